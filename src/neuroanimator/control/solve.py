"""A task solved by its own method: the one place that picks iLQR, MPC or one open-loop plan.

``solve(emulator, task, key=...)`` runs the task's ``method``: for "gradient", MPC
(re-planning on the emulator from the teacher's state) where the task declares
``closed_loop`` and one open-loop plan otherwise; for "ilqr", an iLQR feedback law played on
the teacher and re-planned (``ilqr_mpc``). It judges the controls on the teacher and returns
them with the method's figures. The CLI's ``control`` and the demo both call it.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..errors import ConfigError
from .ilqr import ILQRConfig, ilqr_mpc
from .mpc import MPCConfig, mpc
from .synthesize import SynthConfig, Verdict, synthesize, validate
from .tasks import Task, mirrored_task
from .tasks.core import METHODS


@dataclasses.dataclass(frozen=True)
class Solution:
    """Controls for a task and their verdict on the teacher.

    Attributes:
        method: "gradient-mpc", "gradient-open-loop" or "ilqr-mpc".
        verdict: the teacher's trajectory under ``controls``, judged.
        controls: (T, U) controls as played.
        wall_s: wall-clock seconds, compilation and teacher checks included.
        figures: the method's own counts (re-plans, evaluations, iterations, ...), for JSON.
    """

    method: str
    verdict: Verdict
    controls: np.ndarray
    wall_s: float
    figures: dict

    def summary(self) -> dict:
        """The outcome as JSON: method, verdict (success, objective, errors), wall_s and the
        method's figures."""
        return {
            "method": self.method,
            **self.verdict.to_dict(),
            "wall_s": float(self.wall_s),
            **self.figures,
        }


def _closed_loop_figures(res) -> dict:
    """An ``MPCResult``'s own counts, for JSON."""
    return {
        "replans": res.replans,
        "emulator_evaluations": res.emulator_evaluations,
        "history": list(res.history),
        "history_s": list(res.history_s),
    }


def method_for(
    task: Task, method: str | None = None, *, closed_loop=None, schedule=None, policy=None
) -> str:
    """The method ``solve`` runs: ``method`` where given, else the task's own (``Task.method``),
    which falls back to "gradient" where iLQR does not apply (one open-loop plan, a goal
    schedule, plans seeded by a policy); "ilqr" asked for there is refused."""
    if method is not None and method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose {' or '.join(METHODS)}")
    chosen = task.method if method is None else method
    if chosen == "ilqr" and (closed_loop is False or schedule is not None or policy is not None):
        if method == "ilqr":
            raise ConfigError(
                "iLQR plays a feedback law closed loop: no open loop, goal schedule or policy"
            )
        chosen = "gradient"
    return chosen


def plan_for(
    closed_loop: bool,
    *,
    iterations: int = 400,
    restarts: int = 8,
    replan_iterations: int = 100,
    teacher_checks: bool = True,
    envelope_weight: float = 0.0,
) -> SynthConfig:
    """The planner's settings for a method: MPC re-plans with ``replan_iterations`` optimizer
    steps (the first plan with ``iterations``); one open-loop plan plays its best restarts on
    the teacher every 50 iterations and stops at the first success (``teacher_checks``);
    ``envelope_weight``: ``SynthConfig``'s penalty on leaving the training envelope."""
    return SynthConfig(
        iterations=iterations,
        restarts=restarts,
        chunk=min(replan_iterations if closed_loop else 50, iterations),
        check_on_teacher=teacher_checks and not closed_loop,
        envelope_weight=envelope_weight,
    )


def solve(
    emulator,
    task: Task,
    plan: SynthConfig | None = None,
    *,
    key,
    closed_loop: bool | None = None,
    replan_every: int | None = None,
    progress_fn=None,
    schedule=None,
    policy=None,
    method: str | None = None,
    ilqr: ILQRConfig | None = None,
) -> Solution:
    """Solve ``task`` through ``emulator`` by gradient descent: MPC where ``closed_loop``
    (default: ``task.closed_loop``), else one open-loop plan; judged on the teacher.
    ``plan`` defaults to ``plan_for(closed_loop)``, what ``neuroanimator control`` runs;
    ``replan_every`` (MPC's super steps between re-plans) to ``task.replan_every``.
    ``progress_fn(done, total)`` reports super steps (MPC) or iterations (open loop). A goal
    ``schedule`` (``tasks.goal_schedule``; ``task`` its own) is followed by MPC. A goal that
    its family plans as its mirror image (``tasks.mirrored_task``) is: the image is solved,
    and its controls, mirrored back, are judged on the teacher against ``task`` itself
    (``figures["mirrored_goal"]``). A goal-conditioned ``policy`` of the task's family seeds
    MPC's plans (``mpc``). ``method`` (default ``task.method``): "gradient" as above, or
    "ilqr" (``ilqr_mpc`` with ``ilqr``, default ``ILQRConfig()``, re-planning every
    ``replan_every`` super steps, default ``task.replan_every``), resolved by
    ``method_for``."""
    method = method_for(task, method, closed_loop=closed_loop, schedule=schedule, policy=policy)
    if schedule is None and (image := mirrored_task(task)) is not None:
        other, reflection = image
        t0 = time.perf_counter()
        sol = solve(
            emulator,
            other,
            plan,
            key=key,
            closed_loop=closed_loop,
            replan_every=replan_every,
            progress_fn=progress_fn,
            policy=policy,
            method=method,
            ilqr=ilqr,
        )
        controls = reflection.control(sol.controls)
        verdict = validate(emulator.teacher, task, controls)
        figures = {**sol.figures, "mirrored_goal": list(other.goal)}
        return Solution(sol.method, verdict, controls, time.perf_counter() - t0, figures)
    every = task.replan_every if replan_every is None else replan_every
    if method == "ilqr":
        cfg = dataclasses.replace(ilqr or ILQRConfig(), replan_every=every)
        res = ilqr_mpc(emulator, task, cfg, key=key, progress_fn=progress_fn)
        figures = _closed_loop_figures(res)
        return Solution("ilqr-mpc", res.verdict, res.controls, res.wall_s, figures)
    if schedule is not None:
        if closed_loop is False:
            raise ConfigError("a goal schedule is followed closed loop (MPC), not open loop")
        closed_loop = True
    closed_loop = task.closed_loop if closed_loop is None else closed_loop
    plan = plan_for(closed_loop) if plan is None else plan
    if closed_loop:
        res = mpc(
            emulator,
            task,
            MPCConfig(plan=plan, replan_every=every),
            key=key,
            progress_fn=progress_fn,
            schedule=schedule,
            policy=policy,
        )
        figures = _closed_loop_figures(res)
        return Solution("gradient-mpc", res.verdict, res.controls, res.wall_s, figures)
    if policy is not None:
        raise ConfigError("a policy seeds MPC's plans, not one open-loop plan")
    res = synthesize(emulator, task, plan, key=key, progress_fn=progress_fn)
    verdict = res.verdict or validate(emulator.teacher, task, res.controls)
    figures = {
        "emulator_objective": res.objective,
        "emulator_evaluations": res.emulator_evaluations,
        "teacher_evaluations": max(1, res.teacher_evaluations),
        "iterations": res.iterations,
        "compile_s": res.compile_s,
        "history": list(res.history),
        "history_s": list(res.history_s),
    }
    return Solution("gradient-open-loop", verdict, res.controls, res.wall_s, figures)
