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

import dataclasses
import json
from collections.abc import Callable, Sequence

import numpy as np

from ..errors import ConfigError
from ..models import make
from .objectives import Objective
from .objectives import control_effort as _effort
from .objectives import point_error as _points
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
    """

    name: str
    model: str
    horizon: int
    start: tuple[float, ...]
    objective: Objective
    success: SuccessFn
    description: str = ""
    target: tuple[float, ...] | None = None

    def start_state(self) -> np.ndarray:
        return np.asarray(self.start, dtype=np.float64)

    def to_dict(self) -> dict:
        """JSON-able summary (what ``task.json`` holds)."""
        return {
            "name": self.name,
            "model": self.model,
            "horizon": self.horizon,
            "start": list(self.start),
            "target": None if self.target is None else list(self.target),
            "description": self.description,
            "objective_terms": [[n, w] for n, w, _ in self.objective.terms],
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)


# ---- success tests --------------------------------------------------------------------------
def reach_points(
    targets,
    *,
    tol: float,
    which: Sequence[int] | None = None,
    speed_idx: Sequence[int] = (),
    max_speed: float = np.inf,
) -> SuccessFn:
    """Success when, at the final state, every selected key point is within ``tol`` metres of
    its target (``targets (len(which), 3)``) and every ``|s_i|, i in speed_idx`` is below
    ``max_speed``."""
    tgt = np.asarray(targets, dtype=np.float64)

    def success(teacher, states, controls):
        p = np.asarray(teacher.points(np.asarray(states[-1], dtype=np.float64)))
        if which is not None:
            p = p[list(which)]
        dist = np.linalg.norm(p - tgt, axis=-1)
        speed = float(np.max(np.abs(states[-1][list(speed_idx)]))) if speed_idx else 0.0
        ok = bool(np.all(dist <= tol) and speed <= max_speed)
        return ok, {"max_point_error_m": float(np.max(dist)), "max_speed": speed}

    return success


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
    name: str, target: Sequence[float], horizon: int, description: str, effort: float = 1e-3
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
