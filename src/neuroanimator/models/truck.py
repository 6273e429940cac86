"""The paper's truck: a rigid chassis on four wheels, driven and steered on flat ground."""

from __future__ import annotations

from importlib import resources

import numpy as np

from .base import ModelSpec, _xp
from .freebody import FreeBodyFrame, FreeBodyLayout, random_quat_tilt
from .mjcf import MjcfTeacher, load_mjcf
from .sampling import held_pushes, held_values

WHEEL_RADIUS = 0.38  # m (assets/truck.xml)
WHEELBASE = 2.7  # m
RIDE_HEIGHT = 0.3788  # m, chassis origin above the ground at rest (contact penetration included)
#: corners of the chassis frame box, body frame (m): the key points of the error metric
CORNERS = np.array(
    [[x, y, z] for x in (-2.0, 2.0) for y in (-0.75, 0.75) for z in (0.0, 0.4)], dtype=np.float64
)


class Truck(FreeBodyFrame, MjcfTeacher):
    """Truck: a 1570 kg rigid chassis (4 m × 1.5 m frame, a cab over the front axle) on four
    0.38 m wheels on flat ground, with Coulomb tire-ground friction (μ = 0.9, compliant
    contacts), rear-wheel drive (one motor on both rear wheels, up to 600 N·m per wheel, forward
    and reverse; viscous rolling resistance on every wheel, so full drive tops out at 10 m/s)
    and a steerable front axle (a damped position servo turns it to ctrl × 0.5 rad). Controls:
    drive in [-1, 1], steering in [-1, 1]. Forces: a horizontal push (x, y) on the chassis.
    State (19): chassis position, quaternion, steering angle; chassis linear (world) and angular
    (body) velocity, steering rate and the four wheel spin rates. Wheel spin angles do not
    change the dynamics and are not in the state. Simulator: MuJoCo implicitfast at 2.5 ms (2 s
    rollouts stay within 1 % of the length of 0.625 ms, median and 90th percentile; 5 ms misses
    the 90th percentile); super step 100 steps = 0.25 s.

    Typical use, as sampled: a truck on the ground anywhere within ±50 m, heading uniform,
    driving at a forward speed uniform in [-3, 9] m/s with a small sideslip, its yaw rate that
    of its steering angle (uniform within ±0.5 rad) plus noise, wheels rolling (with a little
    slip); 15 % start at rest. Drive and steering commands are piecewise constant over 1-8 super
    steps (uniform 50 %, full lock or full throttle 20 %, released 30 %), so cruising, turning,
    braking, reversing and sliding at full lock all occur; pushes of standard deviation 1500 N
    act on the chassis 20 % of the time. (Spinning out at speed is chaotic — a change of 1e-6 in
    the start changes the outcome — and, above 8 m/s, outside typical use.)
    """

    point_names = tuple(f"chassis corner {i + 1}" for i in range(8))
    frame_layout = FreeBodyLayout(pos=0, quat=3, linvel=8, angvel=11, force_vectors=((0, 2),))
    FORCE_STD = 1500.0

    def __init__(self, nthread: int | None = None):
        xml = resources.files("neuroanimator.models") / "assets" / "truck.xml"
        model = load_mjcf(str(xml))
        super().__init__(
            model,
            force_bodies=(("chassis", 0), ("chassis", 1)),
            nthread=nthread,
            qpos_keep=tuple(range(8)),  # free joint (7) and steering; not the wheel angles
        )
        self.spec = ModelSpec(
            name="truck",
            state_names=(
                "x",
                "y",
                "z",
                "qw",
                "qx",
                "qy",
                "qz",
                "steer",
                "vx",
                "vy",
                "vz",
                "wx",
                "wy",
                "wz",
                "steer_rate",
                "spin_fl",
                "spin_fr",
                "spin_rl",
                "spin_rr",
            ),  # fmt: skip
            control_names=("drive", "steering"),
            force_names=("push_x", "push_y"),
            control_low=(-1.0, -1.0),
            control_high=(1.0, 1.0),
            force_scale=(self.FORCE_STD,) * 2,
            angle_state=(),
            dt=float(model.opt.timestep),
            n=100,
            length=4.0,
            integrator="IMPLICITFAST",
        )

    # ---- typical use ------------------------------------------------------------------------
    def sample_states(self, rng, batch):
        return self._states(rng, batch)

    outside_description = "Typical starts, but driving at 15 m/s (typical use: -3 to 9 m/s)."

    def sample_states_outside(self, rng, batch):
        """See ``outside_description``."""
        return self._states(rng, batch, fixed_speed=15.0)

    def _states(self, rng, batch, fixed_speed: float | None = None):
        """Typical states; with ``fixed_speed``, every one moving at that forward speed (the
        random draws are the same either way)."""
        s = np.zeros((batch, self.spec.nstate))
        psi = rng.uniform(-np.pi, np.pi, batch)
        s[:, 0:2] = rng.uniform(-50, 50, size=(batch, 2))
        s[:, 2] = RIDE_HEIGHT + rng.normal(scale=0.002, size=batch)
        s[:, 3:7] = random_quat_tilt(rng, psi, 0.004)
        steer = rng.uniform(-0.5, 0.5, batch)
        s[:, 7] = steer
        speed = rng.uniform(-3.0, 9.0, batch)
        slip = rng.normal(scale=0.3, size=batch)
        rest = rng.random(batch) < 0.15
        if fixed_speed is not None:
            speed[:], rest[:] = fixed_speed, False
        speed[rest] = 0.0
        slip[rest] = 0.0
        c, sn = np.cos(psi), np.sin(psi)
        s[:, 8] = c * speed - sn * slip
        s[:, 9] = sn * speed + c * slip
        s[:, 10] = rng.normal(scale=0.02, size=batch)
        s[:, 11:13] = rng.normal(scale=0.02, size=(batch, 2))
        s[:, 13] = speed * np.tan(steer) / WHEELBASE + rng.normal(scale=0.1, size=batch)
        s[:, 14] = rng.normal(scale=0.05, size=batch)
        roll = speed / WHEEL_RADIUS
        s[:, 15:19] = roll[:, None] * (1 + rng.normal(scale=0.03, size=(batch, 4)))
        s[rest, 11:] = 0.0
        return s

    def sample_controls(self, rng, batch, steps):
        return held_values(rng, batch, steps, 2, 8)

    def sample_forces(self, rng, batch, steps):
        return held_pushes(rng, batch, steps, 1, 2, self.FORCE_STD, 0.2, 6)

    # ---- encodings and points ---------------------------------------------------------------
    def features(self, x):
        """Height, tilt (rotation matrix of the heading-free quaternion), heading-frame velocity,
        body angular velocity, steering angle and rate, wheel spin rates: (..., 19) -> (..., 22)."""
        xp = _xp(x)
        return xp.concatenate([self.free_features(x), x[..., 7:8], x[..., 14:19]], axis=-1)

    def points(self, s):
        """Chassis frame corners: (..., 19) -> (..., 8, 3)."""
        return self.body_points(s, CORNERS)
