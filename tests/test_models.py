"""Teachers: one conformance suite over every registered model and over generic MJCF teachers
made from the small files in tests/mjcf (hinge chain, slider, free body with contacts, ball
joint, actuators with activations), then pendulum oracles."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import inputs

import neuroanimator as na
from neuroanimator.evaluate import point_error

B, T = 5, 4


MJCF = Path(__file__).parent / "mjcf"
#: generic teachers of the conformance suite: file in tests/mjcf and MjcfOptions fields
GENERIC = {
    "mjcf:hinge_chain": ("hinge_chain.xml", {}),
    "mjcf:slider": ("slider.xml", {"push_bodies": ("cart",)}),
    "mjcf:free_box": ("free_box.xml", {"push_bodies": ("box",)}),
    "mjcf:ball_joint": ("ball_joint.xml", {"push_bodies": ("bob",)}),
    "mjcf:activated_arm": ("activated_arm.xml", {}),
}


def make_teacher(name: str):
    """A registered teacher, or a generic one from GENERIC."""
    if name in GENERIC:
        file, options = GENERIC[name]
        return na.models.make(MJCF / file, **options)
    return na.models.make(name)


@pytest.fixture(scope="module", params=na.models.names() + list(GENERIC))
def teacher(request):
    return make_teacher(request.param)


# ---- conformance (every registered teacher) -------------------------------------------------
def test_registry_make_is_shared_and_named(teacher):
    if teacher.record()["kind"] == "registered":
        assert na.models.make(teacher.spec.name) is teacher
        assert teacher.spec.name in na.models.names()
    else:  # a file makes a new teacher each time, named after the file, the same one
        again = na.models.make(teacher.path, **teacher.options.to_dict())
        assert again is not teacher and again.spec == teacher.spec
        assert teacher.spec.name == teacher.path.stem
        assert again.record() == teacher.record()


def test_unknown_model_raises():
    with pytest.raises(na.ModelError, match="nope"):
        na.models.make("nope")


def test_spec_sizes_consistent(teacher):
    sp = teacher.spec
    assert sp.nstate == len(sp.state_names) > 0
    assert sp.ncontrol == len(sp.control_names) == len(sp.control_low) == len(sp.control_high)
    assert sp.nforce == len(sp.force_names) == len(sp.force_scale)
    assert all(lo < hi for lo, hi in zip(sp.control_low, sp.control_high, strict=True))
    assert all(0 <= i < sp.nstate for i in sp.angle_state)
    assert len(set(sp.state_names)) == sp.nstate
    assert sp.dt > 0 and sp.n >= 1 and sp.length > 0
    assert sp.dt_super == pytest.approx(sp.dt * sp.n)
    # the spec survives its JSON form
    assert na.models.ModelSpec.from_dict(__import__("json").loads(sp.to_json())) == sp
    for i, j in teacher.velocity_pairs():
        assert 0 <= i < sp.nstate and 0 <= j < sp.nstate and i != j


def test_samples_shapes_finite_bounded(teacher):
    sp = teacher.spec
    s0, u, f = inputs(teacher, 7, 9)
    assert s0.shape == (7, sp.nstate)
    assert u.shape == (7, 9, sp.ncontrol)
    assert f.shape == (7, 9, sp.nforce)
    for a in (s0, u, f):
        assert isinstance(a, np.ndarray) and np.all(np.isfinite(a))
    assert np.all(u >= np.asarray(sp.control_low)) and np.all(u <= np.asarray(sp.control_high))
    # not degenerate: a typical-use distribution varies
    assert np.std(s0) > 0 and (u.size == 0 or np.std(u) > 0)


def test_outside_starts_are_states_beyond_typical_use(teacher):
    """``sample_states_outside``: finite states of the right shape, deterministic, moving
    faster (or, for the lander, higher) than typical use, and simulable."""
    typ = teacher.sample_states(np.random.default_rng(4), 64)
    a = teacher.sample_states_outside(np.random.default_rng(4), 64)
    b = teacher.sample_states_outside(np.random.default_rng(4), 64)
    assert a.shape == typ.shape and np.all(np.isfinite(a))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, typ)
    vel = sorted({v for _, v in teacher.velocity_pairs()})
    vel += [w + k for _, w in teacher.quaternion_pairs() for k in range(3)]
    if teacher.spec.name == "lander":
        assert a[:, 2].min() > 30.0  # typical use flies at most 30 m up
    elif vel:
        assert np.abs(a[:, vel]).mean() > 1.5 * np.abs(typ[:, vel]).mean()
    u = teacher.sample_controls(np.random.default_rng(4), 4, 2)
    assert np.all(np.isfinite(teacher.simulate(a[:4], u)))


def test_point_error_numpy_and_jax_agree(teacher):
    s0, u, f = inputs(teacher, 3, 2)
    s = teacher.simulate(s0, u, f)
    e = teacher.point_error(s[:, 0], s[:, -1])
    assert e.shape == (3,) and np.all(e > 0)
    ej = teacher.point_error(jnp.asarray(s[:, 0]), s[:, -1])
    np.testing.assert_allclose(np.asarray(ej), e, rtol=1e-4)
    # the metric: mean key-point distance over the length
    d = np.linalg.norm(np.asarray(teacher.points(s[:, 0])) - teacher.points(s[:, -1]), axis=-1)
    np.testing.assert_allclose(e, d.mean(axis=-1) / teacher.spec.length, rtol=1e-12)


def test_samples_deterministic(teacher):
    a, b = inputs(teacher, B, T, seed=11), inputs(teacher, B, T, seed=11)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = inputs(teacher, B, T, seed=12)
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("outside", [False, True])
def test_sample_typical_is_the_three_draws_in_order(teacher, outside):
    got = teacher.sample_typical(np.random.default_rng(5), 3, 4, outside=outside)
    rng = np.random.default_rng(5)
    states = teacher.sample_states_outside if outside else teacher.sample_states
    want = (states(rng, 3), teacher.sample_controls(rng, 3, 4), teacher.sample_forces(rng, 3, 4))
    for x, y in zip(got, want, strict=True):
        np.testing.assert_array_equal(x, y)


def test_simulate_shape_row0_deterministic(teacher):
    s0, u, f = inputs(teacher, B, T)
    s = teacher.simulate(s0, u, f)
    assert s.shape == (B, T + 1, teacher.spec.nstate)
    assert np.all(np.isfinite(s))
    np.testing.assert_array_equal(s[:, 0], s0)
    np.testing.assert_array_equal(teacher.simulate(s0, u, f), s)
    # the motion is not trivial
    assert not np.allclose(s[:, -1], s0)


def test_simulate_batch_independent(teacher):
    """Rows do not depend on the batch they are in (threaded and single-thread paths agree)."""
    s0, u, f = inputs(teacher, 9, T)
    whole = teacher.simulate(s0, u, f)
    for i in (0, 4, 8):
        np.testing.assert_allclose(
            teacher.simulate(s0[i : i + 1], u[i : i + 1], f[i : i + 1])[0],
            whole[i],
            rtol=0,
            atol=1e-12,
        )


def test_one_trajectory_is_mujoco_rollouts_to_the_bit(teacher):
    """A MuJoCo teacher steps one trajectory itself (no ``mujoco.rollout`` call): the same
    states to the bit as the rollout a batch of two takes, and none of the previous call's
    solver warm start carried over (the same again after another trajectory)."""
    from neuroanimator.models.mjcf import MjcfTeacher

    if not isinstance(teacher, MjcfTeacher):
        pytest.skip("not a MuJoCo teacher")
    s0, u, f = inputs(teacher, 2, T)
    pair = teacher.simulate(s0, u, f)
    for i in (0, 1, 0):
        np.testing.assert_array_equal(
            teacher.simulate(s0[i : i + 1], u[i : i + 1], f[i : i + 1])[0], pair[i]
        )


def test_an_unstable_trajectory_is_refused_alone_or_in_a_batch():
    """MuJoCo resets a simulation that blows up; both the one-trajectory path and rollout's
    report it instead of returning the reset trajectory."""
    t = make_teacher("mjcf:hinge_chain")
    s = np.zeros((2, t.spec.nstate))
    s[:, list(t.velocity_index)] = 1e11  # beyond MuJoCo's largest allowed velocity
    for b in (1, 2):
        with pytest.raises(na.ModelError, match="unstable"):
            t.simulate(s[:b], np.zeros((b, 1, t.spec.ncontrol)))


def test_simulate_forces_default_zero_and_controls_clipped(teacher):
    sp = teacher.spec
    s0, u, f = inputs(teacher, B, T)
    np.testing.assert_array_equal(
        teacher.simulate(s0, u), teacher.simulate(s0, u, np.zeros_like(f))
    )
    big = u * 5 + np.sign(u) * 3
    lo, hi = np.asarray(sp.control_low), np.asarray(sp.control_high)
    np.testing.assert_array_equal(
        teacher.simulate(s0, big, f), teacher.simulate(s0, np.clip(big, lo, hi), f)
    )


def test_simulate_super_step_composition(teacher):
    """n=2k from s0 equals two super steps of n=k with the inputs held (controls held over each
    super step, so one super step of 2k == two of k with the same input)."""
    s0, u, f = inputs(teacher, B, 1)
    n = teacher.spec.n
    one = teacher.simulate(s0, u, f, n=2 * n)
    two = teacher.simulate(s0, np.repeat(u, 2, axis=1), np.repeat(f, 2, axis=1), n=n)
    np.testing.assert_allclose(one[:, 1], two[:, 2], rtol=0, atol=1e-10)


@pytest.mark.parametrize(
    "case",
    [
        "s0_1d",
        "s0_wrong_width",
        "u_wrong_batch",
        "u_wrong_width",
        "u_2d",
        "f_wrong_shape",
        "nan_s0",
        "inf_u",
        "nan_f",
        "n_zero",
    ],
)
def test_simulate_bad_inputs_raise(teacher, case):
    s0, u, f = inputs(teacher, B, T)
    kw = {}
    if (case == "inf_u" and not teacher.spec.ncontrol) or (
        case == "nan_f" and not teacher.spec.nforce
    ):
        pytest.skip("the model has no such input")
    if case == "s0_1d":
        s0 = s0[0]
    elif case == "s0_wrong_width":
        s0 = np.concatenate([s0, s0[:, :1]], axis=1)
    elif case == "u_wrong_batch":
        u = u[:-1]
    elif case == "u_wrong_width":
        u = np.concatenate([u, np.zeros(u.shape[:2] + (1,))], axis=-1)
    elif case == "u_2d":
        u = u[:, 0]
    elif case == "f_wrong_shape":
        f = f[:, :-1]
    elif case == "nan_s0":
        s0 = s0.copy()
        s0[1, 0] = np.nan
    elif case == "inf_u":
        u = u.copy()
        u[2, 1, 0] = np.inf
    elif case == "nan_f":
        f = f.copy()
        f[0, -1, -1] = np.nan
    elif case == "n_zero":
        kw["n"] = 0
    with pytest.raises(na.ModelError):
        teacher.simulate(s0, u, f, **kw)


def test_points_numpy_and_jax_agree(teacher):
    s0, u, f = inputs(teacher, B, T)
    s = teacher.simulate(s0, u, f)  # (B, T+1, S)
    p = teacher.points(s)
    assert isinstance(p, np.ndarray)
    assert p.ndim == 4 and p.shape[:2] == (B, T + 1) and p.shape[-1] == 3 and p.shape[2] >= 1
    assert np.all(np.isfinite(p))
    pj = teacher.points(jnp.asarray(s, jnp.float32))
    assert not isinstance(pj, np.ndarray)
    np.testing.assert_allclose(np.asarray(pj), p, atol=1e-4 * teacher.spec.length)
    # any leading batch shape
    assert teacher.points(s[0, 0]).shape == p.shape[2:]
    np.testing.assert_allclose(teacher.points(s[1]), p[1], rtol=0, atol=1e-12)


def test_frame_round_trip(teacher):
    s0, u, f = inputs(teacher, B, 1)
    y = teacher.simulate(s0, u, f)[:, 1]
    for i in range(B):
        s, ui, fi = jnp.asarray(s0[i]), jnp.asarray(u[i, 0]), jnp.asarray(f[i, 0])
        xs, xu, xf = teacher.to_local(s, ui, fi)
        assert xs.shape == s.shape and xu.shape == ui.shape and xf.shape == fi.shape
        np.testing.assert_allclose(np.asarray(teacher.to_global(s, xs)), s0[i], atol=1e-5)
        yi = jnp.asarray(y[i])
        np.testing.assert_allclose(
            np.asarray(teacher.to_local_next(s, teacher.to_global(s, yi))), y[i], atol=1e-5
        )


def test_features_finite_and_backend_independent(teacher):
    s0, _, _ = inputs(teacher, 16, T)
    x = teacher.features(s0)
    assert x.shape[0] == 16 and x.ndim == 2 and np.all(np.isfinite(x))
    xj = teacher.features(jnp.asarray(s0, jnp.float32))
    np.testing.assert_allclose(np.asarray(xj), x, atol=1e-4)
    # angles enter only through periodic functions: a full turn changes nothing
    if teacher.spec.angle_state:
        turned = s0.copy()
        turned[:, list(teacher.spec.angle_state)] += 2 * np.pi
        np.testing.assert_allclose(teacher.features(turned), x, atol=1e-9)


def test_perturb_moves_positions_only(teacher):
    """Positions with a velocity and the velocities move by ±eps (fixed signs, not all alike:
    not a translation of the whole model), angles without a velocity by eps, quaternions turn
    by eps; nothing else changes."""
    s0, _, _ = inputs(teacher, B, T)
    p = teacher.perturb(s0, 1e-3)
    moved = sorted(teacher.perturbed_coordinates())
    angles = sorted(set(teacher.spec.angle_state) - set(moved))
    quats = [q + k for q in teacher.quaternion_index() for k in range(4)]
    assert moved, "a teacher has positions and velocities to perturb"
    np.testing.assert_allclose(np.abs(p[:, moved] - s0[:, moved]), 1e-3, rtol=1e-6)
    signs = np.sign(p[0, moved] - s0[0, moved])
    assert len(moved) < 2 or (signs > 0).any() and (signs < 0).any()
    np.testing.assert_array_equal(p[1, moved] - s0[1, moved] > 0, signs > 0)  # the same nudge
    np.testing.assert_allclose(p[:, angles] - s0[:, angles], 1e-3, rtol=1e-6)
    for q in teacher.quaternion_index():  # turned by eps, not moved off the unit sphere
        np.testing.assert_allclose(np.linalg.norm(p[:, q : q + 4], axis=-1), 1.0, atol=1e-12)
        dot = np.abs(np.sum(p[:, q : q + 4] * s0[:, q : q + 4], axis=-1))
        np.testing.assert_allclose(2 * np.arccos(np.minimum(dot, 1.0)), 1e-3, rtol=1e-3)
    rest = [i for i in range(teacher.spec.nstate) if i not in moved + angles + quats]
    np.testing.assert_array_equal(p[:, rest], s0[:, rest])
    assert not np.shares_memory(p, s0)


def test_describe_is_text(teacher):
    assert isinstance(teacher.describe(), str) and teacher.describe()


# ---- pendulum oracles ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pend():
    return na.models.make("pendulum")


def test_pendulum_points_match_mujoco_sites(pend):
    rng = np.random.default_rng(5)
    s = pend.sample_states(rng, 20)
    m = pend.model
    d = mujoco.MjData(m)
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"tip{k}") for k in (1, 2, 3)]
    assert min(sites) >= 0
    p = pend.points(s)
    assert p.shape == (20, 3, 3)
    for i in range(20):
        d.qpos[:] = s[i, :3]
        d.qvel[:] = s[i, 3:]
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(p[i], d.site_xpos[sites], atol=1e-9)


def test_pendulum_simulate_matches_mj_step_loop(pend):
    """simulate (mujoco.rollout, inputs held, subsampled) == a plain mj_step loop with ctrl and
    xfrc_applied set by hand."""
    m = pend.model
    s0, u, f = inputs(pend, 3, 4, seed=9)
    u = u * 1.7  # some out of bounds: simulate clips them, as MuJoCo's ctrlrange does
    out = pend.simulate(s0, u, f)
    bodies = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"link{k}") for k in (1, 2, 3)]
    for b in range(3):
        d = mujoco.MjData(m)
        d.qpos[:] = s0[b, :3]
        d.qvel[:] = s0[b, 3:]
        for t in range(4):
            d.ctrl[:] = np.clip(u[b, t], -1, 1)
            d.xfrc_applied[:] = 0
            for k, body in enumerate(bodies):
                d.xfrc_applied[body, 0] = f[b, t, 2 * k]
                d.xfrc_applied[body, 2] = f[b, t, 2 * k + 1]
            for _ in range(pend.spec.n):
                mujoco.mj_step(m, d)
            np.testing.assert_allclose(
                out[b, t + 1], np.concatenate([d.qpos, d.qvel]), rtol=1e-9, atol=1e-9
            )


def test_pendulum_default_teacher_is_converged(pend):
    """The default configuration vs RK4 at 2.5 ms (at least 4x finer) over 2 s from typical-use
    inputs: within 1 % of the length at the median and the 90th percentile."""
    assert pend.spec.dt >= 4 * 0.0025 - 1e-12
    assert pend.model.opt.timestep == pytest.approx(pend.spec.dt)
    fine = pend.variant(0.0025, "RK4")
    assert fine.spec.n == round(pend.spec.dt_super / 0.0025)
    assert fine.spec.dt_super == pytest.approx(pend.spec.dt_super)
    steps = round(2.0 / pend.spec.dt_super)
    assert steps * pend.spec.dt_super == pytest.approx(2.0)
    s0, u, f = inputs(pend, 64, steps, seed=2024)
    a = pend.simulate(s0, u, f)
    b = fine.simulate(s0, u, f)
    err = point_error(pend, a[:, -1], b[:, -1])
    assert np.median(err) < 0.01
    assert np.quantile(err, 0.9) < 0.01
    # the reference is really a different simulation (the check is not vacuous)
    assert np.max(err) > 0


def test_pendulum_variant_leaves_original_untouched(pend):
    before = (pend.model.opt.timestep, pend.model.opt.integrator, pend.spec)
    v = pend.variant(0.005, "Euler")
    assert v.model.opt.timestep == pytest.approx(0.005)
    assert v.spec.n == round(pend.spec.dt_super / 0.005) and v.spec.integrator == "EULER"
    assert (pend.model.opt.timestep, pend.model.opt.integrator, pend.spec) == before
    with pytest.raises(na.ModelError):
        pend.variant(0.003, "RK4")  # does not divide the 50 ms super step


def test_pendulum_rest_stays_at_rest(pend):
    s0 = np.zeros((2, 6))
    u = np.zeros((2, 20, 3))
    s = pend.simulate(s0, u, np.zeros((2, 20, 6)))
    np.testing.assert_allclose(s, 0.0, atol=1e-10)


def test_pendulum_gravity_swings_horizontal_link_down(pend):
    for q1 in (np.pi / 2, -np.pi / 2):
        s0 = np.array([[q1, 0, 0, 0, 0, 0]], dtype=float)
        s = pend.simulate(s0, np.zeros((1, 4, 3)), np.zeros((1, 4, 6)))
        angle = np.abs(s[0, :, 0])
        assert np.all(np.diff(angle) < 0), angle  # falls toward hanging straight down
        assert np.sign(s[0, 1, 3]) == -np.sign(q1)  # velocity points toward 0
        tip_z = pend.points(s[0])[:, 2, 2]
        assert tip_z[-1] < tip_z[0] - 1e-3  # and the chain's end drops
        assert np.isclose(tip_z[0], 0.0, atol=1e-12)  # horizontal: the end starts at hinge height


def test_pendulum_motor_turns_joint_its_way(pend):
    """A positive torque on joint 1 at rest accelerates q1 positively (and forces too)."""
    s0 = np.zeros((1, 6))
    s = pend.simulate(s0, np.tile([1.0, 0.0, 0.0], (1, 1, 1)), np.zeros((1, 1, 6)))
    assert s[0, 1, 3] > 0
    s = pend.simulate(s0, np.tile([-1.0, 0.0, 0.0], (1, 1, 1)), np.zeros((1, 1, 6)))
    assert s[0, 1, 3] < 0
    # a push in +x on link 3 swings the chain toward +x: the tip moves right
    f = np.zeros((1, 1, 6))
    f[0, 0, 4] = 10.0
    s = pend.simulate(s0, np.zeros((1, 1, 3)), f)
    assert pend.points(s[0, 1])[2, 0] > 1e-3


def test_declared_capabilities(teacher):
    """What render, bench, train and demo ask of a teacher is declared on the interface."""
    s0, _, _ = inputs(teacher, B, T)
    assert teacher.simulator_threads() >= 1
    p = np.asarray(teacher.points(s0))
    assert not teacher.point_names or len(teacher.point_names) == p.shape[-2]
    model = teacher.mujoco_model()
    if model is not None:
        assert isinstance(model, mujoco.MjModel)
        assert teacher.qpos_of(s0).shape == (B, model.nq)
    else:
        assert teacher.spring_body() is not None  # drawn by the spring renderer
    groups = teacher.hierarchy_groups()
    assert groups is None or (isinstance(groups, list) and groups)


def test_declared_reflection_is_a_symmetry_of_the_teacher(teacher):
    """Where a model declares a mirror symmetry, it is one of the teacher itself: the mirror
    image of a start, controls and pushes simulates to the mirror image of the trajectory; it
    is an involution and maps the control bounds onto themselves."""
    r = teacher.reflection()
    if r is None:
        return
    sp = teacher.spec
    for index, sign, n in (
        (r.state_index, r.state_sign, sp.nstate),
        (r.control_index, r.control_sign, sp.ncontrol),
        (r.force_index, r.force_sign, sp.nforce),
    ):
        assert sorted(index) == list(range(n)) and len(sign) == n
        assert set(sign) <= {-1.0, 1.0}
    low, high = np.asarray(sp.control_low), np.asarray(sp.control_high)
    mlow, mhigh = (r.apply(np.zeros(sp.nstate), b, np.zeros(sp.nforce))[1] for b in (low, high))
    np.testing.assert_array_equal(np.minimum(mlow, mhigh), low)
    np.testing.assert_array_equal(np.maximum(mlow, mhigh), high)
    s0, u, f = inputs(teacher, 3, 8, seed=11)
    np.testing.assert_array_equal(
        np.concatenate(r.apply(*r.apply(s0, u[:, 0], f[:, 0])), axis=-1),
        np.concatenate([s0, u[:, 0], f[:, 0]], axis=-1),
    )
    a = teacher.simulate(s0, u, f)
    b = teacher.simulate(*r.apply(s0, u, f))
    mirrored = r.apply(
        a, np.zeros(a.shape[:2] + (sp.ncontrol,)), np.zeros(a.shape[:2] + (sp.nforce,))
    )[0]
    np.testing.assert_allclose(b, mirrored, rtol=0, atol=1e-9 * (1 + np.abs(a).max()))


def test_symmetric_models_declare_their_reflection():
    assert na.models.make("pendulum").reflection() is not None
    assert na.models.make("dolphin").reflection() is not None
