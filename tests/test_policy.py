"""Goals as traced parameters, goal-conditioned policies and goal schedules: the families'
traceable objectives against the tasks they build, the closed-loop rollout against the open
one, policy training, storage and its refusals, MPC following a changing goal, and the CLI."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_cli import cli, ok_json

import neuroanimator as na
from neuroanimator.control.tasks import goal_schedule, random_goals
from neuroanimator.control.tasks.core import _goal_families
from neuroanimator.emulator import rollout_feedback, rollout_jax
from neuroanimator.errors import ConfigError, EmulatorError

FAMILIES = [("pendulum", "reach"), ("truck", "park"), ("lander", "land"), ("dolphin", "swim")]


@pytest.mark.parametrize(("model", "name"), FAMILIES)
def test_traced_family_objective_is_the_tasks_own(model, name):
    """One compiled function of the goal values gives every goal's task objective."""
    teacher = na.models.make(model)
    family = _goal_families(model)[name]
    rng = np.random.default_rng(5)
    T = 40
    s = jnp.asarray(teacher.sample_states(rng, T + 1), jnp.float32)
    u = jnp.asarray(teacher.sample_controls(rng, 1, T)[0], jnp.float32)
    f = jax.jit(lambda g: family.objective(g, T)(s, u))
    for goal in random_goals(model, name, 3, seed=11):
        task = family.build(goal, T * teacher.spec.dt_super)
        assert task.horizon == T
        want = float(task.objective(s, u))
        assert float(f(jnp.asarray(goal, jnp.float32))) == pytest.approx(want, rel=2e-5)


def test_verdicts_of_a_familys_goals_share_one_compilation():
    """``objective_batch`` (every verdict's objective) of goal tasks evaluates the family's
    objective with the goal traced: the task's own value, one compilation for all goals."""
    from neuroanimator.control.synthesize import _family_objectives, objective_batch

    teacher = na.models.make("truck")
    rng = np.random.default_rng(2)
    tasks = [
        na.control.goal_task("truck", "park", g, 8.0) for g in random_goals("truck", "park", 3, 7)
    ]
    T = tasks[0].horizon
    s = teacher.sample_states(rng, 2 * (T + 1)).reshape(2, T + 1, -1)
    u = teacher.sample_controls(rng, 2, T)
    _family_objectives.clear_cache()
    for task in tasks:
        got = objective_batch(task, s, u)
        want = [
            float(task.objective(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32)))
            for a, b in zip(s, u, strict=True)
        ]
        np.testing.assert_allclose(got, want, rtol=2e-5)
    assert _family_objectives._cache_size() == 1


@pytest.mark.parametrize(("model", "name"), FAMILIES)
def test_random_goals_lie_in_the_documented_range(model, name):
    for goal in random_goals(model, name, 200, seed=4):
        assert na.control.goal_task(model, name, goal).goal == pytest.approx(goal)


def test_training_goals_start_where_their_own_tasks_start():
    """The lander's goal sets its start's height and velocity: the policy's training pool
    starts each goal from its own task's start."""
    from neuroanimator.control.policy import _goal_pool

    task = na.control.get_task("lander", "land")
    pool = _goal_pool("lander", task, _goal_families("lander")["land"], 16, 0)
    for v, start, horizon in zip(pool.values, pool.start, pool.horizons, strict=True):
        built = na.control.goal_task("lander", "land", v.tolist())
        np.testing.assert_allclose(start, built.start_state(), rtol=1e-6, atol=1e-6)
        assert horizon == built.horizon
    assert np.ptp(pool.start[:, 2]) > 3.0 and np.ptp(pool.start[:, 9]) > 1.0


def test_feedback_rollout_is_the_open_rollout_of_its_controls():
    emu = na.load("truck")
    rng = np.random.default_rng(0)
    s0 = jnp.asarray(emu.teacher.sample_states(rng, 1)[0], jnp.float32)
    u = jnp.asarray(emu.teacher.sample_controls(rng, 1, 12)[0], jnp.float32)
    states, used = rollout_feedback(emu, s0, lambda s, t: u[t], 12)
    want = rollout_jax(emu, s0, u, jnp.zeros((12, emu.spec.nforce)))
    np.testing.assert_allclose(np.asarray(used), np.asarray(u))
    np.testing.assert_allclose(np.asarray(states), np.asarray(want), rtol=1e-6, atol=1e-6)


def test_noisy_feedback_rollout_steps_with_the_error_model():
    """``eps`` adds each super step's error as ``noisy_step`` does; zero ``eps`` is nominal."""
    emu = na.load("pendulum")
    rng = np.random.default_rng(1)
    s0 = jnp.asarray(emu.teacher.sample_states(rng, 1)[0], jnp.float32)
    u = jnp.asarray(emu.teacher.sample_controls(rng, 1, 10)[0], jnp.float32)
    eps = jnp.asarray(rng.standard_normal((10, emu.spec.nstate)), jnp.float32)
    f0 = jnp.zeros(emu.spec.nforce)
    states, _ = rollout_feedback(emu, s0, lambda s, t: u[t], 10, eps=eps)
    s, want = s0, [s0]
    for t in range(10):
        s = emu.noisy_step(s, u[t], f0, eps[t])
        want.append(s)
    np.testing.assert_allclose(np.asarray(states), np.stack(want), rtol=1e-5, atol=1e-5)
    nominal, _ = rollout_feedback(emu, s0, lambda s, t: u[t], 10)
    zero, _ = rollout_feedback(emu, s0, lambda s, t: u[t], 10, eps=jnp.zeros_like(eps))
    np.testing.assert_allclose(np.asarray(zero), np.asarray(nominal), rtol=1e-6, atol=1e-6)
    assert not np.allclose(np.asarray(states), np.asarray(nominal), atol=1e-4)


def test_step_noise_trains_through_noisy_rollouts_and_needs_an_error_model():
    emu = na.load("pendulum")
    res = na.control.train_policy(emu, "reach", _tiny(iterations=20, step_noise=1.0))
    assert res.policy.metadata["config"]["step_noise"] == 1.0
    assert np.isfinite(res.history[-1]["validation_objective"])
    # the same seed through nominal rollouts ends elsewhere: the noise reached the gradient
    nominal = na.control.train_policy(emu, "reach", _tiny(iterations=20, step_noise=0.0))
    a, b = (np.asarray(r.policy.net.weights[0]) for r in (res, nominal))
    assert not np.allclose(a, b)
    bare = dataclasses.replace(emu, uncertainty=None)
    with pytest.raises(ConfigError, match="error model"):
        na.control.train_policy(bare, "reach", _tiny(iterations=20, step_noise=1.0))
    # the family's default (2 for reach) falls back to nominal rollouts, saying so
    with pytest.warns(UserWarning, match="no error model"):
        res = na.control.train_policy(bare, "reach", _tiny(iterations=20))
    assert res.policy.metadata["config"]["step_noise"] == 0.0
    with pytest.raises(ConfigError, match="step_noise"):
        na.control.train_policy(emu, "reach", _tiny(step_noise=-1.0))


def test_a_policy_takes_its_familys_widths_unless_given():
    """``PolicyConfig.hidden`` None: the family's (``GoalFamily.policy_hidden``); the lander's
    2x64, the pendulum's 2x128; given widths win."""
    from neuroanimator.control.tasks import lander, pendulum

    assert lander.GOALS["land"].policy_hidden == (64, 64)
    assert pendulum.GOALS["reach"].policy_hidden == (128, 128)
    emu = na.load("lander")
    base = dict(batch=2, goals=4, iterations=1, check_every=1)
    res = na.control.train_policy(emu, "land", na.control.PolicyConfig(**base))
    assert res.policy.net.hidden == (64, 64)
    assert res.policy.metadata["config"]["hidden"] == [64, 64]
    res = na.control.train_policy(emu, "land", na.control.PolicyConfig(hidden=(8,), **base))
    assert res.policy.net.hidden == (8,) and res.policy.metadata["config"]["hidden"] == [8]


def _tiny(iterations=60, learning_rate=1e-2, **kw):
    return na.control.PolicyConfig(
        hidden=(32,),
        batch=16,
        goals=64,
        iterations=iterations,
        check_every=20,
        learning_rate=learning_rate,
        **kw,
    )


@pytest.fixture(scope="module")
def trained():
    emu = na.load("pendulum")
    # at 1e-2 (ten times the default) the steps through the SiLU pendulum overshoot: its
    # validation objective went 3.8, 2.5, 4.5; at 5e-3 5.1, 3.4, 2.8 (the tanh one's 7.0, 3.7, 3.1)
    return emu, na.control.train_policy(emu, "reach", _tiny(learning_rate=5e-3), command="test")


def test_policy_training_lowers_the_objective_and_records_itself(trained):
    emu, res = trained
    h = res.history
    assert [r["iteration"] for r in h] == [20, 40, 60] and res.iterations == 60
    assert h[-1]["validation_objective"] < 0.7 * h[0]["validation_objective"]
    md = res.policy.metadata
    assert md["command"] == "test" and md["task"] == "reach" and md["steps"] == 60
    best = min(r["validation_objective"] for r in h)
    assert md["best_validation_objective"] == pytest.approx(best)


def test_policy_plays_on_the_teacher_within_bounds(trained, caplog):
    emu, res = trained
    task = na.control.goal_task("pendulum", "reach", "30,-20,10")
    with jax.log_compiles(True), caplog.at_level("WARNING"):
        run = na.control.run_policy(res.policy, task)
    # the policy compiles once for the play, not once per step (its time-to-go is traced)
    compiles = [r for r in caplog.records if r.getMessage().startswith("Compiling jit(_act)")]
    assert len(compiles) <= 1, len(compiles)
    v = run.verdict
    assert v.states.shape == (task.horizon + 1, 6) and v.controls.shape == (task.horizon, 3)
    assert np.all(np.abs(v.controls) <= 1.0)
    # the teacher's trajectory under the controls is the one judged
    again = emu.teacher.simulate(task.start_state()[None], v.controls[None])[0]
    np.testing.assert_allclose(again, v.states, atol=1e-9)
    with pytest.raises(ConfigError):
        na.control.run_policy(res.policy, na.control.get_task("truck"))


def test_compiled_policy_is_the_policy(trained, monkeypatch):
    """The host kernel of ``Policy.__call__`` against the jitted call on random states,
    goals and times to go; a non-finite state is answered by the jitted call; with the
    kernel off the handle runs on XLA, and both play the same controls on the teacher."""
    from neuroanimator.control.policy import _act
    from neuroanimator.emulator import kernel

    emu, res = trained
    pol = res.policy
    compiled = pol.compile()
    assert compiled.backend == ("kernel" if kernel.enabled() else "xla")
    rng = np.random.default_rng(11)
    t = emu.teacher
    for s, g in zip(t.sample_states(rng, 6), t.sample_states(rng, 6), strict=True):
        tau = float(rng.uniform(0, 3))
        f32 = jnp.float32
        want = _act(pol, jnp.asarray(s, f32), jnp.asarray(g, f32), jnp.asarray(tau, f32))
        got = compiled.act(s, g, tau)
        assert got.dtype == np.float64 and got.shape == (3,)
        np.testing.assert_allclose(got, np.asarray(want), rtol=1e-5, atol=1e-6)
    bad = compiled.act(np.full(6, np.nan), g, 1.0)
    assert bad.shape == (3,) and not np.all(np.isfinite(bad))
    actor = compiled.actor(g)  # the play's path: the goal held, the same controls
    for s in t.sample_states(rng, 3):
        np.testing.assert_allclose(actor(s, 0.75), compiled.act(s, g, 0.75), rtol=1e-6, atol=1e-7)
    assert not np.all(np.isfinite(actor(np.full(6, np.nan), 1.0)))
    with pytest.raises(ValueError, match="shape"):
        actor(np.zeros(5), 1.0)
    with pytest.raises(ValueError, match="shape"):
        compiled.actor(g[:4])
    task = na.control.goal_task("pendulum", "reach", "30,-20,10")
    run = na.control.run_policy(compiled, task)
    assert run.backend == compiled.backend and run.act_us > 0
    monkeypatch.setenv("NEUROANIMATOR_KERNEL", "xla")
    plain = pol.compile()
    assert plain.backend == "xla"
    again = na.control.run_policy(plain, task)
    np.testing.assert_allclose(again.verdict.controls, run.verdict.controls, atol=1e-5)


def test_policy_saves_loads_and_refuses_bad_directories(trained, tmp_path):
    emu, res = trained
    path = na.control.save_policy(res.policy, emu, tmp_path / "pol")
    pol, emu2 = na.control.load_policy(path)
    s = jnp.asarray([0.3, -0.2, 0.1, 0.5, 0.0, -0.4], jnp.float32)
    target = jnp.asarray([1.0, 0.5, -0.5, 0, 0, 0], jnp.float32)
    np.testing.assert_allclose(
        np.asarray(pol(s, target, 1.2)), np.asarray(res.policy(s, target, 1.2))
    )
    assert pol.metadata == res.policy.metadata and emu2.spec.name == "pendulum"
    with pytest.raises(EmulatorError, match="not a policy directory"):
        na.control.load_policy(tmp_path)
    # the input normalizer is trained with the weights: a scale that changed sign is a policy
    # (the same one, with the sign moved into its input), a zero scale is refused
    original = (path / "policy.json").read_text()
    meta = json.loads(original)
    meta["normalizer"]["std"][0] *= -1
    (path / "policy.json").write_text(json.dumps(meta))
    flipped, _ = na.control.load_policy(path)
    assert float(flipped.in_norm.std[0]) == -float(res.policy.in_norm.std[0])
    meta["normalizer"]["std"][0] = 0.0
    (path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(EmulatorError, match="zero"):
        na.control.load_policy(path)
    (path / "policy.json").write_text(original)
    w = dict(np.load(path / "weights.npz"))
    w["w0"][0, 0] = np.nan
    np.savez(path / "weights.npz", **w)
    with pytest.raises(EmulatorError, match="non-finite"):
        na.control.load_policy(path)
    (path / "policy.json").write_text("{")
    with pytest.raises(EmulatorError, match="corrupt"):
        na.control.load_policy(path)


def test_a_clocked_policy_sees_its_phase_and_keeps_its_clock(tmp_path):
    """A clock (``PolicyConfig.clock``) adds sin and cos of 2π·(time to go)/period to the
    inputs: one period later they repeat; the clock is saved and loaded with the policy, the
    host kernel computes the same controls, and a bad period is refused in the config and in
    a policy directory."""
    emu = na.load("pendulum")
    res = na.control.train_policy(emu, "reach", _tiny(iterations=20, clock=(0.5, 2.0)))
    pol = res.policy
    assert pol.clock == (0.5, 2.0) and pol.metadata["config"]["clock"] == [0.5, 2.0]
    s = jnp.asarray([0.3, -0.2, 0.1, 0.5, 0.0, -0.4], jnp.float32)
    g = jnp.asarray([1.0, 0.5, -0.5, 0, 0, 0], jnp.float32)
    x, later = pol.inputs(s, g, 1.25), pol.inputs(s, g, 3.25)  # one period of both clocks on
    plain = dataclasses.replace(pol, clock=())
    n = plain.inputs(s, g, 1.25).shape[0]
    assert x.shape == (n + 4,)
    np.testing.assert_allclose(x[n:], later[n:], atol=1e-5)
    np.testing.assert_allclose(
        x[n:],
        np.r_[np.sin([5 * np.pi, 1.25 * np.pi]), np.cos([5 * np.pi, 1.25 * np.pi])],
        atol=1e-5,
    )
    assert float(later[n - 1] - x[n - 1]) == pytest.approx(2.0)  # the time to go itself
    got = pol.compile().act(np.asarray(s), np.asarray(g), 1.25)
    np.testing.assert_allclose(got, np.asarray(pol(s, g, 1.25)), rtol=1e-5, atol=1e-6)
    path = na.control.save_policy(pol, emu, tmp_path / "pol")
    back, _ = na.control.load_policy(path)
    assert back.clock == (0.5, 2.0)
    np.testing.assert_allclose(np.asarray(back(s, g, 0.7)), np.asarray(pol(s, g, 0.7)))
    meta = json.loads((path / "policy.json").read_text())
    meta["network"]["clock"] = [0.5, -1.0]
    (path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(EmulatorError, match="clock"):
        na.control.load_policy(path)
    with pytest.raises(ConfigError, match="clock"):
        na.control.train_policy(emu, "reach", _tiny(clock=(0.0,)))


def test_a_mirrored_goal_is_played_as_its_image():
    """The dolphin's family plays a point to the right as its mirror image (``mirror``): the
    policy's training goals are all images (none to the right), and its play toward a point
    on the right is the exact mirror of its play toward the image on the left (the teacher is
    symmetric), with the policy's gait fitted first (``gait``) and its family's clock."""
    from neuroanimator.control.policy import Policy, _goal_pool, _imitate
    from neuroanimator.control.tasks.dolphin import swim_gait
    from neuroanimator.emulator.networks import MLP
    from neuroanimator.emulator.transforms import Normalizer

    teacher = na.models.make("dolphin")
    family = _goal_families("dolphin")["swim"]
    base = na.control.get_task("dolphin")
    pool = _goal_pool("dolphin", base, family, 32, 0)
    assert np.all(pool.values[:, 1] >= 0)
    unit = Normalizer(jnp.zeros(1), jnp.ones(1))
    draft = Policy(
        MLP(1, 6, (16,), "tanh", False, key=jax.random.key(0)),
        unit,
        teacher,
        "swim",
        clock=family.clock,
    )
    s0 = jnp.asarray(teacher.rest_state(), jnp.float32)
    n = draft.inputs(s0, s0, 1.0).shape[0]
    norm = Normalizer(jnp.zeros(n), jnp.ones(n))
    net = MLP(n, 6, (16,), "tanh", False, key=jax.random.key(1))
    pol = Policy(net, norm, teacher, "swim", clock=family.clock)
    # the gait is what the fitted policy plays: closer to it than the untrained one
    seen = (jnp.tile(s0, (4, 1)), jnp.tile(s0, (4, 1)), jnp.linspace(0.1, 3.0, 4))
    fitted = _imitate(pol, swim_gait, seen, 200)
    taus = jnp.linspace(0.1, 3.0, 4)
    want = jax.vmap(swim_gait)(taus)
    err = [
        float(jnp.mean((jax.vmap(p, (None, None, 0))(s0, s0, taus) - want) ** 2))
        for p in (pol, fitted)
    ]
    assert err[1] < 0.5 * err[0], err
    right = na.control.goal_task("dolphin", "swim", "1.2,-0.6,0", seconds=1.0)
    left = na.control.goal_task("dolphin", "swim", "1.2,0.6,0", seconds=1.0)
    a, b = na.control.run_policy(fitted, right), na.control.run_policy(fitted, left)
    refl = teacher.reflection()
    ms, mu, _ = refl.apply(b.verdict.states, b.verdict.controls, np.zeros((8, teacher.spec.nforce)))
    np.testing.assert_allclose(a.verdict.controls, mu, atol=1e-6)
    np.testing.assert_allclose(a.verdict.states, ms, atol=1e-6)


def test_plans_beat_their_start_and_give_the_pairs_a_policy_is_fitted_to():
    """``_plan_pairs``: open-loop plans on the emulator toward goals of the family, one per
    goal, lower the family's objective from where they start (the middle of the bounds for a
    family without a gait); the pairs are each plan's emulated states before its horizon, the
    goal's final state, the time to go and the plan's control there."""
    from neuroanimator.control import policy as P
    from neuroanimator.control.synthesize import _bounds
    from neuroanimator.emulator.rollout import fold

    emu = fold(na.load("pendulum"))
    base, fam = P._family("pendulum", "reach")
    pool = P._goal_pool("pendulum", base, fam, 3, 0)
    # horizons that differ: the plans run in groups by horizon, each as long as its longest
    pool = dataclasses.replace(pool, horizons=(pool.horizons - [0, 20, 7]).astype(np.int32))
    steps, dt = int(pool.horizons.max()), emu.spec.dt_super
    s, g, tau, u = P._plan_pairs(emu, fam, pool, 3, steps, 2, 40)
    order = np.argsort(pool.horizons, kind="stable")  # the pairs: goal by goal, by horizon
    pool = pool.take(order)
    h = pool.horizons.astype(int)
    assert s.shape == (h.sum(), emu.spec.nstate) and u.shape == (h.sum(), emu.spec.ncontrol)
    first = np.r_[0, np.cumsum(h)[:-1]]
    np.testing.assert_allclose(np.asarray(s)[first], pool.start, atol=1e-6)
    np.testing.assert_allclose(np.asarray(g)[first], pool.targets)
    np.testing.assert_allclose(np.asarray(tau)[first], h * dt, rtol=1e-6)
    held = P._held_objective(fam, steps, 2)
    mid, _ = _bounds(emu.teacher)
    f = jnp.zeros((steps, emu.spec.nforce))
    for i, k in enumerate(first):
        plan = jnp.zeros((steps, emu.spec.ncontrol)).at[: h[i]].set(u[k : k + h[i]])
        states = rollout_jax(emu, jnp.asarray(pool.start[i]), plan, f)
        np.testing.assert_allclose(
            np.asarray(states[: h[i]]), np.asarray(s[k : k + h[i]]), rtol=1e-4, atol=1e-4
        )
        still = rollout_jax(emu, jnp.asarray(pool.start[i]), jnp.broadcast_to(mid, plan.shape), f)
        v = jnp.asarray(pool.values[i])
        planned = float(held(v, states, plan, int(h[i])))
        assert planned < 0.5 * float(held(v, still, jnp.broadcast_to(mid, plan.shape), int(h[i])))


def test_a_policy_fitted_to_plans_is_checked_before_training_on():
    """With ``plans`` the network is first fitted to the plans; that start is validated
    (iteration 0) and competes with what training through the emulator makes of it."""
    from neuroanimator.control import policy as P
    from neuroanimator.emulator.rollout import fold

    emu = na.load("pendulum")
    cfg = _tiny(iterations=20, plans=4, plan_iterations=20, imitate=50, plan_rounds=1)
    res = na.control.train_policy(emu, "reach", cfg)
    assert [r["iteration"] for r in res.history] == [0, 20]
    assert res.history[0]["train_objective"] is None
    md = res.policy.metadata
    assert md["config"]["plans"] == 4 and md["config"]["imitate"] == 50
    assert md["config"]["plan_rounds"] == 1
    with pytest.raises(ConfigError, match="plans"):
        na.control.train_policy(emu, "reach", _tiny(plans=-1))
    with pytest.raises(ConfigError, match="0 iterations"):
        na.control.train_policy(emu, "reach", _tiny(iterations=0, plans=0))
    # a correction round plays goals, and re-plans those it plays worst from where its own
    # plays on the emulator are, 10-60 % of the way
    folded, pol = fold(emu), res.policy
    base, fam = P._family("pendulum", "reach")
    pool = P._goal_pool("pendulum", base, fam, 3, 0)
    steps, dt = int(pool.horizons.max()), emu.spec.dt_super
    held = P._held_objective(fam, steps, 2)
    s, g, tau, _ = P._replan_pairs(
        folded, fam, pol, pool, 1, 2, steps, 2, cfg.plan_iterations, np.random.default_rng(3)
    )
    starts = 0
    plays = {}
    for k in range(3):
        tg = jnp.asarray(pool.targets[k])
        ctrl = lambda x, j, tg=tg, h=pool.horizons[k]: pol(x, tg, (h - j) * dt)  # noqa: E731
        states, u = rollout_feedback(folded, jnp.asarray(pool.start[k]), ctrl, steps)
        plays[k] = (states, float(held(jnp.asarray(pool.values[k]), states, u, pool.horizons[k])))
    want = sorted(plays, key=lambda k: -plays[k][1])[:2]  # the two played worst
    for k in want:
        at = np.flatnonzero(np.all(np.asarray(g) == pool.targets[k], axis=1))
        assert len(at), "a goal it plays worst is not re-planned"
        first = at[0]
        t = int(round(pool.horizons[k] - float(tau[first]) / dt))
        assert 0.1 * pool.horizons[k] - 1 <= t <= 0.6 * pool.horizons[k]
        np.testing.assert_allclose(np.asarray(s)[first], np.asarray(plays[k][0][t]), atol=1e-4)
        starts += len(at)
    assert starts == len(s)


def test_policy_training_refuses_families_without_goals():
    with pytest.raises(ConfigError, match="no goal family"):
        na.control.train_policy(na.load("pendulum"), "swing-up", _tiny())
    with pytest.raises(ConfigError):
        na.control.train_policy(na.load("pendulum"), "reach", _tiny(iterations=0))


def test_policy_plan_is_the_policy_played_on_the_emulator(trained):
    """``emulated_plan`` against a step-by-step loop of the policy and the emulator's step,
    from the middle of a task (the time to go counts down from there)."""
    from neuroanimator.control.policy import emulated_plan

    emu, res = trained
    task = na.control.goal_task("pendulum", "reach", "30,-20,10")
    s = np.array([0.2, -0.1, 0.3, 0.5, 0.0, -0.2])
    t, dt, T = 25, emu.spec.dt_super, task.horizon
    plan = emulated_plan(res.policy, emu, task, s, t)
    assert plan.shape == (T - t, 3)
    x, target = jnp.asarray(s, jnp.float32), jnp.asarray(task.target, jnp.float32)
    for k in range(T - t):
        u = res.policy(x, target, jnp.float32((T - t - k) * dt))
        np.testing.assert_allclose(plan[k], np.asarray(u), rtol=2e-4, atol=2e-5)
        x = emu.step(x, u, jnp.zeros(emu.spec.nforce, jnp.float32))


def test_mpc_seeded_by_a_policy_starts_from_its_plans(trained):
    """The first plan's restart 0 is the policy's plan from the start; a re-plan at step t
    keeps the warm start as restart 0 and has, as restart 1, the warm start's executed steps
    followed by the policy's plan from the teacher's state then; a policy of another family
    is refused."""
    from neuroanimator.control.mpc import _policy_seeder
    from neuroanimator.control.policy import emulated_plan
    from neuroanimator.control.synthesize import _bounds, squash

    emu, res = trained
    task = na.control.goal_task("pendulum", "reach", "30,-20,10")
    cfg = na.control.plan_for(True, restarts=3)
    seeded = _policy_seeder(emu, task, res.policy, None)
    mid, half = _bounds(emu.teacher)
    u = lambda p: np.asarray(squash(p, mid - half, mid + half))  # noqa: E731
    first = seeded(cfg, jax.random.key(0), None, task.start_state(), 0)
    own = emulated_plan(res.policy, emu, task, task.start_state(), 0)
    np.testing.assert_allclose(u(first[0]), own, atol=2e-3)
    warm = u(first[0]).astype(np.float64)
    s = np.array([0.2, -0.1, 0.3, 0.5, 0.0, -0.2])
    again = seeded(cfg, jax.random.key(1), warm, s, 10)
    np.testing.assert_allclose(u(again[0]), warm, atol=2e-3)
    np.testing.assert_allclose(u(again[1])[:10], warm[:10], atol=2e-3)
    np.testing.assert_allclose(
        u(again[1])[10:], emulated_plan(res.policy, emu, task, s, 10), atol=2e-3
    )
    truck, park = na.load("truck"), na.control.get_task("truck")
    with pytest.raises(ConfigError, match="the policy is for pendulum reach"):
        na.control.mpc(truck, park, key=jax.random.key(0), policy=res.policy)


# ---- goal schedules ---------------------------------------------------------------------------
def test_goal_schedule_checks_its_entries():
    sch = goal_schedule("pendulum", "reach", [(0.0, "30,0,0"), (1.0, [-30.0, 20.0, 0.0])])
    assert sch.steps == (0, 20) and sch.goal_at(0) == (30.0, 0.0, 0.0)
    assert sch.goal_at(19) == (30.0, 0.0, 0.0) and sch.goal_at(20) == (-30.0, 20.0, 0.0)
    # long enough for the last goal from when it is set: 1 s + its own 3 s
    assert sch.task.horizon == 80 and sch.task.target[:2] == pytest.approx(np.radians([-30, 20]))
    for bad in (
        [(0.5, "30,0,0")],  # not from 0
        [(0.0, "30,0,0"), (0.0, "10,0,0")],  # not increasing
        [(0.0, "30,0")],  # two values for three
        [],
    ):
        with pytest.raises(ConfigError):
            goal_schedule("pendulum", "reach", bad)
    with pytest.raises(ConfigError, match="after the horizon"):
        goal_schedule("pendulum", "reach", [(0.0, "30,0,0"), (2.0, "10,0,0")], seconds=1.0)


def test_mpc_follows_a_goal_that_changes():
    """Aiming at one pose, then told another after 1 s: the teacher ends in the second."""
    emu = na.load("pendulum")
    sch = goal_schedule("pendulum", "reach", [(0.0, "60,-30,0"), (1.0, "-40,30,20")])
    sol = na.control.solve(emu, sch.task, key=jax.random.key(0), schedule=sch)  # the CLI's
    assert sol.method == "gradient-mpc" and sol.verdict.success, sol.verdict.errors
    assert sol.figures["replans"] == 16  # every 5 of 80 super steps, the switch at 20 among them
    # until the switch it is the run that keeps the first goal for the same 4 s, after it not
    one = goal_schedule("pendulum", "reach", [(0.0, "60,-30,0")], seconds=4.0)
    kept = na.control.solve(emu, one.task, key=jax.random.key(0), schedule=one)
    np.testing.assert_allclose(sol.verdict.states[:21], kept.verdict.states[:21], atol=1e-6)
    assert np.abs(sol.verdict.states[30] - kept.verdict.states[30]).max() > 0.1
    with pytest.raises(ConfigError, match="schedule's own"):  # not the schedule's task
        na.control.mpc(emu, one.task, key=jax.random.key(0), schedule=sch)


# ---- the CLI ----------------------------------------------------------------------------------
def test_cli_trains_and_plays_a_policy(tmp_path):
    res = ok_json(
        cli(
            "train-policy",
            "pendulum",
            "--task",
            "reach",
            "--out",
            "pol",
            "--iterations",
            20,
            "--hidden",
            "16",
            "--batch",
            8,
            "--check",
            1,
            "--json",
            cwd=tmp_path,
        )
    )
    assert (
        res["iterations"] == 20
        and len(res["checks"]) == 1
        and (tmp_path / "pol" / "emulator").is_dir()
    )
    out = ok_json(
        cli("control", "pendulum", "--policy", "pol", "--goal", "20,10,0", "--json", cwd=tmp_path)
    )
    assert (
        out["method"] == "policy" and out["goal"] == "20,10,0" and isinstance(out["success"], bool)
    )
    seeded = ok_json(
        cli(
            "control", "pendulum", "--policy", "pol", "--closed-loop", "--goal", "20,10,0",
            "--iterations", 4, "--replan-iterations", 2, "--restarts", 2, "--replan-every", 20,
            "--json", cwd=tmp_path,
        )
    )  # fmt: skip
    assert seeded["method"] == "gradient-mpc+policy" and seeded["replans"] == 3
    for args, words in (
        (("control", "truck", "--policy", "pol"), "not 'truck'"),
        (("control", "pendulum", "--policy", "pol", "--open-loop"), "no --emulator"),
        (("train-policy", "pendulum", "--task", "swing-up", "--out", "p2"), "no goal family"),
        (("train-policy", "pendulum", "--out", "p2", "--clock", "1,x"), "--clock must be"),
        (("train-policy", "pendulum", "--out", "p2", "--clock", "-1"), "clock periods"),
    ):
        r = cli(*args, cwd=tmp_path)
        assert r.returncode == 1 and words in r.stderr, r.stderr
        assert r.stderr.strip().count("\n") == 0, r.stderr
    assert not (tmp_path / "p2").exists()


def test_goal_schedule_files_are_read_or_refused(tmp_path):
    from neuroanimator.control.tasks import read_goal_schedule

    (tmp_path / "ok.json").write_text(json.dumps([{"t": 0, "goal": [1, 2, 3]}]))
    assert read_goal_schedule(tmp_path / "ok.json") == [(0.0, [1.0, 2.0, 3.0])]
    (tmp_path / "bad.json").write_text('{"t": 0}')
    with pytest.raises(ConfigError, match="JSON list"):
        read_goal_schedule(tmp_path / "bad.json")
    with pytest.raises(ConfigError, match="no goal schedule file"):
        read_goal_schedule(tmp_path / "missing.json")


def test_cli_goal_schedule_refusals(tmp_path):
    (tmp_path / "late.json").write_text(json.dumps([{"t": 1, "goal": [0, 0, 0]}]))
    for args, words in (
        (("--goal-schedule", "late.json"), "start at 0"),
        (("--goal-schedule", "late.json", "--goal", "1,2,3"), "replaces --goal"),
    ):
        r = cli("control", "pendulum", "--task", "reach", *args, cwd=tmp_path)
        assert r.returncode == 1 and words in r.stderr, r.stderr
        assert r.stderr.strip().count("\n") == 0, r.stderr


def test_plans_toward_goals_of_one_family_share_one_compilation():
    """Two parking spots with the same horizon: the second plan compiles nothing, and each
    plan is the one its own task's objective gives."""
    from neuroanimator.control.synthesize import _plan_run

    emu = na.load("truck")
    a = na.control.goal_task("truck", "park", "-6,3,-60")
    b = na.control.goal_task("truck", "park", "-5,-3.5,45")
    assert a.horizon == b.horizon and a.goal == (-6.0, 3.0, -60.0)
    cfg = na.control.SynthConfig(iterations=20, chunk=10, restarts=2)
    before = _plan_run._cache_size()
    ra = na.control.synthesize(emu, a, cfg, key=jax.random.key(0))
    mid = _plan_run._cache_size()
    rb = na.control.synthesize(emu, b, cfg, key=jax.random.key(0))
    assert mid == before + 1 and _plan_run._cache_size() == mid
    # the traced objective is the task's own: the same plan as the task's objective would give
    import dataclasses

    plain = na.control.synthesize(
        emu, dataclasses.replace(b, goal=None), cfg, key=jax.random.key(0)
    )
    # (up to float32 rounding of the goal's constants, grown over 20 Adam steps)
    np.testing.assert_allclose(rb.controls, plain.controls, atol=5e-3)
    assert np.abs(ra.controls - rb.controls).max() > 0.05


@pytest.mark.slow
@pytest.mark.parametrize(("model", "name"), FAMILIES[2:])
def test_free_body_and_dolphin_policies_train_and_play(model, name):  # ~15 s each
    emu = na.load(model)
    cfg = na.control.PolicyConfig(
        hidden=(16,),
        batch=4,
        goals=8,
        iterations=4,
        check_every=2,
        plans=2,
        plan_iterations=2,
        imitate=10,
    )
    res = na.control.train_policy(emu, name, cfg)
    assert [r["iteration"] for r in res.history] == [0, 2, 4]  # 0: the start fitted to plans
    assert np.isfinite(res.history[-1]["validation_objective"])
    task = na.control.goal_task(model, name, random_goals(model, name, 1, 3)[0])
    run = na.control.run_policy(res.policy, task)
    assert run.verdict.states.shape == (task.horizon + 1, emu.spec.nstate)
    lo, hi = emu.spec.control_low, emu.spec.control_high
    assert np.all(run.verdict.controls >= lo) and np.all(run.verdict.controls <= hi)
