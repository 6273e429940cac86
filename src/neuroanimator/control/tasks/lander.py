"""The lander's task: touch down on a pad (land)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ...models import make
from ..objectives import Objective
from ..objectives import control_effort as _effort
from ..objectives import descent_profile as _descent
from ..objectives import soft_touchdown as _touchdown
from ..objectives import state_error as _state
from ..objectives import term as _term
from ..objectives import tilt_error as _tilt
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

#: Tolerances of the lander's ``land``: at first contact the hull centre within 1.5 m of the
#: pad centre (horizontally), a vertical speed below 1 m/s and a tilt below 15°; at the final
#: time at rest on the pad: within 1.5 m, standing (hull below rest height + 0.1 m), speed
#: below 0.25 m/s, tilt below 15°.
LANDER_PAD_RADIUS = 1.5
LANDER_TOUCHDOWN_SPEED = 1.0
LANDER_REST_SPEED = 0.25
#: a foot (sphere of radius 0.12 m) whose centre is this close to the ground is in contact
FOOT_RADIUS, CONTACT_MARGIN = 0.12, 0.01


#: where the lander's state holds its position, orientation and velocities (by name)
X, Y, Z, QW, QX, QY, VX, VY, VZ, WX, WY, WZ = state_index(
    "lander", "x", "y", "z", "qw", "qx", "qy", "vx", "vy", "vz", "wx", "wy", "wz"
)


def in_contact(teacher, states: np.ndarray) -> np.ndarray:
    """Lander states (..., 13) -> (...,) bool: a foot centre at most ``FOOT_RADIUS +
    CONTACT_MARGIN`` above the ground, or a hull corner at most ``CONTACT_MARGIN``."""
    z = np.asarray(teacher.points(np.asarray(states, dtype=np.float64)))[..., 2]
    feet = np.min(z[..., 8:12], axis=-1) <= FOOT_RADIUS + CONTACT_MARGIN
    return feet | (np.min(z[..., :8], axis=-1) <= CONTACT_MARGIN)


def touchdown(teacher, states: np.ndarray, controls: np.ndarray, substeps: int = 10):
    """First contact of a lander trajectory (teacher states (T+1, 13), controls (T, 4)).

    The super step in which contact first occurs is simulated again on the teacher at
    ``substeps`` times the resolution (a super step is 0.125 s, in which a free fall gains
    0.2 m/s), and the touch-down speed is the fastest descent at the fine state before contact
    and at the first in contact (so a bounce within the super step is not missed).

    Returns:
        None if the trajectory never touches the ground, else (super step index of the first
        state in contact, the state at first contact (13,), vertical touch-down speed m/s,
        positive downwards).
    """
    contact = in_contact(teacher, states)
    if not np.any(contact):
        return None
    k = int(np.argmax(contact))
    if k == 0:
        return 0, np.asarray(states[0]), float(max(0.0, -states[0][VZ]))
    n = max(1, teacher.spec.n // substeps)
    u = np.repeat(np.asarray(controls[k - 1], dtype=np.float64)[None, None], teacher.spec.n // n, 1)
    fine = teacher.simulate(np.asarray(states[k - 1], dtype=np.float64)[None], u, n=n)[0]
    c = in_contact(teacher, fine)
    j = int(np.argmax(c)) if np.any(c) else len(fine) - 1
    speed = float(max(0.0, -fine[j - 1][VZ], -fine[j][VZ]))
    return k, fine[j], speed


def land_on_pad(
    pad_xy: Sequence[float],
    *,
    radius: float = LANDER_PAD_RADIUS,
    touchdown_speed: float = LANDER_TOUCHDOWN_SPEED,
    max_tilt_deg: float = MAX_TILT_DEG,
    rest_speed: float = LANDER_REST_SPEED,
) -> SuccessFn:
    """Success of a lander trajectory: it touches down (``touchdown``) within ``radius`` of
    ``pad_xy``, slower than ``touchdown_speed`` vertically, tilted less than ``max_tilt_deg``,
    and at the final state stands within ``radius`` (hull below rest height + 0.1 m), slower
    than ``rest_speed`` and tilted less than ``max_tilt_deg``. Without a touch-down the
    touch-down figures are those of the final state and ``touchdown_step`` is −1."""
    from ...models.lander import REST_HEIGHT

    pad = np.asarray(pad_xy, dtype=np.float64)

    def success(teacher, states, controls):
        states = np.asarray(states, dtype=np.float64)
        td = touchdown(teacher, states, controls)
        end = states[-1]
        if td is None:
            step, s_td, v_td = -1, end, float(max(0.0, -end[VZ]))
        else:
            step, s_td, v_td = td
        e = {
            "touchdown_step": float(step),
            "touchdown_speed_mps": v_td,
            "touchdown_distance_m": float(np.linalg.norm(s_td[[X, Y]] - pad)),
            "touchdown_tilt_deg": _tilt_deg(s_td[QW : QW + 4]),
            "final_distance_m": float(np.linalg.norm(end[[X, Y]] - pad)),
            "final_height_m": float(end[Z]),
            "final_speed_mps": float(np.linalg.norm(end[[VX, VY, VZ]])),
            "final_tilt_deg": _tilt_deg(end[QW : QW + 4]),
        }
        ok = (
            td is not None
            and v_td <= touchdown_speed
            and e["touchdown_distance_m"] <= radius
            and e["touchdown_tilt_deg"] <= max_tilt_deg
            and e["final_distance_m"] <= radius
            and e["final_height_m"] <= REST_HEIGHT + 0.1
            and e["final_speed_mps"] <= rest_speed
            and e["final_tilt_deg"] <= max_tilt_deg
        )
        return bool(ok), e

    return success


def _lander_braking(
    rest_height: float, dt: float, mu: float, *, safe_speed: float, near: float, width: float
) -> Objective:
    """μ Σ_t σ((near − h_t)/width) · max(0, −(vz_t + min(0, a_t)·Δt) − safe_speed)²: the
    descent speed a super step would end with if the thrust fell short of the weight all
    through it (a_t = throttle_t · MAX_THRUST/MASS · R_zz(s_t) − g), penalized near the ground
    (h_t = z_t − rest_height), Δt = ``dt`` the super step. The plan's states see only the
    ends of the super steps, so without it a plan can cut the throttle in the last one
    before contact and touch down faster than any of its states shows."""
    import jax.numpy as jnp

    from ...models.lander import GRAVITY, MASS, MAX_THRUST
    from ..objectives import near_ground

    def fn(st, u):
        s = st[:-1]
        h = s[:, Z] - rest_height
        rzz = 1.0 - 2.0 * (s[:, QX] ** 2 + s[:, QY] ** 2)  # body z-axis, world z component
        a = u[:, 0] * (MAX_THRUST / MASS) * rzz - GRAVITY
        excess = jnp.maximum(0.0, -(s[:, VZ] + jnp.minimum(a, 0.0) * dt) - safe_speed)
        return jnp.sum(near_ground(h, near, width) * excess**2)

    return _term("braking", fn, mu)


def _lander_stoppable(rest_height: float, mu: float, *, accel: float, speed: float) -> Objective:
    """μ Σ_t max(0, −vz_t − √(speed² + 2·accel·h_t))²: descending faster than braking at
    ``accel`` (m/s², a margin below what the thrust can) could bring down to ``speed`` (m/s) by the
    ground, h_t = max(0, z_t − rest_height), every step after the start. Without it, plans
    sometimes dive through the thin band near the ground that the touch-down penalties watch
    between two super steps and crash (at 4-5 m/s) where the emulator cushions the impact."""
    import jax.numpy as jnp

    def fn(st, u):
        h = jnp.maximum(st[1:, Z] - rest_height, 0.0)
        vmax = jnp.sqrt(speed**2 + 2.0 * accel * h)
        return jnp.sum(jnp.maximum(0.0, -st[1:, VZ] - vmax) ** 2)

    return _term("stoppable", fn, mu)


def _lander_level(
    rest_height: float, mu: float, mu_drift: float, *, near: float, width: float
) -> Objective:
    """Σ_t σ((near − h_t)/width) · (μ (1 − R_zz(s_t)) + μ_drift (vx_t² + vy_t²)): tilted, or
    moving sideways, near the ground, every step after the start (h_t = z_t − rest_height).
    The success test judges the tilt at touch-down, which the final-state and along-the-way
    tilt terms watch only faintly, and a lander sliding sideways as it lands tips over its
    feet: without the term default landings touched down at 7-13° against the 15° tolerance
    (5 seeds) and 4 of 8 random pads failed at 16-21°."""
    import jax.numpy as jnp

    from ..objectives import near_ground, tilt

    k = mu_drift / mu

    def fn(st, u):
        s = st[1:]
        drift = s[:, VX] ** 2 + s[:, VY] ** 2
        low = near_ground(s[:, Z] - rest_height, near, width)
        return jnp.sum(low * (tilt(s[:, QW : QW + 4]) + k * drift))

    return _term("level", fn, mu)


#: reachable pads of ``land`` goals: at most this far (m) horizontally from the start
LAND_MAX_DISTANCE = 10.0
#: where ``land`` starts: above (x, y) = LAND_START_XY (m), at the goal's height and velocity
#: (LAND_START, the built-in task's: 10 m up, drifting 0.3 m/s in x and y, descending at 1)
LAND_START_XY = (2.0, -1.5)
LAND_START = (10.0, -0.3, 0.3, -1.0)  # height (m), vx, vy, vz (m/s)
#: the start's reachable range: height (m), horizontal speed at most (m/s), vertical velocity
#: (m/s, up positive); all inside the typical use the emulator is trained on (in flight 1-30 m
#: up, horizontal velocities of spread 2 m/s, vertical −1.5 ± 1.5 m/s)
LAND_HEIGHT = (5.0, 15.0)
LAND_MAX_SIDE_SPEED = 1.0
LAND_VZ = (-2.0, 0.5)


def land_task(
    pad: Sequence[float] = (0.0, 0.0),
    seconds: float = 10.0,
    description: str | None = None,
    start: Sequence[float] = LAND_START,
) -> Task:
    """``land`` on the pad at ``pad`` (x, y, m) from ``start`` (height m, vx, vy, vz m/s, above
    ``LAND_START_XY``) within ``seconds``; see ``tasks``."""
    from ...errors import ConfigError

    h, vx, vy, vz = (float(v) for v in start)
    dist = float(np.hypot(pad[0] - LAND_START_XY[0], pad[1] - LAND_START_XY[1]))
    if dist > LAND_MAX_DISTANCE:
        raise ConfigError(
            f"goal unreachable: the pad is {dist:.3g} m from the start, land goals reach "
            f"{LAND_MAX_DISTANCE:g} m"
        )
    if not LAND_HEIGHT[0] <= h <= LAND_HEIGHT[1]:
        raise ConfigError(
            f"goal out of range: a start {h:g} m up, land starts {LAND_HEIGHT[0]:g}-"
            f"{LAND_HEIGHT[1]:g} m up"
        )
    if np.hypot(vx, vy) > LAND_MAX_SIDE_SPEED or not LAND_VZ[0] <= vz <= LAND_VZ[1]:
        raise ConfigError(
            f"goal out of range: a start moving ({vx:g}, {vy:g}, {vz:g}) m/s, land starts "
            f"at most {LAND_MAX_SIDE_SPEED:g} m/s sideways and {LAND_VZ[0]:g} to "
            f"{LAND_VZ[1]:g} m/s vertically"
        )
    return _land(tuple(float(v) for v in pad[:2]), (h, vx, vy, vz), seconds, description)


def tasks() -> list[Task]:
    land = land_task(
        description=(
            "from 10 m up, 2.5 m off the pad and drifting (0.4 m/s sideways, 1 m/s down), "
            "land on the pad within 10 s (80 super steps): " + _TOLERANCES
        )
    )
    # iLQR's feedback law lands it in ~1 s, 5 seeds of 5 (gradient MPC: ~6 s, 4 of 5); the
    # family's random pads stay with gradient MPC: iLQR lands on 49 of 50 (goal seed 10) and
    # 46 of 50 (seed 11) in ~1.5 s, gradient MPC on 49 of 50 (seed 10) and on 3 of iLQR's 4
    # misses of seed 11 (low starts far from the pad, touching down hard), in 30-60 s
    return [dataclasses.replace(land, method="ilqr")]


_TOLERANCES = (
    f"touch down within {LANDER_PAD_RADIUS:g} m of the pad centre, slower than "
    f"{LANDER_TOUCHDOWN_SPEED:g} m/s vertically, tilted less than {MAX_TILT_DEG:g}°, "
    f"and stand there at the end, within {LANDER_PAD_RADIUS:g} m, slower than "
    f"{LANDER_REST_SPEED:g} m/s, tilted less than {MAX_TILT_DEG:g}°"
)


def _random_goal(rng) -> list[float]:
    """A pad anywhere within 5 m of the origin (uniform over the disc), from a start uniform
    over the documented range (height, horizontal velocity over its disc, vertical)."""
    r, a = 5.0 * np.sqrt(rng.uniform()), rng.uniform(0.0, 2 * np.pi)
    rv, av = LAND_MAX_SIDE_SPEED * np.sqrt(rng.uniform()), rng.uniform(0.0, 2 * np.pi)
    return [
        float(r * np.cos(a)),
        float(r * np.sin(a)),
        float(rng.uniform(*LAND_HEIGHT)),
        float(rv * np.cos(av)),
        float(rv * np.sin(av)),
        float(rng.uniform(*LAND_VZ)),
    ]


def _land(
    pad: tuple[float, float], start: tuple[float, ...], seconds: float, description: str | None
) -> Task:
    """``land``. Besides the final-state terms, the objective has dense guides along the way
    (drift towards the pad, a descent rate falling with height, v*(h) = −(0.45 + 0.45·h) m/s
    blended to 0 on the ground, staying upright) and, within ~1 m of the ground, soft
    penalties on descending faster than 0.5 m/s at the super steps' ends and at the end of a
    super step with the thrust short of the weight (``_lander_braking``), and everywhere a
    penalty on descending faster than braking at 1.2 m/s² (under half the 2.7 m/s² that full
    thrust leaves over the weight) could stop by the ground (``_lander_stoppable``). The
    descent guide is steep enough that plans reach the ground with seconds to spare (with a
    gentler one, 0.4 + 0.3·h at weight 0.2 and the near-ground penalty over ~2 m, plans crept
    down and touched down hard in the last super steps, 1-2 of 5 seeds)."""
    from ...models.lander import HOVER

    dt = make("lander").spec.dt_super
    T = max(1, round(seconds / dt))  # 80 super steps = 10 s
    h, vx, vy, vz = start
    x0, y0 = LAND_START_XY
    start = named_state("lander", x=x0, y=y0, z=h, qw=1.0, vx=vx, vy=vy, vz=vz)
    target = _pad_state(pad)
    return Task(
        name="land",
        model="lander",
        horizon=T,
        start=start,
        objective=land_objective(pad),
        success=land_on_pad(pad),
        nominal=(float(HOVER), 0.0, 0.0, 0.0),  # hover throttle, attitude jets off
        closed_loop=True,  # 10 s of thrust without feedback drifts: open loop never lands
        # every 5: touched down tilted 15.6° (tolerance 15°), seed 0; every 2: 17 of 24 random
        # pads (goal seeds 0-2), the misses tilted or hard touch-downs; every 1: 21 of 24
        replan_every=1,
        description=description
        or (
            f"from {h:g} m up at ({x0:g}, {y0:g}) m, moving ({vx:g}, {vy:g}, {vz:g}) m/s, "
            f"land on a pad at ({pad[0]:g}, {pad[1]:g}) m within {T * dt:g} s ({T} super "
            "steps): " + _TOLERANCES
        ),
        target=tuple(float(v) for v in target),
    )


def _pad_state(pad):
    """The lander at rest, upright, on the pad ``pad`` (x, y; numpy, or traced jax)."""
    from ...models.lander import REST_HEIGHT

    base = named_state("lander", z=REST_HEIGHT, qw=1.0)
    return with_components(base, {X: pad[0], Y: pad[1]})


def land_objective(pad, horizon: int | None = None) -> Objective:
    """The objective of ``land`` on ``pad`` (x, y, m; may be traced); it does not depend on
    the horizon."""
    from ...models.lander import REST_HEIGHT

    dt = make("lander").spec.dt_super
    target = _pad_state(pad)
    eye = np.eye(len(target))
    return (
        _state(target, 1.0, eye[X] + eye[Y] + 10 * eye[Z])  # 1/m²
        + _state(target, 0.05, eye[X] + eye[Y], along_the_way=True)
        + _descent(Z, VZ, REST_HEIGHT, 0.5, touchdown_speed=0.45, rate=0.45)
        + _vel((VX, VY, VZ), 2.0)
        + _vel((WX, WY, WZ), 0.5)
        + _tilt(QW, 20.0)
        + _tilt(QW, 2.0, along_the_way=True)
        + _touchdown(Z, VZ, REST_HEIGHT, 2.0, safe_speed=0.5, near=0.8, width=0.25)
        + _lander_braking(REST_HEIGHT, dt, 2.0, safe_speed=0.5, near=0.8, width=0.25)
        + _lander_stoppable(REST_HEIGHT, 5.0, accel=1.2, speed=0.5)
        + _lander_level(REST_HEIGHT, 10.0, 2.0, near=0.8, width=0.25)
        + _effort(0.02, (0.01, 1.0, 1.0, 1.0))  # mostly on the attitude jets
    )


#: goal families: task name -> GoalFamily
GOALS = {
    "land": GoalFamily(
        f"X,Y[,H,VX,VY,VZ]: the pad's centre (m), within {LAND_MAX_DISTANCE:g} m of "
        f"({LAND_START_XY[0]:g}, {LAND_START_XY[1]:g}), and the start there: H m up "
        f"({LAND_HEIGHT[0]:g}-{LAND_HEIGHT[1]:g}, default {LAND_START[0]:g}), moving (VX, VY, "
        f"VZ) m/s (at most {LAND_MAX_SIDE_SPEED:g} sideways, VZ {LAND_VZ[0]:g} to "
        f"{LAND_VZ[1]:g}; default {LAND_START[1]:g},{LAND_START[2]:g},{LAND_START[3]:g}); "
        "landed within 10 s",
        lambda v, seconds: land_task(v[:2], 10.0 if seconds is None else seconds, start=v[2:]),
        6,
        _random_goal,
        land_objective,
        defaults=LAND_START,
        # a 2x64 policy lands on 50 of 50 random pads (goal seed 10) as the 2x128 does, its
        # control step in plays on the teacher 9.8 µs against 11.6 (issue 16's 10 µs)
        policy_hidden=(64, 64),
    )
}
