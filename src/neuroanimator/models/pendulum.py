"""The paper's first model: a planar 3-link pendulum."""

from __future__ import annotations

from importlib import resources

import numpy as np

from .base import ModelSpec, Reflection, _xp
from .mjcf import MjcfTeacher, load_mjcf
from .sampling import held_pushes, held_values

LINK = 0.5  # m, each link (see assets/pendulum.xml)


class Pendulum(MjcfTeacher):
    """Planar 3-link pendulum: three 0.5 m, 1 kg links hinged in the vertical x-z plane under
    gravity, viscous joint friction, a motor at each joint (15, 8 and 3 N·m at |u| = 1) and an
    external planar force (x, z) on each link's centre of mass. State: 3 joint angles (relative,
    0 = hanging straight down) and 3 joint velocities. Joint friction: viscous, 0.2 N·m·s/rad.
    Simulator: MuJoCo RK4 at 12.5 ms, the cheapest step dividing the 50 ms super step whose
    2 s rollouts stay within 1 % of the length, at the median and the 90th percentile, of RK4
    at 2.5 ms (16.7 ms misses the 90th percentile); default super step 4 steps = 50 ms.

    Typical use, as sampled for training and evaluation:
    - states: 25 % near hanging at rest (angles and velocities within a few hundredths), 75 %
      with every joint angle uniform over the full circle and velocities normal with standard
      deviations 3, 4, 4 rad/s (joints 1-3), so raised poses and full turns are covered;
    - controls: piecewise constant, each joint holding a value for 1-8 super steps; a value is
      uniform in [-1, 1] (50 %), saturated at ±1 (20 %) or zero (30 %), so smooth and
      bang-bang controllers, as control synthesis produces, are both in range;
    - forces: pushes on each link, piecewise constant over 1-6 super steps, active 30 % of the
      time with each component normal with standard deviation 8 N, zero otherwise.
    """

    VEL_STD = (3.0, 4.0, 4.0)
    point_names = ("tip of link 1", "tip of link 2", "tip of link 3")
    FORCE_STD = 8.0

    def __init__(self, nthread: int | None = None):
        xml = resources.files("neuroanimator.models") / "assets" / "pendulum.xml"
        model = load_mjcf(str(xml))
        bodies = ("link1", "link2", "link3")
        super().__init__(
            model, force_bodies=tuple((b, c) for b in bodies for c in (0, 2)), nthread=nthread
        )
        self.spec = ModelSpec(
            name="pendulum",
            state_names=("q1", "q2", "q3", "qd1", "qd2", "qd3"),
            control_names=("tau1", "tau2", "tau3"),
            force_names=tuple(f"{b}_f{ax}" for b in bodies for ax in ("x", "z")),
            control_low=(-1.0, -1.0, -1.0),
            control_high=(1.0, 1.0, 1.0),
            force_scale=(self.FORCE_STD,) * 6,
            angle_state=(0, 1, 2),
            dt=float(model.opt.timestep),
            n=4,
            length=3 * LINK,
            integrator="RK4",
        )

    # ---- typical use ------------------------------------------------------------------------
    def sample_states(self, rng, batch):
        s = np.empty((batch, 6))
        rest = rng.random(batch) < 0.25
        s[:, :3] = rng.uniform(-np.pi, np.pi, size=(batch, 3))
        s[:, 3:] = rng.normal(size=(batch, 3)) * np.asarray(self.VEL_STD)
        s[rest] = rng.normal(scale=0.03, size=(int(rest.sum()), 6))
        return s

    outside_description = (
        "Spinning at twice the typical speed: joint velocities of twice the typical spread, "
        "none at rest."
    )

    def sample_states_outside(self, rng, batch):
        """See ``outside_description``."""
        s = np.empty((batch, 6))
        s[:, :3] = rng.uniform(-np.pi, np.pi, size=(batch, 3))
        s[:, 3:] = rng.normal(size=(batch, 3)) * 2.0 * np.asarray(self.VEL_STD)
        return s

    def sample_controls(self, rng, batch, steps):
        return held_values(rng, batch, steps, 3, 8)

    def sample_forces(self, rng, batch, steps):
        return held_pushes(rng, batch, steps, 3, 2, self.FORCE_STD, 0.3, 6)

    def reflection(self) -> Reflection:
        """The mirror image in the vertical y-z plane (x -> -x): every angle, velocity and
        motor torque changes sign, and so does the x component of every push."""
        return Reflection(
            state_index=tuple(range(6)),
            state_sign=(-1.0,) * 6,
            control_index=(0, 1, 2),
            control_sign=(-1.0,) * 3,
            force_index=tuple(range(6)),
            force_sign=(-1.0, 1.0) * 3,
        )

    # ---- encodings and points ---------------------------------------------------------------
    def features(self, x):
        """sin/cos of the relative and absolute link angles, now and extrapolated to mid-step,
        and the joint velocities: (..., 6) -> (..., 27)."""
        xp = _xp(x)

        def combos(q):
            q1, q2, q3 = q[..., 0:1], q[..., 1:2], q[..., 2:3]
            return xp.concatenate([q1, q2, q3, q1 + q2, q1 + q2 + q3, q2 + q3], axis=-1)

        a = combos(x[..., :3])
        # the same angles extrapolated to mid-step at constant velocity: where the links will
        # be during the super step, which a small network cannot work out by itself
        am = a + combos(x[..., 3:]) * (0.5 * self.spec.dt_super)
        return xp.concatenate([xp.sin(a), xp.cos(a), xp.sin(am), xp.cos(am), x[..., 3:]], -1)

    def points(self, s):
        """Link tips: (..., 6) -> (..., 3, 3), hinge 1 at the origin, x right, z up."""
        xp = _xp(s)
        phi = xp.cumsum(s[..., :3], axis=-1)
        dx = -LINK * xp.sin(phi)
        dz = -LINK * xp.cos(phi)
        x = xp.cumsum(dx, axis=-1)
        z = xp.cumsum(dz, axis=-1)
        return xp.stack([x, xp.zeros_like(x), z], axis=-1)
