"""Teachers backed by MuJoCo: an MJCF model simulated with ``mujoco.rollout``.

The state is ``qpos ⊕ qvel``; controls are the actuators' ``ctrl``; external forces are chosen
components of ``xfrc_applied`` (a force or torque on a body's centre of mass, world frame).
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
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        force_bodies: tuple[tuple[str, int], ...] = (),
        nthread: int | None = None,
    ):
        if model.nq != model.nv:
            raise ModelError("MjcfTeacher supports models with nq == nv (hinge and slide joints)")
        self.model = model
        self.nthread = max(1, nthread or os.cpu_count() or 1)
        self._force_index = np.array(
            [6 * self._body_id(b) + c for b, c in force_bodies], dtype=np.int64
        )
        ncontrol = mujoco.mj_stateSize(model, _CTRL_XFRC)
        assert ncontrol == model.nu + 6 * model.nbody
        self._ncontrol_full = ncontrol
        self._qpos0 = _offset(model, _FULL, mujoco.mjtState.mjSTATE_QPOS.value)
        self._qvel0 = _offset(model, _FULL, mujoco.mjtState.mjSTATE_QVEL.value)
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

    def _pool(self, nthread: int):
        if nthread not in self._pools:
            datas = [mujoco.MjData(self.model) for _ in range(max(1, nthread))]
            self._pools[nthread] = (
                mj_rollout.Rollout(nthread=nthread if nthread > 1 else 0),
                datas,
            )
        return self._pools[nthread]

    def full_states(self, s: np.ndarray) -> np.ndarray:
        """(B, nstate) states -> (B, nfullphysics) MuJoCo full-physics state vectors."""
        nq = self.model.nq
        full = np.tile(self._template, (s.shape[0], 1))
        full[:, self._qpos0 : self._qpos0 + nq] = s[:, :nq]
        full[:, self._qvel0 : self._qvel0 + nq] = s[:, nq:]
        return full

    def _simulate(self, s0, u, f, n):
        B, T, _ = u.shape
        nq = self.model.nq
        ctrl = np.zeros((B, T, self._ncontrol_full))
        ctrl[..., : self.model.nu] = u
        if self._force_index.size:
            ctrl[..., self.model.nu + self._force_index] = f
        ctrl = np.repeat(ctrl, n, axis=1)
        nthread = 1 if B < 2 * self.nthread else self.nthread
        with self._lock:  # a Rollout's thread pool and scratch data serve one call at a time
            pool, datas = self._pool(nthread)
            state, _ = pool.rollout(
                self.model,
                datas if nthread > 1 else datas[0],
                self.full_states(s0),
                ctrl,
                control_spec=_CTRL_XFRC,
            )
        out = np.empty((B, T + 1, 2 * nq))
        out[:, 0] = s0
        sub = state[:, n - 1 :: n]
        out[:, 1:, :nq] = sub[..., self._qpos0 : self._qpos0 + nq]
        out[:, 1:, nq:] = sub[..., self._qvel0 : self._qvel0 + nq]
        return out

    def velocity_pairs(self) -> tuple[tuple[int, int], ...]:
        nq = self.model.nq
        return tuple((i, nq + i) for i in range(nq))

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
