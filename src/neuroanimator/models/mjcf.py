"""Teachers backed by MuJoCo: an MJCF model simulated with ``mujoco.rollout``.

The state is ``qpos[keep] ⊕ qvel ⊕ act``: every velocity, the positions that change the dynamics
(a wheel's spin angle, for one, does not and can be left out; left-out positions start every
simulation at their reference value), and the activations of actuators that have one (a
filtered motor, an integrated velocity servo, a muscle: state the next step depends on). Free
and ball joints keep their quaternions in ``qpos`` (normalized on the way in). Controls are the
actuators' ``ctrl``; external forces are chosen components of ``xfrc_applied`` (a force or
torque on a body's centre of mass, world frame).
Controls and forces are repeated ``n`` times so that they are held over each super step, and the
rollout's per-step output is subsampled at the super-step boundaries.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from .base import AbstractTeacher, ModelError

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
_CTRL_XFRC = mujoco.mjtState.mjSTATE_CTRL.value | mujoco.mjtState.mjSTATE_XFRC_APPLIED.value
#: the most super steps of one trajectory that the teacher steps itself rather than through
#: ``mujoco.rollout``: its Python loop costs ~1.7 µs a super step, rollout's fixed cost
#: ~50-70 µs a call (one trajectory of the pendulum, 2026-12-24, 2-core EPYC: 0.44× rollout's
#: time at 1 super step, 0.96× at 16, 1.01× at 40; the lander's 0.75×, 0.95×, 0.96×)
ONE_MAX_STEPS = 16
_W = mujoco.mjtWarning
#: the warnings MuJoCo raises where it resets an unstable simulation
_UNSTABLE = np.array([_W.mjWARN_BADQACC, _W.mjWARN_BADQVEL, _W.mjWARN_BADQPOS], np.int64)


def _offset(model: mujoco.MjModel, spec: int, bit: int) -> int:
    """Offset of component ``bit`` inside a state vector of ``spec`` (components in bit order)."""
    return mujoco.mj_stateSize(model, spec & (bit - 1))


def load_mjcf(path: str | os.PathLike) -> mujoco.MjModel:
    """Load an MJCF file, with a one-line error for a missing or malformed file."""
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"no such MJCF file: {p}")
    try:
        return mujoco.MjModel.from_xml_path(str(p))
    except ValueError as e:  # mujoco raises ValueError with the parser's message
        msg = str(e).strip().splitlines()[0] if str(e).strip() else "parse error"
        raise ModelError(f"cannot load MJCF {p}: {msg}") from None


class MjcfTeacher(AbstractTeacher):
    """Base class of MuJoCo-backed teachers (not registered by itself).

    Args:
        model: the compiled MuJoCo model (its timestep and integrator are the teacher's).
        force_bodies: (body name, component) pairs; component 0..5 indexes xfrc_applied
            (force x, y, z, torque x, y, z). One force input per pair.
        nthread: threads for batched rollouts (default: all cores).
        qpos_keep: indices of the ``qpos`` entries in the state (default: all); a free or
            ball joint's entries must be kept or left out together.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        force_bodies: tuple[tuple[str, int], ...] = (),
        nthread: int | None = None,
        qpos_keep: tuple[int, ...] | None = None,
    ):
        self.model = model
        self.qpos_keep = np.arange(model.nq) if qpos_keep is None else np.asarray(qpos_keep)
        self._quat_adr = self._quaternions()
        self.nthread = max(1, nthread or os.cpu_count() or 1)
        self._force_index = np.array(
            [6 * self._body_id(b) + c for b, c in force_bodies], dtype=np.int64
        )
        ncontrol = mujoco.mj_stateSize(model, _CTRL_XFRC)
        assert ncontrol == model.nu + 6 * model.nbody
        self._ncontrol_full = ncontrol
        self._qpos0 = _offset(model, _FULL, mujoco.mjtState.mjSTATE_QPOS.value)
        self._qvel0 = _offset(model, _FULL, mujoco.mjtState.mjSTATE_QVEL.value)
        self._act0 = _offset(model, _FULL, mujoco.mjtState.mjSTATE_ACT.value)
        #: where each state entry sits in MuJoCo's full-physics state vector
        self._state_index = np.concatenate(
            [
                self._qpos0 + self.qpos_keep,
                self._qvel0 + np.arange(model.nv),
                self._act0 + np.arange(model.na),
            ]
        )
        data = mujoco.MjData(model)
        self._template = np.empty(mujoco.mj_stateSize(model, _FULL))
        mujoco.mj_getState(model, data, self._template, _FULL)
        self._lock = threading.Lock()
        self._pools: dict[int, tuple[mj_rollout.Rollout, list[mujoco.MjData]]] = {}

    def _body_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise ModelError(f"no body named {name!r} in the model")
        return i

    def _quaternions(self) -> np.ndarray:
        """State indices of the first (w) entry of every kept free/ball joint quaternion."""
        keep = {int(q): i for i, q in enumerate(self.qpos_keep)}
        out = []
        J = mujoco.mjtJoint
        for j in range(self.model.njnt):
            typ, adr = int(self.model.jnt_type[j]), int(self.model.jnt_qposadr[j])
            if typ not in (J.mjJNT_FREE, J.mjJNT_BALL):
                continue
            qa = adr + (3 if typ == J.mjJNT_FREE else 0)
            span = range(adr, qa + 4)
            kept = [k in keep for k in span]
            if any(kept) and not all(kept):
                raise ModelError("qpos_keep must keep a free or ball joint whole or not at all")
            if all(kept):
                out.append(keep[qa])
        return np.asarray(out, dtype=np.int64)

    @property
    def npos(self) -> int:
        """Number of position entries at the front of the state."""
        return len(self.qpos_keep)

    @property
    def velocity_index(self) -> tuple[int, ...]:
        """State indices of the joint velocities (``qvel``), between the positions and the
        activations."""
        return tuple(range(self.npos, self.npos + self.model.nv))

    def qpos_of(self, s: np.ndarray) -> np.ndarray:
        """(..., nstate) states -> (..., nq) MuJoCo positions, left-out entries at qpos0."""
        s = np.asarray(s, dtype=np.float64)
        qpos = np.broadcast_to(self.model.qpos0, s.shape[:-1] + (self.model.nq,)).copy()
        qpos[..., self.qpos_keep] = s[..., : self.npos]
        for a in self._quat_adr:
            qa = int(self.qpos_keep[a])
            q = qpos[..., qa : qa + 4]
            qpos[..., qa : qa + 4] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return qpos

    def _pool(self, nthread: int):
        if nthread not in self._pools:
            datas = [mujoco.MjData(self.model) for _ in range(max(1, nthread))]
            self._pools[nthread] = (
                mj_rollout.Rollout(nthread=nthread if nthread > 1 else 0),
                datas,
            )
        return self._pools[nthread]

    def full_states(self, s: np.ndarray) -> np.ndarray:
        """(B, nstate) states -> (B, nfullphysics) MuJoCo full-physics state vectors: the
        reference data's (left-out positions at ``qpos0``), the state's entries at
        ``_state_index``, quaternions normalized (as ``qpos_of``)."""
        full = np.tile(self._template, (s.shape[0], 1))
        full[:, self._state_index] = s
        for a in self._quat_adr:
            q = full[:, self._qpos0 + self.qpos_keep[a] :][:, :4]
            q[:] = q / np.linalg.norm(q, axis=-1, keepdims=True)
        return full

    def _simulate(self, s0, u, f, n):
        B, T, _ = u.shape
        ctrl = np.zeros((B, T, self._ncontrol_full))
        ctrl[..., : self.model.nu] = u
        if self._force_index.size:
            ctrl[..., self.model.nu + self._force_index] = f
        nthread = 1 if B < 2 * self.nthread else self.nthread
        with self._lock:  # a Rollout's thread pool and scratch data serve one call at a time
            pool, datas = self._pool(nthread)
            used = datas if nthread > 1 else datas[:1]
            for d in used:  # (the counts' array: a struct per warning costs ~1.5 µs each)
                d.warning.number[_UNSTABLE] = 0
            if B == 1 and T <= ONE_MAX_STEPS:
                out = self._one(datas[0], s0[0], ctrl[0], n)[None]
            else:
                state, _ = pool.rollout(
                    self.model,
                    datas if nthread > 1 else datas[0],
                    self.full_states(s0),
                    np.repeat(ctrl, n, axis=1),
                    control_spec=_CTRL_XFRC,
                )
                out = np.empty((B, T + 1, s0.shape[1]))
                out[:, 0] = s0
                out[:, 1:] = state[:, n - 1 :: n][..., self._state_index]
            unstable = sum(int(d.warning.number[_UNSTABLE].sum()) for d in used)
        if unstable:
            # MuJoCo resets a simulation whose accelerations, velocities or positions blow up
            # and carries on from the reference pose: the trajectory would be silently wrong
            raise ModelError(
                f"{self.spec.name}: the simulation became unstable ({unstable} times MuJoCo "
                "reset it for NaN or huge values); a smaller timestep or milder inputs needed"
            )
        return out

    def _one(self, d: mujoco.MjData, s: np.ndarray, ctrl: np.ndarray, n: int) -> np.ndarray:
        """One trajectory on the calling thread: state ``s`` (S,), ``ctrl`` (T, C) held over
        ``n`` steps each -> (T+1, S). The same states as ``mujoco.rollout``'s to the bit (its
        solver's warm start zeroed first, as rollout does) without its per-call checks and
        copies, or ours for a batch (``ONE_MAX_STEPS``): one pendulum super step through
        ``simulate`` 93 against 170 µs, and the policy's evaluation between such steps, whose
        memory traffic evicts its weights, ~1 µs cheaper."""
        m = self.model
        full = self.full_states(s[None])[0]
        mujoco.mj_setState(m, d, full, _FULL)
        d.qacc_warmstart[:] = 0
        out = np.empty((len(ctrl) + 1, s.size))
        out[0] = s
        for t, c in enumerate(ctrl):
            mujoco.mj_setState(m, d, c, _CTRL_XFRC)
            mujoco.mj_step(m, d, nstep=n)
            mujoco.mj_getState(m, d, full, _FULL)
            out[t + 1] = full[self._state_index]
        return out

    def simulator_threads(self) -> int:
        return self.nthread

    def simulator(self) -> str:
        return f"MuJoCo {mujoco.__version__}, mujoco.rollout on {self.nthread} threads"

    def mujoco_model(self) -> mujoco.MjModel:
        return self.model

    def velocity_pairs(self) -> tuple[tuple[int, int], ...]:
        """(state index of a position, of its velocity) for every kept hinge, slide and free-
        joint translation (whose qvel is the world velocity); quaternions have none."""
        keep = {int(q): i for i, q in enumerate(self.qpos_keep)}
        J = mujoco.mjtJoint
        pairs = []
        for j in range(self.model.njnt):
            typ = int(self.model.jnt_type[j])  # numpy ints do not match the enum with `in`
            qa, va = int(self.model.jnt_qposadr[j]), int(self.model.jnt_dofadr[j])
            span = 3 if typ == J.mjJNT_FREE else (1 if typ in (J.mjJNT_HINGE, J.mjJNT_SLIDE) else 0)
            for k in range(span):
                if qa + k in keep:
                    pairs.append((keep[qa + k], self.npos + va + k))
        return tuple(pairs)

    def variant(self, dt: float, integrator: str) -> MjcfTeacher:
        """A copy of this teacher simulated with another timestep and integrator, the super step
        kept the same length (``n`` scaled); for convergence checks against a finer reference."""
        import copy
        import dataclasses

        other = copy.copy(self)
        other.model = copy.copy(self.model)
        other.model.opt.timestep = dt
        other.model.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
        n = round(self.spec.dt_super / dt)
        if abs(n * dt - self.spec.dt_super) > 1e-12:
            raise ModelError(f"dt={dt} does not divide the super step {self.spec.dt_super}")
        other.spec = dataclasses.replace(self.spec, dt=dt, n=n, integrator=integrator.upper())
        other._lock = threading.Lock()
        other._pools = {}
        return other

    def close(self) -> None:
        for pool, _ in self._pools.values():
            pool.close()
        self._pools.clear()
