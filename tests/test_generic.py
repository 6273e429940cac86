"""Generic MJCF teachers against oracles: MuJoCo's own kinematics, the hand-written pendulum,
the symmetry their frame operators claim; artifacts that carry their model; bad files."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import neuroanimator as na
from neuroanimator.data import generate, load_dataset
from neuroanimator.emulator import TrainConfig, save
from neuroanimator.emulator import train as fit
from neuroanimator.errors import DatasetError, EmulatorError
from neuroanimator.models.generic import GenericMjcf, MjcfOptions

MJCF = Path(__file__).parent / "mjcf"
GYM = Path(__import__("gymnasium").__file__).parent / "envs" / "mujoco" / "assets"


def _states(t, batch=6, seed=0):
    return t.sample_states(np.random.default_rng(seed), batch)


@pytest.mark.parametrize(
    "path",
    [MJCF / f"{n}.xml" for n in ("hinge_chain", "free_box", "ball_joint", "activated_arm")]
    + [GYM / f"{n}.xml" for n in ("reacher", "half_cheetah", "ant", "humanoid")],
    ids=lambda p: p.stem,
)
def test_points_are_mujocos_body_site_and_geom_positions(path):
    t = na.models.make(path, push_bodies=(("bob",) if path.stem == "ball_joint" else ()))
    s = _states(t)
    p = t.points(s)
    pj = np.asarray(t.points(jnp.asarray(s)))
    m, d = t.model, mujoco.MjData(t.model)
    for k in range(len(s)):
        d.qpos[:] = t.qpos_of(s[k])
        mujoco.mj_kinematics(m, d)
        where = {"body": d.xpos, "site": d.site_xpos, "geom": d.geom_xpos}
        ref = np.stack([where[kind][i] for kind, i in t.point_kinds])
        np.testing.assert_allclose(p[k], ref, atol=1e-12)
        np.testing.assert_allclose(pj[k], ref, atol=1e-5)
    assert len(t.point_names) == p.shape[1]


def test_generic_pendulum_matches_the_hand_written_one():
    """The project's own pendulum file made generic: same simulation, and its tip sites are
    the hand-written key points."""
    hand = na.models.make("pendulum")
    xml = resources.files("neuroanimator.models") / "assets" / "pendulum.xml"
    gen = GenericMjcf(Path(str(xml)), MjcfOptions(n=hand.spec.n))
    assert gen.spec.nstate == hand.spec.nstate and gen.spec.dt == hand.spec.dt
    assert gen.spec.control_low == hand.spec.control_low
    assert set(gen.spec.angle_state) == set(hand.spec.angle_state)
    rng = np.random.default_rng(3)
    s0 = hand.sample_states(rng, 8)
    u = hand.sample_controls(rng, 8, 10)
    a = hand.simulate(s0, u)
    b = gen.simulate(s0, u)
    np.testing.assert_array_equal(a, b)
    tips = [gen.point_names.index(n) for n in gen.point_names if n.startswith("tip")]
    assert len(tips) == 3
    np.testing.assert_allclose(gen.points(a)[..., tips, :], hand.points(a), atol=1e-9)


@pytest.mark.parametrize(
    "path,options",
    [
        (MJCF / "free_box.xml", {"push_bodies": ("box",)}),
        (GYM / "half_cheetah.xml", {}),
        (GYM / "humanoid.xml", {}),  # fixed tendons: they move with the body
    ],
    ids=["free_box", "half_cheetah", "humanoid"],
)
def test_frame_removes_a_true_symmetry(path, options):
    """Moving the start moves the teacher's whole trajectory the same way, and moving or (for
    a free root) turning it leaves the local state as it is: what the frame operators assume.
    (Turned contacts are not simulated exactly alike: MuJoCo's pyramidal friction cones are
    aligned with the world axes, so only the shift is checked on the simulation.)"""
    t = na.models.make(path, **options)
    assert not t.fixed_frame
    rng = np.random.default_rng(1)
    s0 = t.sample_states(rng, 4)
    u = t.sample_controls(rng, 4, 6)
    f = t.sample_forces(rng, 4, 6)
    angle = 0.7 if t.frame_layout is not None else 0.0
    ref = t.simulate(s0, u, f)
    moved = t.simulate(t.transform_states(s0, 0.0, (1.5, -2.0)), u, f)
    np.testing.assert_allclose(moved, t.transform_states(ref, 0.0, (1.5, -2.0)), atol=1e-6)
    for k in range(4):
        a, _, _ = t.to_local(jnp.asarray(s0[k]), jnp.asarray(u[k, 0]), jnp.asarray(f[k, 0]))
        b, _, _ = t.to_local(
            jnp.asarray(t.transform_states(s0[k], angle, (1.5, -2.0))),
            jnp.asarray(u[k, 0]),
            jnp.asarray(t_forces(t, f[k, 0], angle)),
        )
        np.testing.assert_allclose(t.features(b), t.features(a), atol=1e-5)


def t_forces(t, f, angle):
    return t.transform_forces(f, angle) if t.frame_layout is not None else f


def test_activations_are_state_and_simulate_as_mujoco_steps():
    """Filtered, integrating and muscle actuators carry activations: they are state after
    qpos and qvel, and the teacher's rollout is MuJoCo's own steps from them."""
    t = na.models.make(MJCF / "activated_arm.xml")
    m = t.model
    assert m.na == 3 and t.spec.nstate == m.nq + m.nv + m.na
    assert t.spec.state_names[-3:] == (
        "shoulder_filter_act",
        "elbow_servo_act",
        "shoulder_muscle_act",
    )
    s, u, f = t.sample_typical(np.random.default_rng(3), 4, 6)
    act = s[:, -3:]
    assert np.ptp(act, axis=0).min() > 1e-3  # typical starts spread the activations
    assert np.all((act[:, 1] >= -2.5) & (act[:, 1] <= 2.5) & (act[:, 2] >= 0) & (act[:, 2] <= 1))
    traj = t.simulate(s, u, f)
    d = mujoco.MjData(m)
    for b in range(len(s)):
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:], d.act[:] = s[b, : m.nq], s[b, m.nq : m.nq + m.nv], act[b]
        for k in range(u.shape[1]):
            d.ctrl[:] = u[b, k]
            mujoco.mj_step(m, d, nstep=t.spec.n)
            np.testing.assert_allclose(traj[b, k + 1], np.concatenate([d.qpos, d.qvel, d.act]))
    # the activations matter: the same pose and velocities with others move differently
    other = s.copy()
    other[:, -3:] = 0.0
    moved = t.simulate(other, u, f)
    assert np.abs(moved[:, 1, : m.nq + m.nv] - traj[:, 1, : m.nq + m.nv]).max() > 1e-3
    # a keyframe's start carries its activations; a goal pose rests with none
    from neuroanimator.control.generic import pose_task, start_state

    np.testing.assert_allclose(start_state(t, 0), [0.5, -0.8, 0, 0, 0.2, -0.8, 0.3])
    task = pose_task(t, "bent")
    np.testing.assert_allclose(task.target, [0.5, -0.8, 0, 0, 0, 0, 0])
    assert "3 with activations" in t.describe() and "1 mocap" in t.describe()


def test_limited_joints_give_their_distance_to_either_end():
    """The limit features of hinge_chain's j2 (range ±90°): the distance to each end now and a
    super step ahead, over a tenth of the range, capped at ±1; off for artifacts recorded
    before the option existed."""
    t = na.models.make(MJCF / "hinge_chain.xml")
    off = na.models.make(MJCF / "hinge_chain.xml", limit_features=False)
    w, dt = np.pi / 10, t.spec.dt_super
    s = np.array([[0.3, 1.5, 0.0, 5.0], [0.3, 0.0, 0.0, 0.0], [0.3, -2.0, 0.0, -1.0]])
    ahead = s[:, 1] + dt * s[:, 3]
    want = np.clip(
        np.stack(
            [
                (s[:, 1] + np.pi / 2) / w,
                (np.pi / 2 - s[:, 1]) / w,
                (ahead + np.pi / 2) / w,
                (np.pi / 2 - ahead) / w,
            ],
            axis=-1,
        ),
        -1,
        1,
    )
    x, y = t.features(s), off.features(s)
    assert x.shape[-1] == y.shape[-1] + 4
    k = y.shape[-1] - 3 * 2 * len(t.point_names)  # the limit block sits before the points
    np.testing.assert_allclose(x[:, k : k + 4], want, atol=1e-12)
    np.testing.assert_allclose(np.asarray(t.features(jnp.asarray(s))), x, atol=1e-5)
    assert want[0, 1] < 1 and want[0, 3] < 0 and np.all(want[1] == 1) and want[2, 0] == -1
    assert MjcfOptions.from_dict({}).limit_features is False
    assert MjcfOptions.from_dict(t.options.to_dict()).limit_features is True


def test_closed_chains_start_on_their_constraints():
    """Typical starts of a four-bar linkage are brought back onto its loop, where spreading
    its three hinges independently breaks it (and MuJoCo's pull back blew the simulation
    up); the loop then holds as well as MuJoCo holds it."""
    t = na.models.make(MJCF / "four_bar.xml")
    m, d = t.model, mujoco.MjData(t.model)

    def gap(qpos):  # the connect's residual (m)
        d.qpos[:] = qpos
        mujoco.mj_fwdPosition(m, d)
        return np.abs(d.efc_pos[: d.nefc][d.efc_type[: d.nefc] == 0]).max()

    rng = np.random.default_rng(0)
    spread = t._spread_qpos(rng, 64)
    assert np.median([gap(q) for q in spread]) > 0.05
    q = spread.copy()
    t._onto_constraints(q)
    assert max(gap(x) for x in q) < 1e-8 and np.ptp(q, axis=0).min() > 1.0
    traj = t.simulate(*t.sample_typical(rng, 16, 30))
    assert np.all(np.isfinite(traj)) and max(gap(x[: m.nq]) for x in traj[:, -1]) < 0.05


def test_mocap_bodies_are_fixed_scenery(tmp_path):
    """A mocap body stays where the model puts it: no key point, no length, and an obstacle
    on one fixes the frame as one on the world does."""
    t = na.models.make(MJCF / "activated_arm.xml")
    assert "target" not in t.point_names and t.spec.length < 0.7
    xml = (MJCF / "free_box.xml").read_text()
    assert not na.models.make(MJCF / "free_box.xml").fixed_frame
    post = '<body name="post" mocap="true" pos="1 0 0.5"><geom type="box" size="0.1 0.1 0.5"/>'
    p = tmp_path / "mocap.xml"
    p.write_text(xml.replace('<geom name="floor"', post + '</body><geom name="floor"'))
    g = na.models.make(p, push_bodies=("box",))
    assert g.fixed_frame and "post" not in g.point_names
    # the box pushed toward the post stops against it
    s = g.rest_state(g.model.qpos0)[None]  # the box at the origin, facing the post
    push = np.zeros((1, 20, 3))
    push[..., 0] = 50.0
    x = g.simulate(s, np.zeros((1, 20, g.spec.ncontrol)), push)[0, :, 0]
    assert x.max() < 1.0 - 0.1 and x[-1] > s[0, 0] + 0.3


def test_worlds_with_obstacles_keep_the_fixed_frame(tmp_path):
    assert na.models.make(GYM / "reacher.xml").fixed_frame  # an arena fixed in the world
    assert na.models.make(MJCF / "hinge_chain.xml").fixed_frame
    # a tendon from a site on the world pulls toward a fixed place; one between the box and
    # its flap moves with them
    xml = (MJCF / "free_box.xml").read_text()
    for anchor, fixed in (("world", True), ("box", False)):
        site = '<site name="anchor" pos="0.5 0 1"/>'
        body = xml.replace('<geom name="floor"', site + '<geom name="floor"')
        if anchor == "box":
            body = xml.replace('<geom type="box" size="0.2', site + '<geom type="box" size="0.2')
        body = body.replace(
            '<geom type="box" pos="0.1', '<site name="tip"/><geom type="box" pos="0.1'
        )
        tendon = '<tendon><spatial><site site="anchor"/><site site="tip"/></spatial></tendon>'
        p = tmp_path / f"{anchor}.xml"
        p.write_text(body.replace("<actuator>", tendon + "<actuator>"))
        assert na.models.make(p).fixed_frame == fixed, anchor
    # an equality constraint to the world likewise; between the model's own parts not
    for name, eq, fixed in (
        ("weld", '<weld body1="box"/>', True),
        ("connect", '<connect body1="flap" body2="box" anchor="0.2 0 0"/>', False),
        ("joint", '<joint joint1="hinge" polycoef="0.1 0 0 0 0"/>', False),
    ):
        p = tmp_path / f"eq_{name}.xml"
        p.write_text(xml.replace("<actuator>", f"<equality>{eq}</equality><actuator>"))
        assert na.models.make(p).fixed_frame == fixed, name


def test_simulator_check_picks_the_cheapest_passing_or_the_most_accurate():
    from neuroanimator.fit import check_simulator

    t = na.models.make(MJCF / "slider.xml", push_bodies=("cart",))  # Euler at 5 ms
    r = check_simulator(t, batch=8)
    kinds = [(c["integrator"], c["n"]) for c in r["candidates"]]
    n = t.spec.n
    assert ("RK4", n) in kinds and ("RK4", 2 * n) in kinds and ("EULER", 4 * n) in kinds
    passing = [c for c in r["candidates"] if c["passes"]]
    assert r["converged"] and r["chosen"] == min(passing, key=lambda c: c["seconds"])
    # nothing passes a zero tolerance: the most accurate (least 90th percentile) is chosen
    r = check_simulator(t, batch=8, tolerance=0.0)
    assert not r["converged"]
    assert r["chosen"]["p90"] == min(c["p90"] for c in r["candidates"])


def test_options_set_super_step_simulator_and_bounds():
    t = na.models.make(MJCF / "hinge_chain.xml", fps=25, integrator="EULER", ctrl_bound=2.0)
    assert t.spec.n == 4 and t.spec.integrator == "EULER"  # 1/25 s of 10 ms steps
    assert t.spec.control_low == (-1.0, -2.0) and t.spec.control_high == (1.0, 2.0)
    assert na.models.make(MJCF / "hinge_chain.xml", n=7, timestep=0.002).spec.dt_super == (
        pytest.approx(0.014)
    )


@pytest.mark.parametrize(
    "text,match",
    [
        ("<mujoco><worldbody><body>", "cannot load MJCF"),
        ('<mujoco><worldbody><geom type="sphere" size="1"/></worldbody></mujoco>', "nothing"),
        (
            '<mujoco><worldbody><body><joint/><geom size="1"/></body></worldbody>'
            '<actuator><motor joint="nope"/></actuator></mujoco>',
            "cannot load MJCF",
        ),
        (
            '<mujoco><asset><mesh file="missing.stl"/></asset><worldbody/></mujoco>',
            "cannot load MJCF",
        ),
        (
            '<mujoco><option timestep="0.05"/><worldbody><body>'
            '<joint name="j" axis="0 1 0" stiffness="1e7"/>'
            '<geom type="capsule" fromto="0 0 0 0 0 -.1" size=".01" mass=".001"/></body>'
            '</worldbody><actuator><motor joint="j" gear="1000"/></actuator></mujoco>',
            "unstable",
        ),
        (
            '<mujoco><worldbody><body><joint name="j"/><geom size=".1"/></body></worldbody>'
            '<actuator><motor joint="j" nsample="3" delay="0.01"/></actuator></mujoco>',
            "delayed actuators",
        ),
    ],
    ids=["truncated", "no_actuators", "bad_reference", "missing_file", "diverges", "delay"],
)
def test_bad_files_get_one_line_errors(tmp_path, text, match):
    p = tmp_path / "bad.xml"
    p.write_text(text)
    with pytest.raises(na.ModelError, match=match) as e:
        na.models.make(p)
    assert "\n" not in str(e.value)


def test_missing_file_and_unknown_option(tmp_path):
    with pytest.raises(na.ModelError, match="no such MJCF"):
        na.models.make(tmp_path / "nope.xml")
    with pytest.raises(TypeError):
        na.models.make(MJCF / "slider.xml", colour="red")
    with pytest.raises(na.ModelError, match="no body named"):
        na.models.make(MJCF / "slider.xml", push_bodies=("nope",))


def test_dataset_and_emulator_carry_their_model(tmp_path):
    """A generic emulator directory holds its model: it loads with no file beside it, makes
    its teacher, refuses a changed model file, and data from other options is refused."""
    work = tmp_path / "src"
    work.mkdir()
    (work / "chain.xml").write_text((MJCF / "hinge_chain.xml").read_text())
    t = na.models.make(work / "chain.xml")
    data = generate(t, tmp_path / "d.h5", trajectories=32, steps=4, seed=0, chunk=16)
    ds = load_dataset(data, t)
    assert ds.settings["teacher"]["sha256"] == t.sha256
    with pytest.raises(DatasetError, match="another"):
        load_dataset(data, t.with_options(fps=20))
    cfg = TrainConfig(hidden=(8,), steps_per_epoch=5, max_epochs=1, batch_size=16)
    emu = fit(t, ds, cfg).emulator
    out = tmp_path / "emu"
    save(emu, out)
    (work / "chain.xml").unlink()  # nothing outside the directory is needed
    loaded = na.load(out)
    assert loaded.teacher.record() == t.record()
    s0 = _states(t, 3, seed=5)
    u = t.sample_controls(np.random.default_rng(5), 3, 4)
    np.testing.assert_allclose(loaded.rollout(s0, u), emu.rollout(s0, u), atol=1e-6)
    assert na.models.make(out).record() == t.record()
    assert (out / "model.xml").read_text() == (MJCF / "hinge_chain.xml").read_text()
    meta = json.loads((out / "emulator.json").read_text())
    assert meta["teacher"]["kind"] == "mjcf"
    # a model file that is not the recorded one is refused, by name
    raw = bytearray((out / "model.mjb").read_bytes())
    raw[-9] ^= 0xFF
    (out / "model.mjb").write_bytes(bytes(raw))
    with pytest.raises(EmulatorError, match="does not match|cannot load"):
        na.load(out)
    # a record pointing outside the directory is refused
    (out / "model.mjb").write_bytes(t.source_bytes)
    meta["teacher"]["file"] = "../src/chain.xml"
    (out / "emulator.json").write_text(json.dumps(meta))
    with pytest.raises(EmulatorError, match="plain name"):
        na.load(out)


# ---- generic control tasks -------------------------------------------------------------------
def test_pose_goals_parse_and_success_is_judged_on_the_teacher():
    t = na.models.make(MJCF / "hinge_chain.xml")
    from neuroanimator.control import pose_task

    task = pose_task(t, "j1=0.5,j2=-0.3", seconds=1.0)
    assert task.horizon == round(1.0 / t.spec.dt_super)
    np.testing.assert_allclose(task.target[:2], (0.5, -0.3))
    assert pose_task(t, "0.5,-0.3").target == task.target  # nq values
    # the goal pose held still from the goal succeeds; from the start it does not
    at_goal = na.control.Task(**{**task.__dict__, "start": task.target})
    still = np.zeros((task.horizon, t.spec.ncontrol))
    assert not na.control.validate(t, task, still).success
    # the motors cannot hold j1 against gravity at rest for free: judge the final state only
    ok, errors = at_goal.success(t, np.array([task.target] * 2), still[:1])
    assert ok and errors["max_point_error_m"] < 1e-12
    batch = task.success_all(t, np.array([[task.start, task.target]] * 3), np.zeros((3, 1, 2)))
    assert batch.tolist() == [True] * 3


@pytest.mark.parametrize(
    "goal,match",
    [
        ("nope=1", "no joint named"),
        ("j2=3", "outside its range"),
        ("1,2,3", "2 qpos values"),
        ("j1=abc", "not a number"),
        ("", "empty"),
        ("7", "keyframes"),
    ],
)
def test_bad_pose_goals(goal, match):
    from neuroanimator.control import pose_task
    from neuroanimator.errors import ConfigError

    with pytest.raises(ConfigError, match=match):
        pose_task(na.models.make(MJCF / "hinge_chain.xml"), goal)


def test_point_task_goals():
    from neuroanimator.control import point_task
    from neuroanimator.errors import ConfigError

    t = na.models.make(MJCF / "hinge_chain.xml")
    task = point_task(t, "tip=0.3,0,-0.6")
    ok, _ = task.success(t, np.array([task.start]), np.zeros((0, 2)))
    assert not ok
    with pytest.raises(ConfigError, match="not a key point"):
        point_task(t, "nope=0,0,0")
    with pytest.raises(ConfigError, match="NAME=x,y,z"):
        point_task(t, "tip=1,2")


# ---- fit -------------------------------------------------------------------------------------
def test_fit_resumes_after_a_kill(tmp_path):
    """`fit` killed (SIGKILL) once its training stage is recorded: the same fit again resumes
    without redoing data or training and writes its report; another fit into the same
    directory is refused."""
    from test_cli import _kill_when

    from neuroanimator.errors import ConfigError
    from neuroanimator.fit import FitConfig
    from neuroanimator.fit import fit as run_fit

    out = tmp_path / "fit"

    def trained() -> bool:
        try:
            return "train" in json.loads((out / "fit.json").read_text())["stages"]
        except (OSError, ValueError, KeyError):
            return False

    args = ("fit", MJCF / "slider.xml", "--out", out, "--minutes", 0.1, "--hidden", 8)
    assert _kill_when((*args, "--no-video"), tmp_path, trained, timeout=240)
    state = json.loads((out / "fit.json").read_text())
    assert {"teacher", "simulator", "data", "train"} <= set(state["stages"])
    assert "evaluate" not in state["stages"]
    with np.load(out / "emulator" / "weights.npz") as z:
        weights = {k: z[k] for k in z.files if not k.startswith("u_")}
    data_mtime = (out / "data.h5").stat().st_mtime_ns
    stages = []
    cfg = FitConfig(minutes=0.1, hidden=(8,), video=False)  # what the command line asked
    report = run_fit(MJCF / "slider.xml", out, cfg, progress_fn=lambda *a: stages.append(a[0]))
    assert not any(s.startswith(("simulating training", "training")) for s in stages)
    with np.load(out / "emulator" / "weights.npz") as z:
        for k, w in weights.items():
            np.testing.assert_array_equal(z[k], w)
    assert (out / "data.h5").stat().st_mtime_ns == data_mtime
    assert report["accuracy"]["median"] and (out / "report.md").read_text().startswith("# slider")
    assert json.loads((out / "report.json").read_text())["model"] == "slider"
    assert na.load(out).teacher.record()["sha256"] == state["stages"]["teacher"]["sha256"]
    # the emulator it leaves predicts its own error, and the report says how well
    assert na.load(out).uncertainty is not None
    assert report["uncertainty"]["evaluation"]["typical"]["predicted_median"]
    assert "## Knowing when it is lost" in (out / "report.md").read_text()
    with pytest.raises(ConfigError, match="other settings"):
        run_fit(MJCF / "slider.xml", out, FitConfig(minutes=0.2, hidden=(8,)))


def test_tasks_start_where_asked():
    t = na.models.make(MJCF / "hinge_chain.xml")
    task = na.control.generic_task(t, "pose", "j1=0.5", start="j1=-0.4,j2=0.2", seconds=1.0)
    np.testing.assert_allclose(task.start_state(), [-0.4, 0.2, 0.0, 0.0])
    from neuroanimator.errors import ConfigError

    with pytest.raises(ConfigError, match="outside its range"):
        na.control.generic_task(t, "pose", "j1=0.5", start="j2=9")
