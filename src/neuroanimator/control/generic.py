"""Control tasks for any MJCF model (a ``GenericMjcf`` teacher): reach a goal pose, or bring a
body or site to a goal point.

>>> import neuroanimator as na
>>> emu = na.load("runs/reacher")                        # the output of `neuroanimator fit`
>>> task = na.control.pose_task(emu.teacher, "joint0=1.2,joint1=-0.8")
>>> res = na.control.mpc(emu, task)                      # judged on the teacher

Goals, as the CLI's ``--goal`` takes them:
- pose: a keyframe (its name or index), ``qpos`` values (all ``nq`` of them), or
  ``joint=value`` pairs (hinges in radians, slides in metres; joints not named keep their
  start value);
- point: ``BODY_OR_SITE=x,y,z`` (metres, world frame).

Success, judged on the teacher at the final super step: every key point (pose) or the chosen
point (point) within ``tol`` (default 5 % of the model's length) of the goal, and every joint
velocity below ``max_speed`` (default 1 rad/s or m/s). The objective is the same distance
(squared, over the length) plus a small velocity term and a control-effort term over the
control range.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np

from ..errors import ConfigError
from ..models.generic import GenericMjcf
from .objectives import control_effort, point_error, velocity_error
from .tasks import Task, reach_points

#: the generic task families and the goal each takes
TASKS = {"pose": "a keyframe, nq qpos values or joint=value pairs", "point": "NAME=x,y,z"}


def _teacher(teacher) -> GenericMjcf:
    if not isinstance(teacher, GenericMjcf):
        raise ConfigError(
            f"the generic tasks ({', '.join(TASKS)}) are for models made from an MJCF file; "
            f"{teacher.spec.name!r} has its own tasks"
        )
    return teacher


def start_state(teacher: GenericMjcf, keyframe: int | None = None) -> np.ndarray:
    """The reference pose ``qpos0`` (or a keyframe's, with its activations) at rest, as a
    state."""
    m = teacher.model
    if keyframe is None:
        return teacher.rest_state(m.qpos0)
    return teacher.rest_state(m.key_qpos[keyframe], m.key_act[keyframe])


def goal_qpos(teacher: GenericMjcf, goal: str | Sequence[float], start: np.ndarray) -> np.ndarray:
    """The goal pose (nq,) that ``goal`` names (see the module docstring)."""
    m = teacher.model
    qpos = np.array(start[: m.nq], dtype=np.float64)
    if not isinstance(goal, str):
        vals = np.asarray(goal, dtype=np.float64)
        if vals.shape != (m.nq,):
            raise ConfigError(f"a pose goal has {m.nq} qpos values, got {vals.size}")
        return vals
    text = goal.strip()
    if not text:
        raise ConfigError("the pose goal is empty")
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, text)
    if key >= 0:
        return m.key_qpos[key].copy()
    if text.isdigit():
        k = int(text)
        if not 0 <= k < m.nkey:
            raise ConfigError(f"the model has {m.nkey} keyframes, not {k + 1}")
        return m.key_qpos[k].copy()
    if "=" in text:
        for part in text.split(","):
            name, _, value = part.partition("=")
            j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name.strip())
            if j < 0:
                raise ConfigError(f"no joint named {name.strip()!r} in the model")
            if int(m.jnt_type[j]) not in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
                raise ConfigError(
                    f"joint {name.strip()!r}: only hinge and slide joints take a value"
                )
            try:
                qpos[m.jnt_qposadr[j]] = float(value)
            except ValueError:
                raise ConfigError(f"joint {name.strip()!r}: {value!r} is not a number") from None
        return qpos
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(
            f"cannot read the pose goal {goal!r}: give a keyframe, {m.nq} numbers or "
            "joint=value pairs"
        ) from None
    return goal_qpos(teacher, values, start)


def _check_reachable(teacher: GenericMjcf, qpos: np.ndarray) -> None:
    m = teacher.model
    for j in range(m.njnt):
        if not m.jnt_limited[j] or int(m.jnt_type[j]) not in (
            mujoco.mjtJoint.mjJNT_HINGE,
            mujoco.mjtJoint.mjJNT_SLIDE,
        ):
            continue
        lo, hi = m.jnt_range[j]
        v = qpos[m.jnt_qposadr[j]]
        if not lo - 1e-9 <= v <= hi + 1e-9:
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint {j}"
            raise ConfigError(
                f"goal unreachable: {name} = {v:g} is outside its range [{lo:g}, {hi:g}]"
            )


def _objective(teacher: GenericMjcf, targets, which, horizon: int):
    lo, hi = np.asarray(teacher.spec.control_low), np.asarray(teacher.spec.control_high)
    half = np.maximum(0.5 * (hi - lo), 1e-9)
    vel = teacher.velocity_index
    return (
        point_error(teacher.points, targets, 10.0, which=which, scale=teacher.spec.length)
        + velocity_error(vel, 0.01)
        + control_effort(1e-3 / horizon, weights=1.0 / half**2)
    )


def pose_task(
    teacher,
    goal: str | Sequence[float],
    *,
    seconds: float = 2.0,
    tol: float | None = None,
    max_speed: float = 1.0,
    start: np.ndarray | None = None,
) -> Task:
    """Reach the pose ``goal`` from ``start`` (default the reference pose at rest) within
    ``seconds``; see the module docstring."""
    t = _teacher(teacher)
    s0 = start_state(t) if start is None else np.asarray(start, dtype=np.float64)
    q = goal_qpos(t, goal, s0)
    _check_reachable(t, q)
    target = t.rest_state(q)
    pts = np.asarray(t.points(target))
    return _reach_task(
        t,
        "pose",
        s0,
        pts,
        None,
        seconds,
        tol,
        max_speed,
        target,
        "reach the goal pose within {T:g} s: every key point within {tol:.3g} m of the goal's "
        "and every joint slower than {max_speed:g}",
    )


def _reach_task(
    t: GenericMjcf, name: str, s0, targets, which, seconds, tol, max_speed, target, text: str
) -> Task:
    """The pose or point task: ``targets`` (P, 3) for the key points ``which`` (None: all)
    within ``tol`` (default 5 % of the length) at rest after ``seconds``, by MPC; ``text``
    is formatted with T (the horizon in seconds), tol and max_speed."""
    horizon = max(1, round(seconds / t.spec.dt_super))
    tol = 0.05 * t.spec.length if tol is None else float(tol)
    vel = t.velocity_index
    return Task(
        name=name,
        model=t.spec.name,
        horizon=horizon,
        start=tuple(float(x) for x in s0),
        objective=_objective(t, targets, which, horizon),
        success=reach_points(targets, tol=tol, which=which, speed_idx=vel, max_speed=max_speed),
        description=text.format(T=horizon * t.spec.dt_super, tol=tol, max_speed=max_speed),
        target=None if target is None else tuple(float(x) for x in target),
        closed_loop=True,
    )


def point_task(
    teacher,
    goal: str,
    *,
    seconds: float = 2.0,
    tol: float | None = None,
    max_speed: float = 1.0,
    start: np.ndarray | None = None,
) -> Task:
    """Bring a body's origin or a site to a point: ``goal`` = ``NAME=x,y,z``."""
    t = _teacher(teacher)
    name, _, xyz = goal.partition("=")
    try:
        p = np.asarray([float(v) for v in xyz.split(",")], dtype=np.float64)
    except ValueError:
        p = np.zeros(0)
    if p.shape != (3,):
        raise ConfigError(f"a point goal is NAME=x,y,z, got {goal!r}")
    kinds = {"body": mujoco.mjtObj.mjOBJ_BODY, "site": mujoco.mjtObj.mjOBJ_SITE}
    which = [
        k
        for k, (kind, i) in enumerate(t.point_kinds)
        if kind in kinds and mujoco.mj_id2name(t.model, kinds[kind], i) == name.strip()
    ]
    if not which:
        raise ConfigError(
            f"{name.strip()!r} is not a key point of the model; choose from "
            f"{', '.join(t.point_names)}"
        )
    if np.linalg.norm(p) > 10 * t.spec.length + 10:
        raise ConfigError(f"goal unreachable: {p.tolist()} is far outside the model's reach")
    s0 = start_state(t) if start is None else np.asarray(start, dtype=np.float64)
    return _reach_task(
        t,
        "point",
        s0,
        p[None],
        which[:1],
        seconds,
        tol,
        max_speed,
        None,
        f"bring {name.strip()} to {p.tolist()} m within {{T:g}} s: within {{tol:.3g}} m, every "
        "joint slower than {max_speed:g}",
    )


def start_pose(teacher, pose: str) -> np.ndarray:
    """The state at rest in the pose ``pose`` (as a pose goal is written; joints not named
    keep the reference pose)."""
    t = _teacher(teacher)
    q = goal_qpos(t, pose, start_state(t))
    _check_reachable(t, q)
    return t.rest_state(q)


def generic_task(
    teacher, name: str, goal: str, *, seconds: float | None = None, start: str | None = None
) -> Task:
    """The generic task ``name`` ("pose" or "point") toward ``goal``, from the reference pose
    at rest or from the pose ``start`` (written as a pose goal)."""
    if name not in TASKS:
        raise ConfigError(f"unknown task {name!r} for {teacher.spec.name!r}; known: pose, point")
    if not goal:
        raise ConfigError(f"task {name!r} needs --goal ({TASKS[name]})")
    kw = {} if seconds is None else {"seconds": seconds}
    if start:
        kw["start"] = start_pose(teacher, start)
    return (pose_task if name == "pose" else point_task)(teacher, goal, **kw)
