"""The dolphin's task: swim to a point."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...models import make
from ..objectives import Objective
from ..objectives import control_effort as _effort
from ..objectives import term as _term
from .core import GoalFamily, SuccessFn, Task

#: Tolerance of the dolphin's ``swim``: the centre of mass within 0.4 m (a fifth of the 2 m
#: body) of the target point at the final time.
DOLPHIN_TARGET_RADIUS = 0.4
#: weights of the dolphin objective's guards that keep plans among the emulator's training
#: rhythms (module level so that experiments can change them before the task is built)
DOLPHIN_COCONTRACTION, DOLPHIN_SMOOTHNESS = 0.05, 1e-3


def _com_error(mass_weights, target, mu: float = 1.0) -> Objective:
    """μ |com(s_T) − target|² (1/m²): the centre of mass of a point-mass body whose state
    starts with its node positions (N × xyz), ``mass_weights (N,)`` summing to 1."""
    import jax.numpy as jnp

    w = jnp.asarray(mass_weights, jnp.float32)
    tgt = jnp.asarray(target, jnp.float32)
    n = len(mass_weights)

    def fn(s, u):
        x = s[-1, : 3 * n].reshape(n, 3)
        return jnp.sum((w @ x - tgt) ** 2)

    return _term("com", fn, mu)


def _cocontraction(pairs: Sequence[tuple[int, int]], mu: float = 1.0) -> Objective:
    """μ Σ_t Σ_pairs u_a·u_b: antagonist muscles contracting together (the dolphin's training
    rhythms never do; the emulator is unreliable there)."""
    a = [p[0] for p in pairs]
    b = [p[1] for p in pairs]

    def fn(s, u):
        return (u[:, a] * u[:, b]).sum()

    return _term("cocontraction", fn, mu)


def _smoothness(mu: float = 1.0) -> Objective:
    """μ Σ_t |u_{t+1} − u_t|²: control changes between super steps."""

    def fn(s, u):
        return ((u[1:] - u[:-1]) ** 2).sum()

    return _term("smoothness", fn, mu)


def reach_com(target: Sequence[float], *, radius: float) -> SuccessFn:
    """Success when at the final state the centre of mass (``teacher.frame``) is within
    ``radius`` metres of ``target (3,)``."""
    tgt = np.asarray(target, dtype=np.float64)

    def success(teacher, states, controls):
        com, _ = teacher.frame(np.asarray(states[-1], dtype=np.float64))
        dist = float(np.linalg.norm(np.asarray(com) - tgt))
        return dist <= radius, {"com_error_m": dist}

    return success


#: reachable points of ``swim`` goals: at most this far (m) from the start's centre of mass
SWIM_MAX_DISTANCE = 3.0
#: the longest ``swim`` played open loop (s); longer ones re-plan on the teacher's state (MPC)
OPEN_LOOP_MAX_S = 8.0
#: the turn that a ``swim`` of the default length makes without extra time, and the seconds
#: added for a point straight to the side (a turn of 90°: swimming with the front pair held,
#: the dolphin turns ~44° in 3 s)
SWIM_FREE_TURN_DEG, SWIM_TURN_S = 30.0, 6.0


def swim_seconds(goal: Sequence[float]) -> float:
    """The default horizon of ``swim`` to ``goal`` (x, y, z, m, from rest at the origin, nose
    along +x): 8 s for the default 1.58 m, a farther point proportionally more, and up to
    ``SWIM_TURN_S`` more for a point off the nose's axis by more than ``SWIM_FREE_TURN_DEG``
    (all of it at 90° and beyond). Measured on 8 random goals at 1-2 m within ±90° (goal seed
    0): with 8 s for every direction, the 6 goals 58-89° off the axis failed (the plans ended
    0.6-1.3 m off); the one at 78°, given 14 s, was reached within 1.3 cm by MPC."""
    g = np.asarray(goal, dtype=np.float64)
    dist = float(np.linalg.norm(g))
    angle = float(np.degrees(np.arccos(np.clip(g[0] / dist, -1.0, 1.0)))) if dist else 0.0
    turn = np.clip((angle - SWIM_FREE_TURN_DEG) / (90.0 - SWIM_FREE_TURN_DEG), 0.0, 1.0)
    return max(OPEN_LOOP_MAX_S, 8.0 * dist / np.hypot(1.5, 0.5)) + SWIM_TURN_S * float(turn)


def swim_task(
    goal: Sequence[float] = (1.5, 0.5, 0.0),
    seconds: float | None = None,
    description: str | None = None,
) -> Task:
    """``swim`` to the point ``goal`` (x, y, z, m) from rest at the origin, over ``seconds``
    (default ``swim_seconds(goal)``); closed loop (MPC) when that is longer than
    ``OPEN_LOOP_MAX_S``."""
    from ...errors import ConfigError

    goal = tuple(float(v) for v in goal)
    dist = float(np.linalg.norm(goal))
    if dist > SWIM_MAX_DISTANCE:
        raise ConfigError(
            f"goal unreachable: the point is {dist:.3g} m away, swim goals reach "
            f"{SWIM_MAX_DISTANCE:g} m"
        )
    teacher = make("dolphin")
    seconds = swim_seconds(goal) if seconds is None else seconds
    T = max(1, round(seconds / teacher.spec.dt_super))  # 64 super steps = 8 s
    start = teacher.rest_state()
    target = start.copy()
    target[: 3 * teacher.body.nnode] += np.tile(goal, teacher.body.nnode)
    return Task(
        name="swim",
        model="dolphin",
        horizon=T,
        start=tuple(float(x) for x in start),
        objective=swim_objective(goal, T),
        success=reach_com(goal, radius=DOLPHIN_TARGET_RADIUS),
        description=description
        or (
            f"from rest (the rest shape at the origin, nose along +x), swim to ({goal[0]:g}, "
            f"{goal[1]:g}, {goal[2]:g}) m in {T * teacher.spec.dt_super:g} s ({T} super "
            f"steps): centre of mass within {DOLPHIN_TARGET_RADIUS:g} m of it at the end"
        ),
        target=tuple(float(x) for x in target),
        nominal=(0.1,) * 6,  # nearly relaxed, where the squashing still has a gradient
        # an open-loop plan's error on the teacher grows with the time swum and the turns
        # made: beyond 8 s it re-plans from the teacher's state
        closed_loop=T * teacher.spec.dt_super > OPEN_LOOP_MAX_S + 1e-9,
    )


def swim_objective(goal, horizon: int) -> Objective:
    """The objective of ``swim`` to ``goal`` (x, y, z, m; may be traced) over ``horizon``
    super steps: the centre of mass there at the end, guarded against co-contraction and
    jerky muscles, a little effort."""
    teacher = make("dolphin")
    weights = teacher.body.mass / teacher.body.mass.sum()
    return (
        _com_error(weights, goal, 1.0)
        + _cocontraction(((0, 1), (2, 3), (4, 5)), DOLPHIN_COCONTRACTION)
        + _smoothness(DOLPHIN_SMOOTHNESS)
        + _effort(1e-3 / horizon)
    )


def _random_goal(rng) -> list[float]:
    """A point 1-2 m away, within 90° of straight ahead, at the start's depth."""
    r, a = rng.uniform(1.0, 2.0), rng.uniform(-np.pi / 2, np.pi / 2)
    return [float(r * np.cos(a)), float(r * np.sin(a)), 0.0]


def _mirror_right(goal) -> list[float] | None:
    """A point to the right (y < 0) is planned as its mirror image on the left: the teacher
    is left-right symmetric (``Dolphin.reflection``, to 6e-14), and the shipped emulator plans
    left turns more reliably (on random goals 1-2 m away within 90°, goal seeds 0 and 1: every
    point to the left reached, the 4 misses all 84-89° to the right, whose mirrored left swims
    reach them)."""
    x, y, z = goal
    return [x, -y, z] if y < 0 else None


#: the period (s) of the swimming stroke a policy is started from (``swim_gait``)
GAIT_PERIOD = 0.8


def swim_gait(tau):
    """The stroke a ``swim`` policy first learns to play, as a function of the time to go
    ``tau`` (s; may be traced): the typical-use rhythm (``Dolphin.sample_controls``) at
    ``GAIT_PERIOD``, amplitude 0.8, the rear pair lagging the mid pair by a quarter period,
    the front pair relaxed: straight swimming, from which the policy learns to steer."""
    import jax.numpy as jnp

    w = -2 * np.pi * tau / GAIT_PERIOD
    mid, rear = jnp.sin(w), jnp.sin(w - 0.5 * np.pi)
    z = jnp.zeros_like(w)
    a = 0.8
    return jnp.stack(
        [
            z,
            z,
            a * jnp.maximum(mid, 0),
            a * jnp.maximum(-mid, 0),
            a * jnp.maximum(rear, 0),
            a * jnp.maximum(-rear, 0),
        ]
    )


#: goal families: task name -> GoalFamily
GOALS = {
    "swim": GoalFamily(
        f"X,Y,Z: the point (m), within {SWIM_MAX_DISTANCE:g} m of the start",
        lambda v, seconds: swim_task(v, seconds),
        3,
        _random_goal,
        swim_objective,
        _mirror_right,
        gait=swim_gait,
        clock=(GAIT_PERIOD,),
        # trained through its closed-loop rollouts alone, 0-2 of 8 held-out points reached;
        # fitted to 256 plans and corrected, 6 of 8 and 34 of 50 random goals
        # (benchmarks/RESULTS.md)
        plans=256,
    )
}


def tasks() -> list[Task]:
    return [
        swim_task(
            description=(
                "from rest (the rest shape at the origin, nose along +x), swim to a point "
                "1.5 m ahead and 0.5 m to the left in 8 s (64 super steps): "
                f"centre of mass within {DOLPHIN_TARGET_RADIUS:g} m of it at the final time"
            )
        )
    ]
