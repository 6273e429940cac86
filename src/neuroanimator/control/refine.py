"""Refinement: fine-tune the emulator on the teacher's trajectories under its own plans.

An emulator trained on typical use can be wrong exactly where a controller drives the model
(a lander's last decimetres above the pad, a dolphin starting from rest): plans that look good
on the emulator then fail on the teacher. ``refine`` closes the loop, the way model-based
control is done today (data aggregation):

1. plan on the current emulator (open loop, or MPC against the teacher) and judge the plan on
   the teacher; stop at the first success;
2. play the plan and ``rollouts − 1`` jittered copies of it on the teacher from the task's
   start (one batched ``simulate``), cut the trajectories into training windows and add them
   to everything gathered so far;
3. fine-tune the emulator (``train(..., init=emulator)``) on the gathered windows mixed with a
   fresh typical-use sample of the same length (so it does not forget the rest of its range),
   then go back to 1.

Success is always judged on the teacher; the refined emulator is an ordinary ``Emulator``
whose metadata records the refinement.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import jax
import numpy as np

from ..data.dataset import Dataset
from ..emulator.emulator import Emulator
from ..emulator.train import TrainConfig, train
from ..errors import ConfigError
from .mpc import MPCConfig, mpc
from .synthesize import SynthConfig, Verdict, synthesize, validate
from .tasks import Task


@dataclasses.dataclass(frozen=True)
class RefineConfig:
    """Settings of ``refine``.

    Attributes:
        rounds: fine-tuning rounds at most (planning happens ``rounds + 1`` times).
        rollouts: teacher trajectories gathered per round: the plan and jittered copies.
        noise: standard deviation of the control jitter, as a fraction of each control's half
            range (held for 1–4 super steps at a time).
        typical: typical-use trajectories drawn afresh each round and mixed in.
        window: super steps per training trajectory; gathered trajectories are cut into
            windows overlapping by half (a task shorter than this is one window).
        plan: settings of the open-loop planner (also the MPC's planner when ``closed_loop``).
        closed_loop: plan with MPC (``mpc``) instead of one open-loop plan.
        replan_every: MPC's super steps between re-plans (None: the task's own).
        train: fine-tuning settings (``train``'s ``init`` keeps the network and normalizers).
        seed: seed of the jitter, the typical-use samples and the planners' restarts.
    """

    rounds: int = 3
    rollouts: int = 64
    noise: float = 0.15
    typical: int = 512
    window: int = 16
    plan: SynthConfig = SynthConfig(iterations=400, chunk=50)
    closed_loop: bool = False
    replan_every: int | None = None
    train: TrainConfig = TrainConfig(
        learning_rate=1e-4,
        unroll=4,
        batch_size=256,
        steps_per_epoch=100,
        max_epochs=15,
        patience=4,
        decay_patience=2,
        max_seconds=300.0,
    )
    seed: int = 0

    def validate(self) -> None:
        if self.rounds < 0 or self.rollouts < 1 or self.typical < 0:
            raise ConfigError("rounds >= 0, rollouts >= 1 and typical >= 0 are required")
        if not 0 <= self.noise <= 2:
            raise ConfigError("noise is a fraction of the control half range, within [0, 2]")
        if self.window < max(2, self.train.unroll):
            raise ConfigError("window must be at least 2 super steps and at least train.unroll")
        self.plan.validate()
        self.train.validate()


@dataclasses.dataclass(frozen=True)
class RefineResult:
    """Outcome of ``refine``.

    Attributes:
        emulator: the last emulator (the one whose plan is ``verdict``'s).
        verdict: the last plan, judged on the teacher.
        controls: (T, U) the last plan.
        rounds: fine-tuning rounds done.
        history: per planning: {round, success, objective, errors, train_s, windows}.
        wall_s: wall-clock seconds, planning, teacher rollouts and fine-tuning included.
        teacher_evaluations: teacher trajectories simulated (full-horizon equivalents).
    """

    emulator: Emulator
    verdict: Verdict
    controls: np.ndarray
    rounds: int
    history: tuple[dict, ...]
    wall_s: float
    teacher_evaluations: float


def _windows(states: np.ndarray, controls: np.ndarray, window: int):
    """Cut (B, T+1, S), (B, T, U) into (W, window+1, S), (W, window, U) overlapping by half."""
    T = controls.shape[1]
    if T <= window:
        return states, controls
    starts = sorted(set(range(0, T - window + 1, max(1, window // 2))) | {T - window})
    s = np.concatenate([states[:, a : a + window + 1] for a in starts])
    u = np.concatenate([controls[:, a : a + window] for a in starts])
    return s, u


def jittered(controls: np.ndarray, n: int, noise: float, low, high, rng) -> np.ndarray:
    """(n, T, U): ``controls (T, U)`` itself, then n − 1 copies with piecewise-constant
    Gaussian jitter (std ``noise`` × half range, held 1–4 super steps), clipped to bounds."""
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    T, U = controls.shape
    hold = rng.integers(1, 5, size=(n, 1, 1))
    seg = np.arange(T)[None, :, None] // hold  # (n, T, 1)
    z = rng.normal(size=(n, T, U))
    z = np.take_along_axis(z, np.broadcast_to(seg, (n, T, U)), axis=1)
    u = controls[None] + noise * 0.5 * (high - low) * z
    u[0] = controls
    return np.clip(u, low, high)


def refine(
    emulator: Emulator,
    task: Task,
    config: RefineConfig | None = None,
    *,
    log_fn: Callable[[str], None] | None = None,
) -> RefineResult:
    """Plan, judge on the teacher, gather the teacher's trajectories near the plan, fine-tune;
    repeat until the plan succeeds on the teacher or ``config.rounds`` are spent.

    Args:
        log_fn: called with one line per planning and per fine-tuning.
    """
    config = config or RefineConfig()
    config.validate()
    teacher = emulator.teacher
    if task.model != teacher.spec.name:
        raise ConfigError(f"task {task.name!r} is for {task.model!r}, not {teacher.spec.name!r}")
    log = log_fn or (lambda _: None)
    sp = teacher.spec
    lo, hi = np.asarray(sp.control_low), np.asarray(sp.control_high)
    rng = np.random.default_rng([config.seed, 0xC0])
    key = jax.random.key(config.seed)
    t_start = time.perf_counter()
    gathered_s, gathered_u = [], []
    history: list[dict] = []
    teacher_evals = 0.0
    emu, r = emulator, 0
    window = min(config.window, task.horizon)  # a short task's trajectories are one window
    while True:
        key, k = jax.random.split(key)
        if config.closed_loop:
            every = task.replan_every if config.replan_every is None else config.replan_every
            cfg = MPCConfig(plan=config.plan, replan_every=every)
            res = mpc(emu, task, cfg, key=k)
            verdict, controls = res.verdict, res.controls
            teacher_evals += res.teacher_evaluations
        else:
            res = synthesize(emu, task, config.plan, key=k)
            controls = res.controls
            verdict = res.verdict or validate(teacher, task, controls)
            teacher_evals += max(1, res.teacher_evaluations)
        entry = {
            "round": r,
            "success": verdict.success,
            "objective": verdict.objective,
            "errors": verdict.errors,
        }
        history.append(entry)
        log(
            f"round {r}: {'success' if verdict.success else 'failure'} on the teacher, "
            f"objective {verdict.objective:.4g}"
        )
        if verdict.success or r >= config.rounds:
            break
        # gather the teacher's trajectories around the plan
        U = jittered(np.asarray(controls, np.float64), config.rollouts, config.noise, lo, hi, rng)
        S = teacher.simulate(np.repeat(task.start_state()[None], len(U), 0), U)
        teacher_evals += len(U)
        if not np.all(np.isfinite(S)):
            raise ConfigError(f"the {sp.name} teacher diverged under the jittered plans")
        s, u = _windows(S, U, window)
        gathered_s.append(s)
        gathered_u.append(u)
        # ... mixed with a fresh typical-use sample of the same length
        parts_s, parts_u = list(gathered_s), list(gathered_u)
        if config.typical:
            s0 = teacher.sample_states(rng, config.typical)
            ut = np.clip(teacher.sample_controls(rng, config.typical, window), lo, hi)
            parts_s.append(teacher.simulate(s0, ut))
            parts_u.append(ut)
            teacher_evals += config.typical * window / task.horizon
        states, ctrls = np.concatenate(parts_s), np.concatenate(parts_u)
        data = Dataset(
            spec=sp,
            settings={"refine": task.name, "round": r},
            states=states,
            controls=ctrls,
            forces=np.zeros(ctrls.shape[:2] + (sp.nforce,)),
        )
        t0 = time.perf_counter()
        tr = train(teacher, data, dataclasses.replace(config.train, seed=config.seed + r), init=emu)
        entry |= {"train_s": time.perf_counter() - t0, "windows": int(len(states))}
        log(
            f"round {r}: fine-tuned on {len(states)} windows in {entry['train_s']:.0f} s "
            f"({tr.epochs} epochs, {tr.stopped_because})"
        )
        emu, r = tr.emulator, r + 1
    if r:
        emu = emu.with_metadata(
            refined={
                "task": f"{task.model}/{task.name}",
                "rounds": r,
                "config": {
                    k: v
                    for k, v in dataclasses.asdict(config).items()
                    if k not in ("plan", "train")
                },
                "base": emulator.metadata.get("command"),
            }
        )
    return RefineResult(
        emulator=emu,
        verdict=verdict,
        controls=np.asarray(controls),
        rounds=r,
        history=tuple(history),
        wall_s=time.perf_counter() - t_start,
        teacher_evaluations=teacher_evals,
    )
