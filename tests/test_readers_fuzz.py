"""The readers against random, truncated and hostile inputs (property-based, with hypothesis):
an emulator directory or a dataset that is not what it should be gets the package's own error
(one line at the CLI), never another exception, never a hang or a huge allocation."""

from __future__ import annotations

import io
import json
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import neuroanimator as na
from neuroanimator.data import load_dataset
from neuroanimator.emulator.io import zoo_path

FUZZ = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
ZOO = zoo_path("pendulum")
JSON_BYTES = (ZOO / "emulator.json").read_bytes()
NPZ_BYTES = (ZOO / "weights.npz").read_bytes()


def _emulator_dir(tmp: Path, json_bytes: bytes = JSON_BYTES, npz: bytes = NPZ_BYTES) -> Path:
    d = tmp / "EMU"
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir()
    (d / "emulator.json").write_bytes(json_bytes)
    (d / "weights.npz").write_bytes(npz)
    return d


def _loads_or_refuses(d: Path) -> None:
    """Either a valid emulator or the package's own error, nothing else."""
    try:
        na.load(d)
    except na.EmulatorError as e:
        assert "\n" not in str(e)


@FUZZ
@given(data=st.binary(max_size=4096))
def test_random_bytes_as_emulator_json(tmp_path, data):
    with pytest.raises(na.EmulatorError):
        na.load(_emulator_dir(tmp_path, json_bytes=data))


@FUZZ
@given(data=st.binary(max_size=4096))
def test_random_bytes_as_weights(tmp_path, data):
    with pytest.raises(na.EmulatorError):
        na.load(_emulator_dir(tmp_path, npz=data))


@FUZZ
@given(which=st.sampled_from(["json", "npz"]), frac=st.floats(0.0, 0.999))
def test_truncated_files(tmp_path, which, frac):
    if which == "json":
        d = _emulator_dir(tmp_path, json_bytes=JSON_BYTES[: int(len(JSON_BYTES) * frac)])
    else:
        d = _emulator_dir(tmp_path, npz=NPZ_BYTES[: int(len(NPZ_BYTES) * frac)])
    with pytest.raises(na.EmulatorError):
        na.load(d)


@FUZZ
@given(pos=st.integers(0, len(NPZ_BYTES) - 1), byte=st.integers(0, 255))
def test_weights_with_a_changed_byte(tmp_path, pos, byte):
    data = bytearray(NPZ_BYTES)
    data[pos] = byte
    _loads_or_refuses(_emulator_dir(tmp_path, npz=bytes(data)))


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*prefix, k))


@FUZZ
@given(data=st.data())
def test_hostile_values_in_emulator_json(tmp_path, data):
    """Any value of the description replaced by arbitrary JSON."""
    meta = json.loads(JSON_BYTES)
    paths = [p for p in _paths(meta) if p]
    path = data.draw(st.sampled_from(paths))
    node = meta
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = data.draw(_JSON)
    _loads_or_refuses(_emulator_dir(tmp_path, json_bytes=json.dumps(meta).encode()))


def _npz_with_header(shape, descr="<f4", payload=b"\0" * 64) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": descr, "fortran_order": False, "shape": shape}
    )
    buf.write(payload)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as z:
        z.writestr("w0.npy", buf.getvalue())
    return out.getvalue()


@FUZZ
@given(shape=st.lists(st.integers(0, 10**9), min_size=1, max_size=3).map(tuple))
def test_declared_shapes_are_not_allocated(tmp_path, shape):
    """An array header may declare any shape: refused unless its bytes are really there."""
    _loads_or_refuses(_emulator_dir(tmp_path, npz=_npz_with_header(shape)))


def test_object_arrays_are_refused(tmp_path):
    with pytest.raises(na.EmulatorError, match="dtype"):
        na.load(_emulator_dir(tmp_path, npz=_npz_with_header((2,), descr="|O")))


@pytest.mark.parametrize("target", ["/dev/zero", "/etc/passwd", "outside"])
def test_links_are_not_followed(tmp_path, target):
    if target == "outside":
        target = tmp_path / "elsewhere.npz"
        target.write_bytes(NPZ_BYTES)
    d = _emulator_dir(tmp_path)
    os.remove(d / "weights.npz")
    os.symlink(target, d / "weights.npz")
    with pytest.raises(na.EmulatorError, match="not a regular file"):
        na.load(d)


@pytest.fixture(scope="module")
def h5_bytes(tmp_path_factory, pendulum):
    p = tmp_path_factory.mktemp("fuzz") / "ok.h5"
    na.data.generate(pendulum, p, trajectories=4, steps=3, seed=1, chunk=4)
    return p.read_bytes()


@FUZZ
@given(frac=st.floats(0.0, 0.999), junk=st.binary(max_size=64))
def test_truncated_or_junk_datasets(tmp_path, h5_bytes, frac, junk):
    """A cut or padded file is refused with DatasetError, unless the cut only took unused
    trailing bytes (found by the fuzzer: 0.1 % off the end, zeros appended): then it must
    read exactly as the whole file does."""
    p = tmp_path / "d.h5"
    p.write_bytes(h5_bytes[: int(len(h5_bytes) * frac)] + junk)
    try:
        got = load_dataset(p)
    except na.DatasetError:
        return
    whole = tmp_path / "whole.h5"
    whole.write_bytes(h5_bytes)
    want = load_dataset(whole)
    for k in ("states", "controls", "forces"):
        np.testing.assert_array_equal(getattr(got, k), getattr(want, k))
    assert got.settings == want.settings


def test_weights_with_a_nul_in_an_array_header(tmp_path):
    """Found by the fuzzer: numpy's header parser fails in the tokenizer on a NUL inside the
    shape; that is a corrupt file like any other."""
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(NPZ_BYTES)) as src, zipfile.ZipFile(buf, "w") as dst:
        for info in src.infolist():
            raw = src.read(info)
            if info.filename == src.infolist()[0].filename:
                i = raw.index(b"'shape': (") + len(b"'shape': (")
                raw = raw[:i] + raw[i:].replace(b",", b"\x00,", 1)
                raw = raw[: raw.index(b"\n") - 1] + raw[raw.index(b"\n") :]  # same length
            dst.writestr(info, raw)
    with pytest.raises(na.EmulatorError, match="corrupt header"):
        na.load(_emulator_dir(tmp_path, npz=buf.getvalue()))
