"""Control objectives: composable pure ``jnp`` functions of one trajectory.

A term maps ``states (T+1, S)`` and ``controls (T, U)`` to a scalar cost; terms add up with
``+`` and scale with ``*``. The paper's objective

    J = μ_u Σ_t u_tᵀ W_u u_t + μ_s Σ_t (s_t − s_d)ᵀ W_s (s_t − s_d)

is ``control_effort(μ_u, W_u) + state_error(s_d, μ_s, W_s)`` (the state term at the final step,
or along the way with ``along_the_way=True``); tasks add terms such as ``point_error`` on the
teacher's key points. Angle components are compared through their wrapped difference
(``2·(1 − cos d)``, ≈ d² near zero, smooth and 2π-periodic), so "upright" is one target whether
the pendulum went round once or not.

>>> from neuroanimator.control import objectives as J
>>> obj = J.control_effort(1e-3) + J.state_error([3.14, 0, 0, 0, 0, 0], 1.0, angles=(0, 1, 2))
>>> float(obj(states, controls))                                  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp

TermFn = Callable[[jnp.ndarray, jnp.ndarray], jnp.ndarray]


@dataclasses.dataclass(frozen=True)
class Objective:
    """A sum of weighted cost terms; call it as ``objective(states, controls) -> scalar``.

    Attributes:
        terms: (name, weight, fn) triples; ``fn(states (T+1, S), controls (T, U)) -> ()``.
    """

    terms: tuple[tuple[str, float, TermFn], ...]

    def __call__(self, states, controls):
        return sum(w * fn(states, controls) for _, w, fn in self.terms)

    def parts(self, states, controls) -> dict[str, jnp.ndarray]:
        """Each term's weighted value, by name (for reports)."""
        return {name: w * fn(states, controls) for name, w, fn in self.terms}

    def __add__(self, other: Objective) -> Objective:
        return Objective(self.terms + other.terms)

    def __mul__(self, k: float) -> Objective:
        return Objective(tuple((n, w * float(k), fn) for n, w, fn in self.terms))

    __rmul__ = __mul__


def term(name: str, fn: TermFn, weight: float = 1.0) -> Objective:
    """Wrap a custom ``fn(states (T+1, S), controls (T, U)) -> scalar`` as an objective."""
    return Objective(((name, float(weight), fn),))


def _quad(d, w):
    """Σ over the last axis of d·W·d: W (n,) is a diagonal, (n, n) a full matrix."""
    if w is None:
        return jnp.sum(d * d, axis=-1)
    w = jnp.asarray(w, jnp.float32)
    if w.ndim == 1:
        return jnp.sum(d * d * w, axis=-1)
    return jnp.einsum("...i,ij,...j->...", d, w, d)


def _pick(states, along_the_way: bool):
    return states[1:] if along_the_way else states[-1:]


def control_effort(mu: float = 1.0, weights: Sequence | None = None) -> Objective:
    """μ_u Σ_t u_tᵀ W_u u_t over all super steps (W_u diagonal (U,), full (U, U) or identity)."""
    return term("effort", lambda s, u: jnp.sum(_quad(u, weights)), mu)


def wrapped_difference(s, target, angles: Sequence[int]):
    """s − target, with angle components replaced by ``2 sin(d/2)`` (so that d·d = 2(1 − cos d)):
    shapes (..., S) and (S,) -> (..., S)."""
    d = s - target
    if angles:
        idx = jnp.asarray(tuple(angles))
        d = d.at[..., idx].set(2.0 * jnp.sin(0.5 * d[..., idx]))
    return d


def state_error(
    target: Sequence[float],
    mu: float = 1.0,
    weights: Sequence | None = None,
    *,
    angles: Sequence[int] = (),
    along_the_way: bool = False,
) -> Objective:
    """μ_s Σ (s − s_d)ᵀ W_s (s − s_d): at the final state, or at every super step after the
    start with ``along_the_way``. ``angles`` are compared by their wrapped difference."""
    tgt = jnp.asarray(target, jnp.float32)

    def fn(s, u):
        d = wrapped_difference(_pick(s, along_the_way), tgt, tuple(angles))
        return jnp.sum(_quad(d, weights))

    return term("state", fn, mu)


def point_error(
    points_fn: Callable,
    targets,
    mu: float = 1.0,
    *,
    which: Sequence[int] | None = None,
    scale: float = 1.0,
    along_the_way: bool = False,
) -> Objective:
    """μ Σ_p |x_p − x_p*|² / scale²: key points ``points_fn(s) (..., P, 3)`` (e.g.
    ``teacher.points``) against ``targets (len(which), 3)`` at the final state (or all steps)."""
    tgt = jnp.asarray(targets, jnp.float32)
    sel = None if which is None else jnp.asarray(tuple(which))

    def fn(s, u):
        p = points_fn(_pick(s, along_the_way))
        if sel is not None:
            p = p[..., sel, :]
        return jnp.sum((p - tgt) ** 2) / scale**2

    return term("points", fn, mu)


def velocity_error(
    indices: Sequence[int], mu: float = 1.0, *, along_the_way: bool = False
) -> Objective:
    """μ Σ s_i² over the velocity components ``indices`` (final state by default): "arrive at
    rest"."""
    idx = jnp.asarray(tuple(indices))
    return term("velocity", lambda s, u: jnp.sum(_pick(s, along_the_way)[..., idx] ** 2), mu)


# ---- free bodies (truck, lander): quaternion (w, x, y, z) at ``quat`` in the state ---------
def heading_error(quat: int, target_heading: float, mu: float = 1.0) -> Objective:
    """μ (1 − cos(ψ − ψ*)) at the final state: ψ the heading of the body x axis on the ground
    plane (as ``models.freebody.heading``), computed from the rotation matrix, smooth
    everywhere (≈ (ψ − ψ*)²/2 near the target)."""
    # jnp throughout, so that the target heading may be a traced value (goal-conditioned
    # training draws goals inside one compiled loss)
    c, s = jnp.cos(target_heading), jnp.sin(target_heading)

    def fn(st, u):
        w, x, y, z = (st[-1, quat + i] for i in range(4))
        hx, hy = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)  # R[0, 0], R[1, 0]
        return 1.0 - (hx * c + hy * s) / jnp.sqrt(hx * hx + hy * hy + 1e-9)

    return term("heading", fn, mu)


def tilt(q):
    """1 − R[2, 2] of quaternions q (..., 4) (w, x, y, z; any norm): 1 − cos of the angle
    between the body z axis and the vertical."""
    return 2 * (q[..., 1] ** 2 + q[..., 2] ** 2) / jnp.sum(q * q, axis=-1)


def tilt_error(quat: int, mu: float = 1.0, *, along_the_way: bool = False) -> Objective:
    """μ (1 − R[2, 2]) (``tilt``), of the final state, or summed over every step with
    ``along_the_way``."""

    def fn(st, u):
        return jnp.sum(tilt(_pick(st, along_the_way)[..., quat : quat + 4]))

    return term("tilt", fn, mu)


def near_ground(h, near: float, width: float):
    """σ((near − h)/width): 1 well below ``near`` metres above rest, 0 well above, the blend
    ``width`` metres wide (the weight of the touch-down penalties). ``jax.nn.sigmoid``, not
    1/(1 + exp(·)): the exponential overflows float32 above ~88 (a lander ~23 m up here), and
    its gradient, inf/inf, turned every gradient of a plan or policy that climbed there NaN."""
    return jax.nn.sigmoid((near - h) / width)


def soft_touchdown(
    height: int,
    vz: int,
    rest_height: float,
    mu: float = 1.0,
    *,
    safe_speed: float = 0.5,
    near: float = 2.0,
    width: float = 0.5,
) -> Objective:
    """μ Σ_t σ((near − h_t)/width) · max(0, −vz_t − safe_speed)²: descending faster than
    ``safe_speed`` (m/s) is penalized only near the ground, h_t = s_t[height] − rest_height
    being the height above the resting height (m), every step after the start."""

    def fn(st, u):
        h = st[1:, height] - rest_height
        excess = jnp.maximum(0.0, -st[1:, vz] - safe_speed)
        return jnp.sum(near_ground(h, near, width) * excess**2)

    return term("touchdown", fn, mu)


def descent_profile(
    height: int,
    vz: int,
    rest_height: float,
    mu: float = 1.0,
    *,
    touchdown_speed: float = 0.5,
    rate: float = 0.2,
    blend: float = 0.2,
) -> Objective:
    """μ Σ_t (vz_t − v*(h_t))²: a descent rate that falls with the height above rest h (m),
    v*(h) = −(touchdown_speed + rate·h)·tanh(h/blend) (m/s), every step after the start; a
    dense guide towards a soft touch-down (at ``touchdown_speed``) and rest on the ground (0)."""

    def fn(st, u):
        h = jnp.maximum(st[1:, height] - rest_height, 0.0)
        ref = -(touchdown_speed + rate * h) * jnp.tanh(h / blend)
        return jnp.sum((st[1:, vz] - ref) ** 2)

    return term("descent", fn, mu)
