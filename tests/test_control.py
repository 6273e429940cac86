"""Control: objectives and their gradients through the emulator, bounded controls, tasks and
their registry, synthesis judged on the teacher (success and honest failure), MPC, baselines
and the CLI."""

from __future__ import annotations

import dataclasses
import importlib
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_cli import cli

import neuroanimator as na
from neuroanimator.control import objectives as J
from neuroanimator.control.synthesize import _loss_fn, unsquash
from neuroanimator.emulator import rollout_jax
from neuroanimator.errors import ConfigError


@pytest.fixture(scope="module")
def emu():
    return na.load("pendulum")


@pytest.fixture(scope="module")
def teacher():
    return na.models.make("pendulum")


def _custom_task(teacher, name: str, goal, horizon: int = 30) -> na.control.Task:
    """The docstring's "define a task in a few lines": the link-3 tip to a point."""
    goal = np.asarray(goal, dtype=float)
    return na.control.Task(
        name=name,
        model="pendulum",
        horizon=horizon,
        start=(0.0,) * 6,
        objective=J.point_error(teacher.points, goal[None], 10.0, which=(2,), scale=1.5)
        + J.velocity_error((3, 4, 5), 0.05)
        + J.control_effort(1e-4),
        success=na.control.reach_points(
            goal[None], tol=0.075, which=(2,), speed_idx=(3, 4, 5), max_speed=1.0
        ),
    )


# ---- objectives -----------------------------------------------------------------------------
def test_objective_terms_compose_and_wrap_angles():
    s = jnp.zeros((4, 6)).at[-1, 0].set(2 * np.pi + 0.1)
    u = jnp.ones((3, 3))
    obj = J.state_error(jnp.zeros(6), 2.0, angles=(0, 1, 2)) + 0.5 * J.control_effort(1.0)
    parts = obj.parts(s, u)
    # one full turn is no error: 2(1 - cos 0.1) ≈ 0.1²
    assert float(parts["state"]) == pytest.approx(2.0 * 2 * (1 - np.cos(0.1)), rel=1e-4)
    assert float(parts["effort"]) == pytest.approx(0.5 * 9.0)
    assert float(obj(s, u)) == pytest.approx(float(parts["state"] + parts["effort"]))
    along = J.state_error(jnp.zeros(6), 1.0, [1, 0, 0, 0, 0, 0], angles=(0,), along_the_way=True)
    assert float(along(s, u)) == pytest.approx(2 * (1 - np.cos(0.1)), rel=1e-4)  # W_s = e_0


def test_gradient_through_emulator_matches_finite_differences(emu, teacher):
    task = _custom_task(teacher, "fd", [0.6, 0.0, -0.9], horizon=6)
    plan_loss = _loss_fn(emu, lambda goal: task.objective)
    loss = jax.jit(lambda p, s0, t0, u_past, f: plan_loss(p, s0, t0, u_past, f, None))
    s0, u_past, f = jnp.zeros(6), jnp.zeros((6, 3)), jnp.zeros((6, 6))
    p = 0.5 * jax.random.normal(jax.random.key(3), (6, 3))
    g = np.asarray(jax.grad(loss)(p, s0, 0, u_past, f))
    assert np.all(np.isfinite(g)) and np.max(np.abs(g)) > 1e-3
    eps = 1e-2
    for t, j in [(0, 0), (2, 1), (4, 2), np.unravel_index(np.argmax(np.abs(g)), g.shape)]:
        up, dn = p.at[t, j].add(eps), p.at[t, j].add(-eps)
        fd = (float(loss(up, s0, 0, u_past, f)) - float(loss(dn, s0, 0, u_past, f))) / (2 * eps)
        assert fd == pytest.approx(float(g[t, j]), rel=3e-2, abs=2e-3)


def test_envelope_penalty_adds_the_steps_outside_the_envelope(emu, teacher):
    """``envelope_weight``: the planning loss grows by w·Σ max(0, e_t − 1)² over the steps
    from t0 on (run from s0), e_t the envelope scores ``rollout(uncertainty=True)`` reports;
    a plan that stays inside costs nothing more."""
    task = _custom_task(teacher, "env", [0.6, 0.0, -0.9], horizon=12)
    f = jnp.zeros((12, 6))
    s0 = np.zeros(6)
    s0[3:] = 8.0 * np.asarray(teacher.VEL_STD)  # spinning hard: outside the envelope
    w = 2.5
    plain = _loss_fn(emu, lambda goal: task.objective)
    guarded = _loss_fn(emu, lambda goal: task.objective, envelope_weight=w)
    for start, p in ((s0, 3.0 * jnp.ones((12, 3))), (np.zeros(6), jnp.zeros((12, 3)))):
        u = np.asarray(jnp.tanh(p))
        extras = []
        for t0 in (0, 1):  # from t0 on the plan runs from s0 (the state at t0)
            env = emu.rollout(start[None], u[None, t0:], uncertainty=True).envelope[0]
            extras.append(w * np.sum(np.maximum(env - 1.0, 0.0) ** 2))
            got = [
                float(fn(p, jnp.asarray(start, jnp.float32), t0, jnp.asarray(u), f, None))
                for fn in (guarded, plain)
            ]
            assert got[0] - got[1] == pytest.approx(extras[-1], rel=1e-3, abs=1e-6)
        # the spin starts outside, hanging still stays inside
        assert (min(extras) > 0) == (start is s0) and min(extras) >= 0


def test_rollout_from_t0_is_rollout_jax_shifted(emu):
    u = 0.7 * jnp.sin(jnp.arange(24.0).reshape(8, 3))
    f = jnp.zeros((8, 6))
    s0 = jnp.asarray([0.1, -0.2, 0.3, 0.0, 0.5, 0.0])
    ref = rollout_jax(emu, s0, u, f)
    np.testing.assert_allclose(rollout_jax(emu, s0, u, f, t0=0), ref, atol=1e-5)
    held = jax.jit(lambda t0: rollout_jax(emu, s0, u, f, t0=t0))(3)  # t0 traced, as in MPC
    np.testing.assert_allclose(held[:4], np.broadcast_to(s0, (4, 6)))
    np.testing.assert_allclose(held[3:], rollout_jax(emu, s0, u[3:], f[3:]), atol=1e-5)


# ---- bounds ---------------------------------------------------------------------------------
def test_squash_never_leaves_the_bounds():
    lo, hi = jnp.asarray([-1.0, 0.0, 2.0]), jnp.asarray([1.0, 5.0, 2.5])
    p = jnp.asarray([[1e30, -1e30, 3.0], [-1e6, 1e6, -40.0], [0.0, 0.0, 0.0]])
    u = np.asarray(na.control.squash(p, lo, hi))
    assert np.all(u >= np.asarray(lo)) and np.all(u <= np.asarray(hi))
    np.testing.assert_allclose(u[2], [0.0, 2.5, 2.25])
    back = na.control.squash(unsquash(jnp.asarray([[0.3, 1.0, 2.1]]), lo, hi), lo, hi)
    np.testing.assert_allclose(back, [[0.3, 1.0, 2.1]], atol=5e-3)


def test_synthesized_controls_respect_bounds_even_from_huge_parameters(emu):
    task = na.control.get_task("pendulum", "reach")
    res = na.control.synthesize(
        emu, task, key=jax.random.key(0), iterations=20, chunk=10, restarts=2,
        init_scale=1e4, learning_rate=100.0,
    )  # fmt: skip
    assert res.controls.shape == (task.horizon, 3) and np.all(np.isfinite(res.controls))
    assert np.all(np.abs(res.controls) <= 1.0)


# ---- synthesis judged on the teacher --------------------------------------------------------
def test_open_loop_synthesis_succeeds_on_the_teacher(emu, teacher):
    task = na.control.get_task("pendulum", "reach")
    res = na.control.synthesize(emu, task, key=jax.random.key(0), iterations=300, restarts=4)
    assert res.emulator_evaluations == 300 * 4 and res.teacher_evaluations == 0
    v = na.control.validate(teacher, task, res.controls)
    assert v.success, v.errors
    assert v.states.shape == (task.horizon + 1, 6)
    assert v.errors["max_point_error_m"] <= 0.075 and v.errors["max_speed"] <= 1.0
    # the verdict is the teacher's: replaying the controls reproduces its trajectory
    again = teacher.simulate(task.start_state()[None], res.controls[None])[0]
    np.testing.assert_allclose(v.states, again)


def test_impossible_task_reports_failure(emu, teacher):
    task = _custom_task(teacher, "unreachable", [2.5, 0.0, 0.0], horizon=20)  # reach is 1.5 m
    res = na.control.synthesize(
        emu, task, key=jax.random.key(1), iterations=100, restarts=2, check_on_teacher=True
    )
    assert res.verdict is not None and not res.verdict.success
    assert res.verdict.errors["max_point_error_m"] > 0.9
    assert res.teacher_evaluations == 2 * 2  # two restarts played after each of 2 chunks
    assert not na.control.validate(teacher, task, res.controls).success


def test_teacher_checks_play_the_restarts_of_lowest_emulator_objective(emu, teacher, monkeypatch):
    """Each check plays ``checked_restarts`` restarts on the teacher, the emulator's best
    first: the three played of four are the three lowest objectives of all four."""
    synth = importlib.import_module("neuroanimator.control.synthesize")  # the module

    task = _custom_task(teacher, "unreachable", [2.5, 0.0, 0.0], horizon=20)
    played: list[np.ndarray] = []
    real = synth.validate_batch

    def spy(t, tk, controls):
        played.append(np.asarray(controls))
        return real(t, tk, controls)

    monkeypatch.setattr(synth, "validate_batch", spy)
    runs = {}
    for n in (3, 4):
        played.clear()
        res = synth.synthesize(
            emu,
            task,
            key=jax.random.key(5),
            iterations=50,
            restarts=4,
            check_on_teacher=True,
            checked_restarts=n,
        )
        assert res.teacher_evaluations == n and played[0].shape[0] == n
        runs[n] = [synth.emulator_objective(emu, task, u) for u in played[0]]
        np.testing.assert_allclose(played[0][0], res.controls)
    assert runs[3] == sorted(runs[3]) and runs[4] == sorted(runs[4])
    np.testing.assert_allclose(runs[3], runs[4][:3], rtol=1e-6)
    with pytest.raises(ConfigError, match="checked_restarts"):
        synth.synthesize(emu, task, key=jax.random.key(5), iterations=50, checked_restarts=0)


def test_mpc_replans_from_the_teachers_state(emu):
    task = na.control.get_task("pendulum", "reach")
    cfg = na.control.MPCConfig(
        plan=na.control.SynthConfig(iterations=200, chunk=50, restarts=4), replan_every=10
    )
    res = na.control.mpc(emu, task, cfg, key=jax.random.key(0))
    assert res.replans == 3 and res.emulator_evaluations == (4 + 1 + 1) * 50 * 4
    assert res.verdict.success, res.verdict.errors
    # one predicted objective per plan, timed in order
    assert len(res.history) == len(res.history_s) == 3 and np.all(np.diff(res.history_s) > 0)
    assert np.all(np.isfinite(res.history))
    assert np.all(np.abs(res.controls) <= 1.0)


def test_solve_replans_at_the_tasks_interval_unless_told(emu):
    """MPC re-plans every ``task.replan_every`` super steps by default (land declares 1),
    and every ``replan_every`` when given."""
    assert na.control.get_task("pendulum", "swing-up").replan_every == 5
    assert na.control.get_task("lander", "land").replan_every == 1
    assert na.control.get_task("truck", "park").replan_every == 5
    task = dataclasses.replace(na.control.get_task("pendulum", "reach"), horizon=6, replan_every=2)
    plan = na.control.SynthConfig(iterations=4, chunk=2, restarts=2)
    key = jax.random.key(0)
    own = na.control.solve(emu, task, plan, key=key, closed_loop=True)
    told = na.control.solve(emu, task, plan, key=key, closed_loop=True, replan_every=3)
    assert (own.figures["replans"], told.figures["replans"]) == (3, 2)


def test_a_goal_planned_as_its_mirror_image_is_judged_as_itself(emu, monkeypatch):
    """A family that plans some goals as their mirror images (``GoalFamily.mirror``; here a
    test family on the pendulum, whose teacher is mirror-symmetric): the image task is
    solved, its controls mirrored back and judged on the teacher against the goal itself,
    which gives exactly the mirror image of solving the image directly."""
    from neuroanimator.control.tasks import mirrored_task
    from neuroanimator.control.tasks import pendulum as tp

    family = dataclasses.replace(
        tp.GOALS["reach"], mirror=lambda v: [-x for x in v] if v[0] < 0 else None
    )
    monkeypatch.setitem(tp.GOALS, "reach", family)
    seconds = 6 * emu.spec.dt_super
    right = na.control.goal_task("pendulum", "reach", "-40,20,10", seconds=seconds)
    left, _ = mirrored_task(right)
    assert left.goal == (40.0, -20.0, -10.0) and left.horizon == right.horizon == 6
    assert mirrored_task(left) is None  # already on the side planned directly
    assert mirrored_task(na.control.goal_task("truck", None, "-7,2,-45")) is None
    # the dolphin's swim plans a point to the right as its image on the left
    swim, _ = mirrored_task(na.control.goal_task("dolphin", None, "0.5,-1.2,0"))
    assert swim.goal == (0.5, 1.2, 0.0)
    assert mirrored_task(na.control.goal_task("dolphin", None, "0.5,1.2,0")) is None
    plan = na.control.SynthConfig(iterations=20, restarts=2)
    key = jax.random.key(3)
    direct = na.control.solve(emu, left, plan, key=key, closed_loop=False)
    mirrored = na.control.solve(emu, right, plan, key=key, closed_loop=False)
    assert mirrored.figures["mirrored_goal"] == [40.0, -20.0, -10.0]
    assert "mirrored_goal" not in direct.figures
    np.testing.assert_allclose(mirrored.controls, -direct.controls)
    np.testing.assert_allclose(mirrored.verdict.states, -direct.verdict.states, atol=1e-9)
    assert mirrored.verdict.success == direct.verdict.success
    assert mirrored.verdict.errors == pytest.approx(direct.verdict.errors, rel=1e-9, abs=1e-12)


def test_baselines_stop_at_success_or_budget(teacher):
    task = na.control.get_task("pendulum", "reach")
    sa = na.control.annealing(teacher, task, na.control.BaselineConfig(max_evaluations=30))
    assert sa.stopped_because == "evaluation budget" and sa.teacher_evaluations == 30
    assert not sa.verdict.success
    es = na.control.cma_es(teacher, task, na.control.BaselineConfig(budget_s=1.0, popsize=8))
    assert es.teacher_evaluations % 8 == 0 and es.stopped_because in ("success", "time budget")
    assert es.verdict.success == (es.stopped_because == "success")


# ---- tasks ----------------------------------------------------------------------------------
def test_task_registry(teacher):
    names = [t.name for t in na.control.tasks_for("pendulum")]
    assert names[:2] == ["swing-up", "reach"]
    assert na.control.get_task("pendulum").name == "swing-up"  # the default: first registered
    task = na.control.register_task(_custom_task(teacher, "test-tip-to-point", [0.6, 0, -0.9]))
    assert na.control.get_task("pendulum", "test-tip-to-point") is task
    with pytest.raises(ConfigError, match="already registered"):
        na.control.register_task(task)
    with pytest.raises(ConfigError, match="unknown task 'nope'.*swing-up"):
        na.control.get_task("pendulum", "nope")
    with pytest.raises(na.ModelError, match="unknown model"):
        na.control.get_task("no-such-model")
    d = json.loads(task.to_json())
    assert d["horizon"] == 30 and [n for n, _ in d["objective_terms"]][0] == "points"


def test_swing_up_target_is_upright(teacher):
    task = na.control.get_task("pendulum", "swing-up")
    tips = np.asarray(teacher.points(np.asarray(task.target)))
    np.testing.assert_allclose(tips[:, 2], [0.5, 1.0, 1.5], atol=1e-12)  # straight up
    ok, err = task.success(teacher, np.zeros((2, 6)), np.zeros((1, 3)))  # hanging: failure
    assert not ok and err["max_point_error_m"] == pytest.approx(3.0)


# ---- CLI ------------------------------------------------------------------------------------
def test_cli_control_smoke(tmp_path):
    r = cli(
        "control", "pendulum", "--task", "reach", "--iterations", 60, "--restarts", 2,
        "--envelope-weight", 1, "--json", "--out", "C", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["task"] == "reach" and res["method"] == "gradient-open-loop"
    assert isinstance(res["success"], bool) and res["objective"] >= 0 and res["wall_s"] > 0
    with np.load(tmp_path / "C" / "controls.npz", allow_pickle=False) as z:
        assert z["controls"].shape == (30, 3) and z["teacher_states"].shape == (31, 6)
    assert json.loads((tmp_path / "C" / "task.json").read_text())["name"] == "reach"


def test_cli_control_by_ilqr(tmp_path):
    r = cli(
        "control", "pendulum", "--task", "reach", "--method", "ilqr", "--iterations", 3,
        "--replan-iterations", 1, "--replan-every", 10, "--json", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["method"] == "ilqr-mpc" and res["replans"] == 3  # 30 super steps, every 10
    assert isinstance(res["success"], bool) and len(res["history"]) == 3
    for bad, why in (
        (["--method", "nope"], "unknown method 'nope'"),
        (["--method", "ilqr", "--open-loop"], "no open loop"),
        (["--method", "ilqr", "--refine", "1"], "--method is for planning"),
        (["--method", "ilqr", "--envelope-weight", "1"], "weighs gradient plans"),
    ):
        r = cli("control", "pendulum", *bad, "--json", cwd=tmp_path)
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        assert why in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_tasks_declare_their_method(emu):
    """iLQR by default where it measured best (swing-up, park, land, the reach family's goals;
    the truck's and the lander's families by gradient MPC), and the task's method is what
    ``solve`` runs unless told, falling back to gradient where iLQR does not apply."""
    swing = na.control.get_task("pendulum", "swing-up")
    assert swing.method == "ilqr" and na.control.get_task("truck", "park").method == "ilqr"
    assert na.control.goal_task("pendulum", "reach", "30,20,10").method == "ilqr"
    assert na.control.goal_task("truck", "park", "-7,2,-45").method == "gradient"
    assert na.control.get_task("lander", "land").method == "ilqr"
    assert na.control.goal_task("lander", "land", "1,1").method == "gradient"
    assert na.control.method_for(swing) == "ilqr"
    assert na.control.method_for(swing, closed_loop=False) == "gradient"
    assert na.control.method_for(swing, "gradient") == "gradient"
    with pytest.raises(ConfigError, match="no open loop"):
        na.control.method_for(swing, "ilqr", closed_loop=False)
    with pytest.raises(ConfigError, match="unknown method"):
        dataclasses.replace(swing, method="newton")
    task = dataclasses.replace(na.control.get_task("pendulum", "reach"), horizon=6)
    cfg = na.control.ILQRConfig(iterations=2, replan_iterations=1, seed_iterations=0)
    sol = na.control.solve(emu, task, key=jax.random.key(0), method="ilqr", ilqr=cfg)
    assert sol.method == "ilqr-mpc" and sol.figures["replans"] == 2  # every 5: steps 0 and 5


def test_cli_control_bad_task(tmp_path):
    r = cli("control", "pendulum", "--task", "nope", "--json", cwd=tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "unknown task 'nope'" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert r.stdout == "" and not any(tmp_path.iterdir())
    r = cli("control", "pendulum", "--envelope-weight", -1, "--iterations", 1, cwd=tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr and "envelope_weight" in r.stderr


# ---- free bodies: truck park, lander land ---------------------------------------------------
@pytest.fixture(scope="module")
def truck():
    return na.models.make("truck")


@pytest.fixture(scope="module")
def lander():
    return na.models.make("lander")


def _hand_parking() -> np.ndarray:
    """A known-good parking manoeuvre (found by hand on the teacher): reverse, full left lock
    while reversing, brake. (32, 2) controls."""
    u = np.zeros((32, 2))
    u[:4, 0], u[4:12, 0], u[14:18, 0] = -1.0, -0.3, 0.6
    u[2:14, 1] = 1.0
    return u


def test_free_body_tasks_are_registered_and_default():
    park, land = na.control.get_task("truck"), na.control.get_task("lander")
    assert (park.name, land.name) == ("park", "land")
    assert [t.name for t in na.control.tasks_for("truck")][0] == "park"
    assert park.horizon == 32 and land.horizon == 80
    assert "0.5 m" in park.description and "10°" in park.description
    assert "1.5 m" in land.description and "1 m/s" in land.description
    assert len(park.start) == 19 and len(land.start) == 13
    for task in (park, land):  # objectives are finite and differentiable on a trajectory
        S, U = len(task.start), 2 if task is park else 4
        s = jnp.tile(jnp.asarray(task.start, jnp.float32), (task.horizon + 1, 1))
        gs, gu = jax.grad(task.objective, argnums=(0, 1))(s, jnp.full((task.horizon, U), 0.3))
        assert gs.shape == s.shape and gu.shape == (task.horizon, U)
        assert np.all(np.isfinite(np.asarray(gs))) and np.all(np.isfinite(np.asarray(gu)))
        assert np.isfinite(float(task.objective(s, jnp.zeros((task.horizon, U)))))
        assert S == s.shape[1]


def test_park_success_on_the_teacher(truck):
    task = na.control.get_task("truck")
    still = na.control.validate(truck, task, np.zeros((32, 2)))  # stays at the start: failure
    assert not still.success and still.errors["position_error_m"] == pytest.approx(45**0.5, 1e-3)
    assert still.errors["heading_error_deg"] == pytest.approx(60.0, abs=0.1)
    good = na.control.validate(truck, task, _hand_parking())
    assert good.success, good.errors
    assert good.objective < still.objective / 50


def test_land_objective_weighs_tilt_and_drift_near_the_ground_only():
    from neuroanimator.control.tasks.lander import QW, QX, VY, Z, land_objective
    from neuroanimator.models.lander import REST_HEIGHT

    level = land_objective((0.0, 0.0)).parts
    T = 8
    s = np.zeros((T + 1, 13), np.float32)
    s[:, QW] = 1.0
    u = jnp.zeros((T, 4))

    def cost(z, tilt_deg=0.0, vy=0.0):
        st = s.copy()
        st[:, Z] = REST_HEIGHT + z
        st[:, QW], st[:, QX] = np.cos(np.radians(tilt_deg) / 2), np.sin(np.radians(tilt_deg) / 2)
        st[:, VY] = vy
        return float(level(jnp.asarray(st), u)["level"])

    assert cost(0.1) == pytest.approx(0.0, abs=1e-9)
    assert cost(0.1, tilt_deg=15) > 100 * cost(3.0, tilt_deg=15) > 0  # near the ground, not above
    assert cost(0.1, vy=0.7) > 100 * cost(3.0, vy=0.7) > 0
    assert cost(0.1, tilt_deg=15) > cost(0.1, tilt_deg=5)


def test_land_objective_has_finite_gradients_far_above_the_ground():
    # the near-ground weight was 1/(1 + exp((h - near)/width)): its exponential overflowed
    # float32 ~23 m up, and its gradient (inf/inf) made a policy's whole gradient NaN
    from neuroanimator.control.tasks.lander import QW, VZ, Z, land_objective

    T = 6
    s = np.zeros((T + 1, 13), np.float32)
    s[:, QW] = 1.0
    s[:, VZ] = np.linspace(-1.0, 2.0, T + 1)
    objective = land_objective((1.0, -1.0))
    u = jnp.full((T, 4), 0.3)
    for z in (0.5, 10.0, 40.0, 400.0):
        st = s.copy()
        st[:, Z] = z
        value, grad = jax.value_and_grad(objective, argnums=(0, 1))(jnp.asarray(st), u)
        assert np.isfinite(float(value)), z
        assert all(np.isfinite(np.asarray(g)).all() for g in grad), z
    assert float(J.near_ground(jnp.float32(400.0), 0.8, 0.25)) == 0.0
    assert float(J.near_ground(jnp.float32(-5.0), 0.8, 0.25)) == pytest.approx(1.0)
    assert float(J.near_ground(jnp.float32(0.8), 0.8, 0.25)) == pytest.approx(0.5)


def test_lander_touchdown_detector(lander):
    from neuroanimator.control.tasks.lander import touchdown
    from neuroanimator.models.lander import GRAVITY, HOVER, REST_HEIGHT

    task = na.control.get_task("lander")
    fall = na.control.validate(lander, task, np.zeros((80, 4)))  # engine off: a hard landing
    e = fall.errors
    assert not fall.success and e["touchdown_step"] == 22
    # free fall of the feet from 8.9 m to contact (centre 0.12 m up), starting at 1 m/s down
    v = np.sqrt(1.0 + 2 * GRAVITY * (10.0 - 1.1 - 0.12))
    assert e["touchdown_speed_mps"] == pytest.approx(v, abs=0.1)
    hover = na.control.validate(lander, task, np.tile([HOVER, 0, 0, 0], (80, 1)))
    assert not hover.success  # descends at a steady 1 m/s, drifting 1.8 m off the pad
    assert touchdown(lander, hover.states[:60], hover.controls[:59]) is None  # still flying
    # a gentle touch-down on the pad: 0.5 m/s down from 0.3 m up, the engine at 80 % of hover
    s0 = np.array([[0.2, 0, REST_HEIGHT + 0.3, 1, 0, 0, 0, 0, 0, -0.5, 0, 0, 0]])
    u = np.tile([0.8 * HOVER, 0, 0, 0], (1, 24, 1))
    states = lander.simulate(s0, u)[0]
    k, _, speed = touchdown(lander, states, u[0])
    v = np.sqrt(0.5**2 + 2 * 0.2 * GRAVITY * 0.3)  # falls 0.3 m at a fifth of lunar gravity
    assert 1 <= k <= 6 and speed == pytest.approx(v, abs=0.03)
    ok, err = task.success(lander, states, u[0])
    assert ok, err
    # at hover throttle it bounces off and floats above the pad: not at rest, a failure
    u = np.tile([HOVER, 0, 0, 0], (1, 24, 1))
    ok, err = task.success(lander, lander.simulate(s0, u)[0], u[0])
    assert not ok and err["touchdown_step"] >= 1 and err["final_height_m"] > REST_HEIGHT + 0.1


def test_truck_mpc_parks_on_the_teacher():  # ~20 s on two cores, mostly compilation
    emu, task = na.load("truck"), na.control.get_task("truck")
    cfg = na.control.MPCConfig(
        plan=na.control.SynthConfig(iterations=300, chunk=50, restarts=8), replan_every=4
    )
    res = na.control.mpc(emu, task, cfg, key=jax.random.key(0))
    assert res.verdict.success, res.verdict.errors
    assert np.all(np.abs(res.controls) <= 1.0)


@pytest.mark.slow
def test_lander_mpc_lands_on_the_teacher(lander):  # ~30 s, compilation included
    emu, task = na.load("lander"), na.control.get_task("lander")
    cfg = na.control.MPCConfig(
        plan=na.control.SynthConfig(iterations=400, chunk=50, restarts=8), replan_every=2
    )
    res = na.control.mpc(emu, task, cfg, key=jax.random.key(1))
    e = res.verdict.errors
    assert res.verdict.success, e
    assert 0 < e["touchdown_step"] < task.horizon and e["touchdown_speed_mps"] <= 1.0
    assert np.all(res.controls >= lander.spec.control_low)
    assert np.all(res.controls <= lander.spec.control_high)


# ---- nominal (warm-start) controls ----------------------------------------------------------
def test_nominal_start_is_respected(lander):
    from neuroanimator.control.synthesize import initial_params, squash
    from neuroanimator.models.lander import HOVER

    task = na.control.get_task("lander")
    assert task.nominal == pytest.approx((HOVER, 0.0, 0.0, 0.0))
    cfg = na.control.SynthConfig(restarts=3, init_scale=0.3)
    lo, hi = np.asarray(lander.spec.control_low), np.asarray(lander.spec.control_high)
    p = initial_params(lander, task, cfg, key=jax.random.key(0))
    assert p.shape == (3, 80, 4)
    u = np.asarray(squash(p, lo, hi))
    np.testing.assert_allclose(u[0], np.tile(task.nominal, (80, 1)), atol=1e-5)  # exact
    assert not np.allclose(u[1], u[0]) and np.abs(u[1:, :, 0] - HOVER).mean() < 0.3  # jittered
    # a warm start (MPC's re-plans) overrides the nominal; no nominal: noise about mid-range
    warm = np.full((80, 4), 0.5)
    pw = initial_params(lander, task, cfg, key=jax.random.key(0), warm=warm)
    np.testing.assert_allclose(np.asarray(squash(pw[0], lo, hi)), warm, atol=1e-5)
    plain = dataclasses.replace(task, nominal=None)
    p0 = initial_params(lander, plain, cfg, key=jax.random.key(0))
    assert float(jnp.abs(p0).mean()) == pytest.approx(0.3 * (2 / np.pi) ** 0.5, rel=0.1)
    assert "nominal" in task.to_dict()
    with pytest.raises(ConfigError, match="nominal"):
        na.control.register_task(dataclasses.replace(task, name="bad", nominal=(2.0, 0, 0, 0)))


# ---- dolphin: swim ----------------------------------------------------------------------------
def _hand_swim(T: int, amp: float = 0.9) -> np.ndarray:
    """A 1 Hz beat of the mid and rear pairs (the rear a quarter period behind, antagonists
    never together), front_right held to turn left. (T, 6) controls."""
    w = 2 * np.pi * (np.arange(T) + 0.5) * 0.125
    mid, rear = np.sin(w), np.sin(w - np.pi / 2)
    u = np.zeros((T, 6))
    u[:, 1] = 1.0
    u[:, 2], u[:, 3] = amp * np.maximum(mid, 0), amp * np.maximum(-mid, 0)
    u[:, 4], u[:, 5] = amp * np.maximum(rear, 0), amp * np.maximum(-rear, 0)
    return u


def test_dolphin_swim_is_registered_and_default():
    dolphin = na.models.make("dolphin")
    task = na.control.get_task("dolphin")
    assert task.name == "swim" and [t.name for t in na.control.tasks_for("dolphin")][0] == "swim"
    assert task.horizon == 64 and "0.4 m" in task.description
    np.testing.assert_allclose(task.start_state(), dolphin.rest_state())
    s = jnp.tile(jnp.asarray(task.start, jnp.float32), (task.horizon + 1, 1))
    gs, gu = jax.grad(task.objective, argnums=(0, 1))(s, jnp.full((task.horizon, 6), 0.3))
    assert np.all(np.isfinite(np.asarray(gs))) and np.all(np.isfinite(np.asarray(gu)))
    # zero controls from rest: the body stays at rest (the teacher's trajectory, checked in
    # the slow test below), 1.58 m from the target, a failure
    rest = np.tile(dolphin.rest_state(), (task.horizon + 1, 1))
    ok, err = task.success(dolphin, rest, np.zeros((task.horizon, 6)))
    assert not ok and err["com_error_m"] == pytest.approx((1.5**2 + 0.5**2) ** 0.5, abs=1e-6)
    # a success test on a state already at the target
    moved = dolphin.perturb(dolphin.rest_state(), 0.0)
    moved[: 3 * dolphin.body.nnode] += np.tile((1.5, 0.3, 0.0), dolphin.body.nnode)
    ok, err = task.success(dolphin, moved[None], None)
    assert ok and err["com_error_m"] == pytest.approx(0.2, abs=1e-6)


@pytest.mark.slow
def test_dolphin_swim_on_the_teacher():  # ~15 s: the teacher at 80 substeps per super step
    """At rest the centre of mass stays at the origin (a failure); a hand-made 1 Hz beat
    turning left (front_right held) gets there."""
    dolphin, task = na.models.make("dolphin"), na.control.get_task("dolphin")
    still, beat = na.control.validate_batch(
        dolphin, task, np.stack([np.zeros((task.horizon, 6)), _hand_swim(task.horizon)])
    )
    assert not still.success
    assert still.errors["com_error_m"] == pytest.approx((1.5**2 + 0.5**2) ** 0.5, abs=0.02)
    assert beat.success and beat.errors["com_error_m"] < 0.3, beat.errors


@pytest.mark.slow
def test_dolphin_swim_synthesized_through_the_shipped_emulator():  # ~1 min, compilation included
    """Gradient descent through the shipped emulator finds a swim that succeeds on the
    teacher: open loop (the best restarts played on the teacher every 50 iterations) and
    closed loop (re-planning every 4 super steps from the teacher's state)."""
    emu, task = na.load("dolphin"), na.control.get_task("dolphin")
    cfg = na.control.SynthConfig(iterations=200, chunk=50, restarts=8, check_on_teacher=True)
    res = na.control.synthesize(emu, task, cfg, key=jax.random.key(0))
    assert res.verdict.success, res.verdict.errors
    plan = na.control.SynthConfig(iterations=200, chunk=50, restarts=8)
    cfg = na.control.MPCConfig(plan=plan, replan_every=4)
    res = na.control.mpc(emu, task, cfg, key=jax.random.key(0))
    assert res.verdict.success and res.verdict.errors["com_error_m"] < 0.2, res.verdict.errors


# ---- goals ------------------------------------------------------------------------------------
def test_park_horizon_follows_the_manoeuvre():
    """The truck's turning to a spot, on the simpler of driving forward or reversing: none
    straight ahead or behind at the start's heading, the heading change in place, symmetric
    left and right; the horizon grows with it past 60°, and with the distance."""
    from neuroanimator.control.tasks.truck import park_task, park_turning

    r = np.radians
    assert park_turning((6.0, 0.0), 0.0) == pytest.approx(0.0, abs=1e-12)
    assert park_turning((-6.0, 0.0), 0.0) == pytest.approx(0.0, abs=1e-12)  # reversing
    assert park_turning((6.0, 0.0), r(170)) == pytest.approx(r(170))
    assert park_turning((-6.0, 3.0), r(-60)) == pytest.approx(r(60))  # the default spot
    for g, psi in (((2.0, 5.0), -30.0), ((-5.0, 4.0), 100.0)):
        mirrored = park_turning((g[0], -g[1]), r(-psi))
        assert park_turning(g, r(psi)) == pytest.approx(mirrored)
    assert park_task().horizon == 32  # 8 s: the default spot turns 60°
    easy, hard = park_task((6.0, 3.0), r(30)), park_task((6.0, 3.0), r(180))
    assert easy.horizon == 32 and hard.horizon > easy.horizon
    assert park_task((10.0, 5.0), r(30)).horizon > easy.horizon


def test_goal_tasks_take_their_goals_and_refuse_bad_ones():
    from neuroanimator.errors import ConfigError

    park = na.control.goal_task("truck", None, "-7,2,-45")
    assert park.name == "park" and park.target[:2] == (-7.0, 2.0)
    assert park.horizon >= na.control.get_task("truck").horizon  # farther: more time
    ok, _ = park.success(na.models.make("truck"), np.array([park.target]), np.zeros((0, 2)))
    assert ok  # standing on the spot at the goal heading is success
    land = na.control.goal_task("lander", "land", [1.0, 1.0])
    assert land.target[:2] == (1.0, 1.0) and land.horizon == 80
    assert land.start == na.control.get_task("lander").start  # the start left out: the default
    high = na.control.goal_task("lander", "land", "1,1,15,0.6,-0.4,-2")
    s = high.start_state()
    assert high.goal == (1.0, 1.0, 15.0, 0.6, -0.4, -2.0) and high.target[:2] == (1.0, 1.0)
    assert (s[2], s[7], s[8], s[9]) == (15.0, 0.6, -0.4, -2.0) and tuple(s[:2]) == (2.0, -1.5)
    assert high.horizon == 80  # 10 s from any start of the range
    reach = na.control.goal_task("pendulum", "reach", "90,-90,0", seconds=1.5)
    default = na.control.get_task("pendulum", "reach")
    np.testing.assert_allclose(reach.target, default.target, atol=1e-12)
    assert reach.horizon == default.horizon
    assert na.control.goal_task("dolphin", None, "1,0,0").horizon == 64
    # a point off the nose's axis gets time to turn, and is re-planned on the teacher's state
    ahead, side = na.control.get_task("dolphin"), na.control.goal_task("dolphin", None, "0,1.5,0")
    assert ahead.horizon == 64 and not ahead.closed_loop
    assert side.horizon == 112 and side.closed_loop  # 8 s + 6 s for the 90° turn
    half = na.control.goal_task("dolphin", None, [1.5 * np.cos(1.0), 1.5 * np.sin(1.0), 0.0])
    assert 64 < half.horizon < 112  # 57°: part of the turn's time
    for model, goal, match in [
        ("truck", "30,0,0", "unreachable"),
        ("lander", "40,0", "unreachable"),
        ("lander", "1,1,20", "5-15 m up"),
        ("lander", "1,1,10,0.8,0.8,0", "at most 1 m/s sideways"),
        ("lander", "1,1,10,0,0,-3", "-2 to 0.5 m/s vertically"),
        ("lander", "1", "takes 2 to 6"),
        ("lander", "1,1,10,0,0,0,0", "takes 2 to 6"),
        ("dolphin", "9,0,0", "unreachable"),
        ("truck", "1,2", "takes 3"),
        ("lander", "a,b", "cannot read"),
        ("pendulum", "nan,0,0", "finite"),
    ]:
        with pytest.raises(ConfigError, match=match):
            na.control.goal_task(model, None, goal)
    assert set(na.control.goal_help("truck")) == {"park"}
