"""The pendulum's tasks: swing-up and reach."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...models import make
from ...models.base import _xp
from ..objectives import Objective
from ..objectives import control_effort as _effort
from ..objectives import point_error as _points
from ..objectives import velocity_error as _vel
from .core import GoalFamily, Task, reach_points, state_index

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
    replan_every: int = 5,
    method: str = "gradient",
    ilqr_seed: bool = True,
) -> Task:
    teacher = make("pendulum")
    tgt = np.asarray(target, dtype=np.float64)
    tips = np.asarray(teacher.points(tgt))  # (3, 3)
    vel = state_index("pendulum", "qd1", "qd2", "qd3")
    objective = _pose_objective(tgt, horizon, effort)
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
        replan_every=replan_every,
        method=method,
        ilqr_seed=ilqr_seed,
    )


def _pose_objective(target, horizon: int, effort: float = 1e-3) -> Objective:
    """Every link tip at its place in the pose ``target`` (S,) (numpy, or traced jax), at rest,
    at the final time."""
    teacher = make("pendulum")
    vel = state_index("pendulum", "qd1", "qd2", "qd3")
    return (
        _points(teacher.points, teacher.points(target), 10.0, scale=teacher.spec.length)
        + _vel(vel, 0.05)
        + _effort(effort / horizon)
    )


def pose_goal_objective(angles_deg, horizon: int) -> Objective:
    """The objective of ``pose_goal_task(angles_deg)`` over ``horizon`` super steps; the angles
    (3,) may be traced."""
    xp = _xp(angles_deg)
    q = xp.radians(xp.asarray(angles_deg))
    return _pose_objective(xp.concatenate([q, xp.zeros(3, q.dtype)]), horizon)


def pose_goal_task(angles_deg: Sequence[float], seconds: float | None = None) -> Task:
    """``reach`` toward any pose: the three relative joint angles (degrees, 0 = hanging),
    reached at rest from hanging at rest in ``seconds`` (default 3 s), by MPC."""
    q = np.radians(np.asarray(angles_deg, dtype=np.float64))
    T = max(1, round((3.0 if seconds is None else seconds) / make("pendulum").spec.dt_super))
    return _pendulum_pose_task(
        "reach",
        tuple(q) + (0.0, 0.0, 0.0),
        T,
        f"from hanging at rest, the pose ({', '.join(f'{a:g}' for a in angles_deg)})° after "
        f"{T * make('pendulum').spec.dt_super:g} s ({T} super steps): every link tip within "
        f"{PENDULUM_TIP_TOL * 100:g} cm and every joint slower than {PENDULUM_MAX_SPEED:g} rad/s",
        closed_loop=True,
        # iLQR's feedback law: 50 of 50 random goals (goal seed 10) in a median 0.19 s, where
        # gradient MPC took 3.6 s for the same 50; from hanging still, without a gradient
        # seed, 50 of 50 too, 0.195 against 0.221 s
        method="ilqr",
        ilqr_seed=False,
    )


#: goal families: task name -> GoalFamily
GOALS = {
    "reach": GoalFamily(
        "Q1,Q2,Q3: the relative joint angles (degrees, 0 = hanging straight down)",
        pose_goal_task,
        3,
        # random goals: each joint uniform in [-90°, 90°]
        lambda rng: [float(x) for x in rng.uniform(-90.0, 90.0, 3)],
        pose_goal_objective,
        # a policy trained through rollouts with the error model's one-step errors (2 of its
        # deviations) corrects the teacher's departures from the emulator: 43 of 50 random
        # goals on the teacher against 38 through nominal rollouts (1 deviation: 42)
        step_noise=2.0,
    ),
    "swing-up": GoalFamily("Q1,Q2,Q3 (as reach)", pose_goal_task, 3, None, pose_goal_objective),
}


def tasks() -> list[Task]:
    return [
        _pendulum_pose_task(
            "swing-up",
            (np.pi, 0.0, 0.0, 0.0, 0.0, 0.0),
            60,
            "from hanging at rest, all three links upright after 3 s (60 super steps): every "
            f"link tip within {PENDULUM_TIP_TOL * 100:g} cm of upright and every joint slower "
            f"than {PENDULUM_MAX_SPEED:g} rad/s",
            closed_loop=True,  # open loop ends 0.47 m off: the swing needs feedback
            # iLQR's feedback law swings it up in ~0.2 s re-planning every 5 super steps, its
            # gains acting in between (gradient MPC: ~2 s, and it needs --replan-every 2: every
            # 5 ended too fast, 1.13 rad/s, for 1 seed of 3, every 3 for 2 of 5, every 2 none)
            replan_every=5,
            method="ilqr",
            ilqr_seed=False,  # 5 of 5 either way, 0.21 s instead of 0.29 (alternated runs)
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
