"""Control tasks (see ``core``): the Task type, success tests, the registry; the built-in
tasks one module per model."""

from .core import (
    MAX_TILT_DEG,
    BatchedSuccess,
    GoalFamily,
    GoalSchedule,
    SuccessFn,
    Task,
    get_task,
    goal_help,
    goal_schedule,
    goal_task,
    mirrored_task,
    random_goals,
    reach_points,
    read_goal_schedule,
    register_task,
    state_index,
    tasks_for,
)

__all__ = [
    "MAX_TILT_DEG",
    "BatchedSuccess",
    "GoalFamily",
    "GoalSchedule",
    "SuccessFn",
    "Task",
    "get_task",
    "goal_help",
    "goal_schedule",
    "goal_task",
    "mirrored_task",
    "random_goals",
    "read_goal_schedule",
    "reach_points",
    "register_task",
    "state_index",
    "tasks_for",
]
