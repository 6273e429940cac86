"""ONNX export: the exported super step, run by onnxruntime, against the JAX rollout of every
zoo model (and a generic MJCF emulator), its metadata, batching, clipping and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_cli import cli, ok_json

import neuroanimator as na
from neuroanimator.errors import ConfigError
from neuroanimator.export import OnnxStep, check_export, export_onnx, read_metadata
from neuroanimator.models.base import ModelSpec

ZOO = ("pendulum", "truck", "lander", "dolphin")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("onnx")
    out = {}
    for m in ZOO:
        emu = na.load(m)
        out[m] = (emu, export_onnx(emu, root / f"{m}.onnx", source=m))
    return out


@pytest.mark.parametrize("model", ZOO)
def test_onnx_rollout_matches_jax(exported, model):
    emu, path = exported[model]
    res = check_export(emu, path, seconds=2.0)
    assert res["seconds"] == pytest.approx(2.0, abs=emu.spec.dt_super)
    # one super step: the export's own rounding, before the dynamics amplify it
    assert res["one_step_point_error"] < 2e-4
    # over 2 s: within what float32 rounding alone makes of the same chain in JAX (folded vs
    # unfolded, or a one-ulp change of the starts, grown over the rollout), or 1e-4 of the
    # length where that floor is lower still
    assert res["float32_floor"] == max(res["float32_unfolded"], res["float32_one_ulp"])
    assert res["max_point_error"] <= max(1e-4, 4 * res["float32_floor"])
    assert res["median_point_error"] <= max(1e-4, res["float32_floor"])


@pytest.mark.parametrize("model", ZOO)
def test_onnx_metadata_and_batches(exported, model):
    emu, path = exported[model]
    md = read_metadata(path)
    assert ModelSpec.from_dict(md["spec"]) == emu.spec
    assert md["dt_super"] == pytest.approx(emu.spec.dt_super)
    assert md["point_names"] == list(emu.teacher.point_names)
    assert md["training"] == emu.metadata and "command" in md["training"]
    assert md["source"] == model and md["dtype"] == "float32"
    t = emu.teacher
    rng = np.random.default_rng(5)
    s = t.sample_states(rng, 5).astype(np.float32)
    u = t.sample_controls(rng, 5, 1)[:, 0].astype(np.float32)
    f = t.sample_forces(rng, 5, 1)[:, 0].astype(np.float32)
    run = OnnxStep(path)
    assert run.dtype == np.float32
    s5, p5 = run.step(s, u, f)
    s1, p1 = run.step(s[2:3], u[2:3], f[2:3])  # the batch size is free (the same up to the
    # rounding of another matrix-product order)
    assert np.abs(p1[0] - p5[2]).max() < 1e-4 * emu.spec.length
    np.testing.assert_allclose(s1[0], s5[2], rtol=1e-3, atol=1e-3)
    assert p5.shape == (5, len(t.point_names), 3)
    np.testing.assert_allclose(p5, np.asarray(t.points(s5)), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("model", ["pendulum", "lander"])
def test_a_float64_export_is_the_jax_step_to_double_precision(exported, model, tmp_path):
    """In double precision the conversion itself is checked: in float32 the chaotic pendulum's
    worst rollout strays ~1e-3 from JAX (as far as JAX's own two float32 evaluations do); in
    float64 onnxruntime and JAX's float64 rollout agree to ~5e-12 over 2 s. jax2onnx computes
    atan2 (a free body's heading) in float32 (onnxruntime's Atan has no double kernel), hence
    the lander's looser bound."""
    emu, _ = exported[model]
    path = export_onnx(
        emu, tmp_path / "d.onnx", batch=1 if model == "lander" else None, float64=True
    )
    assert OnnxStep(path).dtype == np.float64 and read_metadata(path)["dtype"] == "float64"
    res = check_export(emu, path, seconds=2.0)
    assert res["dtype"] == "float64" and "float32_floor" not in res
    assert res["max_point_error"] < {"pendulum": 1e-9, "lander": 1e-6}[model]
    # what float32 itself costs over the rollout is far above the conversion's error
    assert res["float32_rounding"] > 10 * res["max_point_error"]


def test_a_fixed_batch_export_is_smaller_and_the_same_step(exported, tmp_path):
    """``batch=1`` (what the viewer runs): no shape arithmetic on the batch, far fewer nodes for
    a free body's frame operators, the same step as the any-batch graph; rollouts of other
    batch sizes run in slices, and a bad batch is refused."""
    import onnx

    emu, dynamic = exported["truck"]
    path = export_onnx(emu, tmp_path / "t1.onnx", batch=1)
    run = OnnxStep(path)
    assert run.batch == 1 and OnnxStep(dynamic).batch is None
    assert read_metadata(path)["batch"] == 1 and read_metadata(dynamic)["batch"] is None
    graphs = [onnx.load(str(p)).graph.node for p in (path, dynamic)]
    nodes = [len(g) for g in graphs]
    shapes = [sum(n.op_type == "Shape" for n in g) for g in graphs]
    assert nodes[0] < 0.75 * nodes[1] and shapes[0] < 0.1 * shapes[1], (nodes, shapes)
    res = check_export(emu, path, seconds=1.0, batch=3)
    assert res["rollouts"] == 3 and res["one_step_point_error"] < 2e-4
    assert res["max_point_error"] <= max(1e-4, 4 * res["float32_floor"])
    t = emu.teacher
    rng = np.random.default_rng(9)
    s0, u, f = t.sample_typical(rng, 2, 3)
    np.testing.assert_allclose(
        run.rollout(s0, u, f), OnnxStep(dynamic).rollout(s0, u, f), rtol=1e-4, atol=1e-4
    )
    with pytest.raises(ConfigError, match="batches of 1, not 2"):
        run.step(s0, u[:, 0], f[:, 0])
    with pytest.raises(ConfigError, match="batch"):
        export_onnx(emu, tmp_path / "t0.onnx", batch=0)
    assert not (tmp_path / "t0.onnx").exists()


def test_an_optimized_export_is_smaller_and_the_same_step(exported, tmp_path):
    """``optimize=True`` (what the viewer serves): onnxruntime's basic rewrites leave fewer
    nodes, standard operators only and the same metadata, and the step is unchanged."""
    import onnx

    emu, _ = exported["truck"]
    plain = export_onnx(emu, tmp_path / "plain.onnx", batch=1)
    fast = export_onnx(emu, tmp_path / "fast.onnx", batch=1, optimize=True)
    graphs = [onnx.load(str(p)).graph for p in (plain, fast)]
    assert len(graphs[1].node) < 0.8 * len(graphs[0].node), [len(g.node) for g in graphs]
    assert {n.domain for n in graphs[1].node} <= {"", "ai.onnx"}
    assert read_metadata(fast) == read_metadata(plain)
    assert [o.name for o in graphs[1].output] == [o.name for o in graphs[0].output]
    rng = np.random.default_rng(11)
    s0, u, f = emu.teacher.sample_typical(rng, 1, 8)
    np.testing.assert_allclose(
        OnnxStep(fast).rollout(s0, u, f), OnnxStep(plain).rollout(s0, u, f), rtol=0, atol=1e-5
    )


@pytest.mark.parametrize("model", ZOO)
def test_onnx_envelope_matches_jax(exported, model):
    """The shipped emulators carry an uncertainty model: the export's envelope output is the
    JAX envelope score of the same steps, in and outside typical use."""
    emu, path = exported[model]
    t = emu.teacher
    rng = np.random.default_rng(8)
    s = np.concatenate([t.sample_states(rng, 3), t.sample_states_outside(rng, 3)])
    u, f = t.sample_controls(rng, 6, 2), t.sample_forces(rng, 6, 2)
    r = emu.rollout(s, u, f, uncertainty=True, members=2)
    got = OnnxStep(path).envelope(s, u[:, 0], f[:, 0])
    np.testing.assert_allclose(got, r.envelope[:, 0], rtol=1e-4, atol=1e-5)


def test_onnx_clips_controls_as_the_host_api(exported):
    emu, path = exported["pendulum"]
    t = emu.teacher
    rng = np.random.default_rng(6)
    s0 = t.sample_states(rng, 3)
    u = 5.0 * np.ones((3, 1, t.spec.ncontrol))  # far outside [-1, 1]
    f = np.zeros((3, 1, t.spec.nforce))
    ref = emu.rollout(s0, u, f)[:, 1]
    got, _ = OnnxStep(path).step(s0, u[:, 0], f[:, 0])
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)


def test_generic_mjcf_emulator_exports(generic_emulator_dir, tmp_path):
    emu = na.load(generic_emulator_dir)
    path = export_onnx(emu, tmp_path / "g.onnx")
    res = check_export(emu, path, seconds=1.0, batch=4)
    assert res["max_point_error"] <= max(1e-4, 4 * res["float32_floor"])


def test_export_refuses_a_directory(exported, tmp_path):
    with pytest.raises(ConfigError, match="directory"):
        export_onnx(exported["pendulum"][0], tmp_path)


def test_cli_export(tmp_path):
    res = ok_json(
        cli("export", "pendulum", "--out", "p.onnx", "--seconds", 1, "--json", cwd=tmp_path)
    )
    assert res["out"] == "p.onnx" and (tmp_path / "p.onnx").stat().st_size == res["bytes"]
    assert res["max_point_error"] <= max(1e-4, 4 * res["float32_floor"])
    assert res["dtype"] == "float32"
    before = (tmp_path / "p.onnx").read_bytes()
    for bad in (
        ("pendulum", "--out", "p.txt"),
        ("no-such-model", "--out", "p.onnx"),
        ("pendulum", "--out", "p.onnx", "--batch", "0"),
    ):
        r = cli("export", *bad, cwd=tmp_path)
        assert r.returncode == 1 and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert (tmp_path / "p.onnx").read_bytes() == before  # a refused export touched nothing
    r = cli("export", "pendulum", "--out", "d.onnx", "--seconds", 1, "--float64", cwd=tmp_path)
    assert r.returncode == 0 and "float64" in r.stdout and "strays" in r.stdout, r.stderr
    assert json.loads(json.dumps(read_metadata(tmp_path / "p.onnx")["spec"]))["name"] == "pendulum"
