"""Goal-conditioned policies (beyond the paper): controllers that act at once.

A ``Policy`` maps (state, goal, time to go) to a control. It is trained by backpropagation
through closed-loop emulator rollouts (``emulator.rollout_feedback``) over random goals of a
task family from around each goal's start, minimizing the family's own objective (the
paper's gradient through the emulator, amortized over goals instead of spent on each), and is
then run closed loop on the teacher one super step at a time, with no optimization at run time.

Where a family asks for it (``GoalFamily.plans``: the dolphin's swim), the network starts from
plans instead of from nothing: open-loop plans on the emulator toward random goals of the
family (each its own control sequence, optimized by Adam through the emulator as the planner
does), and the network is first fitted to play them at the states they pass through, with
noise on those states, before the gradient through its own closed-loop rollouts takes over.
Trained through its closed-loop rollouts alone, the dolphin's policy learned to swim less
rather than to turn (0-2 of 8 held-out points reached); fitted to 256 plans and corrected in
five rounds (``PolicyConfig.plan_rounds``), 8 of 8, and 47 of 50 random goals.

What the network sees, for any model: the current state in the model's own frame, encoded as
the emulator encodes it (``teacher.features``); the goal's final state (``Task.target``) in
that same frame minus the current local state, angles compared by their wrapped difference
(so for the truck: where the spot is as the truck sees it, how far it has to turn); and the
time left to the task's final time. The output is squashed into the control bounds.

Saved like an emulator: a directory with ``policy.json`` (everything but the weights),
``weights.npz`` (plain arrays) and the emulator it was trained through (``emulator/``), written
atomically; ``load_policy`` reads it back with the same checks as ``load``.

>>> import neuroanimator as na
>>> emu = na.load("pendulum")
>>> res = na.control.train_policy(emu, "reach", na.control.PolicyConfig(iterations=2000))
>>> task = na.control.goal_task("pendulum", "reach", "60,-30,20")
>>> verdict = na.control.run_policy(res.policy, task).verdict   # on the teacher
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..atomic import write_directory
from ..emulator.emulator import Emulator
from ..emulator.io import (
    _check_finite,
    _check_member,
    _load_mlp,
    _mlp_arrays,
    _read_weights,
    library_versions,
    load,
    save,
)
from ..emulator.networks import MLP
from ..emulator.rollout import fold, rollout_feedback, rollout_jax
from ..emulator.transforms import Normalizer
from ..errors import ConfigError, EmulatorError
from ..models.base import AbstractTeacher
from .objectives import wrapped_difference
from .synthesize import SynthConfig, Verdict, _bounds, judge, squash, unsquash
from .tasks import Task, get_task, mirrored_task
from .tasks.core import GoalFamily, _goal_families

FORMAT = "neuroanimator-policy-1"

#: progress_fn(iterations done, iterations total, info)
ProgressFn = Callable[[int, int, str], None]


class Policy(eqx.Module):
    """(state (S,), goal state (S,), time to go (s)) -> control (U,), within the bounds."""

    net: MLP
    in_norm: Normalizer
    teacher: AbstractTeacher = eqx.field(static=True)
    task: str = eqx.field(static=True)
    metadata_json: str = eqx.field(static=True, default="{}")
    #: periods (s) of a clock the network also sees: sin and cos of 2π·(time to go)/period each
    clock: tuple[float, ...] = eqx.field(static=True, default=())

    @property
    def metadata(self) -> dict:
        return json.loads(self.metadata_json)

    def inputs(self, s, target, tau):
        """The network's input (before normalization): the local state's features, the goal
        in the local frame minus the local state, the time to go, and the clock's phases
        (sin, cos per period: a rhythm the policy can lock a gait to)."""
        sp = self.teacher.spec
        xs, _, _ = self.teacher.to_local(
            s, jnp.zeros(sp.ncontrol, s.dtype), jnp.zeros(sp.nforce, s.dtype)
        )
        g = self.teacher.to_local_next(s, target)
        d = wrapped_difference(g, xs, tuple(sp.angle_state))
        tau = jnp.reshape(tau, (1,)).astype(s.dtype)
        parts = [self.teacher.features(xs), d, tau]
        if self.clock:
            w = tau * jnp.asarray([2 * np.pi / p for p in self.clock], s.dtype)
            parts += [jnp.sin(w), jnp.cos(w)]
        return jnp.concatenate(parts)

    def __call__(self, s, target, tau):
        mid, half = _bounds(self.teacher)
        y = self.net(self.in_norm(self.inputs(s, target, tau)))
        return squash(y, mid - half, mid + half)

    def check_task(self, task: Task, *, family: bool = False) -> None:
        """Refuse (``ConfigError``) a task of another model or without a goal state; with
        ``family``, also a task of another family (what seeding a planner needs)."""
        model = self.teacher.spec.name
        if family and (task.model, task.name) != (model, self.task):
            raise ConfigError(
                f"the policy is for {model} {self.task}, the task is {task.model} {task.name}"
            )
        if task.model != model:
            raise ConfigError(f"the policy is for {model!r}, the task for {task.model!r}")
        if task.target is None:
            raise ConfigError(f"task {task.name!r} has no goal state for the policy")

    def compile(self) -> CompiledPolicy:
        """This policy's host stepping handle (``CompiledPolicy``): make one, play many."""
        return CompiledPolicy(self)


class CompiledPolicy:
    """A policy's one evaluation on the host: ``act(s, target, tau)`` -> controls (U,) float64.

    It runs the host kernel translated from ``Policy.__call__`` itself (``kernel.StepKernel``,
    the state, goal state and time to go in its three input slots: measured 2.8-5.8 µs a call
    back to back for 2×128 policies, against 350-390 µs for the jitted call; more between
    teacher steps, which evict its weights and the whole Python call path from the caches:
    medians of 8-12 µs over a play for the pendulum, truck and lander through ``actor``, the
    play's path, and ~3 µs more through ``act``), or, where the
    kernel is off (``NEUROANIMATOR_KERNEL=xla``, no numba) or cannot translate the policy, the
    jitted call (``backend`` says which). Made once (the kernel's first compile of a policy
    structure takes seconds; numba's cache keeps it between processes) and held by the caller.
    """

    def __init__(self, policy: Policy):
        from ..emulator import kernel

        self.policy = policy
        self._kernel = None
        if kernel.enabled():
            sp = policy.teacher.spec
            try:
                self._kernel = kernel.StepKernel(
                    lambda s, g, t: policy(s, g, t[0]), sp.nstate, sp.nstate, 1, nout=sp.ncontrol
                )
            except kernel.Unsupported as e:
                warnings.warn(f"{e}; the policy runs on XLA", stacklevel=2)
        self.backend = "xla" if self._kernel is None else "kernel"

    def act(self, s, target, tau: float) -> np.ndarray:
        """Controls (U,) for state ``s`` (S,), goal state ``target`` (S,), ``tau`` seconds to
        go. Where an input is not finite the kernel refuses it and the jitted call answers
        (with non-finite controls)."""
        if self._kernel is not None:
            u = self._kernel.step(
                np.asarray(s, np.float32),
                np.asarray(target, np.float32),
                np.array([tau], np.float32),  # np.full is 5x slower: ~1 us of a ~5 us call
            )
            if u is not None:
                return u
        return self._xla(s, jnp.asarray(target, jnp.float32), tau)

    def _xla(self, s, target, tau: float) -> np.ndarray:
        f32 = jnp.float32
        u = _act(self.policy, jnp.asarray(s, f32), target, jnp.asarray(tau, f32))
        return np.asarray(u, np.float64)

    def actor(self, target) -> Callable[[np.ndarray, float], np.ndarray]:
        """``act`` toward one goal: ``(s, tau) -> controls (U,)`` float64, the goal state
        converted once. On the kernel a call copies the state and the time to go into
        float32 buffers of the actor's own (``kernel.Buffered``) and runs the compiled
        evaluation with no other work: played between the teacher's steps, which evict the
        caches, that is ~3 µs less a call than ``act``. One actor per thread; a state of the
        wrong shape is refused (``ValueError``); a non-finite one is answered by the jitted
        call, as by ``act``."""
        sp = self.policy.teacher.spec
        goal = jnp.asarray(target, jnp.float32)
        if goal.shape != (sp.nstate,):
            raise ValueError(f"goal state of shape {goal.shape}, not ({sp.nstate},)")
        if self._kernel is None:
            return lambda s, tau: self._xla(s, goal, tau)
        buf = self._kernel.buffered()
        buf.u[:] = np.asarray(goal)
        s_in, tau_in, run, n = buf.s, buf.f, buf.run, sp.nstate

        def act(s, tau: float) -> np.ndarray:
            if len(s) != n:  # (a check np.shape's dispatch makes ~0.5 µs dearer between steps)
                raise ValueError(f"state of shape {np.shape(s)}, not ({n},)")
            s_in[:] = s  # any other shape: numpy's ValueError
            tau_in[0] = tau
            u = run()
            return u if u is not None else self._xla(s, goal, tau)

        return act


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Settings of ``train_policy``.

    Attributes:
        hidden, activation: the policy network (an MLP, as the emulator's); ``hidden``
            None for the family's widths (``GoalFamily.policy_hidden``).
        batch: goals (each with its start) per optimizer step.
        iterations: most optimizer steps through the emulator (0: none, the start fitted to
            plans is the policy); None for ``ITERATIONS``, or 0 where the policy starts from
            plans (trained on through the emulator from them, the dolphin's reached 1 of its
            8 check points instead of 5); ``seconds``: most wall-clock seconds (None: no
            limit). Training also stops by itself when the validation objective has not
            improved for ``patience`` checks (one every ``check_every`` steps); the best
            checked policy is kept.
        learning_rate: Adam's, decayed by cosine to a tenth over ``iterations``.
        clip: global gradient-norm clip (long rollouts have occasional large gradients).
        goals: size of the pool of random goals drawn from the family's range.
        start_noise: standard deviation of the perturbation of the starts, as a fraction of
            each state component's typical spread (robustness to where the teacher really is).
        hold: seconds before the final time over which the objective is averaged (as if
            the task ended at each of those super steps): reach the goal and stay there.
        clock: periods (s) of a clock given to the network as the sine and cosine of the
            time to go over each; () for none; None for the family's (``GoalFamily.clock``).
            A gait (the dolphin's strokes) needs a rhythm that a network of the state alone
            has to invent; with a clock it has one.
        plans: random goals of the family first planned open loop on the emulator (from its
            gait where it has one, kept near it), whose plans the network is fitted to play
            before training through the emulator; 0 for none; None for the family's
            (``GoalFamily.plans``). ``plan_iterations``: the plans' Adam steps.
            ``plan_rounds``: rounds of correction after the fit (DAgger's): the fitted
            policy is played on the emulator toward new goals, the ``plans // 2`` it plays
            worst are re-planned from a state of each play (10-60 % of its way), and it is
            fitted again to all the plans so far, so that it learns to recover where its own
            plays drift.
        imitate: optimizer steps fitting the network to its start before training through the
            emulator: to the plans (minibatches of ``FIT_BATCH`` pairs) where there are any,
            else to the family's ``gait`` (0: none); None for ``PLAN_FIT_STEPS`` with plans
            and ``GAIT_FIT_STEPS`` with a gait. After a fit the learning rate warms up over
            ``WARMUP`` steps.
        step_noise: the one-step error added to every super step of the training rollouts,
            in deviations of the emulator's error model (``Emulator.noisy_step``; an emulator
            without one is refused), so that the policy learns to correct the teacher's
            departures from the emulator, not only the start's; the validation rollouts are
            nominal. 0 for none; None for the family's (``GoalFamily.step_noise``; 0, with a
            warning, for an emulator without an error model).
        seed: seed of the goals, the starts' noise, the steps' noise and the initial weights.
    """

    hidden: tuple[int, ...] | None = None
    activation: str = "tanh"
    batch: int = 128
    iterations: int | None = None
    seconds: float | None = None
    learning_rate: float = 1e-3
    clip: float = 1.0
    goals: int = 2048
    start_noise: float = 0.02
    check_every: int = 100
    patience: int = 8
    hold: float = 0.5
    clock: tuple[float, ...] | None = None
    plans: int | None = None
    plan_iterations: int = 300
    plan_rounds: int = 5
    imitate: int | None = None
    step_noise: float | None = None
    seed: int = 0

    def validate(self) -> None:
        if self.batch < 1 or self.goals < 1 or self.check_every < 1:
            raise ConfigError("batch, goals and check_every must be at least 1")
        if self.iterations is not None and self.iterations < 0:
            raise ConfigError("iterations must be 0 or more")
        if self.learning_rate <= 0 or self.clip <= 0 or self.start_noise < 0 or self.hold < 0:
            raise ConfigError("learning_rate and clip must be positive, start_noise and hold >= 0")
        if self.seconds is not None and not self.seconds > 0:
            raise ConfigError("seconds must be positive")
        if any(h < 1 for h in self.hidden or ()) or self.patience < 1:
            raise ConfigError("hidden widths and patience must be positive")
        if not _valid_clock(self.clock or ()):
            raise ConfigError("clock periods must be positive seconds")
        if (self.plans or 0) < 0 or (self.imitate or 0) < 0 or self.plan_rounds < 0:
            raise ConfigError("plans, plan_rounds and imitate must be 0 or more")
        if self.plan_iterations < 1:
            raise ConfigError("plan_iterations must be at least 1")
        if self.step_noise is not None and not self.step_noise >= 0:
            raise ConfigError("step_noise must be 0 or more")


@dataclasses.dataclass(frozen=True)
class PolicyTrainResult:
    """Outcome of ``train_policy``: the policy (the best validated), its validation objective
    on the emulator per check, wall-clock seconds, iterations and why it stopped."""

    policy: Policy
    history: tuple[dict, ...]
    seconds: float
    iterations: int
    stopped_because: str


@dataclasses.dataclass(frozen=True)
class PolicyRun:
    """The policy played on the teacher for one task: the verdict and wall-clock seconds (no
    optimization: one policy evaluation and one teacher super step per step); ``act_us``: the
    mean µs of one policy evaluation in the play, on ``backend`` ("kernel" or "xla")."""

    verdict: Verdict
    wall_s: float
    act_us: float = float("nan")
    backend: str = ""


def _family(model: str, task_name: str | None) -> tuple[Task, GoalFamily]:
    task = get_task(model, task_name)
    family = _goal_families(model).get(task.name)
    if family is None or family.sample is None or family.objective is None:
        raise ConfigError(f"task {task.name!r} of {model!r} has no goal family to train on")
    return task, family


@dataclasses.dataclass(frozen=True)
class _Goals:
    """A pool of goals of one family: values (N, count), final states (N, S), horizons (N,),
    starts (N, S) (a family's goal may set where its task starts: the lander's does)."""

    values: np.ndarray
    targets: np.ndarray
    horizons: np.ndarray
    start: np.ndarray

    def take(self, idx) -> _Goals:
        """The goals at indices ``idx`` of the pool, in that order."""
        return _Goals(*(np.asarray(getattr(self, f.name))[idx] for f in dataclasses.fields(self)))


def _valid_clock(periods) -> bool:
    """Whether every clock period is a finite, positive number of seconds."""
    return all(np.isfinite(p) and p > 0 for p in periods)


#: optimizer steps through the emulator by default (``PolicyConfig.iterations``)
ITERATIONS = 3000
#: optimizer steps over which the learning rate of a policy fitted to a gait first rises
WARMUP = 200
#: the fit to a start: optimizer steps to a gait, and to plans (``PolicyConfig.imitate``);
#: pairs per step of the fit to plans; the plans' weight on staying near the gait (mean
#: squared control difference); the noise on the plans' states as the network is fitted to
#: them, as a fraction of each state component's spread over the pairs (so that it learns
#: to return to them: on the dolphin's 8 check points, 7 reached with it, 5 without, in
#: throwaway runs without correction rounds)
GAIT_FIT_STEPS, PLAN_FIT_STEPS, FIT_BATCH = 500, 4000, 2048
#: each correction round's fit (``PolicyConfig.plan_rounds``): half the first fit's steps,
#: from this learning rate
REPLAN_LEARNING_RATE = 1e-3
#: each correction round plays this many times as many goals as it re-plans, and re-plans
#: those it plays worst
REPLAN_CANDIDATES = 4
PLAN_GAIT_WEIGHT, PLAN_STATE_NOISE = 0.1, 0.02

#: training goals come from their own seed stream, (this, seed): never the goals that
#: ``random_goals(model, name, n, seed)`` draws for benchmarks with any integer seed
GOAL_STREAM = 0x706F6C


def _goal_pool(model: str, task: Task, family: GoalFamily, n: int, seed: int) -> _Goals:
    """``n`` random goals of the family; a goal the family plays as its mirror image
    (``GoalFamily.mirror``) enters as that image, which is what the policy will be asked."""
    rng = np.random.default_rng((GOAL_STREAM, seed))
    values, targets, horizons, starts = [], [], [], []
    for _ in range(n):
        v = family.sample(rng)
        t = dataclasses.replace(family.build(v, None), goal=tuple(v))
        if (image := mirrored_task(t)) is not None:
            t = image[0]
            v = list(t.goal)
        if t.target is None:
            raise ConfigError(f"{model} {task.name}: goals need a target")
        values.append(v)
        targets.append(t.target)
        horizons.append(t.horizon)
        starts.append(t.start)
    return _Goals(
        np.asarray(values, np.float32),
        np.asarray(targets, np.float32),
        np.asarray(horizons, np.int32),
        np.asarray(starts, np.float32),
    )


def _held_objective(family: GoalFamily, steps: int, hold: int):
    """objective(goal values, states (steps+1, S), controls (steps, U), horizon) -> the
    family's objective of a rollout cut at its own horizon (states after it held at the
    final one, controls after it zero), averaged over the last ``hold`` + 1 cut-off times
    before the horizon: reach the goal and stay there, not pass through it at one instant
    (which the teacher, slightly different from the emulator, would miss)."""

    def cut(values, states, u, h):
        k = jnp.minimum(jnp.arange(steps + 1), h)
        u = jnp.where((jnp.arange(steps) < h)[:, None], u, 0.0)
        return family.objective(values, steps)(states[k], u)

    def held(values, states, u, horizon):
        ends = jnp.maximum(horizon - jnp.arange(hold + 1), 1)
        return jnp.mean(jax.vmap(cut, in_axes=(None, None, None, 0))(values, states, u, ends))

    return held


def _policy_loss(emulator: Emulator, family: GoalFamily, steps: int, hold: int, noise: float):
    """loss(policy, s0 (B, S), goal values (B, count), targets (B, S), horizons (B,), key) ->
    the mean ``_held_objective`` of the closed-loop emulated rollouts; with a ``key`` and
    ``noise`` > 0, each super step's one-step error drawn from the emulator's error model
    times ``noise`` (``rollout_feedback``'s ``eps``), else the nominal rollouts."""
    dt = emulator.spec.dt_super
    held = _held_objective(family, steps, hold)
    S = emulator.spec.nstate

    def one(policy, s0, values, target, horizon, key):
        ctrl = lambda s, t: policy(s, target, (horizon - t) * dt)  # noqa: E731
        eps = None if key is None else noise * jax.random.normal(key, (steps, S), s0.dtype)
        states, u = rollout_feedback(emulator, s0, ctrl, steps, eps=eps)
        return held(values, states, u, horizon)

    def loss(policy, s0, values, targets, horizons, key=None):
        keys = None if key is None or not noise else jax.random.split(key, s0.shape[0])
        per = jax.vmap(one, in_axes=(None, 0, 0, 0, 0, None if keys is None else 0))(
            policy, s0, values, targets, horizons, keys
        )
        return jnp.mean(per)

    return loss


def train_policy(
    emulator: Emulator,
    task: str | None = None,
    config: PolicyConfig | None = None,
    *,
    progress_fn: ProgressFn | None = None,
    command: str | None = None,
) -> PolicyTrainResult:
    """Train a goal-conditioned policy for the goal family of ``task`` (the model's default
    task when None) by backpropagation through closed-loop rollouts of ``emulator``.

    Args:
        config: settings (default ``PolicyConfig()``).
        progress_fn: ``progress_fn(iterations done, total, info)``.
        command: the command line that trains it, recorded in the metadata.
    """
    config = config or PolicyConfig()
    config.validate()
    teacher = emulator.teacher
    base, family = _family(teacher.spec.name, task)
    t_start = time.perf_counter()
    pool = _goal_pool(teacher.spec.name, base, family, config.goals, config.seed)
    val = _goal_pool(teacher.spec.name, base, family, 64, config.seed + 1)
    steps = int(max(pool.horizons.max(), val.horizons.max()))
    rng = np.random.default_rng(config.seed)
    key = jax.random.key(config.seed)
    spread = _state_spread(teacher, rng)

    hidden = family.policy_hidden if config.hidden is None else tuple(config.hidden)

    def network(n_in: int) -> MLP:
        return MLP(n_in, teacher.spec.ncontrol, hidden, config.activation, skip=False, key=key)

    clock = tuple(float(p) for p in (family.clock if config.clock is None else config.clock))
    unit = Normalizer(jnp.zeros(1), jnp.ones(1))
    draft = Policy(network(1), unit, teacher, base.name, clock=clock)
    emu = fold(emulator)
    hold = round(config.hold / emulator.spec.dt_super)
    n_plans = family.plans if config.plans is None else config.plans
    fit_steps = config.imitate
    if fit_steps is None:
        fit_steps = PLAN_FIT_STEPS if n_plans else GAIT_FIT_STEPS
    fitted = bool(fit_steps) and (bool(n_plans) or family.gait is not None)
    iterations = config.iterations
    if iterations is None:
        iterations = 0 if n_plans else ITERATIONS
    if not iterations and not (n_plans and fit_steps):
        raise ConfigError("a policy trained for 0 iterations needs plans to be fitted to")
    if n_plans:  # the inputs' statistics from the plans: the states the policy is to meet
        if progress_fn is not None:
            progress_fn(0, iterations, f"planning {n_plans} goals on the emulator")
        pairs = _plan_pairs(emu, family, pool, n_plans, steps, hold, config.plan_iterations)
        norm, seen = Normalizer.fit(np.asarray(jax.vmap(draft.inputs)(*pairs[:3]))), None
    else:
        norm, seen = _input_normalizer(draft, pool, steps, emulator.spec.dt_super, spread, rng)
    policy = Policy(network(int(norm.mean.shape[0])), norm, teacher, base.name, clock=clock)
    if n_plans:
        if progress_fn is not None:
            progress_fn(0, iterations, f"fitting the policy to {n_plans} plans")
        sched = optax.cosine_decay_schedule(2e-3, max(fit_steps, 1), alpha=0.05)
        policy = _fit(
            policy, *pairs, fit_steps, sched, batch=FIT_BATCH, noise=PLAN_STATE_NOISE, rng=rng
        )
        m = max(1, n_plans // 2)
        for r in range(config.plan_rounds if fit_steps else 0):
            if progress_fn is not None:
                progress_fn(0, iterations, f"correction round {r + 1} of {config.plan_rounds}")
            first = (n_plans + r * REPLAN_CANDIDATES * m) % len(pool.values)
            new = _replan_pairs(
                emu, family, policy, pool, first, m, steps, hold, config.plan_iterations, rng
            )
            pairs = tuple(jnp.concatenate([a, b]) for a, b in zip(pairs, new, strict=True))
            again = max(1, fit_steps // 2)
            sched = optax.cosine_decay_schedule(REPLAN_LEARNING_RATE, again, 0.05)
            policy = _fit(
                policy,
                *pairs,
                again,
                sched,
                batch=FIT_BATCH,
                noise=PLAN_STATE_NOISE,
                rng=rng,
            )
    elif fitted:
        policy = _imitate(policy, family.gait, seen, fit_steps)

    step_noise = family.step_noise if config.step_noise is None else config.step_noise
    if step_noise and emulator.uncertainty is None:
        if config.step_noise is not None:
            raise ConfigError(
                f"step_noise {step_noise:g} needs the emulator's error model: fit one with "
                "`neuroanimator uncertainty EMULATOR --data FILE`, or give step_noise 0"
            )
        warnings.warn(
            f"this emulator has no error model, so the {base.name} policy trains through "
            f"nominal rollouts, not with its family's step noise ({step_noise:g}); fit one "
            "with `neuroanimator uncertainty EMULATOR --data FILE`",
            stacklevel=2,
        )
        step_noise = 0.0
    loss = _policy_loss(emu, family, steps, hold, step_noise)
    noise_key = jax.random.fold_in(key, 1)  # the steps' noise: not the initial weights' key
    lr = config.learning_rate
    if fitted:  # a warm-up, so that the first steps do not throw the fitted gait away
        warm = max(1, min(WARMUP, iterations // 2))
        sched = optax.warmup_cosine_decay_schedule(
            0.0, lr, warm, max(iterations, warm + 1), 0.1 * lr
        )
    else:
        sched = optax.cosine_decay_schedule(lr, max(iterations, 1), alpha=0.1)
    opt = optax.chain(optax.clip_by_global_norm(config.clip), optax.adam(sched))
    params, static = eqx.partition(policy, eqx.is_inexact_array)
    opt_state = opt.init(params)

    @jax.jit
    def update(params, opt_state, s0, values, targets, horizons, it):
        key = jax.random.fold_in(noise_key, it)  # iteration it's step noise, drawn in the call

        def f(p):
            return loss(eqx.combine(p, static), s0, values, targets, horizons, key)

        v, g = jax.value_and_grad(f)(params)
        upd, opt_state = opt.update(g, opt_state, params)
        return optax.apply_updates(params, upd), opt_state, v

    @jax.jit
    def validate(params):
        s0 = jnp.asarray(val.start)
        return loss(eqx.combine(params, static), s0, val.values, val.targets, val.horizons)

    history: list[dict] = []
    best, best_params, since, stopped = np.inf, params, 0, "iterations"
    it, v = 0, jnp.nan

    def check() -> bool:
        """Validate ``params``; keep the best; True when training should stop."""
        nonlocal best, best_params, since, stopped
        vl = float(validate(params))
        history.append(
            {
                "iteration": it,
                "train_objective": float(v) if it else None,  # None: the fitted start
                "validation_objective": vl,
                "seconds": time.perf_counter() - t_start,
            }
        )
        if not np.isfinite(vl):
            stopped = "non-finite objective"
            return True
        if vl < best:
            best, best_params, since = vl, params, 0
        else:
            since += 1
        if since >= config.patience:
            stopped = "validation objective stopped improving"
            return True
        return False

    if fitted or not iterations:  # the fitted start competes: training on may not beat it
        check()
        if not iterations:
            stopped = "fitted to plans, no iterations through the emulator"
    while it < iterations:
        idx = rng.integers(0, len(pool.values), config.batch)
        jitter = rng.standard_normal((config.batch, pool.start.shape[1])).astype(np.float32)
        s0 = pool.start[idx] + config.start_noise * spread * jitter
        params, opt_state, v = update(
            params,
            opt_state,
            s0,
            pool.values[idx],
            pool.targets[idx],
            pool.horizons[idx],
            it,
        )
        it += 1
        out_of_time = config.seconds is not None and time.perf_counter() - t_start > config.seconds
        if (it % config.check_every == 0 or it == iterations or out_of_time) and check():
            break
        if progress_fn is not None:
            last = history[-1]["validation_objective"] if history else None
            progress_fn(it, iterations, "" if last is None else f"objective {last:.4g}")
        if out_of_time:
            stopped = "time budget"
            break
    seconds = time.perf_counter() - t_start
    if not np.isfinite(best):
        raise ConfigError(f"policy training for {base.name} diverged (non-finite objective)")
    metadata = {
        "model": teacher.spec.name,
        "task": base.name,
        "config": {
            **dataclasses.asdict(config),
            "hidden": list(hidden),
            "clock": list(clock),
            "plans": int(n_plans),
            "imitate": int(fit_steps),
            "iterations": int(iterations),
            "step_noise": float(step_noise),
        },
        "steps": steps,
        "iterations": it,
        "seconds": seconds,
        "stopped_because": stopped,
        "best_validation_objective": best,
        "history": history,
        "goal_seed": [GOAL_STREAM, config.seed],
        "validation_goal_seed": [GOAL_STREAM, config.seed + 1],
        "emulator": emulator.metadata.get("command") or emulator.spec.name,
        **({"command": command} if command else {}),
    }
    trained = eqx.combine(best_params, static)
    trained = dataclasses.replace(trained, metadata_json=json.dumps(metadata))
    return PolicyTrainResult(trained, tuple(history), seconds, it, stopped)


def _state_spread(teacher: AbstractTeacher, rng: np.random.Generator) -> np.ndarray:
    """Each state component's spread over typical-use starts (1 where it does not vary)."""
    s = teacher.sample_states(rng, 512)
    sd = np.std(s, axis=0)
    return np.where(sd > 1e-6, sd, 1.0).astype(np.float32)


def _input_normalizer(draft: Policy, pool: _Goals, steps: int, dt: float, spread, rng):
    """Input statistics over states the policy will meet: the teacher simulated from around
    the pool's starts under typical-use controls, at random times, paired with random goals
    of the pool and random times to go."""
    teacher = draft.teacher
    n = min(256, len(pool.values))
    s0 = pool.start[:n] + 0.02 * spread * rng.standard_normal((n, pool.start.shape[1]))
    u = teacher.sample_controls(rng, n, steps)
    traj = teacher.simulate(s0, u)  # (n, T+1, S)
    pick = rng.integers(0, steps + 1, n)
    s = jnp.asarray(traj[np.arange(n), pick], jnp.float32)
    tau = jnp.asarray(rng.uniform(0, steps * dt, n), jnp.float32)
    g = jnp.asarray(pool.targets[:n])
    x = jax.vmap(draft.inputs)(s, g, tau)
    return Normalizer.fit(np.asarray(x)), (s, g, tau)


def _imitate(policy: Policy, gait, seen, iterations: int) -> Policy:
    """``policy`` fitted (Adam, ``iterations`` steps) to play ``gait(tau)`` -> controls at
    the states, goals and times to go it will meet (``seen``): a start that already moves,
    from which the gradient through the rollouts steers (a network that starts still has no
    gradient toward a gait whose thrust grows with the square of its amplitude)."""
    s, g, tau = seen
    reps = 8  # each state at several times to go, so the whole rhythm is seen
    s, g = jnp.tile(s, (reps, 1)), jnp.tile(g, (reps, 1))
    tau = jnp.concatenate([tau, *[jnp.roll(tau, k) + 0.37 * k for k in range(1, reps)]])
    return _fit(policy, s, g, tau, jax.vmap(gait)(tau), iterations, 3e-3)


def _fit(
    policy: Policy,
    s,
    g,
    tau,
    want,
    iterations: int,
    learning_rate,
    *,
    batch=None,
    noise: float = 0.0,
    rng=None,
) -> Policy:
    """``policy`` fitted by Adam (``learning_rate``: a number or a schedule) to give the
    controls ``want`` (N, U) at the states ``s`` (N, S), goal states ``g`` and times to go
    ``tau`` (N,), mean squared error: on all N pairs each step, or on ``batch`` drawn with
    ``rng``; with ``noise``, the states moved by Gaussian noise of that fraction of each
    component's spread over ``s`` (drawn anew each step). One compiled step (``_fit_step``)
    serves every fit of the same batch size."""
    params = eqx.filter(policy, eqx.is_inexact_array)
    state = _ADAM.init(params)
    spread = jnp.float32(noise) * (jnp.std(s, axis=0) + 1e-6)
    whole = batch is None or batch >= len(s)
    key = jax.random.key(0 if rng is None else int(rng.integers(2**31)))
    if callable(learning_rate):
        rates = np.asarray(jax.vmap(learning_rate)(jnp.arange(max(iterations, 1))), np.float32)
    else:
        rates = np.full(max(iterations, 1), learning_rate, np.float32)
    pairs = (s, g, tau, want)
    for i in range(iterations):
        # one compiled gather: four eager ``a[idx]`` cost ~1 ms each here, against ~13 ms
        # for the whole step at 2,048 pairs
        x, y, t, w = pairs if whole else _minibatch(pairs, rng.integers(0, len(s), batch))
        policy, state, key = _fit_step(policy, state, x, y, t, w, spread, key, rates[i])
    return policy


@jax.jit
def _minibatch(pairs, idx):
    """The rows ``idx`` of each of ``pairs``' arrays."""
    return tuple(a[idx] for a in pairs)


#: the fits' optimizer: Adam's direction, scaled by each step's learning rate (``_fit_step``)
_ADAM = optax.scale_by_adam()


@eqx.filter_jit
def _fit_step(policy: Policy, state, x, y, t, want, spread, key, rate):
    """One Adam step of ``_fit``: the mean squared control error at the states ``x`` (moved
    by noise of ``spread``, drawn with a key split from ``key``), goal states ``y`` and times
    to go ``t``. Returns the policy, the optimizer's state and the key to pass next."""
    key, sub = jax.random.split(key)
    x = x + spread * jax.random.normal(sub, x.shape, x.dtype)

    def f(p):
        return jnp.mean((jax.vmap(p)(x, y, t) - want) ** 2)

    grad = eqx.filter_grad(f)(policy)
    direction, state = _ADAM.update(grad, state)
    return eqx.apply_updates(policy, jax.tree.map(lambda d: -rate * d, direction)), state, key


def _replan_pairs(
    emulator: Emulator,
    family: GoalFamily,
    policy: Policy,
    pool: _Goals,
    first: int,
    m: int,
    steps: int,
    hold: int,
    iterations: int,
    rng: np.random.Generator,
):
    """One correction round's pairs: ``policy`` played closed loop on ``emulator`` toward
    ``REPLAN_CANDIDATES`` × ``m`` of the pool's goals from ``first`` on (wrapping round, at
    most the whole pool), and the ``m`` it plays worst (``_held_objective``) planned again
    (``_plan_pairs``, ``iterations`` optimizer steps), each from the state its play reached
    at a random 10-60 % of its horizon, over the time left."""
    idx = (first + np.arange(min(REPLAN_CANDIDATES * m, len(pool.values)))) % len(pool.values)
    traj, worse = _play(
        emulator,
        family,
        policy,
        steps,
        hold,
        jnp.asarray(pool.start[idx]),
        jnp.asarray(pool.values[idx]),
        jnp.asarray(pool.targets[idx]),
        jnp.asarray(pool.horizons[idx]),
    )
    pick = np.argsort(-np.asarray(worse), kind="stable")[:m]
    idx, traj, m = idx[pick], np.asarray(traj)[pick], len(pick)
    hz = pool.horizons[idx]
    t = np.maximum((rng.uniform(0.1, 0.6, m) * hz).astype(int), 1)
    starts = traj[np.arange(m), t].astype(np.float32)
    rest = _Goals(pool.values[idx], pool.targets[idx], (hz - t).astype(np.int32), starts)
    return _plan_pairs(emulator, family, rest, m, steps, hold, iterations)


@eqx.filter_jit
def _play(emulator: Emulator, family: GoalFamily, policy: Policy, steps: int, hold: int, *goals):
    """``policy`` played closed loop on ``emulator`` from the starts toward the goals
    ``(starts (B, S), values (B, count), targets (B, S), horizons (B,))``: the states
    (B, steps + 1, S) and each play's ``_held_objective``."""
    dt = emulator.spec.dt_super
    held = _held_objective(family, steps, hold)

    def play(s, v, g, h):
        ctrl = lambda x, t: policy(x, g, (h - t) * dt)  # noqa: E731
        states, u = rollout_feedback(emulator, s, ctrl, steps)
        return states, held(v, states, u, h)

    return jax.vmap(play)(*goals)


def _plan_pairs(
    emulator: Emulator,
    family: GoalFamily,
    pool: _Goals,
    n: int,
    steps: int,
    hold: int,
    iterations: int,
):
    """Open-loop plans on ``emulator`` (folded) for the first ``n`` goals of ``pool``, in
    ``PLAN_GROUPS`` groups by horizon, each rolled out only as far as its longest horizon
    (rounded up to ``PLAN_STEP_ROUND`` super steps, at most ``steps``) and planned in one
    compiled Adam step (``_plan_step``: the planner's learning rate; each goal's
    ``_held_objective`` over its own horizon, the family's objective for the group's length),
    started from the family's gait where it has one and kept near it (weight
    ``PLAN_GAIT_WEIGHT``), else from the middle of the control bounds. Returns the pairs a
    policy is fitted to, goal after goal (the goals sorted by horizon, stably): the states
    each plan passes through on the emulator before its horizon (M, S), the goal states
    (M, S), the times to go (M,) and the plans' controls there (M, U)."""
    n = min(int(n), len(pool.values))
    order = np.argsort(pool.horizons[:n], kind="stable")
    parts = []
    for idx in np.array_split(order, min(PLAN_GROUPS, n)):
        longest = int(pool.horizons[idx].max())
        t = min(steps, -(-longest // PLAN_STEP_ROUND) * PLAN_STEP_ROUND)
        parts.append(_plan_group(emulator, family, pool.take(idx), t, hold, iterations))
    return tuple(jnp.concatenate(a) for a in zip(*parts, strict=True))


#: ``_plan_pairs`` plans its goals in this many groups by horizon, each group's rollouts as
#: long as its longest horizon rounded up to a multiple of PLAN_STEP_ROUND super steps (the
#: multiple, so that rounds of plans meet the same shapes and reuse their compilations)
PLAN_GROUPS, PLAN_STEP_ROUND = 2, 16


def _plan_group(
    emulator: Emulator, family: GoalFamily, pool: _Goals, steps: int, hold: int, iterations: int
):
    """``_plan_pairs`` for all of ``pool``'s goals at once, over rollouts of ``steps``: the
    pairs goal after goal."""
    dt = emulator.spec.dt_super
    sp = emulator.teacher.spec
    mid, half = _bounds(emulator.teacher)
    n = len(pool.values)
    values, hz = jnp.asarray(pool.values), jnp.asarray(pool.horizons)
    s0, targets = jnp.asarray(pool.start), jnp.asarray(pool.targets)
    tau = ((hz[:, None] - jnp.arange(steps)[None, :]) * dt).astype(jnp.float32)  # (n, T)
    if family.gait is not None:
        guide, weight = jax.vmap(jax.vmap(family.gait))(tau), PLAN_GAIT_WEIGHT
    else:
        guide, weight = jnp.broadcast_to(mid, (n, steps, sp.ncontrol)), 0.0
    live = jnp.arange(steps)[None, :] < hz[:, None]  # (n, T): before each horizon
    bounds = (jnp.asarray(mid - half), jnp.asarray(mid + half))
    goals = (s0, values, hz, guide, live)
    p = unsquash(guide, *bounds, margin=0.05)
    state = _PLAN_ADAM.init(p)
    for _ in range(iterations):
        p, state = _plan_step(emulator, family, steps, hold, p, state, bounds, weight, goals)
    u = squash(p, *bounds)
    f = jnp.zeros((steps, sp.nforce), jnp.float32)
    states = jax.vmap(lambda a, b: rollout_jax(emulator, a, b, f))(s0, u)[:, :-1]
    pick = np.asarray(live)
    goal = jnp.broadcast_to(targets[:, None, :], states.shape)
    return tuple(jnp.asarray(np.asarray(a)[pick]) for a in (states, goal, tau, u))


#: the open-loop plans' optimizer (``_plan_pairs``), at the planner's learning rate
_PLAN_ADAM = optax.adam(SynthConfig().learning_rate)


@eqx.filter_jit
def _plan_step(emulator, family, steps, hold, p, state, bounds, weight, goals):
    """One Adam step of every plan of ``_plan_pairs`` at once: the sum over the goals
    ``(starts, values, horizons, guide controls, live mask)`` of each plan's
    ``_held_objective``, plus ``weight`` × its mean squared distance from the guide before
    its horizon."""
    sp = emulator.teacher.spec
    f = jnp.zeros((steps, sp.nforce), jnp.float32)
    held = _held_objective(family, steps, hold)

    def one(q, s, v, h, g, m):
        u = squash(q, *bounds)
        near = jnp.sum(jnp.where(m[:, None], (u - g) ** 2, 0.0)) / (h * sp.ncontrol)
        return held(v, rollout_jax(emulator, s, u, f), u, h) + weight * near

    grad = jax.grad(lambda q: jnp.sum(jax.vmap(one)(q, *goals)))(p)
    upd, state = _PLAN_ADAM.update(grad, state, p)
    return optax.apply_updates(p, upd), state


@eqx.filter_jit
def _act(policy: Policy, s, target, tau):
    """One policy evaluation, compiled once per policy structure (the weights are traced).
    ``tau`` must be an array: filter_jit takes a Python float as static, and compiles anew for
    each value (a 60-step play compiled 60 times: 14 s instead of 0.1 s, measured)."""
    return policy(s, target, tau)


def emulated_plan(policy: Policy, emulator: Emulator, task: Task, s, t: int) -> np.ndarray:
    """The policy's plan for super steps ``t``.. of ``task`` from state ``s`` (S,) at step
    ``t``: the controls (horizon − t, U) of the policy played closed loop on ``emulator`` to
    the task's final time (what MPC starts a re-plan from, ``mpc(..., policy=)``)."""
    T = task.horizon
    target = jnp.asarray(task.target, jnp.float32)
    u = _plan(policy, emulator, jnp.asarray(s, jnp.float32), target, jnp.asarray(t), T)
    return np.asarray(u, np.float64)[: T - t]


@eqx.filter_jit
def _plan(policy: Policy, emulator: Emulator, s, target, t, steps: int):
    """``steps`` controls of ``policy`` closed loop on ``emulator`` from ``s`` at step ``t`` of
    a ``steps``-step task (past its final time the time to go is negative; callers cut
    there): one compilation per horizon, ``t`` traced."""
    dt = emulator.spec.dt_super
    ctrl = lambda x, k: policy(x, target, (steps - t - k) * dt)  # noqa: E731
    return rollout_feedback(emulator, s, ctrl, steps)[1]


def run_policy(policy: Policy | CompiledPolicy, task: Task, *, progress_fn=None) -> PolicyRun:
    """Play ``policy`` on the teacher for ``task`` (a task of the policy's family, e.g.
    ``goal_task(model, name, goal)``): one policy evaluation and one teacher super step at a
    time, from the task's start, for its horizon; judged by the task's success test. A goal
    that its family plays as the mirror image (``mirrored_task``; what the policy was trained
    on) is played so: the policy sees the mirrored state and goal, and its controls are
    mirrored back. Give the policy's ``CompiledPolicy`` (``policy.compile()``) to play
    several tasks with one; a ``Policy`` is compiled for this play."""
    compiled = policy if isinstance(policy, CompiledPolicy) else CompiledPolicy(policy)
    policy = compiled.policy
    teacher = policy.teacher
    policy.check_task(task)
    t0 = time.perf_counter()
    image = mirrored_task(task)
    target = np.asarray((task if image is None else image[0]).target, np.float32)
    act = compiled.actor(target)
    if image is not None:  # the policy sees the mirrored state; its controls are mirrored back
        mirror, toward = image[1], act

        def act(s, tau):
            return mirror.control(toward(mirror.state(s), tau))

    dt, T = teacher.spec.dt_super, task.horizon
    s = task.start_state()
    states, controls = [s], []
    acting = 0.0
    for t in range(T):
        ta = time.perf_counter()
        u = act(s, (T - t) * dt)
        acting += time.perf_counter() - ta
        s = teacher.simulate(s[None], u[None, None])[0, -1]
        states.append(s)
        controls.append(u)
        if progress_fn is not None:
            progress_fn(t + 1, T)
    verdict = judge(teacher, task, np.asarray(states), np.asarray(controls))
    return PolicyRun(verdict, time.perf_counter() - t0, acting / T * 1e6, compiled.backend)


# ---- storage ---------------------------------------------------------------------------------
def save_policy(policy: Policy, emulator: Emulator, path: str | os.PathLike) -> Path:
    """Write ``policy`` and the ``emulator`` it was trained through to directory ``path``,
    atomically (replacing what was there)."""
    meta = {
        "format": FORMAT,
        "model": policy.teacher.spec.name,
        "task": policy.task,
        "network": {
            "n_in": int(policy.net.weights[0].shape[1]),
            "n_out": int(policy.net.weights[-1].shape[0]),
            "hidden": list(policy.net.hidden),
            "activation": policy.net.activation,
            "clock": list(policy.clock),
        },
        "normalizer": policy.in_norm.to_json(),
        "training": policy.metadata,
        "versions": library_versions(),
    }

    def fill(tmp: Path) -> None:
        save(emulator, tmp / "emulator")
        np.savez(tmp / "weights.npz", **_mlp_arrays(policy.net))
        (tmp / "policy.json").write_text(json.dumps(meta, indent=1) + "\n")

    return write_directory(path, fill)


def load_policy(path: str | os.PathLike) -> tuple[Policy, Emulator]:
    """Read a policy directory written by ``save_policy``: (policy, its emulator).

    Raises:
        EmulatorError: a missing, corrupt or inconsistent directory (one line).
    """
    p = Path(path)
    if not (p / "policy.json").is_file() and not (p / "policy.json").is_symlink():
        raise EmulatorError(f"{p}: not a policy directory (no policy.json)")
    for name in ("policy.json", "weights.npz"):
        _check_member(p, name)
    try:
        meta = json.loads((p / "policy.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise EmulatorError(f"{p}/policy.json is corrupt: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise EmulatorError(f"{p}/policy.json is not a {FORMAT} file")
    emulator = load(p / "emulator")
    try:
        if meta["model"] != emulator.spec.name:
            raise EmulatorError(
                f"{p}: a policy for {meta['model']!r} with a {emulator.spec.name!r} emulator"
            )
        netm = meta["network"]
        arrays = _read_weights(p / "weights.npz")
        net = _load_mlp(
            p, arrays, "", netm["n_in"], netm["n_out"], netm["hidden"], netm["activation"], False
        )
        norm = Normalizer.from_json(meta["normalizer"])
        task = str(meta["task"])
        clock = tuple(float(v) for v in netm.get("clock", ()))
    except EmulatorError:
        raise
    except FileNotFoundError:
        raise EmulatorError(f"{p}: missing weights.npz") from None
    except (KeyError, TypeError, ValueError, AttributeError, OSError) as e:
        raise EmulatorError(f"{p}: corrupt policy ({type(e).__name__}: {e})") from None
    if norm.mean.shape != (netm["n_in"],) or norm.std.shape != (netm["n_in"],):
        raise EmulatorError(f"{p}/policy.json: normalizer sizes do not match the network")
    # trained with the weights (``train_policy``), the input scale may change sign
    _check_finite(p, arrays, {"input": norm}, "policy.json", trained_scale=True)
    if not _valid_clock(clock):
        raise EmulatorError(f"{p}/policy.json: clock periods must be positive seconds")
    _family(emulator.spec.name, task)
    training = json.dumps(meta.get("training", {}))
    policy = Policy(net, norm, emulator.teacher, task, training, clock)
    x = policy.inputs(*(jnp.zeros(emulator.spec.nstate),) * 2, 0.0)
    if x.shape != (netm["n_in"],):
        raise EmulatorError(
            f"{p}: the policy takes {netm['n_in']} inputs, this model gives {x.shape[0]}"
        )
    return policy, emulator
