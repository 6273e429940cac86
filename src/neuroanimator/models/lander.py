"""The paper's lunar lander: a rigid body with a main thruster and attitude jets."""

from __future__ import annotations

from importlib import resources

import numpy as np

from .base import ModelSpec, _xp
from .freebody import FreeBodyFrame, FreeBodyLayout, quat_to_mat, random_quat_tilt
from .mjcf import MjcfTeacher, load_mjcf
from .sampling import held_pushes, held_values

GRAVITY = 1.62  # m/s², lunar
REST_HEIGHT = 1.22  # m, hull centre above the ground standing on its feet
FEATURE_CEILING = 10.0  # m: the network encoding's height stops here (see Lander.features)
CLEARANCE_CEILING = 2.0  # m: and its clearances here
MAX_THRUST = 2430.0  # N (assets/lander.xml)
MASS = 560.0  # kg
HOVER = MASS * GRAVITY / MAX_THRUST  # throttle that balances the weight, ≈ 0.37
#: hull box corners and the four feet, body frame (m): the key points of the error metric
POINTS = np.array(
    [[x, y, z] for x in (-0.6, 0.6) for y in (-0.6, 0.6) for z in (-0.5, 0.5)]
    + [[x, y, -1.1] for x in (-1.1, 1.1) for y in (-1.1, 1.1)],
    dtype=np.float64,
)
#: how far below each key point the lander's surface reaches (the feet are spheres of 0.12 m)
POINT_RADII = np.array([0.0] * 8 + [0.12] * 4, dtype=np.float64)


def _throttle(rng, batch, steps, max_hold, p, mean, sd) -> np.ndarray:
    """(batch, steps, 1) throttle held 1..``max_hold`` super steps: uniform, off or full, or
    near hover (normal around ``mean``, standard deviation ``sd``, clipped to [0, 1]), with
    probabilities ``p`` (see ``held_values``)."""
    main = held_values(rng, batch, steps, 1, max_hold, 0.0, 1.0, p=p, rest=HOVER)
    near = rng.normal(mean, sd, size=main.shape)
    return np.where(main == HOVER, np.clip(near, 0.0, 1.0), main)


class Lander(FreeBodyFrame, MjcfTeacher):
    """Lunar lander: a 560 kg rigid body (a 1.2 m × 1.2 m × 1 m hull on four splayed legs with
    round feet, 2.4 m across) in lunar gravity, 1.62 m/s². A main thruster along the body axis
    (throttle in [0, 1] × 2430 N, 2.5 × the weight; hover at ≈ 0.37) and three attitude jets,
    one per body axis, each pushing both ways (in [-1, 1] × 300 N·m). The feet and hull touch
    down on flat ground with Coulomb friction (μ = 0.8) and compliant contacts standing in for
    the legs' shock absorbers. Forces: a push (x, y, z) on the hull.
    State (13): position, quaternion (renormalized after every emulated step), world linear
    velocity, body angular velocity. Simulator: MuJoCo implicitfast at 2.5 ms (2 s rollouts stay
    within 1 % of the length of 0.625 ms, median and 90th percentile; 5 ms misses the 90th
    percentile); super step 50 steps = 0.125 s.

    Typical use, as sampled: the first ``LANDING_FRACTION`` (20 %) of every batch are landing
    approaches, what a landing controller flies: 0.1-3 m above the rest height, nearly upright
    (tilt 0.05 rad), descending slowly (0-1.5 m/s, uniform), drifting little (0.5 m/s) and
    turning little (0.1 rad/s), with the throttle held 1-4 super steps near hover (75 %, normal
    around HOVER + 0.02, standard deviation 0.06), uniform (15 %) or off or full (10 %) and the
    attitude jets small (within ±0.5, idle half the time); so touch-downs at controlled speeds
    and the contact transition under thrust are well covered. Of the rest, 35 % stand on or
    just above the ground (up to 1 m, slow) and 65 % fly at 1-30 m, tilt normal with standard
    deviation 0.2 rad, horizontal velocity normal (2 m/s), vertical velocity normal around a
    descent of 1.5 m/s, angular velocity normal (0.3 rad/s), throttle piecewise constant over
    1-6 super steps: near hover (30 %), uniform (40 %), off or full (30 %), attitude jets
    uniform (35 %), full either way (15 %) or idle (50 %); so descents, hovering, attitude
    manoeuvres, touch-downs and hard landings all occur. All anywhere within ±50 m, heading
    uniform. Pushes of standard deviation 150 N act 20 % of the time. ``sample_states`` and
    ``sample_controls`` agree on which rows are approaches (the first
    ``landing_rows(batch)``), so drawing both for one batch pairs approach states with
    approach throttles.
    """

    point_names = tuple(f"hull corner {i + 1}" for i in range(8)) + tuple(
        f"foot {i + 1}" for i in range(4)
    )
    frame_layout = FreeBodyLayout(pos=0, quat=3, linvel=7, angvel=10, force_vectors=((0, 3),))
    FORCE_STD = 150.0

    def __init__(self, nthread: int | None = None):
        xml = resources.files("neuroanimator.models") / "assets" / "lander.xml"
        model = load_mjcf(str(xml))
        super().__init__(model, force_bodies=tuple(("hull", c) for c in range(3)), nthread=nthread)
        self.spec = ModelSpec(
            name="lander",
            state_names=(
                "x",
                "y",
                "z",
                "qw",
                "qx",
                "qy",
                "qz",
                "vx",
                "vy",
                "vz",
                "wx",
                "wy",
                "wz",
            ),  # fmt: skip
            control_names=("main", "jet_roll", "jet_pitch", "jet_yaw"),
            force_names=("push_x", "push_y", "push_z"),
            control_low=(0.0, -1.0, -1.0, -1.0),
            control_high=(1.0, 1.0, 1.0, 1.0),
            force_scale=(self.FORCE_STD,) * 3,
            angle_state=(),
            dt=float(model.opt.timestep),
            n=50,
            length=2.4,
            integrator="IMPLICITFAST",
        )

    # ---- typical use ------------------------------------------------------------------------
    #: share of every sampled batch (its first rows) that are landing approaches
    LANDING_FRACTION = 0.2

    def landing_rows(self, batch: int) -> int:
        """How many of the first rows of a sampled batch of ``batch`` are landing approaches."""
        return int(round(self.LANDING_FRACTION * batch))

    def sample_states(self, rng, batch):
        """(batch, 13) typical states: the first ``landing_rows(batch)`` landing approaches,
        the rest on the ground (35 %) or in flight (65 %); see the class docstring."""
        k = self.landing_rows(batch)
        s = np.zeros((batch, 13))
        s[:k] = self._approach_states(rng, k)
        s[k:] = self._free_states(rng, batch - k)
        return s

    outside_description = "In flight 35-45 m up (typical use flies at most 30 m up)."

    def sample_states_outside(self, rng, batch):
        """See ``outside_description``."""
        s = self._free_states(rng, batch)
        s[:, 2] = rng.uniform(35.0, 45.0, batch)
        return s

    def _approach_states(self, rng, batch):
        s = np.zeros((batch, 13))
        s[:, 0:2] = rng.uniform(-50, 50, size=(batch, 2))
        s[:, 2] = REST_HEIGHT + rng.uniform(0.1, 3.0, batch)
        s[:, 3:7] = random_quat_tilt(rng, rng.uniform(-np.pi, np.pi, batch), 0.05)
        s[:, 7:9] = rng.normal(scale=0.5, size=(batch, 2))
        s[:, 9] = -rng.uniform(0.0, 1.5, batch)
        s[:, 10:13] = rng.normal(scale=0.1, size=(batch, 3))
        return s

    def _free_states(self, rng, batch):
        s = np.zeros((batch, 13))
        ground = rng.random(batch) < 0.35
        psi = rng.uniform(-np.pi, np.pi, batch)
        s[:, 0:2] = rng.uniform(-50, 50, size=(batch, 2))
        s[:, 2] = np.where(
            ground, REST_HEIGHT + rng.uniform(0, 1.0, batch), rng.uniform(1.0, 30.0, batch)
        )
        tilt = np.where(ground, 0.05, 0.2)
        s[:, 3:7] = random_quat_tilt(rng, psi, tilt)
        vscale = np.where(ground, 0.3, 1.0)[:, None]
        s[:, 7:9] = rng.normal(scale=2.0, size=(batch, 2)) * vscale
        s[:, 9] = (rng.normal(-1.5, 1.5, batch)) * vscale[:, 0]
        s[:, 10:13] = rng.normal(scale=0.3, size=(batch, 3)) * vscale * tilt[:, None] / 0.2
        return s

    def sample_controls(self, rng, batch, steps):
        """(batch, steps, 4) typical controls: approach throttles and small attitude jets for
        the first ``landing_rows(batch)`` rows, the general mix for the rest."""
        k = self.landing_rows(batch)
        # approaches: mostly near hover (a little above, to brake), sometimes anything
        main_a = _throttle(rng, k, steps, 4, (0.15, 0.1, 0.75), HOVER + 0.02, 0.06)
        jets_a = held_values(rng, k, steps, 3, 4, -0.5, 0.5, p=(0.4, 0.1, 0.5))
        main = _throttle(rng, batch - k, steps, 6, (0.4, 0.3, 0.3), HOVER, 0.08)
        jets = held_values(rng, batch - k, steps, 3, 6, -1.0, 1.0, p=(0.35, 0.15, 0.5))
        return np.concatenate(
            [np.concatenate([main_a, jets_a], axis=-1), np.concatenate([main, jets], axis=-1)],
            axis=0,
        )

    def sample_forces(self, rng, batch, steps):
        return held_pushes(rng, batch, steps, 1, 3, self.FORCE_STD, 0.2, 6)

    # ---- encodings and points ---------------------------------------------------------------
    #: 3: the clearances joined the encoding (2: the height feature stops at
    #: ``FEATURE_CEILING``; 1: the height itself)
    encoding_version = 3

    def features(self, x):
        """Height (capped at ``FEATURE_CEILING``), tilt (rotation matrix of the heading-free
        quaternion), heading-frame velocity, body angular velocity, and the clearance of the
        lowest point of the lander (a foot's sphere or a hull corner) above the ground, now and
        ballistically at the end of the super step (z + vz·Δt), both capped at
        ``CLEARANCE_CEILING``: (..., 13) -> (..., 18).

        Nothing in the lander's dynamics depends on its height far above the ground (gravity
        is uniform, there is no air), so the encoding does not either: a lander 40 m up is
        emulated as one 10 m up, which typical use (at most 30 m) covers. Below the ceiling
        the height tells the network where the ground is; no point of the lander reaches it
        within a super step from the ceiling below ~65 m/s. Where the ground is for the lowest
        point is the minimum over twelve points turned by the tilt, a kink a small network
        forms poorly from the height and the tilt; the clearances give it directly, at a
        resolution near the ground that the height, spread over 30 m of typical use, lacks.
        Without them (encoding version 2) the emulator's one-step vertical speed along a
        landing planned through it erred by 0.36-0.40 m/s 0.4-0.6 m above touch-down, and its
        median held-out error at 1 / 2 s was 1.89 / 7.38 %; with them, on the same data and
        schedule, 1.53 / 5.91 % (1.34 / 5.46 % after an unrolled stage; benchmarks/RESULTS.md,
        Truck and lander)."""
        xp = _xp(x)
        f = self.free_features(x)
        L = self.frame_layout
        z = x[..., L.pos + 2 : L.pos + 3]
        # the world z of each key point relative to the hull centre: R's last row times it
        zrow = quat_to_mat(x[..., L.quat : L.quat + 4])[..., 2, :]
        # the constants in the state's own precision (a float32 step stays float32, and a
        # float64 export traces no mixed-precision op)
        points, radii = (xp.asarray(a, dtype=zrow.dtype) for a in (POINTS.T, POINT_RADII))
        low = z + xp.min(zrow @ points - radii, axis=-1, keepdims=True)
        end = low + x[..., L.linvel + 2 : L.linvel + 3] * self.spec.dt_super
        return xp.concatenate(
            [
                xp.minimum(f[..., :1], FEATURE_CEILING),
                f[..., 1:],
                xp.minimum(low, CLEARANCE_CEILING),
                xp.minimum(end, CLEARANCE_CEILING),
            ],
            axis=-1,
        )

    def control_features(self, x, u):
        """The controls and the main thrust as a vector in the heading frame, along the body
        axis as it points at mid-step (turned by the current angular velocity for Δt/2) and
        scaled by the throttle: (..., 4) -> (..., 7). The velocity change is nearly linear in
        it, which a small network cannot otherwise form as a product of state and control."""
        xp = _xp(x)
        L = self.frame_layout
        R = quat_to_mat(x[..., L.quat : L.quat + 4])
        w = x[..., L.angvel : L.angvel + 3]
        h = 0.5 * self.spec.dt_super
        # e_z + (ω × e_z)·Δt/2 in the body frame, then into the heading frame
        body = xp.stack([h * w[..., 1], -h * w[..., 0], xp.ones_like(w[..., 0])], axis=-1)
        axis = (R @ body[..., None])[..., 0]
        return xp.concatenate([u, axis * u[..., :1]], axis=-1)

    def points(self, s):
        """Hull corners and feet: (..., 13) -> (..., 12, 3)."""
        return self.body_points(s, POINTS)
