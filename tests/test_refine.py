"""Refinement on the teacher's trajectories under the emulator's own plans: it stops at the
first success without touching the emulator, and where plans fail it gathers teacher data
near them and fine-tunes, repairing a damaged emulator."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from test_cli import _kill_when, cli
from test_control import _custom_task

import neuroanimator as na
from neuroanimator.control.refine import RefineConfig, _windows, jittered, refine
from neuroanimator.emulator.train import TrainConfig
from neuroanimator.emulator.transforms import Normalizer
from neuroanimator.errors import ConfigError

SMALL = RefineConfig(
    rounds=1,
    rollouts=16,
    typical=64,
    window=10,
    plan=na.control.SynthConfig(iterations=100, chunk=50, restarts=2),
    train=TrainConfig(
        learning_rate=1e-3,
        unroll=2,
        batch_size=128,
        steps_per_epoch=30,
        max_epochs=6,
        patience=6,
        decay_patience=6,
    ),
)


@pytest.fixture(scope="module")
def emu():
    return na.load("pendulum")


def _one_step_error(emu, states, controls) -> float:
    """Median relative one-step error of ``emu`` on teacher trajectories (B, T+1, S)."""
    s, u = states[:, :-1].reshape(-1, 6), controls.reshape(-1, 3)
    pred = emu.rollout(s, u[:, None])[:, 1]
    return float(np.median(np.linalg.norm(pred - states[:, 1:].reshape(-1, 6), axis=-1)))


def test_jitter_keeps_the_plan_first_and_the_bounds():
    rng = np.random.default_rng(0)
    lo, hi = np.array([-1.0, 0.0]), np.array([1.0, 2.0])
    plan = np.tile([0.9, 1.0], (12, 1))
    u = jittered(plan, 32, 0.5, lo, hi, rng)
    assert u.shape == (32, 12, 2)
    np.testing.assert_array_equal(u[0], plan)
    assert np.all(u >= lo) and np.all(u <= hi)
    assert np.std(u[1:, :, 1]) > 0.2  # the copies do move


def test_windows_cover_the_trajectory_overlapping_by_half():
    s = np.arange(2 * 21).reshape(2, 21, 1).astype(float)  # T = 20
    u = np.arange(2 * 20).reshape(2, 20, 1).astype(float)
    ws, wu = _windows(s, u, 8)
    assert ws.shape[1:] == (9, 1) and wu.shape[1:] == (8, 1)
    assert ws.shape[0] == 2 * 4  # starts 0, 4, 8, 12
    np.testing.assert_array_equal(ws[-1, :, 0], s[1, 12:21, 0])  # the last window ends at T


def test_refine_stops_at_the_first_success(emu):
    task = na.control.get_task("pendulum", "reach")
    cfg = dataclasses.replace(SMALL, plan=dataclasses.replace(SMALL.plan, iterations=300))
    r = refine(emu, task, cfg)
    assert r.verdict.success and r.rounds == 0 and r.emulator is emu
    assert len(r.history) == 1 and r.teacher_evaluations == 1


def test_refine_repairs_a_damaged_emulator(emu):
    teacher = emu.teacher
    # a biased emulator: every predicted change is off by half a standard deviation
    bad = dataclasses.replace(
        emu, out_norm=Normalizer(emu.out_norm.mean + 0.5 * emu.out_norm.std, emu.out_norm.std)
    )
    # shorter than the window: the gathered trajectories are one window each
    task = _custom_task(teacher, "unreachable", [2.5, 0.0, 0.0], horizon=8)
    r = refine(bad, task, SMALL)
    assert not r.verdict.success  # an impossible task stays a failure
    assert r.rounds == 1 and len(r.history) == 2 and r.history[0]["windows"] > 16
    assert r.emulator.metadata["refined"]["task"] == "pendulum/unreachable"
    # judged on fresh teacher trajectories near the last plan, never seen in training
    rng = np.random.default_rng(7)
    lo, hi = teacher.spec.control_low, teacher.spec.control_high
    U = jittered(r.controls, 16, 0.15, lo, hi, rng)
    S = teacher.simulate(np.repeat(task.start_state()[None], 16, 0), U)
    before, after = _one_step_error(bad, S, U), _one_step_error(r.emulator, S, U)
    assert after < 0.5 * before, (before, after)


def test_refine_rejects_bad_settings(emu):
    task = na.control.get_task("pendulum", "reach")
    with pytest.raises(ConfigError, match="window"):
        refine(emu, task, dataclasses.replace(SMALL, window=1))
    with pytest.raises(ConfigError, match="is for"):
        refine(emu, na.control.get_task("truck", "park"), SMALL)


def test_cli_refine_succeeds_without_rounds_when_the_first_plan_does(tmp_path):
    """...and, killed (SIGKILL) as it starts writing to --out, the same command again leaves
    one whole result there and nothing else (no temporary of the killed run)."""
    args = ("control", "pendulum", "--task", "reach", "--iterations", 300, "--restarts", 4)
    args += ("--refine", 2, "--json", "--out", "C")
    out = tmp_path / "C"
    assert _kill_when(args, tmp_path, lambda: out.is_dir() and any(out.iterdir()), timeout=240)
    for p in out.iterdir():  # whatever the killed run left under its own name is whole
        if p.name == "controls.npz":
            np.load(p)["controls"]
        elif p.name == "task.json":
            json.loads(p.read_text())
    r = cli(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["method"] == "gradient-open-loop+refine" and res["success"] is True
    assert res["rounds"] == 0 and len(res["history"]) == 1
    # nothing refined, no emulator written; the killed run's temporaries are gone
    assert sorted(p.name for p in out.iterdir()) == ["controls.npz", "task.json"]
    saved = json.loads((out / "task.json").read_text())["result"]
    assert saved["success"] is True and saved["objective"] == res["objective"]
    bad = cli("control", "pendulum", "--refine", -1, cwd=tmp_path)
    assert bad.returncode == 1 and "--refine" in bad.stderr and "Traceback" not in bad.stderr
