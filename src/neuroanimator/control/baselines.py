"""Baselines on the teacher itself, with the task's objective and success test: simulated
annealing (the 1995 controller-synthesis method the paper compares against) and CMA-ES (what a
user would reach for today).

Both search the controls (T·U numbers inside the control bounds) directly, stop at the first
teacher trajectory that passes the success test, or at a budget of seconds or evaluations. A
teacher evaluation is one simulated trajectory of the task's horizon; CMA-ES simulates a whole
population in one batched ``teacher.simulate`` call.

Simulated annealing is ``scipy.optimize.dual_annealing`` with ``no_local_search=True``: its
generalized (Tsallis) visiting distribution and acceptance with the classic annealing schedule,
without the L-BFGS-B polishing that would spend T·U finite-difference evaluations per gradient.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..models.base import AbstractTeacher
from .synthesize import ProgressFn, Verdict, judge, objective_batch
from .tasks import Task


@dataclasses.dataclass(frozen=True)
class BaselineConfig:
    """Budgets and settings of a baseline search.

    Attributes:
        budget_s: wall-clock limit (s).
        max_evaluations: limit on teacher trajectories simulated.
        popsize: CMA-ES population (None: the ``cma`` default, 4 + 3 ln(T·U)).
        sigma0: CMA-ES initial step, in control units.
        seed: the search's random seed.
    """

    budget_s: float = 60.0
    max_evaluations: int = 1_000_000
    popsize: int | None = None
    sigma0: float = 0.5
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class BaselineResult:
    """Outcome of a baseline: the best trajectory found (a success if one was found).

    Attributes:
        method: "cma-es" or "annealing".
        verdict: the teacher's verdict on the returned controls.
        wall_s: seconds until success (or until the budget ran out).
        teacher_evaluations: teacher trajectories simulated.
        stopped_because: "success", "time budget" or "evaluation budget" (or "converged").
        trace: (seconds since the start, best objective on the teacher so far) after each
            batch of evaluations.
    """

    method: str
    verdict: Verdict
    wall_s: float
    teacher_evaluations: int
    stopped_because: str
    trace: tuple[tuple[float, float], ...] = ()


class _Stop(Exception):
    pass


class _Search:
    """Bookkeeping shared by the baselines: counts evaluations, keeps the best, stops."""

    def __init__(self, teacher: AbstractTeacher, task: Task, config: BaselineConfig, progress):
        self.teacher, self.task, self.config, self.progress = teacher, task, config, progress
        self.shape = (task.horizon, teacher.spec.ncontrol)
        self.lo = np.tile(np.asarray(teacher.spec.control_low), task.horizon)
        self.hi = np.tile(np.asarray(teacher.spec.control_high), task.horizon)
        self.start = task.start_state()
        self.evals = 0
        self.best: tuple[float, np.ndarray, np.ndarray] | None = None
        self.success: Verdict | None = None
        self.reason = ""
        self.t0 = time.perf_counter()
        self.trace: list[tuple[float, float]] = []

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """x (B, T·U) flat controls -> (B,) objectives on the teacher; raises _Stop at the
        first success or when a budget is spent."""
        x = np.clip(np.atleast_2d(x), self.lo, self.hi)
        B = x.shape[0]
        u = x.reshape((B,) + self.shape)
        states = self.teacher.simulate(np.repeat(self.start[None], B, 0), u)
        self.evals += B
        obj = objective_batch(self.task, states, u)
        i = int(np.argmin(obj))
        if self.best is None or obj[i] < self.best[0]:
            self.best = (float(obj[i]), states[i], u[i])
        self.trace.append((time.perf_counter() - self.t0, self.best[0]))
        for b in np.argsort(obj):
            ok, _ = self.task.success(self.teacher, states[b], u[b])
            if ok:
                self.success = judge(self.teacher, self.task, states[b], u[b])
                self.reason = "success"
                raise _Stop
        elapsed = time.perf_counter() - self.t0
        if self.progress is not None:
            self.progress(min(elapsed, self.config.budget_s), self.config.budget_s)
        if elapsed > self.config.budget_s:
            self.reason = "time budget"
            raise _Stop
        if self.evals >= self.config.max_evaluations:
            self.reason = "evaluation budget"
            raise _Stop
        return obj

    def result(self, method: str) -> BaselineResult:
        wall = time.perf_counter() - self.t0
        if self.success is not None:
            verdict = self.success
        else:
            _, states, u = self.best
            verdict = judge(self.teacher, self.task, states, u)
        return BaselineResult(
            method, verdict, wall, self.evals, self.reason or "converged", tuple(self.trace)
        )


def cma_es(
    teacher: AbstractTeacher,
    task: Task,
    config: BaselineConfig | None = None,
    *,
    progress_fn: ProgressFn | None = None,
) -> BaselineResult:
    """CMA-ES (``cma`` package) on the teacher, from all-zero controls, with the control bounds
    handled by ``cma``'s boundary transformation; one batched simulation per generation."""
    import cma

    config = config or BaselineConfig()
    search = _Search(teacher, task, config, progress_fn)
    opts = {
        "bounds": [list(search.lo), list(search.hi)],
        "seed": config.seed + 1,  # cma treats 0 as "random"
        "verbose": -9,
        "maxfevals": config.max_evaluations,
    }
    if config.popsize is not None:
        opts["popsize"] = config.popsize
    es = cma.CMAEvolutionStrategy(np.zeros(search.lo.size), config.sigma0, opts)
    try:
        while not es.stop():
            xs = es.ask()
            es.tell(xs, list(search.evaluate(np.asarray(xs))))
    except _Stop:
        pass
    return search.result("cma-es")


def annealing(
    teacher: AbstractTeacher,
    task: Task,
    config: BaselineConfig | None = None,
    *,
    progress_fn: ProgressFn | None = None,
) -> BaselineResult:
    """Simulated annealing (``scipy.optimize.dual_annealing``, no local search) on the teacher,
    one trajectory per evaluation."""
    from scipy.optimize import dual_annealing

    config = config or BaselineConfig()
    search = _Search(teacher, task, config, progress_fn)
    try:
        dual_annealing(
            lambda x: float(search.evaluate(x[None])[0]),
            bounds=list(zip(search.lo, search.hi, strict=True)),
            maxfun=config.max_evaluations,
            maxiter=10**9,
            no_local_search=True,
            seed=config.seed,
            x0=np.zeros(search.lo.size),
        )
    except _Stop:
        pass
    return search.result("annealing")


BASELINES = {"cma-es": cma_es, "annealing": annealing}
