"""The teacher interface: what every physics-based model offers the rest of the system.

A teacher is static (its physical parameters are fixed when it is made) and its state is dynamic:
``simulate`` maps initial states and held-per-super-step controls and forces to the state at the
end of every super step. Host-side methods take and return numpy arrays; the frame operators and
``points`` are pure array functions that also work on ``jax.numpy`` arrays, so they can sit inside
``jit`` and be differentiated.
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import json
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


class ModelError(ValueError):
    """Bad input to a teacher: unknown name, wrong shapes, non-finite values."""


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """Names, sizes and bounds of a teacher's state ``s``, control ``u`` and force ``f`` groups.

    Attributes:
        name: registry name of the model.
        state_names, control_names, force_names: one name per component.
        control_low, control_high: bounds of each control component.
        force_scale: typical magnitude of each force component (N), for documentation and
            normalization; forces are not clipped.
        angle_state: indices of state components that are angles (wrap-around).
        dt: simulator timestep δt (s).
        n: default number of simulator steps per super step, Δt = n·δt.
        length: characteristic length (m); point errors are reported as a fraction of it.
        integrator: the simulator's integrator, as used for ``dt``.
    """

    name: str
    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    force_names: tuple[str, ...]
    control_low: tuple[float, ...]
    control_high: tuple[float, ...]
    force_scale: tuple[float, ...]
    angle_state: tuple[int, ...]
    dt: float
    n: int
    length: float
    integrator: str

    @property
    def nstate(self) -> int:
        return len(self.state_names)

    @property
    def ncontrol(self) -> int:
        return len(self.control_names)

    @property
    def nforce(self) -> int:
        return len(self.force_names)

    @property
    def dt_super(self) -> float:
        return self.dt * self.n

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelSpec:
        fields = {f.name for f in dataclasses.fields(cls)}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in fields}
        return cls(**kw)


PERTURB_SEED = 1618033  # the signs of ``perturb``'s nudges


@dataclasses.dataclass(frozen=True)
class Reflection:
    """A mirror symmetry of a teacher's dynamics: with ``M`` the map below, simulating M(s0),
    M(u), M(f) gives M of the original trajectory (a dolphin turning right is the mirror image
    of one turning left). Each of state, controls and forces is mapped by taking coordinates
    in a new order and flipping some signs: ``x' = sign * x[..., index]``. Training uses it to
    add the mirror image of every trajectory (``TrainConfig.mirror``), so that the emulator
    learns both sides of a symmetric motion from the same data."""

    state_index: tuple[int, ...]
    state_sign: tuple[float, ...]
    control_index: tuple[int, ...]
    control_sign: tuple[float, ...]
    force_index: tuple[int, ...]
    force_sign: tuple[float, ...]

    def apply(self, s, u, f):
        """Mirror states (..., S), controls (..., U) and forces (..., F) (numpy arrays)."""
        return self.state(s), self.control(u), _mirror(f, *self._maps[2])

    def state(self, s):
        """Mirror states (..., S) alone."""
        return _mirror(s, *self._maps[0])

    def control(self, u):
        """Mirror controls (..., U) alone."""
        return _mirror(u, *self._maps[1])

    @functools.cached_property
    def _maps(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """(index, sign) arrays of the state, control and force maps, made once: made from
        the tuples at each call, a dolphin state's map cost 13 µs instead of 1 µs, in a
        policy's every mirrored control step."""
        return tuple(
            (np.asarray(index, np.intp), np.asarray(sign, np.float64))
            for index, sign in (
                (self.state_index, self.state_sign),
                (self.control_index, self.control_sign),
                (self.force_index, self.force_sign),
            )
        )


def _mirror(a, index: np.ndarray, sign: np.ndarray):
    """``sign * a[..., index]`` (a ``Reflection``'s map of one kind of array; one state,
    the policy's case, indexed without the ellipsis: 2 µs instead of 4)."""
    a = np.asarray(a)
    return (a[index] if a.ndim == 1 else a[..., index]) * sign


def _xp(a: Any):
    """The array namespace of ``a``: jax.numpy for jax arrays and tracers, numpy otherwise."""
    return jnp if isinstance(a, jax.Array) else np


class AbstractTeacher(abc.ABC):
    """A physics-based model that can be simulated and emulated.

    Subclasses fill ``spec``, ``simulate``, the three samplers and ``points``; free bodies
    override ``to_local``/``to_global`` (the identity here, right for models fixed in the world)
    and any model may override ``features`` (the network's encoding of a local state).
    """

    spec: ModelSpec
    #: True where the model is fixed in the world: to_local/to_global are the identity, so
    #: rollouts may precompute the control and force terms outside the time loop.
    fixed_frame: bool = True
    #: One name per key point of ``points`` (empty: unnamed), for legends and reports.
    point_names: tuple[str, ...] = ()

    # ---- simulation -------------------------------------------------------------------------
    @abc.abstractmethod
    def _simulate(self, s0: np.ndarray, u: np.ndarray, f: np.ndarray, n: int) -> np.ndarray:
        """Validated inputs: s0 (B, S), u (B, T, U), f (B, T, F) float64 -> (B, T+1, S)."""

    def simulate(
        self, s0: np.ndarray, u: np.ndarray, f: np.ndarray | None = None, n: int | None = None
    ) -> np.ndarray:
        """Simulate the teacher, controls and forces held constant over each super step.

        Args:
            s0: (batch, nstate) initial states.
            u: (batch, T, ncontrol) controls, one row per super step; clipped to the bounds.
            f: (batch, T, nforce) external forces, one row per super step (zeros if None).
            n: simulator steps per super step (default ``spec.n``).
        Returns:
            (batch, T+1, nstate) states at the start and at the end of every super step.
        """
        s0, u, f = self.check_inputs(s0, u, f)
        n = self.spec.n if n is None else int(n)
        if n < 1:
            raise ModelError(f"n must be a positive integer, got {n}")
        lo, hi = np.asarray(self.spec.control_low), np.asarray(self.spec.control_high)
        return self._simulate(s0, np.clip(u, lo, hi), f, n)

    def check_inputs(
        self, s0: Any, u: Any, f: Any = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Validate shapes and finiteness; return float64 arrays (B, S), (B, T, U), (B, T, F)."""
        sp = self.spec
        s0 = np.asarray(s0, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        if s0.ndim != 2 or s0.shape[1] != sp.nstate:
            raise ModelError(
                f"{sp.name}: initial states must have shape (batch, {sp.nstate}), got {s0.shape}"
            )
        if u.ndim != 3 or u.shape[0] != s0.shape[0] or u.shape[2] != sp.ncontrol:
            raise ModelError(
                f"{sp.name}: controls must have shape ({s0.shape[0]}, T, {sp.ncontrol}), "
                f"got {u.shape}"
            )
        if f is None:
            f = np.zeros(u.shape[:2] + (sp.nforce,))
        f = np.asarray(f, dtype=np.float64)
        if f.shape != u.shape[:2] + (sp.nforce,):
            raise ModelError(
                f"{sp.name}: forces must have shape {u.shape[:2] + (sp.nforce,)}, got {f.shape}"
            )
        for name, a in (("initial states", s0), ("controls", u), ("forces", f)):
            if not np.isfinite(a).all():  # (np.all's dispatch: ~1 µs a call more)
                raise ModelError(f"{sp.name}: {name} contain NaN or inf")
        return s0, u, f

    # ---- typical-use distribution -----------------------------------------------------------
    @abc.abstractmethod
    def sample_states(self, rng: np.random.Generator, batch: int) -> np.ndarray:
        """(batch, nstate) initial states from the typical-use distribution."""

    @abc.abstractmethod
    def sample_controls(self, rng: np.random.Generator, batch: int, steps: int) -> np.ndarray:
        """(batch, steps, ncontrol) control sequences from the typical-use distribution."""

    @abc.abstractmethod
    def sample_forces(self, rng: np.random.Generator, batch: int, steps: int) -> np.ndarray:
        """(batch, steps, nforce) external-force sequences from the typical-use distribution."""

    def sample_typical(
        self, rng: np.random.Generator, batch: int, steps: int, *, outside: bool = False
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(starts, controls, forces) of ``batch`` typical-use trajectories of ``steps`` super
        steps, drawn from ``rng`` in that order (``sample_states`` or, with ``outside``,
        ``sample_states_outside``; then ``sample_controls`` and ``sample_forces``): the one
        place every dataset, held-out set and probe draws them, so that a seed means the same
        trajectories everywhere."""
        states = self.sample_states_outside if outside else self.sample_states
        s0 = states(rng, batch)
        return s0, self.sample_controls(rng, batch, steps), self.sample_forces(rng, batch, steps)

    #: Version of this model's network encoding (``features``, ``control_features``). A model
    #: bumps it when its encoding changes meaning; every saved emulator records it and loading
    #: refuses one saved with another version, whose network would misread its inputs.
    encoding_version: int = 1

    #: What ``sample_states_outside`` draws, in words (``evaluate`` reports it).
    outside_description: str = (
        "Typical starts moving twice as fast: every velocity of a position and every angular "
        "velocity doubled."
    )

    def sample_states_outside(self, rng: np.random.Generator, batch: int) -> np.ndarray:
        """(batch, nstate) starts outside typical use, where an emulator is expected to be
        worse: what its uncertainty estimate is tested on. Default: typical starts moving
        twice as fast; models override it (and ``outside_description``) with what their users
        would try (the lander far higher up)."""
        s = self.sample_states(rng, batch)
        fast = sorted({v for _, v in self.velocity_pairs()})
        fast += [w + k for _, w in self.quaternion_pairs() for k in range(3)]
        s[:, fast] *= 2.0
        return s

    # ---- frame operators and encodings (pure, jnp-compatible) -------------------------------
    def to_local(self, s, u, f):
        """T_x⁰: express (s, u, f) in the model's own frame. Identity for fixed models."""
        return s, u, f

    def to_global(self, s, y):
        """T_y⁰: put a local next state ``y`` back in the world frame of reference state ``s``."""
        return y

    def to_local_next(self, s, s_next):
        """Inverse of ``to_global``: the next state ``s_next`` in the local frame of ``s``."""
        return s_next

    def features(self, x):
        """Network encoding of a local state ``x`` (..., nstate) -> (..., nfeatures).

        Default: angles as (sin, cos), the rest as is.
        """
        xp = _xp(x)
        ang = list(self.spec.angle_state)
        rest = [i for i in range(self.spec.nstate) if i not in ang]
        parts = []
        if ang:
            a = x[..., ang]
            parts += [xp.sin(a), xp.cos(a)]
        if rest:
            parts.append(x[..., rest])
        return xp.concatenate(parts, axis=-1)

    def control_features(self, x, u):
        """Network encoding of the local controls ``u`` (..., ncontrol) given the local state
        ``x``: (..., ncontrol) -> (..., ncontrols). Default: the controls as they are. A model
        may add what its kinematics makes of them (a thrust as a vector, for one)."""
        return u

    @abc.abstractmethod
    def points(self, s):
        """World positions of the model's key points: (..., nstate) -> (..., P, 3)."""

    def point_error(self, a, b):
        """The error metric of every accuracy figure: the mean distance between the key points
        of states a and b (..., nstate), as a fraction of the length -> (...). numpy or jnp."""
        xp = jnp if isinstance(a, jax.Array) or isinstance(b, jax.Array) else np
        d = xp.asarray(self.points(a)) - xp.asarray(self.points(b))
        return xp.linalg.norm(d, axis=-1).mean(axis=-1) / self.spec.length

    def velocity_pairs(self) -> tuple[tuple[int, int], ...]:
        """(position index, velocity index) pairs of the state, the tangents used by cubic
        interpolation. Default: none (interpolation falls back to linear)."""
        return ()

    def quaternion_pairs(self) -> tuple[tuple[int, int], ...]:
        """(quaternion start index, body angular velocity start index) of every unit
        quaternion in the state (free bodies). Default: none."""
        return ()

    def quaternion_index(self) -> tuple[int, ...]:
        """Start indices of the state's unit quaternions (renormalized by interpolation)."""
        return tuple(q for q, _ in self.quaternion_pairs())

    def perturbed_coordinates(self) -> set[int]:
        """The state coordinates ``perturb`` moves by ±eps: positions paired with a velocity,
        those velocities, and the angular velocities of the quaternions."""
        pos_vel = {i for pair in self.velocity_pairs() for i in pair}
        ang = {w + k for _, w in self.quaternion_pairs() for k in range(3)}
        return pos_vel | ang

    def perturb(self, s: np.ndarray, eps: float) -> np.ndarray:
        """A copy of states ``s`` nudged by ``eps``: the probe of the teacher's own sensitivity
        (what no emulator can beat), which must change the motion, not move the model as a
        whole. Every position that has a velocity (joint angles, slides, body translations,
        the dolphin's node coordinates, so its shape changes) and every velocity of those and
        of the orientations is moved by +eps or -eps (signs drawn once from a fixed seed, the
        same for every state and run), angles without a velocity by +eps, and every unit
        quaternion is turned by eps radians about a fixed axis of its frame (orientation)."""
        out = np.array(s, dtype=np.float64, copy=True)
        idx = sorted(self.perturbed_coordinates())
        signs = np.random.default_rng(PERTURB_SEED).choice([-1.0, 1.0], size=len(idx))
        out[..., idx] += eps * signs
        rest = sorted(set(self.spec.angle_state) - set(idx))  # angles with no velocity
        out[..., rest] += eps
        if self.quaternion_index():
            from .freebody import quat_mul

            axis = np.array([1.0, -2.0, 3.0]) / np.sqrt(14.0)
            turn = np.concatenate([[np.cos(eps / 2)], np.sin(eps / 2) * axis])
            for q in self.quaternion_index():
                out[..., q : q + 4] = quat_mul(out[..., q : q + 4], turn)
        return out

    # ---- what callers outside the physics need ---------------------------------------------
    def simulator_threads(self) -> int:
        """Threads ``simulate`` runs a batch on (reported beside every speed figure)."""
        return 1

    def simulator(self) -> str:
        """What runs ``simulate``, in words (reported beside every speed figure)."""
        return f"{type(self).__name__}.simulate (Python) on {self.simulator_threads()} thread(s)"

    def reflection(self) -> Reflection | None:
        """The model's mirror symmetry (``Reflection``), or None where it declares none."""
        return None

    def hierarchy_groups(self, structure: str = "suf", latent: int = 16) -> list[dict] | None:
        """The tree of sub-networks of a hierarchical emulator for this model (see
        ``networks.Hierarchy``), or None where the model defines none."""
        return None

    def mujoco_model(self):
        """The ``mujoco.MjModel`` that draws this teacher (with ``qpos_of``), or None where it
        is not MuJoCo-backed."""
        return None

    def qpos_of(self, s: np.ndarray) -> np.ndarray:
        """MuJoCo positions (..., nq) of states (..., nstate); MuJoCo-backed teachers only."""
        raise NotImplementedError(f"{self.spec.name} is not MuJoCo-backed")

    def spring_body(self):
        """The point-mass and spring body the spring renderer draws (the dolphin), or None."""
        return None

    # ---- identity -----------------------------------------------------------------------------
    def record(self) -> dict:
        """How to make this teacher again, stored with every dataset and emulator. A registered
        model is its name; a teacher made from a file (``GenericMjcf``) adds the file's hash
        and the options it was made with."""
        return {"kind": "registered", "name": self.spec.name}

    def write_files(self, directory) -> dict:
        """Write into ``directory`` what ``record`` needs to make this teacher on another
        machine (nothing for a registered model); return the record."""
        return self.record()

    def describe(self) -> str:
        """One paragraph on the model and its typical-use distribution."""
        return (self.__doc__ or self.spec.name).strip().split("\n\n")[0]
