"""Control tasks: what to achieve, from where, by when, and how success is judged (on the
teacher).

A task is a frozen ``Task``: a model name, a horizon in super steps, a start state, an objective
(a pure function of the trajectory, minimized on the emulator) and a success test (applied to
the *teacher's* trajectory under the synthesized controls). Tasks live in a registry keyed by
model; the first registered for a model is its default.

Defining a task takes a few lines:

>>> import numpy as np, neuroanimator as na
>>> from neuroanimator.control import Task, register_task, objectives as J, reach_points
>>> t = na.models.make("pendulum")
>>> goal = np.array([0.6, 0.0, -0.9])                     # link-3 tip, metres (x, 0, z)
>>> task = register_task(Task(
...     name="tip-to-point", model="pendulum", horizon=30, start=(0.0,) * 6,
...     objective=J.point_error(t.points, goal[None], 10.0, which=(2,), scale=t.spec.length)
...     + J.velocity_error((3, 4, 5), 0.05) + J.control_effort(1e-3),
...     success=reach_points(goal[None], tol=0.075, which=(2,), speed_idx=(3, 4, 5),
...                          max_speed=1.0),
... ))
"""

from __future__ import annotations

import abc
import dataclasses
import json
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..models import make
from .objectives import Objective
from .objectives import control_effort as _effort
from .objectives import descent_profile as _descent
from .objectives import heading_error as _heading
from .objectives import point_error as _points
from .objectives import soft_touchdown as _touchdown
from .objectives import state_error as _state
from .objectives import term as _term
from .objectives import tilt_error as _tilt
from .objectives import velocity_error as _vel

#: success(teacher, states (T+1, S), controls (T, U)) -> (success, {error name: value})
SuccessFn = Callable[[object, np.ndarray, np.ndarray], tuple[bool, dict[str, float]]]


@dataclasses.dataclass(frozen=True)
class Task:
    """One control problem.

    Attributes:
        name: registry name within the model (e.g. "swing-up").
        model: teacher name (``na.models.make(model)``).
        horizon: number of super steps T; controls have shape (T, ncontrol).
        start: initial state (nstate,).
        objective: ``objective(states (T+1, S), controls (T, U)) -> scalar`` (jnp, pure).
        success: test of a teacher trajectory, see ``SuccessFn``.
        description: one sentence, with the tolerances.
        target: desired final state (nstate,) where the task has one (documentation, videos).
        nominal: control vector (ncontrol,) the optimizer's initial plan starts from at every
            super step (restarts are jittered around it in the unconstrained parameters);
            None: mid-range controls.
        closed_loop: the method that solves the task by default: True for receding-horizon
            control (MPC, re-planning from the teacher's state), False for one open-loop plan
            (where feedback is not needed, open loop is the faster of the two).
    """

    name: str
    model: str
    horizon: int
    start: tuple[float, ...]
    objective: Objective
    success: SuccessFn
    description: str = ""
    target: tuple[float, ...] | None = None
    nominal: tuple[float, ...] | None = None
    closed_loop: bool = False

    def start_state(self) -> np.ndarray:
        return np.asarray(self.start, dtype=np.float64)

    def success_all(self, teacher, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """The success test of a batch: states (B, T+1, S), controls (B, T, U) -> (B,) bool;
        in one vectorized call where the test is a ``BatchedSuccess``, else one call each."""
        if isinstance(self.success, BatchedSuccess):
            return self.success.batch(teacher, states, controls)
        return np.array(
            [self.success(teacher, s, u)[0] for s, u in zip(states, controls, strict=True)],
            dtype=bool,
        )

    def to_dict(self) -> dict:
        """JSON-able summary (what ``task.json`` holds)."""
        return {
            "name": self.name,
            "model": self.model,
            "horizon": self.horizon,
            "start": list(self.start),
            "target": None if self.target is None else list(self.target),
            "nominal": None if self.nominal is None else list(self.nominal),
            "closed_loop": self.closed_loop,
            "description": self.description,
            "objective_terms": [[n, w] for n, w, _ in self.objective.terms],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)


# ---- success tests --------------------------------------------------------------------------
class BatchedSuccess(abc.ABC):
    """A success test (a ``SuccessFn``) that can also judge a whole batch in one call."""

    @abc.abstractmethod
    def __call__(self, teacher, states, controls) -> tuple[bool, dict[str, float]]:
        """One trajectory: states (T+1, S), controls (T, U)."""

    @abc.abstractmethod
    def batch(self, teacher, states, controls) -> np.ndarray:
        """A batch: states (B, T+1, S), controls (B, T, U) -> (B,) bool."""


@dataclasses.dataclass(frozen=True, eq=False)  # hashed by identity: a Task is a jit static
class reach_points(BatchedSuccess):  # noqa: N801 (used as a function)
    """Success when, at the final state, every selected key point is within ``tol`` metres of
    its target (``targets (len(which), 3)``) and every ``|s_i|, i in speed_idx`` is below
    ``max_speed``."""

    targets: Any
    tol: float
    which: Sequence[int] | None = None
    speed_idx: Sequence[int] = ()
    max_speed: float = np.inf

    def _measure(self, teacher, final):
        """final (..., S) -> worst point distance (...), top speed (...)."""
        final = np.asarray(final, dtype=np.float64)
        p = np.asarray(teacher.points(final))
        if self.which is not None:
            p = p[..., list(self.which), :]
        dist = np.linalg.norm(p - np.asarray(self.targets, dtype=np.float64), axis=-1).max(-1)
        speed = (
            np.abs(final[..., list(self.speed_idx)]).max(-1)
            if self.speed_idx
            else np.zeros(final.shape[:-1])
        )
        return dist, speed

    def __call__(self, teacher, states, controls):
        dist, speed = self._measure(teacher, np.asarray(states)[-1])
        ok = bool(dist <= self.tol and speed <= self.max_speed)
        return ok, {"max_point_error_m": float(dist), "max_speed": float(speed)}

    def batch(self, teacher, states, controls):
        dist, speed = self._measure(teacher, np.asarray(states)[:, -1])
        return (dist <= self.tol) & (speed <= self.max_speed)


# ---- registry -------------------------------------------------------------------------------
_TASKS: dict[str, dict[str, Task]] = {}
_BUILTIN: dict[str, Callable[[], list[Task]]] = {}


def register_task(task: Task, *, replace: bool = False) -> Task:
    """Add ``task`` to the registry (its model's default if it is the first); returns it."""
    _load_builtin(task.model)
    tasks = _TASKS.setdefault(task.model, {})
    if task.name in tasks and not replace:
        raise ConfigError(f"task {task.name!r} is already registered for {task.model!r}")
    if task.horizon < 1:
        raise ConfigError(f"task {task.name!r}: horizon must be at least 1 super step")
    if task.nominal is not None:
        spec = make(task.model).spec
        lo, hi = np.asarray(spec.control_low), np.asarray(spec.control_high)
        u = np.asarray(task.nominal, dtype=np.float64)
        if u.shape != lo.shape or np.any(u < lo) or np.any(u > hi):
            raise ConfigError(
                f"task {task.name!r}: nominal controls must be {len(lo)} values within the bounds"
            )
    tasks[task.name] = task
    return task


def _load_builtin(model: str) -> None:
    factory = _BUILTIN.pop(model, None)
    if factory is not None:
        for t in factory():
            _TASKS.setdefault(model, {}).setdefault(t.name, t)


def tasks_for(model: str) -> list[Task]:
    """The tasks registered for ``model``, the default first."""
    _load_builtin(model)
    return list(_TASKS.get(model, {}).values())


def get_task(model: str, name: str | None = None) -> Task:
    """Task ``name`` of ``model`` (its default when ``name`` is None).

    Raises:
        ConfigError: no such task (the message lists the known ones).
    """
    tasks = {t.name: t for t in tasks_for(model)}
    if not tasks:
        make(model)  # an unknown model raises ModelError naming the known ones
        raise ConfigError(f"no control tasks are registered for model {model!r}")
    if name is None:
        return next(iter(tasks.values()))
    if name not in tasks:
        raise ConfigError(f"unknown task {name!r} for {model!r}; known tasks: {', '.join(tasks)}")
    return tasks[name]


# ---- built-in tasks -------------------------------------------------------------------------
#: Tolerances of the pendulum tasks: every judged link tip within 7.5 cm of its target (5 % of
#: the 1.5 m characteristic length, 15 % of one link) and every joint slower than 1 rad/s at
#: the final time.
PENDULUM_TIP_TOL = 0.075
PENDULUM_MAX_SPEED = 1.0


def _pendulum_pose_task(
    name: str,
    target: Sequence[float],
    horizon: int,
    description: str,
    effort: float = 1e-3,
    closed_loop: bool = False,
) -> Task:
    teacher = make("pendulum")
    tgt = np.asarray(target, dtype=np.float64)
    tips = np.asarray(teacher.points(tgt))  # (3, 3)
    vel = (3, 4, 5)
    objective = (
        _points(teacher.points, tips, 10.0, scale=teacher.spec.length)
        + _vel(vel, 0.05)
        + _effort(effort / horizon)
    )
    success = reach_points(tips, tol=PENDULUM_TIP_TOL, speed_idx=vel, max_speed=PENDULUM_MAX_SPEED)
    return Task(
        name=name,
        model="pendulum",
        horizon=horizon,
        start=(0.0,) * 6,
        objective=objective,
        success=success,
        description=description,
        target=tuple(float(x) for x in tgt),
        closed_loop=closed_loop,
    )


def _pendulum_tasks() -> list[Task]:
    return [
        _pendulum_pose_task(
            "swing-up",
            (np.pi, 0.0, 0.0, 0.0, 0.0, 0.0),
            60,
            "from hanging at rest, all three links upright after 3 s (60 super steps): every "
            f"link tip within {PENDULUM_TIP_TOL * 100:g} cm of upright and every joint slower "
            f"than {PENDULUM_MAX_SPEED:g} rad/s",
            closed_loop=True,  # open loop ends 0.47 m off: the swing needs feedback
        ),
        _pendulum_pose_task(
            "reach",
            (np.pi / 2, -np.pi / 2, 0.0, 0.0, 0.0, 0.0),
            30,
            "from hanging at rest, an L pose after 1.5 s (30 super steps): link 1 horizontal, "
            f"links 2-3 hanging down, every link tip within {PENDULUM_TIP_TOL * 100:g} cm and "
            f"every joint slower than {PENDULUM_MAX_SPEED:g} rad/s",
        ),
    ]


_BUILTIN["pendulum"] = _pendulum_tasks


# ---- truck: the backer-upper ----------------------------------------------------------------
#: Tolerances of the truck's ``park``: chassis centre within 0.5 m of the target (an eighth of
#: the 4 m chassis), heading within 10°, horizontal speed below 0.5 m/s, chassis tilt below 15°
#: (on its wheels), all at the final time.
TRUCK_POS_TOL = 0.5
TRUCK_HEADING_TOL_DEG = 10.0
TRUCK_MAX_SPEED = 0.5
MAX_TILT_DEG = 15.0


def _tilt_deg(q: np.ndarray) -> float:
    """Angle (degrees) between the body z axis of the quaternion q (4,) and the vertical."""
    q = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return float(np.degrees(np.arccos(np.clip(1 - 2 * (q[1] ** 2 + q[2] ** 2), -1, 1))))


def park_pose(
    target_xy: Sequence[float],
    target_heading: float,
    *,
    pos_tol: float = TRUCK_POS_TOL,
    heading_tol_deg: float = TRUCK_HEADING_TOL_DEG,
    max_speed: float = TRUCK_MAX_SPEED,
    max_tilt_deg: float = MAX_TILT_DEG,
) -> SuccessFn:
    """Success of a free body on the ground (the truck's layout: position 0..2, quaternion
    3..6, world linear velocity 8..10) when at the final state its centre is within ``pos_tol``
    metres of ``target_xy``, its heading within ``heading_tol_deg`` of ``target_heading``
    (radians), its horizontal speed below ``max_speed`` and its tilt below ``max_tilt_deg``."""
    from ..models.freebody import heading

    tgt = np.asarray(target_xy, dtype=np.float64)

    def success(teacher, states, controls):
        s = np.asarray(states[-1], dtype=np.float64)
        dist = float(np.linalg.norm(s[0:2] - tgt))
        dpsi = float(heading(s[3:7])) - target_heading
        dpsi = abs(float(np.degrees(np.arctan2(np.sin(dpsi), np.cos(dpsi)))))
        speed = float(np.hypot(s[8], s[9]))
        tilt = _tilt_deg(s[3:7])
        ok = dist <= pos_tol and dpsi <= heading_tol_deg and speed <= max_speed
        ok = ok and tilt <= max_tilt_deg
        errors = {"position_error_m": dist, "heading_error_deg": dpsi, "speed_mps": speed}
        return bool(ok), errors | {"tilt_deg": tilt}

    return success


def _truck_tasks() -> list[Task]:
    from ..models.truck import RIDE_HEIGHT

    T = 32  # 8 s
    goal, psi = (-6.0, 3.0), -np.pi / 3  # 6 m back, 3 m to the left, turned 60° clockwise
    start = (0.0, 0.0, RIDE_HEIGHT, 1.0) + (0.0,) * 15
    target = np.array(start)
    target[0:2], target[3], target[6] = goal, np.cos(psi / 2), np.sin(psi / 2)
    objective = (
        _state(target, 1.0, np.eye(19)[0] + np.eye(19)[1])  # centre position, 1/m²
        + _heading(3, psi, 20.0)
        + _vel((8, 9), 1.0)
        + _vel((13,), 1.0)  # yaw rate
        + _effort(1e-2 / T)
    )
    return [
        Task(
            name="park",
            model="truck",
            horizon=T,
            start=start,
            objective=objective,
            success=park_pose(goal, psi),
            description=(
                "the truck backer-upper: from rest at the origin heading +x, park 6 m back and "
                "3 m to the left, heading turned 60° clockwise (reversing into the spot), "
                f"after 8 s (32 super steps): chassis centre within {TRUCK_POS_TOL:g} m, "
                f"heading within {TRUCK_HEADING_TOL_DEG:g}°, horizontal speed below "
                f"{TRUCK_MAX_SPEED:g} m/s, tilt below {MAX_TILT_DEG:g}°"
            ),
            target=tuple(float(x) for x in target),
            closed_loop=True,  # open loop ends 0.76 m off the spot
        )
    ]


_BUILTIN["truck"] = _truck_tasks


# ---- lander: touch down on a pad ------------------------------------------------------------
#: Tolerances of the lander's ``land``: at first contact the hull centre within 1.5 m of the
#: pad centre (horizontally), a vertical speed below 1 m/s and a tilt below 15°; at the final
#: time at rest on the pad: within 1.5 m, standing (hull below rest height + 0.1 m), speed
#: below 0.25 m/s, tilt below 15°.
LANDER_PAD_RADIUS = 1.5
LANDER_TOUCHDOWN_SPEED = 1.0
LANDER_REST_SPEED = 0.25
#: a foot (sphere of radius 0.12 m) whose centre is this close to the ground is in contact
FOOT_RADIUS, CONTACT_MARGIN = 0.12, 0.01


def in_contact(teacher, states: np.ndarray) -> np.ndarray:
    """Lander states (..., 13) -> (...,) bool: a foot centre at most ``FOOT_RADIUS +
    CONTACT_MARGIN`` above the ground, or a hull corner at most ``CONTACT_MARGIN``."""
    z = np.asarray(teacher.points(np.asarray(states, dtype=np.float64)))[..., 2]
    feet = np.min(z[..., 8:12], axis=-1) <= FOOT_RADIUS + CONTACT_MARGIN
    return feet | (np.min(z[..., :8], axis=-1) <= CONTACT_MARGIN)


def touchdown(teacher, states: np.ndarray, controls: np.ndarray, substeps: int = 10):
    """First contact of a lander trajectory (teacher states (T+1, 13), controls (T, 4)).

    The super step in which contact first occurs is simulated again on the teacher at
    ``substeps`` times the resolution (a super step is 0.125 s, in which a free fall gains
    0.2 m/s), and the touch-down speed is the fastest descent at the fine state before contact
    and at the first in contact (so a bounce within the super step is not missed).

    Returns:
        None if the trajectory never touches the ground, else (super step index of the first
        state in contact, the state at first contact (13,), vertical touch-down speed m/s,
        positive downwards).
    """
    contact = in_contact(teacher, states)
    if not np.any(contact):
        return None
    k = int(np.argmax(contact))
    if k == 0:
        return 0, np.asarray(states[0]), float(max(0.0, -states[0][9]))
    n = max(1, teacher.spec.n // substeps)
    u = np.repeat(np.asarray(controls[k - 1], dtype=np.float64)[None, None], teacher.spec.n // n, 1)
    fine = teacher.simulate(np.asarray(states[k - 1], dtype=np.float64)[None], u, n=n)[0]
    c = in_contact(teacher, fine)
    j = int(np.argmax(c)) if np.any(c) else len(fine) - 1
    speed = float(max(0.0, -fine[j - 1][9], -fine[j][9]))
    return k, fine[j], speed


def land_on_pad(
    pad_xy: Sequence[float],
    *,
    radius: float = LANDER_PAD_RADIUS,
    touchdown_speed: float = LANDER_TOUCHDOWN_SPEED,
    max_tilt_deg: float = MAX_TILT_DEG,
    rest_speed: float = LANDER_REST_SPEED,
) -> SuccessFn:
    """Success of a lander trajectory: it touches down (``touchdown``) within ``radius`` of
    ``pad_xy``, slower than ``touchdown_speed`` vertically, tilted less than ``max_tilt_deg``,
    and at the final state stands within ``radius`` (hull below rest height + 0.1 m), slower
    than ``rest_speed`` and tilted less than ``max_tilt_deg``. Without a touch-down the
    touch-down figures are those of the final state and ``touchdown_step`` is −1."""
    from ..models.lander import REST_HEIGHT

    pad = np.asarray(pad_xy, dtype=np.float64)

    def success(teacher, states, controls):
        states = np.asarray(states, dtype=np.float64)
        td = touchdown(teacher, states, controls)
        end = states[-1]
        if td is None:
            step, s_td, v_td = -1, end, float(max(0.0, -end[9]))
        else:
            step, s_td, v_td = td
        e = {
            "touchdown_step": float(step),
            "touchdown_speed_mps": v_td,
            "touchdown_distance_m": float(np.linalg.norm(s_td[0:2] - pad)),
            "touchdown_tilt_deg": _tilt_deg(s_td[3:7]),
            "final_distance_m": float(np.linalg.norm(end[0:2] - pad)),
            "final_height_m": float(end[2]),
            "final_speed_mps": float(np.linalg.norm(end[7:10])),
            "final_tilt_deg": _tilt_deg(end[3:7]),
        }
        ok = (
            td is not None
            and v_td <= touchdown_speed
            and e["touchdown_distance_m"] <= radius
            and e["touchdown_tilt_deg"] <= max_tilt_deg
            and e["final_distance_m"] <= radius
            and e["final_height_m"] <= REST_HEIGHT + 0.1
            and e["final_speed_mps"] <= rest_speed
            and e["final_tilt_deg"] <= max_tilt_deg
        )
        return bool(ok), e

    return success


def _lander_braking(
    rest_height: float, dt: float, mu: float, *, safe_speed: float, near: float, width: float
) -> Objective:
    """μ Σ_t σ((near − h_t)/width) · max(0, −(vz_t + min(0, a_t)·Δt) − safe_speed)²: the
    descent speed a super step would end with if the thrust fell short of the weight all
    through it (a_t = throttle_t · MAX_THRUST/MASS · R_zz(s_t) − g), penalized near the ground
    (h_t = z_t − rest_height), Δt = ``dt`` the super step. The plan's states see only the
    ends of the super steps, so without it a plan can cut the throttle in the last one
    before contact and touch down faster than any of its states shows."""
    import jax.numpy as jnp

    from ..models.lander import GRAVITY, MASS, MAX_THRUST
    from .objectives import near_ground

    def fn(st, u):
        s = st[:-1]
        h = s[:, 2] - rest_height
        rzz = 1.0 - 2.0 * (s[:, 4] ** 2 + s[:, 5] ** 2)  # body z-axis, world z component
        a = u[:, 0] * (MAX_THRUST / MASS) * rzz - GRAVITY
        excess = jnp.maximum(0.0, -(s[:, 9] + jnp.minimum(a, 0.0) * dt) - safe_speed)
        return jnp.sum(near_ground(h, near, width) * excess**2)

    return _term("braking", fn, mu)


def _lander_stoppable(rest_height: float, mu: float, *, accel: float, speed: float) -> Objective:
    """μ Σ_t max(0, −vz_t − √(speed² + 2·accel·h_t))²: descending faster than braking at
    ``accel`` (m/s², a margin below what the thrust can) could bring down to ``speed`` (m/s) by the
    ground, h_t = max(0, z_t − rest_height), every step after the start. Without it, plans
    sometimes dive through the thin band near the ground that the touch-down penalties watch
    between two super steps and crash (at 4-5 m/s) where the emulator cushions the impact."""
    import jax.numpy as jnp

    def fn(st, u):
        h = jnp.maximum(st[1:, 2] - rest_height, 0.0)
        vmax = jnp.sqrt(speed**2 + 2.0 * accel * h)
        return jnp.sum(jnp.maximum(0.0, -st[1:, 9] - vmax) ** 2)

    return _term("stoppable", fn, mu)


def _lander_tasks() -> list[Task]:
    """``land``. Besides the final-state terms, the objective has dense guides along the way
    (drift towards the pad, a descent rate falling with height, v*(h) = −(0.45 + 0.45·h) m/s
    blended to 0 on the ground, staying upright) and, within ~1 m of the ground, soft
    penalties on descending faster than 0.5 m/s at the super steps' ends and at the end of a
    super step with the thrust short of the weight (``_lander_braking``), and everywhere a
    penalty on descending faster than braking at 1.2 m/s² (under half the 2.7 m/s² that full
    thrust leaves over the weight) could stop by the ground (``_lander_stoppable``). The
    descent guide is steep enough that plans reach the ground with seconds to spare (with a
    gentler one, 0.4 + 0.3·h at weight 0.2 and the near-ground penalty over ~2 m, plans crept
    down and touched down hard in the last super steps, 1-2 of 5 seeds)."""
    from ..models.lander import HOVER, REST_HEIGHT

    dt = make("lander").spec.dt_super
    T = 80  # 10 s
    start = (2.0, -1.5, 10.0, 1.0, 0.0, 0.0, 0.0, -0.3, 0.3, -1.0, 0.0, 0.0, 0.0)
    target = (0.0, 0.0, REST_HEIGHT, 1.0) + (0.0,) * 9
    objective = (
        _state(target, 1.0, np.eye(13)[0] + np.eye(13)[1] + 10 * np.eye(13)[2])  # 1/m²
        + _state(target, 0.05, np.eye(13)[0] + np.eye(13)[1], along_the_way=True)
        + _descent(2, 9, REST_HEIGHT, 0.5, touchdown_speed=0.45, rate=0.45)
        + _vel((7, 8, 9), 2.0)
        + _vel((10, 11, 12), 0.5)
        + _tilt(3, 20.0)
        + _tilt(3, 2.0, along_the_way=True)
        + _touchdown(2, 9, REST_HEIGHT, 2.0, safe_speed=0.5, near=0.8, width=0.25)
        + _lander_braking(REST_HEIGHT, dt, 2.0, safe_speed=0.5, near=0.8, width=0.25)
        + _lander_stoppable(REST_HEIGHT, 5.0, accel=1.2, speed=0.5)
        + _effort(0.02, (0.01, 1.0, 1.0, 1.0))  # mostly on the attitude jets
    )
    return [
        Task(
            name="land",
            model="lander",
            horizon=T,
            start=start,
            objective=objective,
            success=land_on_pad((0.0, 0.0)),
            nominal=(float(HOVER), 0.0, 0.0, 0.0),  # hover throttle, attitude jets off
            closed_loop=True,  # 10 s of thrust without feedback drifts: open loop never lands
            description=(
                "from 10 m up, 2.5 m off the pad and drifting (0.4 m/s sideways, 1 m/s down), "
                "land on the pad within 10 s (80 super steps): touch down within "
                f"{LANDER_PAD_RADIUS:g} m of the pad centre, slower than "
                f"{LANDER_TOUCHDOWN_SPEED:g} m/s vertically, tilted less than {MAX_TILT_DEG:g}°, "
                f"and stand there at the end, within {LANDER_PAD_RADIUS:g} m, slower than "
                f"{LANDER_REST_SPEED:g} m/s, tilted less than {MAX_TILT_DEG:g}°"
            ),
            target=target,
        )
    ]


_BUILTIN["lander"] = _lander_tasks


# ---- dolphin: swim to a point ---------------------------------------------------------------
#: Tolerance of the dolphin's ``swim``: the centre of mass within 0.4 m (a fifth of the 2 m
#: body) of the target point at the final time.
DOLPHIN_TARGET_RADIUS = 0.4
#: weights of the dolphin objective's guards that keep plans among the emulator's training
#: rhythms (module level so that experiments can change them before the task is built)
DOLPHIN_COCONTRACTION, DOLPHIN_SMOOTHNESS = 0.05, 1e-3


def _com_error(mass_weights, target, mu: float = 1.0) -> Objective:
    """μ |com(s_T) − target|² (1/m²): the centre of mass of a point-mass body whose state
    starts with its node positions (N × xyz), ``mass_weights (N,)`` summing to 1."""
    import jax.numpy as jnp

    w = jnp.asarray(mass_weights, jnp.float32)
    tgt = jnp.asarray(target, jnp.float32)
    n = len(mass_weights)

    def fn(s, u):
        x = s[-1, : 3 * n].reshape(n, 3)
        return jnp.sum((w @ x - tgt) ** 2)

    return _term("com", fn, mu)


def _cocontraction(pairs: Sequence[tuple[int, int]], mu: float = 1.0) -> Objective:
    """μ Σ_t Σ_pairs u_a·u_b: antagonist muscles contracting together (the dolphin's training
    rhythms never do; the emulator is unreliable there)."""
    a = [p[0] for p in pairs]
    b = [p[1] for p in pairs]

    def fn(s, u):
        return (u[:, a] * u[:, b]).sum()

    return _term("cocontraction", fn, mu)


def _smoothness(mu: float = 1.0) -> Objective:
    """μ Σ_t |u_{t+1} − u_t|²: control changes between super steps."""

    def fn(s, u):
        return ((u[1:] - u[:-1]) ** 2).sum()

    return _term("smoothness", fn, mu)


def reach_com(target: Sequence[float], *, radius: float) -> SuccessFn:
    """Success when at the final state the centre of mass (``teacher.frame``) is within
    ``radius`` metres of ``target (3,)``."""
    tgt = np.asarray(target, dtype=np.float64)

    def success(teacher, states, controls):
        com, _ = teacher.frame(np.asarray(states[-1], dtype=np.float64))
        dist = float(np.linalg.norm(np.asarray(com) - tgt))
        return dist <= radius, {"com_error_m": dist}

    return success


def _dolphin_tasks() -> list[Task]:
    teacher = make("dolphin")
    T = 64  # 8 s
    goal = (1.5, 0.5, 0.0)  # 1.5 m ahead, 0.5 m to the left
    start = teacher.rest_state()
    weights = teacher.body.mass / teacher.body.mass.sum()
    target = start.copy()
    target[: 3 * teacher.body.nnode] += np.tile(goal, teacher.body.nnode)
    objective = (
        _com_error(weights, goal, 1.0)
        + _cocontraction(((0, 1), (2, 3), (4, 5)), DOLPHIN_COCONTRACTION)
        + _smoothness(DOLPHIN_SMOOTHNESS)
        + _effort(1e-3 / T)
    )
    return [
        Task(
            name="swim",
            model="dolphin",
            horizon=T,
            start=tuple(float(x) for x in start),
            objective=objective,
            success=reach_com(goal, radius=DOLPHIN_TARGET_RADIUS),
            description=(
                "from rest (the rest shape at the origin, nose along +x), swim to a point "
                f"{goal[0]:g} m ahead and {goal[1]:g} m to the left in 8 s (64 super steps): "
                f"centre of mass within {DOLPHIN_TARGET_RADIUS:g} m of it at the final time"
            ),
            target=tuple(float(x) for x in target),
            nominal=(0.1,) * 6,  # nearly relaxed, where the squashing still has a gradient
        )
    ]


_BUILTIN["dolphin"] = _dolphin_tasks
