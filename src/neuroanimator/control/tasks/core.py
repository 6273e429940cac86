"""Control tasks: what to achieve, from where, by when, and how success is judged (on the
teacher).

A task is a frozen ``Task``: a model name, a horizon in super steps, a start state, an objective
(a pure function of the trajectory, minimized on the emulator) and a success test (applied to
the *teacher's* trajectory under the synthesized controls). Tasks live in a registry keyed by
model; the first registered for a model is its default. The built-in tasks live one module per
model (``pendulum``, ``truck``, ``lander``, ``dolphin``), each read through the model's state
names (``state_index``), and are built the first time their model is asked for.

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
import importlib
import json
from collections.abc import Callable, Sequence
from typing import Any

import jax.numpy as jnp
import numpy as np

from ...errors import ConfigError
from ...models import make
from ...models.base import _xp
from ..objectives import Objective

#: the methods a task may be solved by (``Task.method``)
METHODS = ("gradient", "ilqr")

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
        replan_every: closed loop, the super steps played on the teacher between re-plans by
            default, for the task's ``method``: fewer where the end is sensitive to the
            emulator's drift over an open segment (the lander touches down level; gradient
            MPC's swing-up wants 2, its iLQR law, whose gains act in between, 5).
        goal: the goal values of a task made from its family's goal (``goal_task``), else
            None; planners then trace the objective as ``family.objective(goal, horizon)``,
            so that plans toward other goals of the same horizon compile nothing.
        method: how the task is solved by default (``solve``): "gradient" (shooting by
            gradient descent: MPC or one open-loop plan, as ``closed_loop`` says) or "ilqr"
            (an iLQR feedback law played on the teacher and re-planned, ``ilqr_mpc``).
        ilqr_seed: whether iLQR's first plan starts from a short gradient plan
            (``ILQRConfig.seed_iterations``), else from ``nominal``. iLQR is local: the
            truck's random spots need the seed (33 of 50 parked without it, 46-47 with), the
            pendulum's poses do not (50 of 50 random goals and the swing-up without it,
            ~25 % sooner).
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
    replan_every: int = 5
    goal: tuple[float, ...] | None = None
    method: str = "gradient"
    ilqr_seed: bool = True

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError(f"unknown method {self.method!r}; choose {' or '.join(METHODS)}")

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
            "method": self.method,
            **({"goal": list(self.goal)} if self.goal is not None else {}),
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


#: The largest tilt a free body on the ground may end with in the truck and lander tasks.
MAX_TILT_DEG = 15.0


def _tilt_deg(q: np.ndarray) -> float:
    """Angle (degrees) between the body z axis of the quaternion q (4,) and the vertical."""
    q = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return float(np.degrees(np.arccos(np.clip(1 - 2 * (q[1] ** 2 + q[2] ** 2), -1, 1))))


def with_components(base: Sequence[float], values: dict[int, Any]):
    """``base`` (S,) with the components ``values`` {index: value} replaced: numpy where every
    value is, else jax.numpy (values may be traced)."""
    if all(_xp(v) is np for v in values.values()):
        out = np.array(base, dtype=np.float64)
        for i, v in values.items():
            out[i] = v
        return out
    out = jnp.asarray(base, jnp.float32)
    for i, v in values.items():
        out = out.at[i].set(v)
    return out


def state_index(model: str, *names: str) -> tuple[int, ...]:
    """Indices of the named components of ``model``'s state (``spec.state_names``), so that
    tasks read states through names rather than positions."""
    sn = make(model).spec.state_names
    missing = [n for n in names if n not in sn]
    if missing:
        raise ConfigError(f"{model} has no state components {', '.join(missing)}")
    return tuple(sn.index(n) for n in names)


def named_state(model: str, **values: float) -> tuple[float, ...]:
    """A state of ``model`` given by component names (the rest zero)."""
    names = make(model).spec.state_names
    s = np.zeros(len(names))
    for k, v in values.items():
        s[state_index(model, k)[0]] = v
    return tuple(float(x) for x in s)


# ---- registry -------------------------------------------------------------------------------
_TASKS: dict[str, dict[str, Task]] = {}
#: model -> module of this package whose ``tasks()`` builds its tasks (imported when first
#: asked) and whose ``GOALS`` are its goal families
_MODULES: dict[str, str] = {
    "pendulum": "pendulum",
    "truck": "truck",
    "lander": "lander",
    "dolphin": "dolphin",
}
_BUILTIN = dict(_MODULES)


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


@dataclasses.dataclass(frozen=True)
class GoalFamily:
    """A task with a goal as parameters (a model module's ``GOALS[task name]``).

    Attributes:
        doc: the goal's values, units and reachable range (what ``--goal`` takes).
        build: ``build(values, seconds or None) -> Task``.
        count: how many values the goal has.
        defaults: the values a goal may leave out at its end (the last ``len(defaults)``
            of the ``count``), filled in from these; () where every value must be given.
        sample: ``sample(rng) -> values``, a random goal from the documented range for
            benchmarks, or None.
        objective: ``objective(values (count,), horizon) -> Objective``: the objective
            ``build`` gives its task, written so that the values may be traced jax arrays (a
            goal-conditioned policy draws goals inside one compiled loss; MPC follows a
            changing goal with one compilation), or None.
        mirror: ``mirror(values) -> values or None``, for a teacher with a ``reflection``:
            the goal's mirror image where the family plans a goal as that image (its task is
            solved, then the controls are mirrored back: ``mirrored_task``), None where it
            plans the goal itself. For a family whose emulator is measured to plan one side
            of a symmetric motion more reliably than the other.
        gait: ``gait(time to go) -> controls (U,)`` (traceable), a rhythm that a policy of
            the family is first fitted to play (``PolicyConfig.imitate``) before it is
            trained through the emulator, or None: for a task whose motion a still policy
            has no gradient toward (swimming strokes).
        clock: periods (s) of the clock a policy of the family sees by default
            (``PolicyConfig.clock``); () for none.
        plans: how many random goals a policy of the family is first fitted to the
            emulator's open-loop plans for, by default (``PolicyConfig.plans``); 0 for none:
            for a family whose policy the gradient through its own rollouts alone does not
            teach (the dolphin's turns).
        step_noise: the one-step error, in deviations of the emulator's error model, added
            to each super step of the rollouts a policy of the family trains through, by
            default (``PolicyConfig.step_noise``); 0 for none.
        policy_hidden: the hidden widths of a policy of the family, by default
            (``PolicyConfig.hidden``).
    """

    doc: str
    build: Callable[[list[float], float | None], Task]
    count: int
    sample: Callable[[np.random.Generator], list[float]] | None = None
    objective: Callable[[Any, int], Objective] | None = None
    mirror: Callable[[list[float]], list[float] | None] | None = None
    defaults: tuple[float, ...] = ()
    gait: Callable[[Any], Any] | None = None
    clock: tuple[float, ...] = ()
    plans: int = 0
    step_noise: float = 0.0
    policy_hidden: tuple[int, ...] = (128, 128)


def goal_task(
    model: str, name: str | None, goal: str | Sequence[float], seconds: float | None = None
) -> Task:
    """Task ``name`` of a built-in ``model`` (its default when None) toward ``goal``: the
    values its family takes, in its units (``goal_help``), as numbers or a comma-separated
    string; ``seconds`` overrides the horizon that follows from the goal."""
    task = get_task(model, name)
    family = _goal_families(model).get(task.name)
    if family is None:
        raise ConfigError(f"task {task.name!r} of {model!r} takes no goal")
    values = _goal_values(model, task.name, family, goal)
    if seconds is not None and not seconds > 0:
        raise ConfigError(f"--seconds must be positive, got {seconds}")
    return dataclasses.replace(family.build(values, seconds), goal=tuple(values))


def goal_family(task: Task) -> GoalFamily | None:
    """The goal family a task was made from (``task.goal`` set), else None."""
    if task.goal is None:
        return None
    family = _goal_families(task.model).get(task.name)
    return family if family is not None and family.objective is not None else None


def mirrored_task(task: Task):
    """(the task of the goal's mirror image, the teacher's ``Reflection``) where ``task``'s
    family plans its goal as the mirror image (``GoalFamily.mirror``), else None. The image
    task has the same horizon, and its start must be the mirror image of ``task``'s (else
    None): controls solving it, mirrored, solve ``task`` on a mirror-symmetric teacher."""
    family = goal_family(task)
    if family is None or family.mirror is None:
        return None
    image = family.mirror(list(task.goal))
    teacher = make(task.model)
    reflection = teacher.reflection()
    if image is None or reflection is None:
        return None
    seconds = task.horizon * teacher.spec.dt_super
    other = dataclasses.replace(family.build(image, seconds), goal=tuple(image))
    start = reflection.state(task.start_state())
    if other.horizon != task.horizon or not np.allclose(start, other.start_state(), atol=1e-9):
        return None
    return other, reflection


def _goal_values(model: str, name: str, family: GoalFamily, goal) -> list[float]:
    """The values of ``goal`` (numbers, or a comma-separated string), checked against the
    family."""
    if isinstance(goal, str):
        try:
            values = [float(v) for v in goal.split(",")]
        except ValueError:
            raise ConfigError(f"cannot read the goal {goal!r}: give {family.doc}") from None
    else:
        values = [float(v) for v in goal]
    least = family.count - len(family.defaults)
    if not least <= len(values) <= family.count or not all(np.isfinite(values)):
        n = f"{family.count}" if least == family.count else f"{least} to {family.count}"
        raise ConfigError(f"{model} {name} takes {n} finite goal values: {family.doc}")
    return values + [float(v) for v in family.defaults[len(values) - least :]]


@dataclasses.dataclass(frozen=True)
class GoalSchedule:
    """Goals that change while the model moves: ``goals[k]`` (the family's values) holds from
    super step ``steps[k]`` on (``steps[0] == 0``, increasing). ``task`` is the family's task
    toward the last goal over the whole horizon: its success test judges the end."""

    family: GoalFamily
    steps: tuple[int, ...]
    goals: tuple[tuple[float, ...], ...]
    task: Task

    def goal_at(self, t: int) -> tuple[float, ...]:
        """The goal in force at super step ``t``."""
        k = int(np.searchsorted(np.asarray(self.steps), t, side="right")) - 1
        return self.goals[max(k, 0)]

    def to_dict(self) -> dict:
        dt = make(self.task.model).spec.dt_super
        return {
            "goals": [
                {"t": round(s * dt, 9), "goal": list(g)}
                for s, g in zip(self.steps, self.goals, strict=True)
            ],
            "seconds": round(self.task.horizon * dt, 9),
        }


def goal_schedule(
    model: str,
    name: str | None,
    entries: Sequence[tuple[float, str | Sequence[float]]],
    seconds: float | None = None,
) -> GoalSchedule:
    """A ``GoalSchedule`` of task ``name``'s family from ``entries`` [(time in s, goal)], the
    first at time 0, times increasing; every goal checked as ``goal_task`` checks it. The
    horizon is ``seconds``, or else long enough for every goal to be reached in its own time
    from when it is set (the latest of each switch time plus that goal's horizon)."""
    task = get_task(model, name)
    family = _goal_families(model).get(task.name)
    if family is None or family.objective is None:
        raise ConfigError(f"task {task.name!r} of {model!r} takes no goal schedule")
    if not entries:
        raise ConfigError("a goal schedule needs at least one goal")
    dt = make(model).spec.dt_super
    times = [float(t) for t, _ in entries]
    if times[0] != 0.0 or any(b <= a for a, b in zip(times, times[1:], strict=False)):
        raise ConfigError("goal schedule times must start at 0 and increase")
    goals = [_goal_values(model, task.name, family, g) for _, g in entries]
    built = [family.build(g, None) for g in goals]  # each goal checked as goal_task checks it
    if any(b.start != built[0].start for b in built):
        raise ConfigError("every goal of a schedule must share the task's start")
    if seconds is None:
        seconds = max(t + b.horizon * dt for t, b in zip(times, built, strict=True))
    elif not seconds > 0:
        raise ConfigError(f"--seconds must be positive, got {seconds}")
    steps = tuple(round(t / dt) for t in times)
    if any(b <= a for a, b in zip(steps, steps[1:], strict=False)):
        raise ConfigError(f"goal schedule times must be at least one super step ({dt:g} s) apart")
    final = dataclasses.replace(family.build(goals[-1], seconds), goal=tuple(goals[-1]))
    if steps[-1] >= final.horizon:
        raise ConfigError(f"the last goal is set at {times[-1]:g} s, after the horizon")
    return GoalSchedule(family, steps, tuple(tuple(g) for g in goals), final)


def read_goal_schedule(path) -> list[tuple[float, list[float]]]:
    """Entries of a goal schedule file: JSON, a list of {"t": seconds, "goal": [values]}."""
    from pathlib import Path

    p = Path(path)
    try:
        data = json.loads(p.read_text())
        entries = [(float(e["t"]), [float(v) for v in e["goal"]]) for e in data]
    except FileNotFoundError:
        raise ConfigError(f"no goal schedule file {p}") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError):
        raise ConfigError(
            f'{p}: a goal schedule is a JSON list of {{"t": seconds, "goal": [values]}}'
        ) from None
    return entries


def goal_help(model: str) -> dict[str, str]:
    """Task name -> what its goal takes, for the built-in ``model``."""
    return {name: family.doc for name, family in _goal_families(model).items()}


def random_goals(model: str, name: str | None, n: int, seed: int) -> list[list[float]]:
    """``n`` goals of task ``name``'s family drawn from its documented random range."""
    task = get_task(model, name)
    family = _goal_families(model).get(task.name)
    if family is None or family.sample is None:
        raise ConfigError(f"task {task.name!r} of {model!r} has no random goals")
    rng = np.random.default_rng(seed)
    return [family.sample(rng) for _ in range(n)]


def _goal_families(model: str) -> dict[str, GoalFamily]:
    module = _MODULES.get(model)
    if module is None:
        return {}
    return importlib.import_module(f"{__package__}.{module}").GOALS


def _load_builtin(model: str) -> None:
    module = _BUILTIN.pop(model, None)
    if module is not None:
        for t in importlib.import_module(f"{__package__}.{module}").tasks():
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
