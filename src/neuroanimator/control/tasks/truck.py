"""The truck's task: the backer-upper (park)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ...errors import ConfigError
from ...models import make
from ...models.base import _xp
from ..objectives import Objective
from ..objectives import control_effort as _effort
from ..objectives import heading_error as _heading
from ..objectives import state_error as _state
from ..objectives import velocity_error as _vel
from .core import (
    MAX_TILT_DEG,
    GoalFamily,
    SuccessFn,
    Task,
    _tilt_deg,
    named_state,
    state_index,
    with_components,
)

#: Tolerances of the truck's ``park``: chassis centre within 0.5 m of the target (an eighth of
#: the 4 m chassis), heading within 10°, horizontal speed below 0.5 m/s, chassis tilt below 15°
#: (on its wheels), all at the final time.
TRUCK_POS_TOL = 0.5
TRUCK_HEADING_TOL_DEG = 10.0
TRUCK_MAX_SPEED = 0.5


def park_pose(
    target_xy: Sequence[float],
    target_heading: float,
    *,
    pos_tol: float = TRUCK_POS_TOL,
    heading_tol_deg: float = TRUCK_HEADING_TOL_DEG,
    max_speed: float = TRUCK_MAX_SPEED,
    max_tilt_deg: float = MAX_TILT_DEG,
) -> SuccessFn:
    """Success of a free body on the ground (the truck's layout: position 0..2, quaternion
    3..6, world linear velocity 8..10) when at the final state its centre is within ``pos_tol``
    metres of ``target_xy``, its heading within ``heading_tol_deg`` of ``target_heading``
    (radians), its horizontal speed below ``max_speed`` and its tilt below ``max_tilt_deg``."""
    from ...models.freebody import heading

    tgt = np.asarray(target_xy, dtype=np.float64)

    x, qw, vx, vy = state_index("truck", "x", "qw", "vx", "vy")

    def success(teacher, states, controls):
        s = np.asarray(states[-1], dtype=np.float64)
        dist = float(np.linalg.norm(s[x : x + 2] - tgt))
        dpsi = float(heading(s[qw : qw + 4])) - target_heading
        dpsi = abs(float(np.degrees(np.arctan2(np.sin(dpsi), np.cos(dpsi)))))
        speed = float(np.hypot(s[vx], s[vy]))
        tilt = _tilt_deg(s[qw : qw + 4])
        ok = dist <= pos_tol and dpsi <= heading_tol_deg and speed <= max_speed
        ok = ok and tilt <= max_tilt_deg
        errors = {"position_error_m": dist, "heading_error_deg": dpsi, "speed_mps": speed}
        return bool(ok), errors | {"tilt_deg": tilt}

    return success


#: the reachable parking spots of ``park`` goals: centre at most this far from the start (m)
PARK_MAX_DISTANCE = 12.0


def park_start() -> tuple[float, ...]:
    """The start of every ``park``: at rest at the origin, heading +x, on its wheels."""
    from ...models.truck import RIDE_HEIGHT

    return named_state("truck", z=RIDE_HEIGHT, qw=1.0)


def _park_target(goal, psi):
    """The parked state: the start moved to ``goal`` (x, y) and turned to ``psi`` (numpy, or
    traced jax)."""
    xp = _xp(psi)
    x, y, qw, qz = state_index("truck", "x", "y", "qw", "qz")
    values = {x: goal[0], y: goal[1], qw: xp.cos(psi / 2), qz: xp.sin(psi / 2)}
    return with_components(park_start(), values)


def _park_objective(goal, psi, horizon: int) -> Objective:
    x, y, qw, vx, vy, wz = state_index("truck", "x", "y", "qw", "vx", "vy", "wz")
    eye = np.eye(len(park_start()))
    return (
        _state(_park_target(goal, psi), 1.0, eye[x] + eye[y])  # centre position, 1/m²
        + _heading(qw, psi, 20.0)
        + _vel((vx, vy), 1.0)
        + _vel((wz,), 1.0)  # yaw rate
        + _effort(1e-2 / horizon)
    )


def park_goal_objective(values, horizon: int) -> Objective:
    """The objective of the ``park`` goal ``values`` (x, y in m, heading in degrees; may be
    traced) over ``horizon`` super steps."""
    return _park_objective(values[:2], _xp(values).radians(values[2]), horizon)


def park_turning(goal: Sequence[float], psi: float) -> float:
    """How far (radians) the truck turns to park at ``goal`` (x, y) heading ``psi`` from the
    origin heading +x, on the simpler of two manoeuvres: drive forward, turning towards the
    spot, then to ``psi``; or reverse, the tail towards the spot, then turn to ``psi``.

    The horizon's allowance for the manoeuvre: with 4 s at most for a spot turned round
    (heading beyond ±90°), spots needing 128-178° of turning were missed by 0.5-1.4 m (5 of
    24 random goals), and every one was reached in 12 s."""

    def wrap(a):
        return float(np.arctan2(np.sin(a), np.cos(a)))

    a = float(np.arctan2(goal[1], goal[0]))  # bearing of the spot
    b = wrap(a - np.pi)  # heading while reversing straight to it
    return min(abs(a) + abs(wrap(psi - a)), abs(b) + abs(wrap(psi - b)))


def park_task(
    goal: Sequence[float] = (-6.0, 3.0),
    psi: float = -np.pi / 3,
    seconds: float | None = None,
    description: str | None = None,
) -> Task:
    """``park`` toward the spot ``goal`` (x, y, m) with heading ``psi`` (radians), from rest at
    the origin heading +x; 8 s for the default 6.7 m, a farther spot proportionally more, and
    6 s more per 90° that the manoeuvre turns beyond 60° (``park_turning``; the default spot's
    is 60°)."""
    dist = float(np.hypot(*goal))
    if dist > PARK_MAX_DISTANCE:
        raise ConfigError(
            f"goal unreachable: the spot is {dist:.3g} m away, park goals reach "
            f"{PARK_MAX_DISTANCE:g} m"
        )
    if seconds is None:
        seconds = max(8.0, 8.0 * dist / np.hypot(6.0, 3.0)) + 6.0 * max(
            0.0, park_turning(goal, psi) - np.pi / 3
        ) / (np.pi / 2)
    T = max(1, round(seconds / make("truck").spec.dt_super))  # 32 super steps = 8 s
    target = _park_target(goal, psi)
    return Task(
        name="park",
        model="truck",
        horizon=T,
        start=park_start(),
        objective=_park_objective(goal, psi, T),
        success=park_pose(goal, psi),
        description=description
        or (
            f"from rest at the origin heading +x, park at ({goal[0]:g}, {goal[1]:g}) m "
            f"heading {np.degrees(psi):g}° after {T * make('truck').spec.dt_super:g} s "
            f"({T} super steps): {_TOLERANCES}"
        ),
        target=tuple(float(v) for v in target),
        closed_loop=True,  # open loop ends 0.76 m off the spot
    )


_TOLERANCES = (
    f"chassis centre within {TRUCK_POS_TOL:g} m, heading within {TRUCK_HEADING_TOL_DEG:g}°, "
    f"horizontal speed below {TRUCK_MAX_SPEED:g} m/s, tilt below {MAX_TILT_DEG:g}°"
)

#: goal families: task name -> GoalFamily
GOALS = {
    "park": GoalFamily(
        "X,Y,HEADING_DEG: the spot's centre (m) and heading (degrees), within "
        f"{PARK_MAX_DISTANCE:g} m of the start",
        lambda v, seconds: park_task(v[:2], np.radians(v[2]), seconds),
        3,
        # random goals: a spot 4-9 m away in any direction, any heading
        lambda rng: _polar(rng, 4.0, 9.0, np.pi) + [float(rng.uniform(-180.0, 180.0))],
        park_goal_objective,
        # a 2x64 policy parks on 50 of 50 random spots (goal seed 10) as the 2x128 does, its
        # control step in plays on the teacher 4.3-4.5 µs against 6.8-8.2 (alternated runs)
        policy_hidden=(64, 64),
    )
}


def _polar(rng, r0: float, r1: float, half_angle: float) -> list[float]:
    r, a = rng.uniform(r0, r1), rng.uniform(-half_angle, half_angle)
    return [float(r * np.cos(a)), float(r * np.sin(a))]


def tasks() -> list[Task]:
    park = park_task(
        description=(
            "the truck backer-upper: from rest at the origin heading +x, park 6 m back and "
            "3 m to the left, heading turned 60° clockwise (reversing into the spot), "
            f"after 8 s (32 super steps): {_TOLERANCES}"
        )
    )
    # iLQR's feedback law parks it in ~0.15 s, 5 seeds of 5 (gradient MPC: ~0.6 s); the
    # family's random spots stay with gradient MPC, 50 of 50 against iLQR's 46-47 (goal seed 10)
    return [dataclasses.replace(park, method="ilqr")]
