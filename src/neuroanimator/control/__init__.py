"""Control through the emulator: objectives, tasks, gradient synthesis, MPC and baselines.

>>> import jax, neuroanimator as na
>>> emu, teacher = na.load("pendulum"), na.models.make("pendulum")
>>> task = na.control.get_task("pendulum", "reach")
>>> res = na.control.synthesize(emu, task, key=jax.random.key(0), iterations=400)
>>> verdict = na.control.validate(teacher, task, res.controls)   # judged on the teacher
>>> closed = na.control.mpc(emu, task, key=jax.random.key(0))    # re-plans every 5 steps
>>> fixed = na.control.refine(emu, task)  # fine-tunes on the teacher near failing plans
"""

from . import objectives
from .baselines import BASELINES, BaselineConfig, BaselineResult, annealing, cma_es
from .generic import generic_task, point_task, pose_task
from .ilqr import ILQRConfig, ilqr_mpc
from .mpc import MPCConfig, MPCResult, mpc
from .policy import (
    CompiledPolicy,
    Policy,
    PolicyConfig,
    PolicyRun,
    PolicyTrainResult,
    load_policy,
    run_policy,
    save_policy,
    train_policy,
)
from .refine import RefineConfig, RefineResult, refine
from .solve import Solution, method_for, plan_for, solve
from .synthesize import (
    SynthConfig,
    SynthesisResult,
    Verdict,
    squash,
    synthesize,
    validate,
    validate_batch,
)
from .tasks import (
    Task,
    get_task,
    goal_help,
    goal_schedule,
    goal_task,
    random_goals,
    reach_points,
    register_task,
    tasks_for,
)

__all__ = [
    "BASELINES",
    "BaselineConfig",
    "BaselineResult",
    "MPCConfig",
    "MPCResult",
    "CompiledPolicy",
    "ILQRConfig",
    "Policy",
    "PolicyConfig",
    "PolicyRun",
    "PolicyTrainResult",
    "RefineConfig",
    "RefineResult",
    "Solution",
    "SynthConfig",
    "SynthesisResult",
    "Task",
    "Verdict",
    "annealing",
    "cma_es",
    "generic_task",
    "get_task",
    "goal_help",
    "goal_schedule",
    "goal_task",
    "ilqr_mpc",
    "load_policy",
    "method_for",
    "mpc",
    "objectives",
    "plan_for",
    "point_task",
    "pose_task",
    "random_goals",
    "reach_points",
    "refine",
    "register_task",
    "run_policy",
    "save_policy",
    "solve",
    "squash",
    "synthesize",
    "tasks_for",
    "train_policy",
    "validate",
    "validate_batch",
]
