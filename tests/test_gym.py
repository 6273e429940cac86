"""Gymnasium envs over an emulator and over its teacher: Gymnasium's own checker, agreement with
the rollout API, the vector env's batching and next-step autoreset."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import neuroanimator as na
from neuroanimator.errors import ConfigError


@pytest.fixture(scope="module")
def emu():
    return na.load("pendulum")


@pytest.mark.parametrize("teacher", [False, True], ids=["emulator", "teacher"])
@pytest.mark.parametrize("task", [None, "swing-up"], ids=["free", "task"])
def test_check_env(emu, teacher, task):
    env = na.gym.make(emu, task, teacher=teacher)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # unbounded states, as MuJoCo's
        check_env(env, skip_render_check=True)


def test_check_env_on_a_generic_model_with_a_goal(generic_emulator_dir):
    env = na.gym.make(generic_emulator_dir, "pose", goal="j1=0.5,j2=-0.3")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, env.task.start_state())
    assert env.max_steps == env.task.horizon


def test_steps_are_the_rollout_and_rewards_the_objective(emu):
    """Ten env steps equal one ten-step rollout of the same actions; the rewards add up to
    minus the objective's terms over each step."""
    env = na.gym.make(emu, "swing-up")
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, size=(10, 3)).astype(np.float32)
    states, rewards = [obs], []
    for k in range(10):
        obs, r, term, trunc, _ = env.step(u[k])
        states.append(obs)
        rewards.append(r)
    ref = emu.rollout(env.task.start_state()[None], u[None].astype(np.float64))[0]
    np.testing.assert_allclose(np.array(states), ref, atol=2e-4)
    k = 4
    want = -float(env.task.objective(np.array(states[k : k + 2]), u[k : k + 1]))
    assert rewards[k] == pytest.approx(want, rel=1e-4)


def test_teacher_env_is_the_teacher(emu):
    env = na.gym.make(emu, teacher=True)
    obs, _ = env.reset(seed=4)
    u = np.array([0.3, -0.2, 0.1], np.float32)
    nxt, *_ = env.step(u)
    ref = emu.teacher.simulate(obs[None], u[None, None].astype(np.float64))[0, 1]
    np.testing.assert_allclose(nxt, ref, atol=1e-6)


@pytest.mark.parametrize("teacher", [False, True], ids=["emulator", "teacher"])
def test_vector_env_matches_single_envs_and_autoresets(emu, teacher):
    n = 5
    venv = na.gym.make_vec(emu, n, "swing-up", teacher=teacher, max_steps=3)
    env = na.gym.make(emu, "swing-up", teacher=teacher, max_steps=3)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (n, 6) and venv.single_action_space.shape == (3,)
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, size=(4, n, 3)).astype(np.float32)
    single = []
    for i in range(n):
        o, _ = env.reset(seed=0)
        row = [o]
        for k in range(3):
            o, *_ = env.step(acts[k, i])
            row.append(o)
        single.append(row)
    single = np.array(single)  # (n, 4, S)
    for k in range(3):
        obs, rew, term, trunc, _ = venv.step(acts[k])
        np.testing.assert_allclose(obs, single[:, k + 1], atol=1e-4)
        assert rew.shape == (n,) and not term.any()
        assert trunc.all() == (k == 2)
    # next-step autoreset: the step after the truncation starts every env over
    obs, rew, term, trunc, _ = venv.step(acts[3])
    np.testing.assert_array_equal(obs, np.tile(venv.task.start_state(), (n, 1)))
    assert not rew.any() and not term.any() and not trunc.any()


def test_vector_env_terminates_on_success(emu):
    """An env that starts at the goal and holds still succeeds at its first step."""
    task = na.control.get_task("pendulum", "swing-up")
    at_goal = na.control.Task(**{**task.__dict__, "start": task.target})
    venv = na.gym.make_vec(emu, 3, at_goal, teacher=True)
    venv.reset(seed=0)
    _, _, term, trunc, _ = venv.step(np.zeros((3, 3), np.float32))
    assert term.all() and not trunc.any()


def test_bad_requests_get_clear_errors(emu, generic_emulator_dir):
    with pytest.raises(ConfigError, match="goal"):
        na.gym.make(emu, "swing-up", goal="1,2")
    with pytest.raises(ConfigError, match="unknown task"):
        na.gym.make(emu, "nope")
    with pytest.raises(ConfigError, match="no joint named"):
        na.gym.make(generic_emulator_dir, "pose", goal="nope=1")
    with pytest.raises(ConfigError, match="num_envs"):
        na.gym.make_vec(emu, 0)


def test_envelope_is_reported_and_warned_about(emu):
    """With ``envelope=True`` every step says how far its input is from the data the emulator
    was checked on: typical starts stay inside, a pendulum spinning with every joint at eight
    times the typical spread of speeds is outside, and the single env warns once per episode;
    the scores are the uncertainty model's own."""
    env = na.gym.make(emu, envelope=True)
    obs, _ = env.reset(seed=3)
    obs, _, _, _, info = env.step(np.zeros(3, np.float32))
    assert 0.0 < info["envelope"] < 1.0 and info["outside_envelope"] is False
    env.reset(seed=3)
    fast = obs.copy()
    fast[3:] = 8.0 * np.asarray(emu.teacher.VEL_STD)
    env.unwrapped._state = fast
    with pytest.warns(na.gym.EnvelopeWarning, match="left the emulator's training envelope"):
        _, _, _, _, info = env.step(np.zeros(3, np.float32))
    assert info["outside_envelope"] is True and info["envelope"] > 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # only once per episode
        env.step(np.zeros(3, np.float32))
    r = emu.rollout(fast[None], np.zeros((1, 1, 3)), uncertainty=True)
    np.testing.assert_allclose(info["envelope"], r.envelope[0, 0], rtol=1e-5)

    venv = na.gym.make_vec(emu, 4, envelope=True)
    venv.reset(seed=1)
    venv._states[0] = fast
    _, _, _, _, infos = venv.step(np.zeros((4, 3), np.float32))
    assert infos["envelope"].shape == (4,)
    assert infos["outside_envelope"][0] and not infos["outside_envelope"][1:].any()
    assert "envelope" not in na.gym.make(emu).step(np.zeros(3, np.float32))[4]


def test_envelope_needs_an_uncertainty_model(make_emulator):
    with pytest.raises(ConfigError, match="no uncertainty model"):
        na.gym.make(make_emulator(), envelope=True)
