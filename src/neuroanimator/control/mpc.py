"""Closed loop (beyond the paper): receding-horizon control that re-plans on the emulator from
the teacher's true state every ``replan_every`` super steps.

The plan keeps the task's absolute time axis (T super steps): at step t the already executed
steps are frozen and the emulated trajectory starts from the teacher's state at t, so the
horizon shrinks towards the task's final time and a single compiled planner serves every
re-plan. Each re-plan is warm-started from the previous plan (restart 0) and perturbed copies
of it (the other restarts). Given a goal-conditioned policy of the task's family, the first
plan starts from the policy's own plan (played closed loop on the emulator), and every re-plan
has it, from the teacher's state then, as its restart 1.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..emulator.emulator import Emulator
from ..errors import ConfigError
from .policy import emulated_plan
from .synthesize import (
    Planner,
    ProgressFn,
    SynthConfig,
    Verdict,
    _bounds,
    _check_task,
    initial_params,
    judge,
    squash,
    unsquash,
)
from .tasks import GoalSchedule, Task


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    """Settings of receding-horizon control.

    Attributes:
        plan: settings of the optimizer; ``plan.iterations`` for the first plan, ``plan.chunk``
            iterations per re-plan.
        replan_every: super steps executed on the teacher between re-plans (k).
        replan_noise: standard deviation of the perturbation of the warm start in restarts > 0.
    """

    plan: SynthConfig = SynthConfig()
    replan_every: int = 5
    replan_noise: float = 0.1

    def validate(self) -> None:
        self.plan.validate()
        if self.replan_every < 1:
            raise ConfigError("replan_every must be at least 1 super step")


@dataclasses.dataclass(frozen=True)
class MPCResult:
    """Outcome of ``mpc``.

    Attributes:
        verdict: the teacher's trajectory under the executed controls, judged.
        controls: (T, U) executed controls.
        wall_s: wall-clock seconds (planning, teacher steps, compilation included).
        replans: number of plans made (the first included).
        emulator_evaluations: emulated trajectories with gradients over all plans.
        teacher_evaluations: teacher super steps simulated / horizon (trajectory equivalents).
        history: per plan, the task objective the emulator predicts for the best plan (the
            executed controls followed by the planned ones, from the teacher's state then).
        history_s: wall-clock seconds since the start at each plan of ``history``.
    """

    verdict: Verdict
    controls: np.ndarray
    wall_s: float
    replans: int
    emulator_evaluations: int
    teacher_evaluations: float
    history: tuple[float, ...] = ()
    history_s: tuple[float, ...] = ()

    @classmethod
    def judged(cls, teacher, task: Task, states, executed, t_start, replans, evals, history, at):
        """The closed loop's result: the teacher's ``states`` (T+1, S) under the ``executed``
        controls (T, U) judged by ``task``, the wall time since ``t_start``
        (``time.perf_counter``), one teacher trajectory, ``replans`` plans of ``evals``
        emulated rollouts, each plan's predicted objective (``history``) at ``at`` s."""
        return cls(
            verdict=judge(teacher, task, np.asarray(states), executed),
            controls=executed,
            wall_s=time.perf_counter() - t_start,
            replans=replans,
            emulator_evaluations=evals,
            teacher_evaluations=1.0,
            history=tuple(history),
            history_s=tuple(at),
        )


def mpc(
    emulator: Emulator,
    task: Task,
    config: MPCConfig | None = None,
    *,
    key: jax.Array,
    progress_fn: ProgressFn | None = None,
    schedule: GoalSchedule | None = None,
    policy=None,
) -> MPCResult:
    """Run ``task`` closed loop on the teacher, re-planning on ``emulator``.

    Args:
        config: settings (default ``MPCConfig()``).
        key: PRNG key of the first plan's restarts and the warm-start perturbations.
        progress_fn: ``progress_fn(super steps executed, horizon)``.
        schedule: goals that change while it runs (``tasks.goal_schedule``): each re-plan
            aims at the goal in force then (one compilation for all of them), a goal change
            triggers a re-plan at once with the first plan's iterations (warm-started from
            the plan for the previous goal), and ``task`` must be ``schedule.task`` (the last
            goal's, over the whole horizon, whose success test judges the end).
        policy: a goal-conditioned ``Policy`` of the task's family (``train_policy``): the
            first plan starts from its plan, and each re-plan tries its plan from the
            teacher's state then beside the warm start (restart 1; with one restart, none).
    """
    config = config or MPCConfig()
    config.validate()
    _check_task(emulator, task)
    if schedule is not None and task is not schedule.task:
        raise ConfigError("with a goal schedule, the task is the schedule's own (schedule.task)")
    teacher = emulator.teacher
    pc = config.plan
    t_start = time.perf_counter()
    planner = Planner(emulator, task, pc, None if schedule is None else schedule.family)
    goal_at = (lambda t: None) if schedule is None else schedule.goal_at
    switches = () if schedule is None else schedule.steps[1:]
    T, U = task.horizon, teacher.spec.ncontrol
    mid, half = _bounds(teacher)
    lo, hi = mid - half, mid + half
    key, k0 = jax.random.split(key)
    seeded = _policy_seeder(emulator, task, policy, schedule)
    state = planner.init(seeded(pc, k0, None, task.start_state(), 0))
    s = task.start_state()
    executed = np.zeros((T, U))
    states = [s]
    t, replans, e_evals, chunks = 0, 0, 0, max(1, -(-pc.iterations // pc.chunk))
    history: list[float] = []
    history_s: list[float] = []
    first_chunks = chunks
    while t < T:
        s0 = jnp.asarray(s, jnp.float32)
        past = jnp.asarray(executed, jnp.float32)
        goal = goal_at(t)
        if t in switches:  # a new goal: as many iterations as the first plan
            chunks = first_chunks
        for _ in range(chunks):
            state = planner.run(state, s0, t, past, goal)
        e_evals += chunks * pc.chunk * pc.restarts
        replans += 1
        chunks = 1
        bl = np.asarray(state[3])
        plan = np.asarray(squash(state[2][int(np.argmin(bl))], lo, hi), np.float64)
        history.append(float(bl.min()))
        history_s.append(time.perf_counter() - t_start)
        # execute up to the next re-plan, or the next change of goal if that comes first
        k = min([config.replan_every, T - t] + [c - t for c in switches if c > t])
        executed[t : t + k] = plan[t : t + k]
        seg = teacher.simulate(s[None], executed[None, t : t + k])[0]
        states.extend(seg[1:])
        s, t = seg[-1], t + k
        if progress_fn is not None:
            progress_fn(t, T)
        if t < T:
            key, kw = jax.random.split(key)
            warm = dataclasses.replace(pc, init_scale=config.replan_noise)
            state = planner.init(seeded(warm, kw, plan, s, t))
    return MPCResult.judged(
        teacher, task, states, executed, t_start, replans, e_evals, history, history_s
    )


def _policy_seeder(emulator: Emulator, task: Task, policy, schedule):
    """seeded(config, key, warm plan or None, teacher state, t) -> a plan's
    starting parameters (R, T, U): ``initial_params``'s, with the policy's plan from the
    state at ``t`` (the steps before ``t`` from ``warm``) as restart 0 of the first plan and
    restart 1 of a re-plan (where there are two); without a policy, ``initial_params``'s."""
    teacher = emulator.teacher

    def plain(config, key, warm, s, t):
        return initial_params(teacher, task, config, key=key, warm=warm)

    if policy is None:
        return plain
    if schedule is not None:
        raise ConfigError("a policy seeds MPC toward one goal, not a goal schedule")
    policy.check_task(task, family=True)
    mid, half = _bounds(teacher)

    def with_policy(warm, s, t):  # warm's steps before t, then the policy's plan from s
        full = np.zeros((task.horizon, teacher.spec.ncontrol)) if warm is None else warm.copy()
        full[t:] = emulated_plan(policy, emulator, task, s, t)
        return full

    def seeded(config, key, warm, s, t):
        if warm is None:
            return initial_params(teacher, task, config, key=key, warm=with_policy(None, s, t))
        params = initial_params(teacher, task, config, key=key, warm=warm)
        if params.shape[0] < 2:  # one restart: the warm start only, no policy rollout
            return params
        p = unsquash(jnp.asarray(with_policy(warm, s, t), jnp.float32), mid - half, mid + half)
        return params.at[1].set(p)

    return seeded
