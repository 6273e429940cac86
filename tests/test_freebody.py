"""Free rigid bodies (truck, lander): quaternion algebra, the body-frame operators, the
symmetry they remove (for the teacher within contact noise, for the emulator exactly) and each
model's physics against simple oracles."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import check_window_loss, inputs, randomize

import neuroanimator as na
from neuroanimator.emulator.train import init_emulator
from neuroanimator.models import freebody as fb
from neuroanimator.models.mjcf import MjcfTeacher

FREE = ("truck", "lander")


@pytest.fixture(scope="module", params=FREE)
def teacher(request):
    return na.models.make(request.param)


def _point_err(t, a, b):
    return np.linalg.norm(np.asarray(t.points(a)) - np.asarray(t.points(b)), axis=-1).max(-1)


# ---- quaternions ------------------------------------------------------------------------------
def test_quaternion_helpers_match_mujoco():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    p = rng.normal(size=(20, 4))
    p /= np.linalg.norm(p, axis=-1, keepdims=True)
    for i in range(20):
        m = np.zeros(9)
        mujoco.mju_quat2Mat(m, q[i])
        np.testing.assert_allclose(fb.quat_to_mat(q[i]), m.reshape(3, 3), atol=1e-12)
        r = np.zeros(4)
        mujoco.mju_mulQuat(r, q[i], p[i])
        np.testing.assert_allclose(fb.quat_mul(q[i], p[i]), r, atol=1e-12)
    psi = rng.uniform(-np.pi, np.pi, 20)
    np.testing.assert_allclose(fb.heading(fb.yaw_quat(psi)), psi, atol=1e-12)
    # heading is that of the body x axis on the ground, whatever the tilt
    qt = fb.random_quat_tilt(rng, psi, 0.3)
    x_axis = fb.quat_to_mat(qt)[:, :, 0]
    np.testing.assert_allclose(fb.heading(qt), np.arctan2(x_axis[:, 1], x_axis[:, 0]), atol=1e-9)


# ---- the frame operators ---------------------------------------------------------------------
def test_local_state_is_invariant_to_the_symmetry(teacher):
    """Turning about the vertical and moving horizontally changes nothing in the local frame."""
    s0, u, f = inputs(teacher, 16, 1, seed=1)
    x, xu, xf = teacher.to_local(s0, u[:, 0], f[:, 0])
    for angle, shift in ((0.7, (3.0, -4.0)), (-2.9, (-120.0, 55.0)), (np.pi, (0.0, 0.0))):
        xr, xur, xfr = teacher.to_local(
            teacher.transform_states(s0, angle, shift),
            u[:, 0],
            teacher.transform_forces(f[:, 0], angle),
        )
        np.testing.assert_allclose(xr, x, atol=1e-9)
        np.testing.assert_allclose(xfr, xf, atol=1e-9)
        np.testing.assert_array_equal(xur, xu)
    L = teacher.frame_layout
    assert np.all(x[:, L.pos : L.pos + 2] == 0)  # horizontal position removed
    assert np.all(x[:, L.quat] >= 0)  # one sign of the quaternion
    np.testing.assert_allclose(fb.heading(x[:, L.quat : L.quat + 4]), 0, atol=1e-9)


def test_local_next_round_trip_and_backends(teacher):
    s0, u, f = inputs(teacher, 16, 1, seed=2)
    s1 = teacher.simulate(s0, u, f)[:, 1]
    y = teacher.to_local_next(s0, s1)
    back = teacher.to_global(s0, y)
    np.testing.assert_allclose(back, s1, atol=1e-9)
    # the local change as the body sees it does not depend on where the body is
    a, sh = 1.3, (40.0, -7.0)
    yr = teacher.to_local_next(
        teacher.transform_states(s0, a, sh), teacher.transform_states(s1, a, sh)
    )
    np.testing.assert_allclose(yr, y, atol=1e-9)
    # jax agrees with numpy and differentiates
    yj = jax.vmap(teacher.to_local_next)(jnp.asarray(s0), jnp.asarray(s1))
    np.testing.assert_allclose(np.asarray(yj), y, atol=1e-4)
    g = jax.grad(lambda s: jnp.sum(teacher.to_global(s, jnp.asarray(y[0]))))(jnp.asarray(s0[0]))
    assert np.all(np.isfinite(np.asarray(g)))


def test_to_global_renormalizes_the_quaternion(teacher):
    s0, _, _ = inputs(teacher, 4, 1, seed=3)
    L = teacher.frame_layout
    y = teacher.to_local_next(s0, s0)
    y[:, L.quat : L.quat + 4] *= 1.3  # an emulator's step drifts off the unit sphere
    q = teacher.to_global(s0, y)[:, L.quat : L.quat + 4]
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)


def test_teacher_invariance_within_contact_noise(teacher):
    """A rollout from a turned and moved start (forces turned too) is the turned and moved
    rollout, up to the contact solver's rounding."""
    s0, u, f = inputs(teacher, 6, round(1.0 / teacher.spec.dt_super), seed=4)
    ref = teacher.simulate(s0, u, f)
    a, sh = 2.2, (-30.0, 17.0)
    out = teacher.simulate(teacher.transform_states(s0, a, sh), u, teacher.transform_forces(f, a))
    err = _point_err(teacher, out, teacher.transform_states(ref, a, sh))
    assert err.max() < 1e-3 * teacher.spec.length, err.max()


@pytest.fixture(scope="module")
def free_emulator(teacher, tmp_path_factory):
    path = tmp_path_factory.mktemp(teacher.spec.name) / "tiny.h5"
    na.data.generate(teacher, path, trajectories=16, steps=3, chunk=16, seed=5)
    data = na.data.load_dataset(path, teacher)
    cfg = na.TrainConfig(hidden=(16,), activation="tanh", delta="kinematic")
    return randomize(init_emulator(teacher, data, cfg, key=jax.random.key(0)), seed=1, scale=0.3)


def test_emulator_invariance_exact(teacher, free_emulator):
    """The emulator sees only the local frame, so it is invariant by construction: one step
    from a turned and moved state is the turned and moved step to float32 rounding; over a
    rollout that rounding is only amplified by the (random) network's own dynamics."""
    s0, u, f = inputs(teacher, 64, 6, seed=6)
    step = jax.jit(jax.vmap(free_emulator.step))
    one = np.asarray(step(*(jnp.asarray(x, jnp.float32) for x in (s0, u[:, 0], f[:, 0]))))
    ref = free_emulator.rollout(s0, u, f)
    assert np.all(np.isfinite(ref))
    for a, sh in ((0.9, (12.0, -5.0)), (-2.5, (300.0, 80.0))):
        sr = teacher.transform_states(s0, a, sh)
        fr = teacher.transform_forces(f, a)
        got = step(*(jnp.asarray(x, jnp.float32) for x in (sr, u[:, 0], fr[:, 0])))
        err = _point_err(teacher, np.asarray(got), teacher.transform_states(one, a, sh))
        ulp = 6e-8 * (60 + np.hypot(*sh))  # float32 spacing at these coordinates
        assert err.max() < 50 * ulp, (err.max(), ulp)
        out = free_emulator.rollout(sr, u, fr)
        err = _point_err(teacher, out, teacher.transform_states(ref, a, sh))[:, :3]
        assert err.max() < 1e-3 * teacher.spec.length, err.max()
    L = teacher.frame_layout
    np.testing.assert_allclose(np.linalg.norm(ref[..., L.quat : L.quat + 4], axis=-1), 1, atol=1e-5)


def test_lander_emulator_is_invariant_to_height_above_the_ceiling(free_emulator):
    """Nothing in the lander's dynamics depends on height far above the ground, and neither
    does its encoding: one emulated step from 12 m and from 40 m up is the same step moved up,
    while near the ground (where the height tells the network where contact is) it is not."""
    from neuroanimator.models.lander import FEATURE_CEILING

    t = free_emulator.teacher
    if t.spec.name != "lander":
        pytest.skip("the height ceiling is the lander's")
    s0, u, f = inputs(t, 16, 1, seed=8)
    step = jax.jit(jax.vmap(free_emulator.step))

    def at(z):
        s = s0.copy()
        s[:, 2] = z
        return s, np.asarray(step(*(jnp.asarray(x, jnp.float32) for x in (s, u[:, 0], f[:, 0]))))

    (lo, a), (hi, b) = at(FEATURE_CEILING + 2.0), at(FEATURE_CEILING + 30.0)
    np.testing.assert_allclose(b - hi, a - lo, atol=2e-5)  # the same Δ, to float32 rounding
    (g1, c), (g2, d) = at(2.0), at(4.0)
    assert np.abs((d - g2) - (c - g1)).max() > 1e-3


def test_lander_clearances_are_those_of_its_lowest_point():
    """The lander's encoding ends with the clearance of its lowest point (a foot's sphere or a
    hull corner) and that clearance moved by vz·Δt, both capped: against the teacher's own
    key points of typical states, in numpy and in jax; zero for a lander standing level."""
    from neuroanimator.models.lander import CLEARANCE_CEILING, REST_HEIGHT

    t = na.models.make("lander")
    s = t.sample_states(np.random.default_rng(3), 256)
    s[:64, 2] = REST_HEIGHT + np.linspace(-0.2, 1.0, 64)  # near and at the ground
    z = np.asarray(t.points(s))[..., 2]
    low = np.minimum(z[:, :8].min(-1), z[:, 8:].min(-1) - 0.12)
    x = np.stack([t.to_local(si, np.zeros(4), np.zeros(3))[0] for si in s])
    feats = t.features(x)
    np.testing.assert_allclose(feats[:, -2], np.minimum(low, CLEARANCE_CEILING), atol=1e-12)
    end = np.minimum(low + s[:, 9] * t.spec.dt_super, CLEARANCE_CEILING)
    np.testing.assert_allclose(feats[:, -1], end, atol=1e-12)
    np.testing.assert_allclose(t.features(jnp.asarray(x, jnp.float32)), feats, atol=1e-5)
    assert np.any(feats[:, -2] < CLEARANCE_CEILING) and np.any(feats[:, -2] == CLEARANCE_CEILING)
    stand = np.zeros(13)
    stand[2], stand[3] = REST_HEIGHT, 1.0
    assert abs(t.features(stand)[-2]) < 1e-12


def test_emulator_rollout_paths_agree(teacher, free_emulator):
    """fold, batch_rollout, rollout_jax and the compiled handle against a loop over step, for
    a model that is not fixed in the world (the frame operators run inside every step)."""
    from neuroanimator.emulator import batch_rollout, fold, rollout_jax

    assert not teacher.fixed_frame
    s0, u, f = inputs(teacher, 3, 4, seed=7)
    u = np.clip(u, teacher.spec.control_low, teacher.spec.control_high)
    js0, ju, jf = (jnp.asarray(a, jnp.float32) for a in (s0, u, f))
    step = jax.jit(jax.vmap(free_emulator.step))
    s, loop = js0, [js0]
    for k in range(u.shape[1]):
        s = step(s, ju[:, k], jf[:, k])
        loop.append(s)
    loop = np.asarray(jnp.stack(loop, axis=1))
    assert np.max(np.abs(loop[:, -1] - loop[:, 0])) > 1e-2
    folded = fold(free_emulator)
    assert folded.in_norm is None and folded.out_norm is None
    rb = jax.jit(batch_rollout)
    a = rb(free_emulator, js0, ju, jf)
    b = rb(folded, js0, ju, jf)
    c = jax.vmap(lambda *x: rollout_jax(free_emulator, *x))(js0, ju, jf)
    compiled = free_emulator.compile()
    d = compiled.rollout_arrays(js0, ju, jf)
    atol = 1e-5 * max(1.0, float(np.abs(loop).max()))
    for got in (a, b, c, d):
        np.testing.assert_allclose(np.asarray(got), loop, rtol=1e-5, atol=atol)
    np.testing.assert_allclose(free_emulator.rollout(s0, u, f), loop, rtol=1e-5, atol=atol)
    np.testing.assert_allclose(compiled.rollout(s0, u, f), loop, rtol=1e-5, atol=atol)
    np.testing.assert_allclose(compiled.step(s0[0], u[0, 0], f[0, 0]), loop[0, 1], atol=atol)


def test_window_loss_is_the_step_by_step_loss(teacher, free_emulator, tmp_path):
    path = tmp_path / "w.h5"
    na.data.generate(teacher, path, trajectories=4, steps=4, chunk=4, seed=9)
    check_window_loss(free_emulator, na.data.load_dataset(path, teacher), K=3, n=4)


# ---- MuJoCo plumbing -----------------------------------------------------------------------------
def test_points_are_the_mujoco_geometry():
    truck = na.models.make("truck")
    s0, _, _ = inputs(truck, 3, 1, seed=8)
    m, d = truck.model, mujoco.MjData(truck.model)
    g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "frame")
    for i in range(3):
        d.qpos[:] = truck.qpos_of(s0[i])
        mujoco.mj_kinematics(m, d)
        R, c, h = d.geom_xmat[g].reshape(3, 3), d.geom_xpos[g], m.geom_size[g]
        box = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
        np.testing.assert_allclose(truck.points(s0[i]), c + box @ R.T, atol=1e-9)
    lander = na.models.make("lander")
    s0, _, _ = inputs(lander, 3, 1, seed=8)
    m, d = lander.model, mujoco.MjData(lander.model)
    feet = [i for i in range(m.ngeom) if m.geom_type[i] == mujoco.mjtGeom.mjGEOM_SPHERE]
    for i in range(3):
        d.qpos[:] = lander.qpos_of(s0[i])
        mujoco.mj_kinematics(m, d)
        got = lander.points(s0[i])[8:]
        for j in feet:  # every foot centre is one of the key points
            assert np.min(np.linalg.norm(got - d.geom_xpos[j], axis=-1)) < 1e-9


def test_left_out_positions_start_at_reference():
    truck = na.models.make("truck")
    assert truck.spec.nstate == 19 and truck.npos == 8
    s0, _, _ = inputs(truck, 2, 1, seed=9)
    q = truck.qpos_of(s0)
    assert q.shape == (2, truck.model.nq)
    np.testing.assert_array_equal(q[:, 8:], 0.0)  # the four wheel spin angles
    np.testing.assert_allclose(q[:, :8], s0[:, :8], atol=1e-12)  # sampled quaternions are unit
    s0[:, 3:7] *= 2.0
    np.testing.assert_allclose(truck.qpos_of(s0)[:, :8], q[:, :8], atol=1e-12)  # normalized
    assert truck.velocity_pairs() == ((0, 8), (1, 9), (2, 10), (7, 14))
    assert na.models.make("pendulum").velocity_pairs() == ((0, 3), (1, 4), (2, 5))
    with pytest.raises(na.ModelError, match="free or ball joint"):
        MjcfTeacher.__init__(object.__new__(type(truck)), truck.model, qpos_keep=(0, 1, 2, 3, 4))


# ---- physics oracles ---------------------------------------------------------------------------
def _still(t, batch=1):
    s0, _, _ = inputs(t, batch, 1, seed=10)
    s0[:, t.frame_layout.linvel :] = 0.0
    return s0


def test_truck_drives_forward_and_reverse_and_steers():
    t = na.models.make("truck")
    s0 = _still(t, 3)
    s0[:, 3:7] = fb.yaw_quat(np.array([0.4, 0.4, 0.4]))
    s0[:, 7] = 0.0
    T = 8  # 2 s
    u = np.zeros((3, T, 2))
    u[0, :, 0] = 1.0  # forward
    u[1, :, 0] = -1.0  # reverse
    u[2, :, :] = (1.0, 1.0)  # forward, steering left
    s = t.simulate(s0, u)
    fwd = np.array([np.cos(0.4), np.sin(0.4)])
    moved = (s[:, -1, :2] - s0[:, :2]) @ fwd
    assert moved[0] > 1.0 and moved[1] < -1.0
    # rolling, not sliding: rear wheel spin matches the ground speed
    v = s[0, -1, 8:10] @ fwd
    np.testing.assert_allclose(s[0, -1, 17:19] * 0.38, v, rtol=0.05)
    # steering left turns the heading counter-clockwise; the servo reaches its 0.5 rad target
    assert fb.heading(s[2, -1, 3:7]) - 0.4 > 0.2
    assert abs(s[2, -1, 7] - 0.5) < 0.02
    # it stays on its wheels
    assert np.all(np.abs(s[:, :, 2] - 0.379) < 0.05)


def test_lander_falls_at_lunar_gravity_and_thrusts_along_its_axis():
    t = na.models.make("lander")
    s0 = _still(t, 3)
    s0[:, 2] = 40.0
    s0[:, 3:7] = [1, 0, 0, 0]
    s0[1, 3:7] = fb.quat_mul(fb.yaw_quat(np.array(0.3)), np.array([np.cos(0.2), np.sin(0.2), 0, 0]))
    T = 8  # 1 s
    u = np.zeros((3, T, 4))
    u[1, :, 0] = 1.0  # full main thrust, tilted lander
    u[2, :, 1] = 1.0  # roll jet
    s = t.simulate(s0, u)
    dt = T * t.spec.dt_super
    np.testing.assert_allclose(s[0, -1, 9], -1.62 * dt, rtol=1e-3)
    np.testing.assert_allclose(s[0, -1, 2], 40 - 0.5 * 1.62 * dt**2, rtol=1e-4)
    # thrust along the body axis: 2430 N on 560 kg, minus gravity (the attitude holds)
    axis = fb.quat_to_mat(s0[1, 3:7])[:, 2]
    acc = (s[1, 1, 7:10] - s0[1, 7:10]) / t.spec.dt_super
    np.testing.assert_allclose(acc, 2430 / 560 * axis - [0, 0, 1.62], atol=0.02)
    # the roll jet spins it about the body x axis at 300 N·m / I_xx
    w = s[2, 1, 10:13]
    assert w[0] > 0.1 and abs(w[1]) < 1e-6 and abs(w[2]) < 1e-6


def test_lander_touches_down_and_stands():
    t = na.models.make("lander")
    s0 = _still(t)
    s0[:, 2] = 3.0
    s0[:, 3:7] = [1, 0, 0, 0]
    s = t.simulate(s0, np.zeros((1, 40, 4)))  # 5 s: free fall, touch-down, settle
    np.testing.assert_allclose(s[0, -1, 2], 1.22, atol=0.01)
    assert np.abs(s[0, -1, 7:]).max() < 0.05


def test_lander_typical_use_covers_landing_approaches():
    """A fifth of every sampled batch are slow, upright approaches near the ground flown with
    near-hover throttle (what a landing controller does), and the teacher touches down from
    them at controlled speeds; the rest is the general mix."""
    from neuroanimator.control.tasks.lander import in_contact
    from neuroanimator.models.lander import HOVER, REST_HEIGHT

    t = na.models.make("lander")
    rng = np.random.default_rng(3)
    B, T = 500, 16
    s0, u = t.sample_states(rng, B), t.sample_controls(rng, B, T)
    k = t.landing_rows(B)
    assert k == 100
    a, rest = s0[:k], s0[k:]
    h = a[:, 2] - REST_HEIGHT
    assert np.all((h >= 0.1) & (h <= 3.0)) and np.all((a[:, 9] <= 0) & (a[:, 9] >= -1.5))
    tilt = 2 * np.arcsin(np.clip(np.hypot(a[:, 4], a[:, 5]), 0, 1))
    assert np.quantile(tilt, 0.9) < 0.15
    assert np.median(np.abs(u[:k, :, 0] - HOVER)) < 0.08  # near hover
    assert np.median(np.abs(u[k:, :, 0] - HOVER)) > 0.1  # the general mix is wider
    assert (rest[:, 2] > 5.0).mean() > 0.4  # flights high up are still there
    s = t.simulate(a[:32], u[:32])  # 2 s
    touched = in_contact(t, s).any(axis=1)
    assert touched.mean() > 0.45, touched.mean()  # half touch down within 2 s


# ---- rendering ---------------------------------------------------------------------------------
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
def test_render_follows_the_body(tmp_path):
    """A free body is rendered with a camera that follows it: the truck drives 7 m, yet stays
    in the picture (the centre of the panel differs from the ground around it)."""
    from test_render import read_mp4

    from neuroanimator.render.video import render_trajectories

    t = na.models.make("truck")
    s0 = _still(t)
    s0[:, 7] = 0.0
    u = np.tile([1.0, 0.3], (1, 12, 1))
    traj = t.simulate(s0, u)[0]
    assert np.linalg.norm(traj[-1, :2] - traj[0, :2]) > 5
    res = render_trajectories(
        t, [traj, traj], ["a", "b"], tmp_path / "t.mp4", fps=4, width=96, height=96
    )
    meta, frames = read_mp4(tmp_path / "t.mp4")
    assert frames.shape[0] == res["frames"] == 13
    centre = frames[:, 36:60, 36:60].astype(float)
    edge = frames[:, 4:16, 4:16].astype(float)
    assert np.all(np.abs(centre.mean(axis=(1, 2)) - edge.mean(axis=(1, 2))).max(axis=-1) > 10)


def test_kinematic_delta_turns_quaternions_as_mujoco_does(teacher):
    from neuroanimator.emulator.transforms import make_delta

    op = make_delta("kinematic", teacher)
    L = teacher.frame_layout
    assert op.quats == ((L.quat, L.angvel),)
    s0, _, _ = inputs(teacher, 8, 1, seed=11)
    x = np.asarray(teacher.to_local(s0, np.zeros((8, 1)), np.zeros((8, teacher.spec.nforce)))[0])
    x[:, L.angvel : L.angvel + 3] = np.random.default_rng(0).normal(scale=1.5, size=(8, 3))
    d = np.zeros_like(x)
    got = np.asarray(op.apply(jnp.asarray(x), jnp.asarray(d)))
    for i in range(8):  # MuJoCo's own integration of a body angular velocity
        q = x[i, L.quat : L.quat + 4].copy()
        mujoco.mju_quatIntegrate(q, x[i, L.angvel : L.angvel + 3], op.dt)
        np.testing.assert_allclose(
            got[i, L.quat : L.quat + 4], q - x[i, L.quat : L.quat + 4], atol=2e-6
        )
    # residual inverts apply, whatever the network output
    dn = np.random.default_rng(1).normal(scale=0.1, size=x.shape)
    back = op.residual(jnp.asarray(x), op.apply(jnp.asarray(x), jnp.asarray(dn)))
    np.testing.assert_allclose(np.asarray(back), dn, atol=1e-5)


def test_interpolated_frames_keep_unit_quaternions(teacher):
    s0, u, f = inputs(teacher, 2, 4, seed=12)
    s = teacher.simulate(s0, u, f)
    (iq,) = teacher.quaternion_index()
    for method in ("linear", "cubic"):
        _, frames = na.interpolate(
            s, teacher.spec.dt_super, 30, method, teacher.velocity_pairs(), (iq,)
        )
        np.testing.assert_allclose(np.linalg.norm(frames[..., iq : iq + 4], axis=-1), 1, atol=1e-12)


def test_lander_thrust_feature_predicts_the_velocity_change():
    """The lander's control encoding holds the thrust as a vector in the heading frame: times
    2430 N / 560 kg, minus gravity, it is the teacher's velocity change over a super step (no
    spin, no jets, in flight)."""
    from neuroanimator.models.lander import MASS, MAX_THRUST

    t = na.models.make("lander")
    s0, u, _ = inputs(t, 16, 1, seed=13)
    s0[:, 2] = 30.0
    s0[:, t.frame_layout.angvel :] = 0.0
    u[..., 1:] = 0.0
    s1 = t.simulate(s0, u)[:, 1]
    x, xu, _ = t.to_local(s0, u[:, 0], np.zeros((16, 3)))
    thrust = t.control_features(x, xu)[:, 4:]
    dv = t.to_local_next(s0, s1)[:, 7:10] - x[:, 7:10]
    dt = t.spec.dt_super
    np.testing.assert_allclose(dv, (thrust * MAX_THRUST / MASS - [0, 0, 1.62]) * dt, atol=1e-3)
