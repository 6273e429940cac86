"""Open-loop controller synthesis by gradient descent through the emulator (the paper), and
validation of controls on the teacher.

Controls are one vector per super step, ``u = mid + half·tanh(p)`` of unconstrained parameters
``p (T, U)``, so every control lies inside ``[control_low, control_high]`` whatever ``p`` is.
The objective of the emulated trajectory is minimized with Optax (Adam by default) over
``p``; the whole optimization loop (``lax.scan`` over iterations, ``vmap`` over random
restarts) runs inside one ``jax.jit``. The restart with the lowest objective on the emulator
is returned; ``validate`` plays it on the teacher, where success is judged.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..emulator.emulator import Emulator
from ..emulator.rollout import fold, rollout_jax
from ..emulator.uncertainty import step_envelope
from ..errors import ConfigError
from ..models.base import AbstractTeacher
from .tasks import Task
from .tasks.core import GoalFamily, goal_family

ProgressFn = Callable[[int, int], None]


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """Settings of gradient synthesis.

    Attributes:
        iterations: optimizer steps (per restart).
        learning_rate: Adam (or momentum SGD) step size on the tanh parameters.
        restarts: random initializations optimized together (batched with vmap).
        init_scale: standard deviation of the initial parameters (0: all controls mid-range).
        optimizer: "adam" or "momentum".
        chunk: iterations per jitted call; between calls progress is reported and, with
            ``check_on_teacher``, the current best controls are played on the teacher.
        check_on_teacher: stop at the first chunk whose best controls succeed on the teacher:
            after each chunk the ``checked_restarts`` restarts of lowest emulator objective are
            played on the teacher (one batched call).
        checked_restarts: restarts played on the teacher at each check, best first. Two by
            default: on the dolphin's swim (12 seeds, 8 restarts) the best two by the emulator
            succeeded at the first check on 10 seeds and at the second on the other 2, in a
            median 0.55 s against 2.0 s playing all 8 (its teacher takes 0.16 s for one
            trajectory, 1.8 s for 8); the best one alone, 0.44 s, failed one seed for 200
            iterations.
        envelope_weight: where above 0 (and the emulator has an uncertainty model), the
            planning loss adds ``envelope_weight · Σ_t max(0, e_t − 1)²`` over the emulated
            super steps, e_t the training-envelope score of step t's input: plans are kept
            where the emulator was trained and checked, instead of exploiting its errors
            outside (a plan that looks good on the emulator and fails on the teacher).
    """

    iterations: int = 400
    learning_rate: float = 0.05
    restarts: int = 8
    init_scale: float = 0.3
    optimizer: str = "adam"
    chunk: int = 50
    check_on_teacher: bool = False
    checked_restarts: int = 2
    envelope_weight: float = 0.0

    def validate(self) -> None:
        if min(self.iterations, self.restarts, self.chunk, self.checked_restarts) < 1:
            raise ConfigError("iterations, restarts, chunk and checked_restarts must be at least 1")
        if self.optimizer not in ("adam", "momentum"):
            raise ConfigError(f"unknown optimizer {self.optimizer!r}; choose adam or momentum")
        if not self.learning_rate > 0:
            raise ConfigError("learning_rate must be positive")
        if not self.envelope_weight >= 0:
            raise ConfigError("envelope_weight must be 0 or more")


@dataclasses.dataclass(frozen=True)
class Verdict:
    """Controls played on the teacher.

    Attributes:
        success: the task's success test on the teacher's trajectory.
        objective: the task objective of the teacher's trajectory.
        errors: the success test's figures (e.g. worst tip distance, top joint speed).
        states: (T+1, S) teacher trajectory; controls: (T, U) as played (clipped).
    """

    success: bool
    objective: float
    errors: dict[str, float]
    states: np.ndarray
    controls: np.ndarray

    def to_dict(self) -> dict:
        return {"success": self.success, "objective": self.objective, "errors": self.errors}


@dataclasses.dataclass(frozen=True)
class SynthesisResult:
    """Outcome of ``synthesize``.

    Attributes:
        controls: (T, U) best controls found (lowest emulator objective).
        objective: their objective on the emulator.
        wall_s: wall-clock seconds, compilation included (none after the first call with the
            same emulator, task and settings); compile_s: estimated compilation, the first
            chunk's excess over the second (0 with a single chunk).
        iterations: optimizer steps taken (per restart).
        emulator_evaluations: emulated trajectories with their gradient (iterations × restarts).
        teacher_evaluations: teacher trajectories simulated (``check_on_teacher`` only).
        verdict: the teacher's verdict when ``check_on_teacher`` ran, else None.
        history: best emulator objective after each chunk; history_s: the wall-clock
            seconds since the start at which each was reached.
    """

    controls: np.ndarray
    objective: float
    wall_s: float
    compile_s: float
    iterations: int
    emulator_evaluations: int
    teacher_evaluations: int
    verdict: Verdict | None
    history: tuple[float, ...]
    history_s: tuple[float, ...] = ()


# ---- parametrization ------------------------------------------------------------------------
def _bounds(teacher: AbstractTeacher) -> tuple[jnp.ndarray, jnp.ndarray]:
    lo = jnp.asarray(teacher.spec.control_low, jnp.float32)
    hi = jnp.asarray(teacher.spec.control_high, jnp.float32)
    return 0.5 * (hi + lo), 0.5 * (hi - lo)


def squash(p, low, high):
    """Unconstrained parameters p (..., U) -> controls inside [low, high] (..., U)."""
    low, high = jnp.asarray(low), jnp.asarray(high)
    u = 0.5 * (high + low) + 0.5 * (high - low) * jnp.tanh(p)
    return jnp.clip(u, low, high)


def unsquash(u, low, high, margin: float = 1e-3):
    """Inverse of ``squash`` (controls at a bound map to a large finite parameter)."""
    low, high = jnp.asarray(low), jnp.asarray(high)
    z = (jnp.asarray(u) - 0.5 * (high + low)) / (0.5 * (high - low))
    return jnp.arctanh(jnp.clip(z, -1 + margin, 1 - margin))


# ---- the planner ----------------------------------------------------------------------------
def _loss_fn(emulator: Emulator, objective_of: Callable, envelope_weight: float = 0.0):
    """``loss(p (T, U), s0 (S,), t0, u_past (T, U), f (T, F), goal)``: the objective
    ``objective_of(goal)`` of the emulated trajectory under ``squash(p)``, with the steps
    before ``t0`` already executed (controls ``u_past``, state held at s0:
    ``rollout_jax(..., t0=t0)``), plus the envelope penalty of ``SynthConfig.envelope_weight``
    over the steps from ``t0`` on (none where the emulator has no uncertainty model)."""
    mid, half = _bounds(emulator.teacher)
    lo, hi = mid - half, mid + half
    penalize = envelope_weight > 0 and emulator.uncertainty is not None

    def loss(p, s0, t0, u_past, f, goal):
        u = squash(p, lo, hi)
        steps = jnp.arange(u.shape[0])
        u = jnp.where((steps < t0)[:, None], u_past, u)
        states = rollout_jax(emulator, s0, u, f, t0=t0)
        value = objective_of(goal)(states, u)
        if penalize:
            score = jax.vmap(lambda s, a, b: step_envelope(emulator, s, a, b))(states[:-1], u, f)
            out = jnp.where(steps >= t0, jnp.maximum(score - 1.0, 0.0), 0.0)
            value = value + envelope_weight * jnp.sum(out**2)
        return value

    return loss


def _optimizer(config: SynthConfig) -> optax.GradientTransformation:
    if config.optimizer == "adam":
        return optax.adam(config.learning_rate)
    return optax.sgd(config.learning_rate, momentum=0.9, nesterov=True)


def _solver_settings(config: SynthConfig) -> SynthConfig:
    """The settings the compiled planner depends on (the others left at their defaults), so
    that runs differing only in iterations, restarts or checks share one compilation."""
    return SynthConfig(
        learning_rate=config.learning_rate,
        optimizer=config.optimizer,
        chunk=config.chunk,
        envelope_weight=config.envelope_weight,
    )


# module-level jitted functions: the emulator is a traced argument, the task and the settings
# static ones, so JAX's own compilation cache serves repeated plans (nothing kept per emulator)
@functools.partial(jax.jit, static_argnames="config")
def _plan_init(p, *, config: SynthConfig):
    opt = _optimizer(config)
    return p, jax.vmap(opt.init)(p), p, jnp.full(p.shape[:1], jnp.inf, jnp.float32)


@functools.partial(jax.jit, static_argnames=("task", "config", "family", "horizon"))
def _plan_run(
    emulator: Emulator, state, s0, t0, u_past, goal, *, task, config: SynthConfig, family, horizon
):
    """``config.chunk`` optimizer steps of every restart. The objective is ``task``'s, or with
    a goal ``family`` (``task`` None) ``family.objective(goal, horizon)`` of the traced goal
    values: one compilation serves every goal of the family at that horizon."""
    opt = _optimizer(config)
    w = config.envelope_weight
    if family is None:
        loss = _loss_fn(fold(emulator), lambda goal: task.objective, w)
    else:
        loss = _loss_fn(fold(emulator), lambda goal: family.objective(goal, horizon), w)
    grad = jax.value_and_grad(loss)
    F = emulator.teacher.spec.nforce

    def one(p, o, bp, bl):
        f = jnp.zeros((p.shape[0], F), jnp.float32)

        def it(c, _):
            p, o, bp, bl = c
            v, g = grad(p, s0, t0, u_past, f, goal)
            better = v < bl
            bp, bl = jnp.where(better, p, bp), jnp.where(better, v, bl)
            upd, o = opt.update(g, o, p)
            return (optax.apply_updates(p, upd), o, bp, bl), None

        (p, o, bp, bl), _ = jax.lax.scan(it, (p, o, bp, bl), None, length=config.chunk)
        # the objective of the last iterate, which the loop has not evaluated yet
        v = loss(p, s0, t0, u_past, f, goal)
        better = v < bl
        return p, o, jnp.where(better, p, bp), jnp.where(better, v, bl)

    return jax.vmap(one)(*state)


@dataclasses.dataclass(frozen=True, eq=False)
class Planner:
    """Gradient planning on ``emulator`` for ``task``, restarts batched with vmap.

    ``init(p (R, T, U)) -> state``; ``run(state, s0 (S,), t0, u_past (T, U)) -> state`` takes
    ``config.chunk`` optimizer steps per restart in one jitted ``lax.scan``; the state is
    ``(p, opt_state, best_p, best_loss (R,))``. Both call module-level jitted functions, so a
    new planner for the same emulator structure, task and settings compiles nothing.
    """

    emulator: Emulator
    task: Task
    config: SynthConfig
    family: GoalFamily | None = None

    def init(self, p):
        return _plan_init(p, config=_solver_settings(self.config))

    def run(self, state, s0, t0, u_past, goal=None):
        """``goal``: the values of the family's goal to plan toward (default ``task.goal``);
        with a family (``family``, or the one ``task`` was made from), changing it compiles
        nothing."""
        settings = _solver_settings(self.config)
        family = self.family or goal_family(self.task)
        goal = self.task.goal if goal is None else goal
        if (family is None) != (goal is None):
            raise ConfigError("a planner with a goal family takes a goal, and only then")
        return _plan_run(
            self.emulator,
            state,
            s0,
            t0,
            u_past,
            jnp.zeros(0) if goal is None else jnp.asarray(goal, jnp.float32),
            task=self.task if family is None else None,
            config=settings,
            family=family,
            horizon=self.task.horizon,
        )


def _check_task(emulator: Emulator, task: Task) -> None:
    if emulator.spec.name != task.model:
        raise ConfigError(f"task {task.name!r} is for {task.model!r}, not {emulator.spec.name!r}")
    if len(task.start) != emulator.spec.nstate:
        n = emulator.spec.nstate
        raise ConfigError(f"task {task.name!r}: start state must have {n} values")


def initial_params(
    teacher: AbstractTeacher, task: Task, config: SynthConfig, *, key: jax.Array, warm=None
):
    """(R, T, U) starting parameters. Without ``warm (T, U)`` controls and without a task
    nominal: random normal · init_scale (around mid-range). Otherwise the ``warm`` controls
    (else ``task.nominal`` at every super step) mapped through ``unsquash``: exactly in
    restart 0, plus random normal · init_scale in the others."""
    T, U = task.horizon, teacher.spec.ncontrol
    noise = config.init_scale * jax.random.normal(key, (config.restarts, T, U), jnp.float32)
    if warm is None and task.nominal is None:
        return noise
    if warm is None:
        warm = jnp.broadcast_to(jnp.asarray(task.nominal, jnp.float32), (T, U))
    mid, half = _bounds(teacher)
    p0 = unsquash(jnp.asarray(warm, jnp.float32), mid - half, mid + half)
    return p0[None] + noise.at[0].set(0.0)


def synthesize(
    emulator: Emulator,
    task: Task,
    config: SynthConfig | None = None,
    *,
    key: jax.Array,
    progress_fn: ProgressFn | None = None,
    **overrides,
) -> SynthesisResult:
    """Open-loop controls for ``task`` by gradient descent through ``emulator``.

    Args:
        config: settings (default ``SynthConfig()``); keyword ``overrides`` replace fields,
            e.g. ``synthesize(emu, task, key=k, iterations=200)``.
        key: PRNG key of the random restarts.
        progress_fn: called as ``progress_fn(iterations done, iterations total)``.
    Returns:
        ``SynthesisResult`` with controls (T, U) (numpy) of the restart with the lowest
        objective on the emulator.
    """
    config = dataclasses.replace(config or SynthConfig(), **overrides)
    config.validate()
    _check_task(emulator, task)
    teacher = emulator.teacher
    t_start = time.perf_counter()
    plan = Planner(emulator, task, config)
    s0 = jnp.asarray(task.start, jnp.float32)
    u_past = jnp.zeros((task.horizon, teacher.spec.ncontrol), jnp.float32)
    state = plan.init(initial_params(teacher, task, config, key=key))
    mid, half = _bounds(teacher)
    n_chunks = -(-config.iterations // config.chunk)
    done, history, compile_s, t_evals, verdict = 0, [], 0.0, 0, None
    history_s: list[float] = []
    for c in range(n_chunks):
        t0 = time.perf_counter()
        state = plan.run(state, s0, 0, u_past)
        bl = np.asarray(state[3])
        dt = time.perf_counter() - t0
        if c == 0:
            first = dt
        elif c == 1:
            compile_s = max(0.0, first - dt)
        done += config.chunk
        history.append(float(bl.min()))
        history_s.append(time.perf_counter() - t_start)
        if progress_fn is not None:
            progress_fn(min(done, n_chunks * config.chunk), n_chunks * config.chunk)
        if config.check_on_teacher:
            best_first = np.argsort(bl, kind="stable")[: config.checked_restarts]
            us = np.asarray(squash(state[2][best_first], mid - half, mid + half), np.float64)
            verdicts = validate_batch(teacher, task, us)
            t_evals += len(verdicts)
            wins = [v for v in verdicts if v.success]
            if wins:
                verdict = min(wins, key=lambda v: v.objective)
                break
    bl = np.asarray(state[3])
    best = int(np.argmin(bl))
    controls = np.asarray(squash(state[2][best], mid - half, mid + half), np.float64)
    if config.check_on_teacher and verdict is None:
        verdict = validate(teacher, task, controls)
    elif verdict is not None:
        controls = verdict.controls
    return SynthesisResult(
        controls=controls,
        objective=emulator_objective(emulator, task, controls) if verdict else float(bl[best]),
        wall_s=time.perf_counter() - t_start,
        compile_s=compile_s,
        iterations=done,
        emulator_evaluations=done * config.restarts,
        teacher_evaluations=t_evals,
        verdict=verdict,
        history=tuple(history),
        history_s=tuple(history_s),
    )


# ---- evaluation on the emulator and the teacher ---------------------------------------------
@functools.partial(jax.jit, static_argnames="task")
def _objectives(states, controls, *, task: Task):
    return jax.vmap(task.objective)(states, controls)


@functools.partial(jax.jit, static_argnames=("family", "horizon"))
def _family_objectives(states, controls, goal, *, family: GoalFamily, horizon: int):
    return jax.vmap(family.objective(goal, horizon))(states, controls)


def objective_batch(task: Task, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Task objective of trajectories: states (B, T+1, S), controls (B, T, U) -> (B,). A task
    made from a goal family is evaluated by the family's objective with the goal values
    traced, as its planner does: one compilation per family and horizon serves every goal
    (compiling ``task.objective`` for each new goal cost 0.25-0.3 s, measured on the lander,
    ten times a policy's whole play)."""
    s, u = jnp.asarray(states, jnp.float32), jnp.asarray(controls, jnp.float32)
    family = goal_family(task)
    if family is None:
        out = _objectives(s, u, task=task)
    else:
        goal = jnp.asarray(task.goal, jnp.float32)
        out = _family_objectives(s, u, goal, family=family, horizon=task.horizon)
    return np.asarray(out, np.float64)


def emulator_objective(emulator: Emulator, task: Task, controls: np.ndarray) -> float:
    """The objective of ``controls (T, U)`` on the emulator."""
    s = emulator.rollout(task.start_state()[None], np.asarray(controls)[None])
    return float(objective_batch(task, s, np.asarray(controls)[None])[0])


def validate_batch(teacher: AbstractTeacher, task: Task, controls: np.ndarray) -> list[Verdict]:
    """Play controls (B, T, U) on the teacher (one batched ``simulate`` call) from the task's
    start; one ``Verdict`` per row."""
    controls = np.asarray(controls, dtype=np.float64)
    if controls.ndim != 3 or controls.shape[1:] != (task.horizon, teacher.spec.ncontrol):
        raise ConfigError(
            f"controls must have shape (B, {task.horizon}, {teacher.spec.ncontrol}), "
            f"got {controls.shape}"
        )
    lo, hi = np.asarray(teacher.spec.control_low), np.asarray(teacher.spec.control_high)
    controls = np.clip(controls, lo, hi)
    B = controls.shape[0]
    states = teacher.simulate(np.repeat(task.start_state()[None], B, 0), controls)
    objs = objective_batch(task, states, controls)
    out = []
    for b in range(B):
        ok, errors = task.success(teacher, states[b], controls[b])
        out.append(Verdict(bool(ok), float(objs[b]), errors, states[b], controls[b]))
    return out


def validate(teacher: AbstractTeacher, task: Task, controls: np.ndarray) -> Verdict:
    """Play ``controls (T, U)`` open loop on the teacher from the task's start state and judge
    the task's success on the teacher's trajectory."""
    return validate_batch(teacher, task, np.asarray(controls)[None])[0]


def judge(teacher: AbstractTeacher, task: Task, states: np.ndarray, controls: np.ndarray):
    """Verdict on an already simulated teacher trajectory states (T+1, S), controls (T, U)."""
    ok, errors = task.success(teacher, states, controls)
    obj = float(objective_batch(task, states[None], controls[None])[0])
    return Verdict(bool(ok), obj, errors, np.asarray(states), np.asarray(controls))
