"""A teacher made from any MJCF file: state, controls, pushes, frame, features, key points and
typical use derived from the model itself.

>>> import neuroanimator as na
>>> t = na.models.make("path/to/reacher.xml")          # or GenericMjcf(path, MjcfOptions(...))

What is derived, and how (documented for users in ``GenericMjcf``'s docstring):

- state: every ``qpos`` entry, every ``qvel`` entry (free and ball joints keep their
  quaternions), then the activations of actuators that have one; controls: the actuators,
  bounded by their ``ctrlrange`` (an unbounded actuator gets ``±ctrl_bound``); forces:
  optional pushes (x, y, z) on named bodies.
- frame: where the world is flat ground under vertical gravity (only horizontal planes are
  fixed in it, no equality constraint to it and no tendon with a site or wrapping geom on it),
  the dynamics do not depend on where the model stands: a free root gets the free-body operators
  (horizontal position and heading removed), unlimited horizontal slides of the root are
  expressed relative to the current state (``to_local`` zeroes them, the network predicts
  their change).
- features: sin/cos of unlimited hinges, the rotation matrix of ball joints, the free-body
  encoding of a free root, everything else as it is; invariant coordinates left out.
- key points: the origins of every body that moves, and every site on one; the length is the
  diameter of the moving geometry at the reference pose.
- mocap bodies stay where the model puts them: scenery fixed in the world, as the world's own
  bodies are (a target marker, an obstacle, the anchor of a weld).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import shutil
from pathlib import Path

import mujoco
import numpy as np

from .base import ModelError, ModelSpec, _xp
from .freebody import FreeBodyFrame, FreeBodyLayout, quat_mul, quat_to_mat, random_quat_tilt
from .mjcf import MjcfTeacher, load_mjcf
from .sampling import held_pushes, held_values

J = mujoco.mjtJoint
MODEL_FILE = "model.mjb"  # the self-contained compiled model an artifact carries
SOURCE_FILE = "model.xml"  # a copy of the MJCF it was compiled from, for people to read


@dataclasses.dataclass(frozen=True)
class MjcfOptions:
    """How a generic teacher is made from its file (recorded with every artifact).

    Attributes:
        push_bodies: bodies that take an external push (x, y, z world force at the centre of
            mass), one force group each.
        fps: target frame rate: the super step is the whole number of the file's timesteps
            closest to 1/fps (ignored when ``n`` is given).
        n: simulator steps per super step (overrides ``fps``).
        timestep, integrator: the simulator's timestep (s) and integrator ("EULER", "RK4",
            "IMPLICIT", "IMPLICITFAST"), default the file's own.
        ctrl_bound: bounds ±ctrl_bound of actuators without a ctrlrange.
        push_scale: standard deviation (N) of sampled pushes; default half the pushed
            subtree's weight.
        invariant: use the frame operators where the world allows them (see the module).
        warmup_s: typical starts are taken along rollouts of up to this many seconds from spread
            poses at rest, so velocities come from the dynamics themselves.
        point_features: give the network the key points of the local state, now and
            extrapolated to mid-step at constant joint velocity (where the bodies are, which
            a small network cannot work out from joint angles by itself).
        limit_features: give the network, for every limited hinge and slide, its distance
            to either end of the range, now and a super step ahead at its current velocity,
            over a tenth of the range and capped at ±1: flat away from the ends, a ramp at
            them, so that a stop within the step (a cart slammed into the end of its rail) is
            one input's kink rather than a corner the network has to carve out of the angle.
            Artifacts recorded before the option have it off.
    """

    push_bodies: tuple[str, ...] = ()
    fps: float = 30.0
    n: int | None = None
    timestep: float | None = None
    integrator: str | None = None
    ctrl_bound: float = 1.0
    push_scale: float | None = None
    invariant: bool = True
    warmup_s: float = 0.5
    point_features: bool = True
    limit_features: bool = True

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> MjcfOptions:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ModelError(f"unknown MJCF options: {', '.join(sorted(unknown))}")
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
        kw.setdefault("limit_features", False)  # recorded before it existed: without
        return cls(**kw)


def model_bytes(model: mujoco.MjModel) -> bytes:
    """The model as MJB bytes (self-contained: meshes and textures included)."""
    buf = np.empty(mujoco.mj_sizeModel(model), dtype=np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return buf.tobytes()


def _axis_angle(axis: np.ndarray, angle, xp):
    """Rotation matrices (..., 3, 3) about the constant unit ``axis`` (3,) by ``angle`` (...)."""
    c, s = xp.cos(angle)[..., None, None], xp.sin(angle)[..., None, None]
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return c * np.eye(3) + s * K + (1 - c) * np.outer(axis, axis)


class _Kinematics:
    """Forward kinematics of a MuJoCo body tree as a pure array function (numpy or jax.numpy),
    following ``mj_kinematics``: body frames from their parents, joints applied in order
    (slides and hinges relative to ``qpos0``, ball and free joints from their quaternions)."""

    def __init__(self, model: mujoco.MjModel):
        m = model
        self.parent = m.body_parentid.copy()
        self.pos = m.body_pos.copy()
        self.rot = np.array([_quat_mat(q) for q in m.body_quat])
        self.joints = [
            [
                (int(m.jnt_type[j]), int(m.jnt_qposadr[j]), m.jnt_axis[j].copy(), m.jnt_pos[j])
                for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b])
            ]
            for b in range(m.nbody)
        ]
        self.qpos0 = m.qpos0.copy()
        self.mocap = m.body_mocapid.copy()

    def frames(self, qpos):
        """(..., nq) -> lists of body positions (..., 3) and rotations (..., 3, 3)."""
        xp = _xp(qpos)
        batch = qpos.shape[:-1]
        xpos = [xp.zeros(batch + (3,))]
        xmat = [xp.broadcast_to(xp.eye(3), batch + (3, 3))]
        for b in range(1, len(self.parent)):
            p = int(self.parent[b])
            R = xmat[p] @ self.rot[b]
            pos = xpos[p] + xmat[p] @ self.pos[b]
            for typ, adr, axis, anchor in self.joints[b]:
                if typ == J.mjJNT_FREE:
                    pos = qpos[..., adr : adr + 3]
                    q = qpos[..., adr + 3 : adr + 7]
                    R = quat_to_mat(q / xp.linalg.norm(q, axis=-1, keepdims=True))
                    continue
                if typ == J.mjJNT_SLIDE:
                    pos = pos + (R @ axis) * (qpos[..., adr : adr + 1] - self.qpos0[adr])
                    continue
                xanchor = R @ anchor + pos
                if typ == J.mjJNT_HINGE:
                    Rl = _axis_angle(axis, qpos[..., adr] - self.qpos0[adr], xp)
                else:  # ball
                    q = qpos[..., adr : adr + 4]
                    Rl = quat_to_mat(q / xp.linalg.norm(q, axis=-1, keepdims=True))
                R = R @ Rl
                pos = xanchor - R @ anchor
            xpos.append(pos)
            xmat.append(R)
        return xpos, xmat


def _quat_mat(q) -> np.ndarray:
    return quat_to_mat(np.asarray(q, dtype=np.float64) / np.linalg.norm(q))


class GenericMjcf(FreeBodyFrame, MjcfTeacher):
    """A teacher made from an MJCF file. State: ``qpos``, ``qvel``, then the activations
    (``act``) of actuators with dynamics (filters, integrators, muscles); controls: the
    actuators within their ctrlrange; forces: pushes (x, y, z) on ``push_bodies``; key points
    (``point_names``): the origins of the moving bodies and the sites on them (a body whose
    origin no joint moves is represented by its geoms' centres), less those that stay still in
    typical use; length: the diameter of the moving geometry at the reference pose.

    Typical use, as sampled (seeded by the caller's generator):
    - poses: the reference pose ``qpos0`` or one of the file's keyframes, then each joint
      spread: a limited hinge or slide uniform over its range (70 %) or near the reference
      (normal, a tenth of the range), an unlimited hinge uniform over the full circle (50 %) or
      normal (0.3 rad) around the reference, an unlimited slide normal with a quarter of the
      length, a ball joint turned by a random axis-angle (0.3 rad), a free body at its
      reference height with a uniform heading and a small tilt (0.1 rad); a model that
      penetrates the ground is lifted out where its root can move up; then each pose is moved
      onto the model's equality constraints (a closed chain's loop, a weld) by least-norm
      Gauss-Newton steps, or replaced by the reference pose where that does not converge;
    - activations: uniform over ``actrange`` where it is limited, else over the control's
      bounds for the kinds that follow the control (filters; muscles within [0, 1]), else
      zero (an unlimited integrator, a user's dynamics);
    - velocities: zero, then the state after a uniform 0..``warmup_s`` seconds of the sampled
      controls and pushes, so that speeds (and activations) are those the model's own
      dynamics reach;
    - controls: held for 1-8 super steps per actuator, uniform within the bounds (50 %), at
      either bound (20 %) or at the middle of the range (30 %); for a third of the
      trajectories smoothed over three super steps (ramps rather than jumps); each
      trajectory's actuator uses its full amplitude (30 %) or a uniform fraction of it;
    - pushes: on each push body 30 % of the time, normal with ``push_scale``, held 1-6 super
      steps.
    Replace any of it by subclassing and overriding the three ``sample_*`` methods (or train
    on recorded trajectories written in the dataset format, see ``data``).

    Refused with a one-line ModelError: a file that does not parse or references missing
    files, a model nothing drives (no actuators and no pushes), state the teacher's would
    not hold (delay histories, plugin state, plastic deformation), a model whose simulation
    diverges from typical starts. Mocap bodies stay at the model's poses for them (fixed
    scenery).
    """

    def __init__(
        self,
        path: str | Path,
        options: MjcfOptions | None = None,
        *,
        nthread: int | None = None,
        name: str | None = None,
    ):
        self.path = Path(path)
        self.options = opt = options or MjcfOptions()
        if self.path.suffix == ".mjb":
            try:
                model = mujoco.MjModel.from_binary_path(str(self.path))
            except ValueError as e:
                raise ModelError(f"cannot load {self.path}: {e}") from None
            self.source_bytes = self.path.read_bytes()
        else:
            model = load_mjcf(self.path)
            self.source_bytes = model_bytes(model)
        self.sha256 = hashlib.sha256(self.source_bytes).hexdigest()
        if opt.timestep is not None:
            if not opt.timestep > 0:
                raise ModelError(f"timestep must be positive, got {opt.timestep}")
            model.opt.timestep = opt.timestep
        if opt.integrator is not None:
            try:
                model.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{opt.integrator}")
            except AttributeError:
                raise ModelError(
                    f"unknown integrator {opt.integrator!r}; choose EULER, RK4, IMPLICIT or "
                    "IMPLICITFAST"
                ) from None
        if model.nu == 0 and not opt.push_bodies:
            raise ModelError(
                f"{self.path.name} has no actuators and no pushes were asked for: nothing "
                "drives it (give push bodies)"
            )
        St = mujoco.mjtState
        for part, what in (
            (St.mjSTATE_HISTORY, "delayed actuators or sensors (their history)"),
            (St.mjSTATE_PLUGIN, "plugins with state"),
            (St.mjSTATE_PLASTIC, "plastic flex deformation"),
        ):
            if mujoco.mj_stateSize(model, part.value):
                raise ModelError(f"{self.path.name}: {what} are not supported")
        super().__init__(
            model,
            force_bodies=tuple((b, c) for b in opt.push_bodies for c in range(3)),
            nthread=nthread,
        )
        self._kin = _Kinematics(model)
        self._describe_joints()
        self._choose_frame()
        self._choose_points()
        dt = float(model.opt.timestep)
        n = opt.n if opt.n is not None else max(1, round(1.0 / (opt.fps * dt)))
        if n < 1:
            raise ModelError(f"n must be a positive integer, got {n}")
        lo, hi = self._control_bounds()
        integ = mujoco.mjtIntegrator(int(model.opt.integrator)).name.removeprefix("mjINT_")
        self.spec = ModelSpec(
            name=name or self._model_name(),
            state_names=self._state_names(),
            control_names=tuple(
                mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or f"u{i}"
                for i in range(model.nu)
            ),
            force_names=tuple(f"{b}_f{ax}" for b in opt.push_bodies for ax in "xyz"),
            control_low=tuple(lo),
            control_high=tuple(hi),
            force_scale=tuple(s for s in self._push_std() for _ in range(3)),
            angle_state=tuple(self._angles),
            dt=dt,
            n=int(n),
            length=self._length,
            integrator=integ,
        )
        self._drop_still_points()

    # ---- what the file holds --------------------------------------------------------------
    def _model_name(self) -> str:
        stem = self.path.stem
        return stem if stem and stem != "model" else (self.model.names.split(b"\0")[0].decode())

    def _describe_joints(self) -> None:
        m = self.model
        self._angles: list[int] = []  # unlimited hinges: wrap-around angles
        self._balls: list[int] = []  # qpos index of every ball joint's quaternion
        self._free: list[tuple[int, int]] = []  # (qposadr, dofadr) of free joints
        lim = []  # limited hinges and slides
        for j in range(m.njnt):
            typ, adr = int(m.jnt_type[j]), int(m.jnt_qposadr[j])
            if typ in (J.mjJNT_HINGE, J.mjJNT_SLIDE) and m.jnt_limited[j]:
                lo, hi = (float(v) for v in m.jnt_range[j])
                if hi > lo:
                    lim.append((adr, m.nq + int(m.jnt_dofadr[j]), lo, hi))
            if typ == J.mjJNT_HINGE and not m.jnt_limited[j]:
                self._angles.append(adr)
            elif typ == J.mjJNT_BALL:
                self._balls.append(adr)
            elif typ == J.mjJNT_FREE:
                self._free.append((adr, int(m.jnt_dofadr[j])))
        lim = np.array(lim, dtype=np.float64).reshape(-1, 4)
        #: limited hinges and slides: state indices of the position and velocity, the range
        self._limit_q, self._limit_v = lim[:, 0].astype(np.int64), lim[:, 1].astype(np.int64)
        self._limit_lo, self._limit_hi = lim[:, 2], lim[:, 3]

    def _state_names(self) -> tuple[str, ...]:
        m = self.model
        pos, vel = [None] * m.nq, [None] * m.nv
        for j in range(m.njnt):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}"
            typ, qa, va = int(m.jnt_type[j]), int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
            if typ == J.mjJNT_FREE:
                qn = ("x", "y", "z", "qw", "qx", "qy", "qz")
                vn = ("vx", "vy", "vz", "wx", "wy", "wz")
            elif typ == J.mjJNT_BALL:
                qn, vn = ("qw", "qx", "qy", "qz"), ("wx", "wy", "wz")
            else:
                qn, vn = ("",), ("",)
            for k, s in enumerate(qn):
                pos[qa + k] = f"{name}_{s}" if s else name
            for k, s in enumerate(vn):
                vel[va + k] = f"{name}_{s}" if s else f"{name}_vel"
        act = [None] * m.na
        for i in range(m.nu):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or f"actuator{i}"
            adr, num = int(m.actuator_actadr[i]), int(m.actuator_actnum[i])
            for k in range(num if adr >= 0 else 0):
                act[adr + k] = f"{name}_act" if num == 1 else f"{name}_act{k}"
        return tuple(pos) + tuple(vel) + tuple(act)

    def _fixed(self, bodies) -> np.ndarray:
        """Whether each body is fixed in the world: welded to it, or to a mocap body (which
        stays where the model puts it)."""
        w = self.model.body_weldid[np.asarray(bodies)]
        return (w == 0) | (self.model.body_mocapid[w] >= 0)

    def _flat_world(self) -> bool:
        """True where only horizontal planes are fixed in the world and gravity is vertical:
        the dynamics are then the same wherever the model stands on the ground."""
        m = self.model
        g = m.opt.gravity
        if abs(g[0]) > 1e-12 or abs(g[1]) > 1e-12:
            return False
        if self._tendon_through_world() or self._constraint_through_world():
            return False
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        for gi in np.flatnonzero(self._fixed(m.geom_bodyid)):
            if m.geom_type[gi] != mujoco.mjtGeom.mjGEOM_PLANE:
                return False
            if abs(abs(d.geom_xmat[gi].reshape(3, 3)[2, 2]) - 1.0) > 1e-9:
                return False
        return True

    def _tendon_through_world(self) -> bool:
        """Whether a tendon's path touches the world: a site or wrapping geom on a body
        welded to it. Tendons of joints (fixed tendons: the humanoid's abdomen and legs) and
        spatial ones between moving bodies move with the model."""
        m, W = self.model, mujoco.mjtWrap
        for w in range(int(m.nwrap)):
            typ, obj = int(m.wrap_type[w]), int(m.wrap_objid[w])
            if typ == W.mjWRAP_SITE:
                body = m.site_bodyid[obj]
            elif typ in (W.mjWRAP_SPHERE, W.mjWRAP_CYLINDER):
                body = m.geom_bodyid[obj]
            else:  # a joint, a pulley: no place in space
                continue
            if self._fixed(body):
                return True
        return False

    def _constraint_through_world(self) -> bool:
        """Whether an equality constraint ties the model to the world: a connect or weld
        with a body (or a site on one) welded to it, or a kind with no such reading (flex).
        Joint and tendon equalities, and connects or welds between moving bodies (a closed
        chain), move with the model."""
        m, E = self.model, mujoco.mjtEq
        for i in range(int(m.neq)):
            typ = int(m.eq_type[i])
            if typ in (E.mjEQ_JOINT, E.mjEQ_TENDON):
                continue
            if typ not in (E.mjEQ_CONNECT, E.mjEQ_WELD):
                return True
            ids = (int(m.eq_obj1id[i]), int(m.eq_obj2id[i]))
            if int(m.eq_objtype[i]) == mujoco.mjtObj.mjOBJ_SITE:
                ids = tuple(int(m.site_bodyid[k]) for k in ids)
            if any(self._fixed(b) for b in ids):
                return True
        return False

    def _choose_frame(self) -> None:
        """Pick the frame operators the world allows (see the module docstring)."""
        m = self.model
        self._slides: list[int] = []  # qpos indices of invariant horizontal root slides
        self.frame_layout = None
        if not self.options.invariant or not self._flat_world():
            return
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        for j in range(m.njnt):
            b = int(m.jnt_bodyid[j])
            if m.body_parentid[b] != 0:
                continue
            typ, adr = int(m.jnt_type[j]), int(m.jnt_qposadr[j])
            if typ == J.mjJNT_SLIDE and not m.jnt_limited[j] and abs(d.xaxis[j][2]) < 1e-9:
                self._slides.append(adr)
            elif typ == J.mjJNT_FREE and self._free and adr == self._free[0][0]:
                qa, va = adr, m.nq + int(m.jnt_dofadr[j])
                vectors = tuple((3 * k, 3) for k in range(len(self.options.push_bodies)))
                self.frame_layout = FreeBodyLayout(qa, qa + 3, va, va + 3, vectors)
        if self.frame_layout is not None:
            self._slides = []  # a free root's operators already remove the horizontal pose

    def _choose_points(self) -> None:
        """Key points: the origin of every moving body and every site on one; a body whose
        origin no joint moves (it sits on the hinge it turns about) is represented by its
        geoms' centres instead. Each point is (body, offset in the body frame)."""
        m = self.model
        if self._fixed(np.arange(m.nbody)).all():
            raise ModelError(f"{self.path.name}: no body can move (no joints)")
        name = lambda kind, i: mujoco.mj_id2name(m, kind, int(i)) or f"{kind.name[6:].lower()} {i}"  # noqa: E731
        O = mujoco.mjtObj
        cands = [("body", b, b, np.zeros(3), name(O.mjOBJ_BODY, b)) for b in range(1, m.nbody)]
        cands += [
            ("site", k, m.site_bodyid[k], m.site_pos[k], name(O.mjOBJ_SITE, k))
            for k in range(m.nsite)
        ]
        cands += [
            ("geom", g, m.geom_bodyid[g], m.geom_pos[g], name(O.mjOBJ_GEOM, g))
            for g in range(m.ngeom)
        ]
        cands = [c for c in cands if not self._fixed(c[2])]
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        geoms = np.flatnonzero(~self._fixed(m.geom_bodyid))
        if geoms.size:
            r = m.geom_rbound[geoms][:, None]
            lo = (d.geom_xpos[geoms] - r).min(axis=0)
            hi = (d.geom_xpos[geoms] + r).max(axis=0)
            length = float(np.linalg.norm(hi - lo))
        else:
            pts = d.xpos[np.flatnonzero(~self._fixed(np.arange(m.nbody)))]
            length = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
        self._length = length if length > 0 else float(m.stat.extent)
        self._point_body = np.array([c[2] for c in cands], dtype=np.int64)
        self._point_offset = np.array([c[3] for c in cands], dtype=np.float64).reshape(-1, 3)
        pts = np.asarray(self.points(self._spread_qpos(np.random.default_rng(0), 32)))
        moves = np.ptp(pts, axis=0).max(axis=-1) > 1e-9 * self._length
        origin_moves = {c[2] for c, k in zip(cands, moves, strict=True) if k and c[0] == "body"}
        keep = [
            k and (c[0] != "geom" or c[2] not in origin_moves)
            for c, k in zip(cands, moves, strict=True)
        ]
        if not any(keep):
            raise ModelError(f"{self.path.name}: no point of the model moves")
        self.point_kinds = tuple((c[0], int(c[1])) for c in cands)
        self.point_names = tuple(c[4] for c in cands)
        self._keep_points(np.asarray(keep))

    def _keep_points(self, keep: np.ndarray) -> None:
        """Keep the key points where ``keep`` (P,) is True (their bodies, offsets, names)."""
        self._point_body = self._point_body[keep]
        self._point_offset = self._point_offset[keep]
        self.point_kinds = tuple(k for k, m in zip(self.point_kinds, keep, strict=True) if m)
        self.point_names = tuple(n for n, m in zip(self.point_names, keep, strict=True) if m)

    def _drop_still_points(self) -> None:
        """Drop key points that stay where they start in typical use (a target marker on
        free slides that nothing pushes): they are scenery, and would dilute the error."""
        rng = np.random.default_rng(0)
        T = max(2, round(1.0 / self.spec.dt_super))
        traj = self.simulate(*self.sample_typical(rng, 16, T))
        if not np.all(np.isfinite(traj)):
            raise ModelError(f"{self.path.name} diverges in its own simulation from typical starts")
        p = np.asarray(self.points(traj))  # (16, T+1, P, 3)
        moves = np.ptp(p, axis=1).max(axis=(0, -1)) > 1e-9 * self._length
        if moves.any() and not moves.all():
            self._keep_points(moves)

    def _control_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        m = self.model
        b = float(self.options.ctrl_bound)
        lo = np.where(m.actuator_ctrllimited, m.actuator_ctrlrange[:, 0], -b)
        hi = np.where(m.actuator_ctrllimited, m.actuator_ctrlrange[:, 1], b)
        return lo.astype(float), hi.astype(float)

    def _push_std(self) -> list[float]:
        if self.options.push_scale is not None:
            return [float(self.options.push_scale)] * len(self.options.push_bodies)
        g = float(np.linalg.norm(self.model.opt.gravity)) or 1.0
        return [
            0.5 * g * float(self.model.body_subtreemass[self._body_id(b)])
            for b in self.options.push_bodies
        ]

    # ---- identity and files ---------------------------------------------------------------
    def record(self) -> dict:
        """The file's hash and the options, in their JSON form (what artifacts store)."""
        record = {
            "kind": "mjcf",
            "name": self.spec.name,
            "file": MODEL_FILE,
            "sha256": self.sha256,
            "options": self.options.to_dict(),
        }
        return json.loads(json.dumps(record))

    def write_files(self, directory: Path) -> dict:
        directory = Path(directory)
        (directory / MODEL_FILE).write_bytes(self.source_bytes)
        if self.path.suffix != ".mjb":
            shutil.copyfile(self.path, directory / SOURCE_FILE)
        elif (self.path.parent / SOURCE_FILE).is_file():
            shutil.copyfile(self.path.parent / SOURCE_FILE, directory / SOURCE_FILE)
        return self.record()

    def with_options(self, **changes) -> GenericMjcf:
        """The same file made with some options changed (a new teacher)."""
        t = type(self).__new__(type(self))
        GenericMjcf.__init__(
            t,
            self.path,
            dataclasses.replace(self.options, **changes),
            nthread=self.nthread,
            name=self.spec.name,
        )
        return t

    # ---- typical use ----------------------------------------------------------------------
    def _spread_qpos(self, rng: np.random.Generator, batch: int) -> np.ndarray:
        m = self.model
        refs = np.vstack([m.qpos0[None]] + ([m.key_qpos] if m.nkey else []))
        qpos = refs[rng.integers(0, len(refs), size=batch)].copy()
        for j in range(m.njnt):
            typ, a = int(m.jnt_type[j]), int(m.jnt_qposadr[j])
            if typ in (J.mjJNT_HINGE, J.mjJNT_SLIDE):
                if m.jnt_limited[j]:
                    lo, hi = m.jnt_range[j]
                    wide = rng.random(batch) < 0.7
                    near = qpos[:, a] + rng.normal(scale=0.1 * (hi - lo), size=batch)
                    qpos[:, a] = np.clip(np.where(wide, rng.uniform(lo, hi, batch), near), lo, hi)
                elif typ == J.mjJNT_HINGE:
                    wide = rng.random(batch) < 0.5
                    qpos[:, a] += np.where(
                        wide, rng.uniform(-np.pi, np.pi, batch), rng.normal(scale=0.3, size=batch)
                    )
                else:
                    qpos[:, a] += rng.normal(scale=0.25 * self._length, size=batch)
            elif typ == J.mjJNT_BALL:
                axis = rng.normal(size=(batch, 3))
                axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
                ang = rng.normal(scale=0.3, size=batch)
                dq = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], 1)
                qpos[:, a : a + 4] = quat_mul(qpos[:, a : a + 4], dq)
            elif typ == J.mjJNT_FREE:
                q = random_quat_tilt(rng, rng.uniform(-np.pi, np.pi, batch), 0.1)
                qpos[:, a + 3 : a + 7] = quat_mul(q, qpos[:, a + 3 : a + 7])
        return qpos

    def _lift_out(self, qpos: np.ndarray) -> None:
        """Raise poses that penetrate the ground by the depth, where the root can move up."""
        m = self.model
        up = None
        for j in range(m.njnt):
            if m.body_parentid[m.jnt_bodyid[j]] != 0:
                continue
            typ, a = int(m.jnt_type[j]), int(m.jnt_qposadr[j])
            if typ == J.mjJNT_FREE:
                up = a + 2
            elif typ == J.mjJNT_SLIDE and np.allclose(np.abs(m.jnt_axis[j]), (0, 0, 1)):
                up = a
        if up is None or m.ngeom == 0:
            return
        d = mujoco.MjData(m)
        for k in range(qpos.shape[0]):
            d.qpos[:] = qpos[k]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)
            depth = -min((c.dist for c in d.contact[: d.ncon]), default=0.0)
            if depth > 0:
                qpos[k, up] += depth + 1e-3

    def _spread_act(self, rng: np.random.Generator, batch: int) -> np.ndarray:
        """Activations of typical starts (see the class docstring): (batch, na)."""
        m, D = self.model, mujoco.mjtDyn
        act = np.zeros((batch, m.na))
        lo, hi = self._control_bounds()
        for i in range(m.nu):
            adr, num = int(m.actuator_actadr[i]), int(m.actuator_actnum[i])
            dyn = int(m.actuator_dyntype[i])
            if adr < 0:
                continue
            if m.actuator_actlimited[i]:
                a, b = m.actuator_actrange[i]
            elif dyn in (D.mjDYN_FILTER, D.mjDYN_FILTEREXACT):
                a, b = lo[i], hi[i]
            elif dyn == D.mjDYN_MUSCLE:
                a, b = np.clip((lo[i], hi[i]), 0.0, 1.0)
            else:
                continue
            act[:, adr : adr + num] = rng.uniform(a, b, (batch, num))
        return act

    def rest_state(self, qpos, act=None) -> np.ndarray:
        """The state (nstate,) at rest in the pose ``qpos`` (nq,): every velocity zero, the
        activations ``act`` (na,), default zero (as MuJoCo resets them)."""
        m = self.model
        act = np.zeros(m.na) if act is None else np.asarray(act, dtype=np.float64)
        return np.concatenate([np.asarray(qpos, dtype=np.float64), np.zeros(m.nv), act])

    def _onto_constraints(self, qpos: np.ndarray, iterations: int = 50) -> None:
        """Move poses onto the model's equality constraints (a closed chain's loop, a weld),
        in place: Gauss-Newton steps of least norm on the residuals MuJoCo reports. A pose
        spread joint by joint breaks them, and the solver's pull back from far off blows the
        simulation up. A pose that does not come within 1e-9 of the length is replaced by
        the reference pose, brought onto them the same way; where even the reference pose
        does not get there (constraints not meant to hold exactly: anchors that disagree, a
        soft weld as a spring), the poses are left as spread."""
        m = self.model
        if not m.neq:
            return
        mm = copy.copy(m)  # dense Jacobians, no contacts or limits: only the equality rows
        mm.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
        mm.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT) | int(
            mujoco.mjtDisableBit.mjDSBL_LIMIT
        )
        d = mujoco.MjData(mm)
        tol = 1e-9 * self._length
        eq = int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)

        def project(q: np.ndarray) -> bool:
            d.qpos[:] = q
            for _ in range(iterations):
                mujoco.mj_fwdPosition(mm, d)
                rows = d.efc_type[: d.nefc] == eq
                r = d.efc_pos[: d.nefc][rows]
                if r.size == 0 or np.abs(r).max() <= tol:
                    q[:] = d.qpos
                    return True
                J = d.efc_J[: d.nefc * m.nv].reshape(d.nefc, m.nv)[rows]
                dq = -np.linalg.lstsq(J, r, rcond=None)[0]
                mujoco.mj_integratePos(mm, d.qpos, dq, 1.0)
            return False

        reference = m.qpos0.copy()
        if not project(reference):
            return
        for k in range(qpos.shape[0]):
            if not project(qpos[k]):
                qpos[k] = reference

    def sample_states(self, rng, batch):
        m = self.model
        s = np.zeros((batch, self.spec.nstate))
        qpos = self._spread_qpos(rng, batch)
        self._lift_out(qpos)
        self._onto_constraints(qpos)
        s[:, : m.nq] = qpos
        s[:, m.nq + m.nv :] = self._spread_act(rng, batch)
        steps = int(round(self.options.warmup_s / self.spec.dt_super))
        if steps < 1:
            return s
        traj = self.simulate(
            s,
            self.sample_controls(rng, batch, steps),
            self.sample_forces(rng, batch, steps),
        )
        pick = rng.integers(0, steps + 1, size=batch)
        out = traj[np.arange(batch), pick]
        if not np.all(np.isfinite(out)):
            raise ModelError(f"{self.spec.name}: the simulation diverged from typical starts")
        if self.frame_layout is not None:  # q and -q are one pose: the sign the frame keeps
            u0, f0 = np.zeros((batch, self.spec.ncontrol)), np.zeros((batch, self.spec.nforce))
            out = self.to_global(out, self.to_local(out, u0, f0)[0])
        return out

    def sample_controls(self, rng, batch, steps):
        lo, hi = np.asarray(self.spec.control_low), np.asarray(self.spec.control_high)
        v = held_values(rng, batch, steps, len(lo), 8)
        smooth = rng.random(batch) < 1 / 3
        if steps > 2 and smooth.any():
            k = np.ones(3) / 3
            pad = np.concatenate([v[smooth, :1], v[smooth, :1], v[smooth]], axis=1)
            v[smooth] = (pad[:, :-2] + pad[:, 1:-1] + pad[:, 2:]) * k[0]
        # how much of the range a trajectory uses: all of it at times, mostly less
        scale = np.where(
            rng.random((batch, 1, len(lo))) < 0.3, 1.0, rng.random((batch, 1, len(lo)))
        )
        return 0.5 * (lo + hi) + 0.5 * (hi - lo) * v * scale

    def sample_forces(self, rng, batch, steps):
        nb = len(self.options.push_bodies)
        if nb == 0:
            return np.zeros((batch, steps, 0))
        out = held_pushes(rng, batch, steps, nb, 3, 1.0, 0.3, 6)
        return out * np.repeat(np.asarray(self._push_std()), 3)

    # ---- frame, encodings and points ------------------------------------------------------
    @property
    def fixed_frame(self) -> bool:  # type: ignore[override]
        return self.frame_layout is None and not self._slides

    def to_local(self, s, u, f):
        if self.frame_layout is not None:
            return super().to_local(s, u, f)
        if not self._slides:
            return s, u, f
        return _zero(s, self._slides), u, f

    def to_local_next(self, s, s_next):
        if self.frame_layout is not None:
            return super().to_local_next(s, s_next)
        if not self._slides:
            return s_next
        return _shift(s_next, s, self._slides, -1.0)

    def to_global(self, s, y):
        if self.frame_layout is not None:
            return super().to_global(s, y)
        if not self._slides:
            return y
        return _shift(y, s, self._slides, 1.0)

    def quaternion_pairs(self) -> tuple[tuple[int, int], ...]:
        m = self.model
        pairs = []
        for j in range(m.njnt):
            typ, qa, va = int(m.jnt_type[j]), int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
            if typ == J.mjJNT_FREE:
                pairs.append((qa + 3, m.nq + va + 3))
            elif typ == J.mjJNT_BALL:
                pairs.append((qa, m.nq + va))
        return tuple(pairs)

    def features(self, x):
        """sin/cos of unlimited hinges, rotation matrices of ball joints, the free-body encoding
        of a free root, the other positions, every velocity and activation as they are;
        coordinates the frame removes are left out."""
        xp = _xp(x)
        parts = []
        drop = set(self._slides)
        if self.frame_layout is not None:
            parts.append(super().free_features(x))
            L = self.frame_layout
            drop |= set(range(L.pos, L.pos + 7))
            drop |= {L.linvel + k for k in range(6)}
        if self._angles:
            a = x[..., self._angles]
            parts += [xp.sin(a), xp.cos(a)]
        for qa in self._balls:
            R = quat_to_mat(x[..., qa : qa + 4])
            parts.append(R.reshape(R.shape[:-2] + (9,)))
            drop |= set(range(qa, qa + 4))
        for qa, _ in self._free[(1 if self.frame_layout is not None else 0) :]:
            R = quat_to_mat(x[..., qa + 3 : qa + 7])
            parts.append(R.reshape(R.shape[:-2] + (9,)))
            drop |= set(range(qa + 3, qa + 7))
        drop |= set(self._angles)
        rest = [i for i in range(self.spec.nstate) if i not in drop]
        if rest:
            parts.append(x[..., rest])
        if self.options.limit_features and self._limit_q.size:
            lo, hi = self._limit_lo, self._limit_hi
            w = 0.1 * (hi - lo)
            q = x[..., self._limit_q]
            ahead = q + self.spec.dt_super * x[..., self._limit_v]
            ends = [(q - lo) / w, (hi - q) / w, (ahead - lo) / w, (hi - ahead) / w]
            parts.append(xp.clip(xp.concatenate(ends, axis=-1), -1.0, 1.0))
        if self.options.point_features:
            p = self.points(x)
            parts.append(p.reshape(p.shape[:-2] + (-1,)))
            pairs = self.velocity_pairs()
            if pairs:
                pos, vel = (list(a) for a in zip(*pairs, strict=True))
                mid = (
                    x.at[..., pos].add(0.5 * self.spec.dt_super * x[..., vel])
                    if xp is not np
                    else _added(x, pos, 0.5 * self.spec.dt_super * x[..., vel])
                )
                pm = self.points(mid)
                parts.append(pm.reshape(pm.shape[:-2] + (-1,)))
        return xp.concatenate(parts, axis=-1)

    def points(self, s):
        """The key points (see ``_choose_points``): (..., nstate) -> (..., P, 3)."""
        xp = _xp(s)
        xpos, xmat = self._kin.frames(s[..., : self.model.nq])
        pts = [
            xpos[int(b)] + xmat[int(b)] @ off
            for b, off in zip(self._point_body, self._point_offset, strict=True)
        ]
        return xp.stack(pts, axis=-2)

    def transform_states(self, s, angle, shift):
        """The symmetry the frame removes, applied on the host (tests of invariance)."""
        if self.frame_layout is not None:
            return super().transform_states(s, angle, shift)
        out = np.array(s, dtype=np.float64, copy=True)
        for k, a in enumerate(self._slides):
            out[..., a] += np.asarray(shift, dtype=np.float64).ravel()[k % 2]
        return out

    def describe(self) -> str:
        m = self.model
        kinds = {J.mjJNT_FREE: "free", J.mjJNT_BALL: "ball", J.mjJNT_SLIDE: "slide"}
        counts: dict[str, int] = {}
        for t in m.jnt_type:
            k = kinds.get(int(t), "hinge")
            counts[k] = counts.get(k, 0) + 1
        joints = ", ".join(f"{v} {k}" for k, v in counts.items())
        frame = (
            "free-body frame"
            if self.frame_layout is not None
            else ("translation-invariant root slides" if self._slides else "fixed frame")
        )
        mocap = f" ({m.nmocap} mocap, fixed)" if m.nmocap else ""
        acts = int(np.sum(m.actuator_actnum > 0))
        acts = f" ({acts} with activations)" if acts else ""
        return (
            f"Generic MJCF teacher from {self.path.name}: {m.nbody - 1} bodies{mocap}, joints "
            f"{joints or 'none'}, {m.nu} actuators{acts}, {len(self.options.push_bodies)} push "
            f"bodies; {frame}; {self.spec.integrator} at {self.spec.dt * 1e3:g} ms, super step "
            f"{self.spec.n} steps = {self.spec.dt_super * 1e3:g} ms; length "
            f"{self.spec.length:.3g} m."
        )


def _added(x: np.ndarray, idx, v) -> np.ndarray:
    out = np.array(x, dtype=np.float64, copy=True)
    out[..., idx] += v
    return out


def _zero(s, idx):
    xp = _xp(s)
    if xp is np:
        out = np.array(s, copy=True)
        out[..., idx] = 0.0
        return out
    return s.at[..., idx].set(0.0)


def _shift(y, s, idx, sign: float):
    xp = _xp(y) if _xp(y) is not np else _xp(s)
    if xp is np:
        out = np.array(y, dtype=np.result_type(y, s), copy=True)
        out[..., idx] += sign * np.asarray(s)[..., idx]
        return out
    return xp.asarray(y).at[..., idx].add(sign * s[..., idx])


def from_record(record: dict, directory: Path, nthread: int | None = None) -> GenericMjcf:
    """The generic teacher an artifact in ``directory`` recorded (its MJB file and options);
    refuses files whose hash is not the recorded one."""
    file = str(record.get("file", MODEL_FILE))
    if Path(file).name != file or file in ("", ".", ".."):
        raise ModelError(f"{directory}: the recorded model file {file!r} is not a plain name")
    path = Path(directory) / file
    if not path.is_file():
        raise ModelError(f"{directory}: the model file {path.name} is missing")
    t = GenericMjcf(
        path,
        MjcfOptions.from_dict(record.get("options", {})),
        nthread=nthread,
        name=record.get("name"),
    )
    if t.sha256 != record.get("sha256"):
        raise ModelError(
            f"{directory}: {path.name} does not match the model this artifact was made with "
            "(its hash differs)"
        )
    return t
