"""CLI smoke runs in subprocesses: the happy path end to end, and bad input giving one line on
stderr, a non-zero exit and no file touched."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import dir_bytes

import neuroanimator as na

DATA_SEED = 3
#: the tiny dataset every CLI test starts from (run twice: generate must be idempotent)
GENERATE = ("generate", "pendulum", "--out", "X.h5", "--trajectories", 32, "--steps", 6)
GENERATE += ("--chunk", 16, "--seed", DATA_SEED, "--json")


def cli(*args, cwd, timeout=240):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "COLUMNS": "200"}
    return subprocess.run(
        [sys.executable, "-m", "neuroanimator.cli", *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def ok_json(r) -> dict:
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def data_file(work):
    r = cli(*GENERATE, cwd=work)
    res = ok_json(r)
    assert res["trajectories"] == 32 and res["steps"] == 6 and res["seed"] == DATA_SEED
    return work / "X.h5"


@pytest.fixture(scope="module")
def emu_dir(work, data_file):
    r = cli(
        "train",
        "pendulum",
        "--data",
        data_file,
        "--out",
        "EMU",
        "--hidden",
        8,
        "--steps-per-epoch",
        20,
        "--max-epochs",
        3,
        "--batch-size",
        64,
        "--json",
        cwd=work,
    )
    res = ok_json(r)
    assert res["epochs"] <= 3 and np.isfinite(res["best_val_loss"])
    assert res["n_params"] > 0
    return work / "EMU"


def test_models_json(work):
    res = ok_json(cli("models", "--json", cwd=work))
    names = [m["name"] for m in res["models"]]
    assert names == na.models.names()
    pend = next(m for m in res["models"] if m["name"] == "pendulum")
    assert pend["nstate"] == 6 and pend["ncontrol"] == 3 and pend["nforce"] == 6


def test_help_lists_commands(work):
    r = cli("--help", cwd=work)
    assert r.returncode == 0
    for verb in ("models", "generate", "train", "evaluate", "bench", "emulate", "fit", "control"):
        assert verb in r.stdout


def test_activation_help_names_every_activation():
    """The ``--activation`` help of ``train`` and ``fit`` (written out: the CLI does not import
    JAX to start) names exactly the activations the networks have."""
    import typer

    from neuroanimator.cli import app
    from neuroanimator.emulator.networks import ACTIVATIONS

    group = typer.main.get_command(app)
    for verb in ("train", "fit"):
        opt = next(p for p in group.commands[verb].params if p.name == "activation")
        names = [w.strip(" .") for w in opt.help.replace(" or ", ", ").split(",")]
        assert sorted(names) == sorted(ACTIVATIONS), verb


def test_generate_wrote_dataset_and_is_idempotent(data_file, work):
    ds = na.data.load_dataset(data_file)
    assert ds.states.shape == (32, 7, 6) and ds.settings["seed"] == DATA_SEED
    before = data_file.read_bytes()
    r = cli(*GENERATE, cwd=work)
    ok_json(r)
    assert data_file.read_bytes() == before


def test_train_wrote_emulator(emu_dir):
    emu = na.load(emu_dir)
    md = emu.metadata
    assert md["data_seed"] == DATA_SEED
    assert emu.net.hidden == (8,)
    assert "stopped_because" in md and md["epochs"] <= 3
    assert not any(p.name.startswith(".EMU") for p in emu_dir.parent.iterdir())  # no temporaries


def _kill_when(args, cwd, ready, timeout=120):
    """Start the CLI with ``args``, SIGKILL it once ``ready()`` holds (polled), and return
    whether it was killed before finishing."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    cmd = [sys.executable, "-m", "neuroanimator.cli", *map(str, args)]
    proc = subprocess.Popen(
        cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < timeout:
        if ready():
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.05)
    proc.wait()
    return False


def _after(seconds: float, path=None):
    """A readiness test: ``seconds`` after ``path`` appeared (or after the first poll)."""
    seen: list[float] = []

    def ready() -> bool:
        if not seen and (path is None or path.exists()):
            seen.append(time.monotonic())
        return bool(seen) and time.monotonic() - seen[0] > seconds

    return ready


def test_generate_killed_then_rerun_equals_an_uninterrupted_run(tmp_path):
    args = ("generate", "pendulum", "--out", "K.h5", "--trajectories", 4096, "--steps", 40)
    args += ("--chunk", 256, "--seed", 5)
    assert _kill_when(args, tmp_path, _after(1.0, tmp_path / "K.h5.partial"))
    assert not (tmp_path / "K.h5").exists()
    ok_json(cli(*args, "--json", cwd=tmp_path))
    ref = tmp_path / "ref"
    ref.mkdir()
    ok_json(cli(*args, "--json", cwd=ref))
    with h5py.File(tmp_path / "K.h5") as a, h5py.File(ref / "K.h5") as b:
        for k in ("states", "controls", "forces"):
            np.testing.assert_array_equal(a[k][()], b[k][()])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["K.h5", "ref"]


def test_train_killed_then_rerun_restarts_cleanly(data_file, tmp_path):
    """Killed while training (after its first checkpoint if it wrote one): the same command
    again finishes, the emulator loads, and nothing is left beside it."""
    shutil.copy(data_file, tmp_path / "X.h5")
    args = ("train", "pendulum", "--data", "X.h5", "--out", "EMU", "--hidden", 8)
    args += ("--max-epochs", 100000, "--max-seconds", 60, "--steps-per-epoch", 2, "--seed", 1)
    args += ("--patience", 100000, "--decay-patience", 100000)
    assert _kill_when(args, tmp_path, _after(8.0))
    ok_json(cli(*args, "--max-epochs", 3, "--json", cwd=tmp_path))
    assert na.load(tmp_path / "EMU").metadata["epochs"] <= 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["EMU", "X.h5"]


def test_evaluate_long(emu_dir, work):
    """``--long``: 5 s and 10 s, blow-ups, and the passive check, in the table and the JSON."""
    r = cli("evaluate", emu_dir, "--trajectories", 4, "--long", cwd=work)
    assert r.returncode == 0, r.stderr
    assert "10 s" in r.stdout and "blown up" in r.stdout and "passive" in r.stdout
    args = ("evaluate", emu_dir, "--trajectories", 4, "--long", "--long-trajectories", 6)
    res = ok_json(cli(*args, "--json", cwd=work))
    assert res["long"]["horizons_s"] == [5.0, 10.0] and res["long"]["n_trajectories"] == 6
    assert 0.0 <= res["long"]["blowup_fraction"] <= 1.0
    pv = res["passive"]
    assert pv["seconds"] == 10.0 and pv["final_speed_teacher_median"] >= 0.0
    assert 0.0 <= pv["final_speed_gap_p90"] <= pv["final_speed_gap_max"]
    # six rollouts: the fraction at rest is a count of them, all of them where even the
    # largest gap is within the tolerance
    assert pv["rest_fraction"] * 6 == pytest.approx(round(pv["rest_fraction"] * 6))
    if pv["final_speed_gap_max"] <= pv["rest_tolerance_mps"]:
        assert pv["rest_fraction"] == 1.0
    for bad in (("--trajectories", 0), ("--long", "--long-trajectories", 0)):
        r = cli("evaluate", emu_dir, *bad, cwd=work)
        assert r.returncode == 1 and "at least 1" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_evaluate_json(emu_dir, work):
    res = ok_json(cli("evaluate", emu_dir, "--trajectories", 8, "--json", cwd=work))
    for k in (
        "horizons_s",
        "median",
        "p90",
        "teacher_sensitivity_median",
        "n_trajectories",
        "seed",
    ):
        assert k in res
    n = len(res["horizons_s"])
    assert n >= 1
    for k in ("median", "p90", "teacher_sensitivity_median"):
        assert len(res[k]) == n and all(np.isfinite(x) and x >= 0 for x in res[k])
    assert all(m <= p + 1e-12 for m, p in zip(res["median"], res["p90"], strict=True))
    assert res["n_trajectories"] == 8 and res["seed"] != DATA_SEED
    # the teacher's own sensitivity to a 1e-6 perturbation is tiny
    assert max(res["teacher_sensitivity_median"]) < 1e-3


def test_bench_json(emu_dir, work):
    res = ok_json(cli("bench", emu_dir, "--repeats", 1, "--steps", 5, "--json", cwd=work))
    for k in ("speedup_batch1", "speedup_batch1024", "teacher_config"):
        assert k in res
    assert res["speedup_batch1"] > 0 and res["speedup_batch1024"] > 0
    assert "RK4" in res["teacher_config"]
    # against the machine's floor, measured in the same run
    assert res["peak_gflops"] > 0 and res["flops_per_step"] > 0 and res["call_latency_us"] > 0
    assert res["cpu"]["cores"] >= 1 and isinstance(res["cpu"]["isa"], list)
    for b in ("1", "1024"):
        r = res["by_batch"][b]
        assert r["backend"] in ("kernel", "xla")
        assert 0 < r["fraction_of_peak"] < 1.5  # a network step cannot beat a big matmul much
        expect = res["flops_per_step"] / r["emulator_us_per_super_step"] / 1e3
        assert abs(r["gflops"] - expect) < 1e-6 * expect
    p = cli("bench", cwd=work)
    assert p.returncode == 1 and "give one emulator or --all" in p.stderr


def test_bench_times_after_a_timed_warm_up():
    """Each timing follows untimed calls lasting ``warmup_s``, not just a few calls: the other
    side's run (an XLA teacher's worker threads) slows short calls for tens of ms after it."""
    from neuroanimator.bench import _time

    calls = []

    def fn():
        calls.append(time.perf_counter())
        time.sleep(0.001)

    sec = _time(fn, min_seconds=0.0, warmup=3, warmup_s=0.03)
    assert 0.001 <= sec < 0.02
    # warm-up calls for 30 ms, then one sizing the timed loop, then one timed
    assert calls[-2] - calls[0] >= 0.03
    calls.clear()
    _time(fn, min_seconds=0.0, warmup=3, warmup_s=0.0)
    assert len(calls) == 5  # three warm-up calls, one sizing the timed loop, one timed


def test_emulate_writes_npz(emu_dir, work):
    res = ok_json(
        cli("emulate", emu_dir, "--out", "traj.npz", "--seconds", 0.5, "--json", cwd=work)
    )
    T = round(0.5 / na.models.make("pendulum").spec.dt_super)
    assert res["super_steps"] == T
    with np.load(work / "traj.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    assert arrays["states"].shape == (1, T + 1, 6)
    assert arrays["controls"].shape == (1, T, 3) and arrays["forces"].shape == (1, T, 6)
    nf = res["frames"]
    assert nf == 16 and arrays["frame_times"].shape == (nf,)
    assert arrays["frames"].shape == (1, nf, 6) and arrays["points"].shape == (1, nf, 3, 3)
    assert all(np.all(np.isfinite(a)) for a in arrays.values())
    # the first frame is the start state, and the states are the emulator's rollout
    np.testing.assert_allclose(arrays["frames"][:, 0], arrays["states"][:, 0])
    emu = na.load(emu_dir)
    np.testing.assert_allclose(
        emu.rollout(arrays["states"][:, 0], arrays["controls"], arrays["forces"]),
        arrays["states"],
        rtol=1e-6,
        atol=1e-6,
    )


# ---- bad input ----------------------------------------------------------------------------
def one_line_error(r):
    """Non-zero exit, no traceback, and the error is one line of stderr ("error: ..."), the last.

    Progress lines a command printed before it failed are allowed before it."""
    assert r.returncode != 0
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines, "nothing on stderr"
    assert lines[-1].startswith("error:"), r.stderr
    assert sum("error" in ln.lower() for ln in lines) == 1, r.stderr
    return lines[-1]


@pytest.fixture
def spot(work, emu_dir, data_file, tmp_path):
    """A scratch directory with a copy of the good emulator and dataset."""
    shutil.copytree(emu_dir, tmp_path / "EMU")
    shutil.copy(data_file, tmp_path / "X.h5")
    return tmp_path


def test_generate_unknown_model(spot):
    line = one_line_error(
        cli("generate", "nope", "--out", "Y.h5", "--trajectories", 4, "--steps", 2, cwd=spot)
    )
    assert "nope" in line
    assert not (spot / "Y.h5").exists() and not (spot / "Y.h5.partial").exists()


def test_generate_refuses_different_dataset(spot):
    before = (spot / "X.h5").read_bytes()
    line = one_line_error(
        cli(
            "generate",
            "pendulum",
            "--out",
            "X.h5",
            "--trajectories",
            16,
            "--steps",
            3,
            "--seed",
            5,
            cwd=spot,
        )
    )
    assert "force" in line
    assert (spot / "X.h5").read_bytes() == before


def test_train_missing_data(spot):
    before = dir_bytes(spot / "EMU")
    one_line_error(
        cli(
            "train",
            "pendulum",
            "--data",
            "missing.h5",
            "--out",
            "EMU",
            "--hidden",
            8,
            "--max-epochs",
            1,
            cwd=spot,
        )
    )
    assert dir_bytes(spot / "EMU") == before


def test_train_truncated_data(spot):
    data = (spot / "X.h5").read_bytes()
    (spot / "T.h5").write_bytes(data[: len(data) // 2])
    before = dir_bytes(spot / "EMU")
    one_line_error(
        cli(
            "train",
            "pendulum",
            "--data",
            "T.h5",
            "--out",
            "EMU",
            "--hidden",
            8,
            "--max-epochs",
            1,
            cwd=spot,
        )
    )
    assert dir_bytes(spot / "EMU") == before


def test_train_bad_hidden(spot):
    before = dir_bytes(spot / "EMU")
    line = one_line_error(
        cli("train", "pendulum", "--data", "X.h5", "--out", "EMU", "--hidden", "abc", cwd=spot)
    )
    assert "hidden" in line
    assert dir_bytes(spot / "EMU") == before


def test_train_bad_structure(spot):
    before = dir_bytes(spot / "EMU")
    line = one_line_error(
        cli("train", "pendulum", "--data", "X.h5", "--out", "EMU", "--structure", "xyz", cwd=spot)
    )
    assert "xyz" in line
    assert dir_bytes(spot / "EMU") == before


def test_evaluate_corrupt_emulator(spot):
    text = (spot / "EMU" / "emulator.json").read_text()
    (spot / "EMU" / "emulator.json").write_text(text[: len(text) // 2])
    one_line_error(cli("evaluate", "EMU", "--trajectories", 4, cwd=spot))


def test_evaluate_truncated_weights(spot):
    data = (spot / "EMU" / "weights.npz").read_bytes()
    (spot / "EMU" / "weights.npz").write_bytes(data[: len(data) // 2])
    one_line_error(cli("evaluate", "EMU", "--trajectories", 4, cwd=spot))


@pytest.mark.parametrize("where", ["weights", "normalizer"])
def test_evaluate_refuses_non_finite_emulator(spot, where):
    """NaN weights or a NaN normalizer: refused at load (one line, non-zero exit), not
    evaluated into NaN medians with exit code 0."""
    if where == "weights":
        with np.load(spot / "EMU" / "weights.npz") as z:
            arrays = {k: z[k] for k in z.files}
        arrays["w0"] = arrays["w0"].copy()
        arrays["w0"][0, 0] = np.nan
        np.savez(spot / "EMU" / "weights.npz", **arrays)
    else:
        meta = json.loads((spot / "EMU" / "emulator.json").read_text())
        meta["normalizers"]["output"]["std"][0] = float("nan")
        (spot / "EMU" / "emulator.json").write_text(json.dumps(meta))
    line = one_line_error(cli("evaluate", "EMU", "--trajectories", 4, cwd=spot))
    assert "non-finite" in line


def test_evaluate_refuses_training_seed(spot):
    assert na.load(spot / "EMU").metadata["data_seed"] == DATA_SEED
    line = one_line_error(
        cli("evaluate", "EMU", "--trajectories", 4, "--seed", DATA_SEED, cwd=spot)
    )
    assert "seed" in line


def test_emulate_bad_method(spot):
    one_line_error(
        cli("emulate", "EMU", "--out", "t.npz", "--seconds", 0.2, "--method", "quintic", cwd=spot)
    )
    assert not (spot / "t.npz").exists()


# ---- models made from an MJCF file -----------------------------------------------------------
MJCF = Path(__file__).parent / "mjcf"


def test_fit_refuses_bad_files_and_keeps_what_is_in_out(tmp_path):
    out = tmp_path / "OUT"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body>")
    line = one_line_error(cli("fit", bad, "--out", out, cwd=tmp_path))
    assert "cannot load MJCF" in line
    assert (out / "keep.txt").read_text() == "mine" and sorted(os.listdir(out)) == ["keep.txt"]
    still = tmp_path / "still.xml"
    still.write_text(
        '<mujoco><worldbody><body><joint/><geom size=".1"/></body></worldbody></mujoco>'
    )
    assert "nothing drives it" in one_line_error(cli("fit", still, "--out", out, cwd=tmp_path))
    assert "not a fit directory" in one_line_error(
        cli("fit", MJCF / "slider.xml", "--out", out, cwd=tmp_path)
    )
    assert "MJCF file" in one_line_error(cli("fit", "model.txt", "--out", out, cwd=tmp_path))
    line = one_line_error(
        cli("fit", MJCF / "slider.xml", "--out", out, "--activation", "cosh", cwd=tmp_path)
    )
    assert "unknown activation 'cosh'" in line and "silu" in line
    assert (out / "keep.txt").read_text() == "mine"


def test_generate_and_control_take_a_file_or_a_directory(tmp_path, generic_emulator_dir):
    res = ok_json(
        cli(
            "generate",
            MJCF / "hinge_chain.xml",
            "--out",
            "g.h5",
            "--trajectories",
            8,
            "--steps",
            3,
            "--json",
            cwd=tmp_path,
        )
    )
    assert res["trajectories"] == 8
    res = ok_json(
        cli(
            "control",
            generic_emulator_dir,
            "--task",
            "pose",
            "--goal",
            "j1=0.5",
            "--iterations",
            5,
            "--replan-iterations",
            5,
            "--restarts",
            2,
            "--json",
            cwd=tmp_path,
        )
    )
    assert res["task"] == "pose" and res["goal"] == "j1=0.5" and isinstance(res["success"], bool)
    line = one_line_error(
        cli("control", generic_emulator_dir, "--task", "pose", "--goal", "nope=1", cwd=tmp_path)
    )
    assert "no joint named 'nope'" in line
    line = one_line_error(cli("control", "pendulum", "--goal", "1,2", cwd=tmp_path))
    assert "takes 3 finite goal values" in line
    line = one_line_error(cli("control", "truck", "--goal", "30,0,0", cwd=tmp_path))
    assert "goal unreachable" in line
