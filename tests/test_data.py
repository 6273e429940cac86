"""Datasets: generation (deterministic, resumable, atomic, never clobbering) and loading."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

import neuroanimator as na
from neuroanimator.data import generate, load_dataset
from neuroanimator.models import ModelSpec

KW = dict(trajectories=40, steps=5, chunk=16, seed=7)


class Interrupted(Exception):
    pass


def _arrays(path):
    with h5py.File(path, "r") as h:
        return {k: h[k][()] for k in ("states", "controls", "forces")}, dict(h.attrs)


@pytest.fixture(scope="module")
def good(tmp_path_factory, pendulum):
    """An uninterrupted reference run."""
    p = tmp_path_factory.mktemp("good") / "ref.h5"
    generate(pendulum, p, **KW)
    return p


def test_file_layout_and_attributes(good, pendulum):
    sp = pendulum.spec
    with h5py.File(good, "r") as h:
        assert h["states"].shape == (40, 6, sp.nstate)
        assert h["controls"].shape == (40, 5, sp.ncontrol)
        assert h["forces"].shape == (40, 5, sp.nforce)
        assert all(h[k].dtype == np.float64 for k in ("states", "controls", "forces"))
        assert h["states"].chunks is not None
        assert ModelSpec.from_dict(json.loads(h.attrs["spec"])) == sp
        settings = json.loads(h.attrs["settings"])
        assert int(h.attrs["complete"]) == 40
    for k, v in dict(model="pendulum", trajectories=40, steps=5, n=sp.n, seed=7, chunk=16).items():
        assert settings[k] == v
    assert not good.with_name(good.name + ".partial").exists()


def test_load_dataset_contents_are_teacher_rollouts(good, pendulum):
    ds = load_dataset(good, pendulum)
    assert ds.n_trajectories == 40
    assert ds.spec == pendulum.spec
    assert ds.settings["seed"] == 7
    sp = pendulum.spec
    assert np.all(ds.controls >= np.asarray(sp.control_low))
    assert np.all(ds.controls <= np.asarray(sp.control_high))
    # oracle: the stored states are what the teacher does under the stored inputs
    again = pendulum.simulate(ds.states[:, 0], ds.controls, ds.forces)
    np.testing.assert_allclose(again, ds.states, rtol=0, atol=1e-12)
    # and the trajectories differ from one another (per-chunk seeds are not repeated)
    assert len(np.unique(ds.states[:, 0, 0])) == 40


def test_generate_deterministic(good, tmp_path, pendulum):
    p = tmp_path / "again.h5"
    generate(pendulum, p, **KW)
    a, _ = _arrays(good)
    b, _ = _arrays(p)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    c, _ = _arrays(generate(pendulum, tmp_path / "other.h5", **{**KW, "seed": 8}))
    assert not np.array_equal(a["states"], c["states"])


def test_generate_resumes_after_interruption(good, tmp_path, pendulum):
    p = tmp_path / "resumed.h5"
    partial = tmp_path / "resumed.h5.partial"
    calls = []

    def boom(done, total):
        calls.append((done, total))
        raise Interrupted

    with pytest.raises(Interrupted):
        generate(pendulum, p, **KW, progress_fn=boom)
    assert calls == [(16, 40)]
    assert not p.exists()
    assert partial.exists()
    with h5py.File(partial, "r") as h:
        assert int(h.attrs["complete"]) == 16

    resumed_calls = []
    out = generate(pendulum, p, **KW, progress_fn=lambda d, t: resumed_calls.append(d))
    assert out == p
    assert resumed_calls == [32, 40]  # the first chunk was not simulated again
    assert p.exists() and not partial.exists()
    a, attrs_a = _arrays(good)
    b, attrs_b = _arrays(p)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert attrs_a == attrs_b


def test_partial_with_other_settings_is_discarded(good, tmp_path, pendulum):
    p = tmp_path / "x.h5"
    with pytest.raises(Interrupted):
        generate(
            pendulum,
            p,
            **{**KW, "seed": 99},
            progress_fn=lambda d, t: (_ for _ in ()).throw(Interrupted()),
        )
    assert (tmp_path / "x.h5.partial").exists()
    generate(pendulum, p, **KW)
    a, _ = _arrays(good)
    b, _ = _arrays(p)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])


def test_existing_same_dataset_is_kept(good, tmp_path, pendulum):
    p = tmp_path / "same.h5"
    p.write_bytes(good.read_bytes())
    before = p.read_bytes()
    calls = []
    generate(pendulum, p, **KW, progress_fn=lambda d, t: calls.append(d))
    assert calls == []  # nothing simulated
    assert p.read_bytes() == before


def test_existing_different_dataset_refused_then_forced(good, tmp_path, pendulum):
    p = tmp_path / "d.h5"
    p.write_bytes(good.read_bytes())
    before = p.read_bytes()
    for other in ({"seed": 8}, {"steps": 4}, {"trajectories": 32}, {"chunk": 8}):
        with pytest.raises(na.DatasetError):
            generate(pendulum, p, **{**KW, **other})
        assert p.read_bytes() == before
    assert not (tmp_path / "d.h5.partial").exists()
    generate(pendulum, p, **{**KW, "seed": 8}, force=True)
    ds = load_dataset(p)
    assert ds.settings["seed"] == 8
    fresh, _ = _arrays(generate(pendulum, tmp_path / "fresh8.h5", **{**KW, "seed": 8}))
    np.testing.assert_array_equal(ds.states, fresh["states"])


def test_existing_non_dataset_refused(tmp_path, pendulum):
    p = tmp_path / "notes.h5"
    p.write_text("my precious notes\n")
    with pytest.raises(na.DatasetError):
        generate(pendulum, p, **KW)
    assert p.read_text() == "my precious notes\n"


@pytest.mark.parametrize("bad", [dict(trajectories=0), dict(steps=0), dict(chunk=0)])
def test_generate_bad_settings(tmp_path, pendulum, bad):
    with pytest.raises(na.DatasetError):
        generate(pendulum, tmp_path / "z.h5", **{**KW, **bad})
    assert not (tmp_path / "z.h5").exists()


# ---- load errors -----------------------------------------------------------------------------
def test_load_missing(tmp_path):
    with pytest.raises(na.DatasetError):
        load_dataset(tmp_path / "nope.h5")


def test_load_truncated(good, tmp_path):
    p = tmp_path / "trunc.h5"
    data = good.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(na.DatasetError):
        load_dataset(p)


def test_load_not_hdf5(tmp_path):
    p = tmp_path / "text.h5"
    p.write_text("this is not an HDF5 file\n" * 100)
    with pytest.raises(na.DatasetError):
        load_dataset(p)


def test_load_empty_file(tmp_path):
    p = tmp_path / "empty.h5"
    p.write_bytes(b"")
    with pytest.raises(na.DatasetError):
        load_dataset(p)


def test_load_hdf5_without_attributes(tmp_path):
    p = tmp_path / "plain.h5"
    with h5py.File(p, "w") as h:
        h["states"] = np.zeros((2, 3, 6))
    with pytest.raises(na.DatasetError):
        load_dataset(p)


@pytest.mark.parametrize("name", ["states", "controls", "forces"])
def test_load_nan_injected(good, tmp_path, name):
    p = tmp_path / "nan.h5"
    p.write_bytes(good.read_bytes())
    with h5py.File(p, "r+") as h:
        h[name][3, 2, 1] = np.nan
    with pytest.raises(na.DatasetError, match=name):
        load_dataset(p)


def test_load_incomplete_partial_file_refused(tmp_path, pendulum):
    """An interrupted run's ``.partial`` holds only some trajectories: loading it must not
    silently return a smaller dataset (load_dataset documents 'incomplete file' as an error)."""
    p = tmp_path / "inc.h5"
    with pytest.raises(Interrupted):
        generate(pendulum, p, **KW, progress_fn=lambda d, t: (_ for _ in ()).throw(Interrupted()))
    with pytest.raises(na.DatasetError):
        load_dataset(tmp_path / "inc.h5.partial")


def test_load_wrong_shapes(good, tmp_path):
    p = tmp_path / "shape.h5"
    p.write_bytes(good.read_bytes())
    with h5py.File(p, "r+") as h:
        del h["forces"]
        h["forces"] = np.zeros((40, 5, 2))
    with pytest.raises(na.DatasetError):
        load_dataset(p)


# ---- split -----------------------------------------------------------------------------------
def test_split_by_trajectory(good):
    ds = load_dataset(good)
    tr, va = ds.split(0.25, seed=1)
    assert va.n_trajectories == 10 and tr.n_trajectories == 30
    rows = {r.tobytes(): i for i, r in enumerate(ds.states)}
    ti = [rows[r.tobytes()] for r in tr.states]
    vi = [rows[r.tobytes()] for r in va.states]
    assert sorted(ti + vi) == list(range(40)) and not set(ti) & set(vi)
    # controls and forces travel with their trajectory
    np.testing.assert_array_equal(tr.controls, ds.controls[ti])
    np.testing.assert_array_equal(va.forces, ds.forces[vi])
    assert tr.spec == ds.spec and va.settings == ds.settings
    # deterministic in the seed, different across seeds
    tr2, va2 = ds.split(0.25, seed=1)
    np.testing.assert_array_equal(va.states, va2.states)
    _, va3 = ds.split(0.25, seed=2)
    assert not np.array_equal(va.states, va3.states)


def test_split_too_small(good):
    ds = load_dataset(good)
    one = type(ds)(ds.spec, ds.settings, ds.states[:1], ds.controls[:1], ds.forces[:1])
    with pytest.raises(na.DatasetError):
        one.split(0.1)
