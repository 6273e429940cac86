"""The operators around the network: input structures and the normalizers T_x^σ, T_y^σ.

The frame operators T_x⁰ / T_y⁰ belong to the teacher (``to_local``/``to_global``), since only
the model knows its own frame; the Δ-state operator T_y^Δ is the addition in ``Emulator.step``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError

#: Which groups feed the network for each of the paper's input structures.
STRUCTURES: dict[str, tuple[str, ...]] = {
    "suf": ("s", "u", "f"),
    "sf": ("s", "f"),
    "su": ("s", "u"),
    "s": ("s",),
}


def check_structure(structure: str) -> tuple[str, ...]:
    if structure not in STRUCTURES:
        raise ConfigError(
            f"unknown input structure {structure!r}; choose from {', '.join(STRUCTURES)}"
        )
    return STRUCTURES[structure]


class Normalizer(eqx.Module):
    """Zero mean, unit variance per component: z = (x - mean) / std, fitted on data."""

    mean: jnp.ndarray
    std: jnp.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, floor: float = 1e-5, relative: float = 1e-5) -> Normalizer:
        """Fit on samples ``x`` (N, D). Components that do not vary beyond float32 rounding
        get std 1 (left as they are): a spread below ``floor`` or below ``relative`` × |mean|.
        Scaled to unit variance, such a component is mostly rounding noise, and the network
        learns to amplify it: the truck's features of its tiny roll and pitch (cosines with
        mean 0.9999996 and std 3e-6, a sine with std 3.6e-6) made 1e-7 of relative noise on
        the state change a predicted wheel spin rate by 0.11 rad/s in one step; retrained the
        same way with them left as they are, 1.6e-4, at an equal or lower error."""
        x = np.asarray(x, dtype=np.float64)
        x = x.reshape(int(np.prod(x.shape[:-1])), x.shape[-1])
        mean = x.mean(axis=0)
        std = x.std(axis=0)
        std = np.where(std < np.maximum(floor, relative * np.abs(mean)), 1.0, std)
        return cls(jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32))

    def __call__(self, x):
        return (x - self.mean) / self.std

    def inverse(self, z):
        return z * self.std + self.mean

    def to_json(self) -> dict:
        return {"mean": np.asarray(self.mean).tolist(), "std": np.asarray(self.std).tolist()}

    @classmethod
    def from_json(cls, d: dict) -> Normalizer:
        return cls(jnp.asarray(d["mean"], jnp.float32), jnp.asarray(d["std"], jnp.float32))


def _quat_step(q, w, dt):
    """q ⊗ exp(½·w·dt): a unit quaternion (..., 4) turned by a body angular velocity w
    (..., 3) held for dt, minus q — the orientation change of rigid-body kinematics."""
    half = 0.5 * dt * w
    a2 = jnp.sum(half * half, axis=-1, keepdims=True)
    a = jnp.sqrt(a2 + 1e-30)
    # sin(a)/a and cos(a), smooth through a = 0
    s = jnp.where(a2 < 1e-12, 1.0 - a2 / 6.0, jnp.sin(a) / a)
    e = jnp.concatenate([jnp.cos(a), s * half], axis=-1)
    qw, qv = q[..., :1], q[..., 1:]
    ew, ev = e[..., :1], e[..., 1:]
    prod = jnp.concatenate(
        [qw * ew - jnp.sum(qv * ev, axis=-1, keepdims=True), qw * ev + ew * qv + jnp.cross(qv, ev)],
        axis=-1,
    )
    return prod - q


class DeltaOperator:
    """T_y^Δ: how the network's (unnormalized) output becomes the change of the local state.

    ``plain`` (the paper): the output is the change itself. ``kinematic``: for each
    (position, velocity) pair the position change is predicted by the trapezoid rule from the
    current velocity and the predicted velocity change, Δq = Δt·(q̇ + Δq̇/2), and, for each
    (quaternion, body angular velocity) pair, the orientation change by turning at the mean
    angular velocity, Δq = q ⊗ exp(½Δt(ω + Δω/2)) − q; the network only adds a correction.
    A small network then spends its precision on the accelerations, which is what the poses
    follow from. It acts after the network, so ``fold`` (which only rewrites the network's
    layers) leaves it as is.
    """

    def __init__(
        self,
        pairs: tuple[tuple[int, int], ...],
        dt: float,
        quats: tuple[tuple[int, int], ...] = (),
    ):
        self.pairs = tuple(pairs)
        self.dt = float(dt)
        self.quats = tuple(quats)

    def _kinematics(self, xs, dv):
        """The kinematic part of the change, given the (predicted or observed) change dv."""
        out = jnp.zeros_like(xs)
        if self.pairs:
            p = [a for a, _ in self.pairs]
            v = [b for _, b in self.pairs]
            out = out.at[..., p].set(self.dt * (xs[..., v] + 0.5 * dv[..., v]))
        for iq, iw in self.quats:
            w = xs[..., iw : iw + 3] + 0.5 * dv[..., iw : iw + 3]
            out = out.at[..., iq : iq + 4].set(_quat_step(xs[..., iq : iq + 4], w, self.dt))
        return out

    def apply(self, xs, d):
        """Change of the local state from the network output d: (..., S), (..., S) -> (..., S)."""
        if not self.pairs and not self.quats:
            return d
        return d + self._kinematics(xs, d)

    def residual(self, xs, delta):
        """Inverse of ``apply``: the network target for an observed change ``delta``."""
        if not self.pairs and not self.quats:
            return delta
        # the kinematic part depends on d only through the velocity entries, which it leaves
        # unchanged, so the observed change gives it directly
        return delta - self._kinematics(xs, delta)


DELTAS = ("plain", "kinematic")


def make_delta(kind: str, teacher) -> DeltaOperator:
    if kind == "plain":
        return DeltaOperator((), 0.0)
    if kind == "kinematic":
        return DeltaOperator(
            teacher.velocity_pairs(), teacher.spec.dt_super, teacher.quaternion_pairs()
        )
    raise ConfigError(f"unknown delta operator {kind!r}; choose from {', '.join(DELTAS)}")
