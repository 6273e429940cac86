"""Atomic writes of files: a killed write's temporary is removed by the next write of the same
file (once its process is gone), and nothing else is touched."""

from __future__ import annotations

import os

import numpy as np
import pytest

from neuroanimator.atomic import atomic_output, write_npz_atomic, write_text_atomic

DEAD = 4_194_399  # above Linux's largest pid: no such process


def test_next_write_removes_what_a_killed_write_left(tmp_path):
    path = tmp_path / "controls.npz"
    stale = tmp_path / f".controls.npz.tmp-{DEAD}-k3j2.npz"
    live = tmp_path / f".controls.npz.tmp-{os.getpid()}-inflight.npz"
    other = [tmp_path / ".controls.npz.notes", tmp_path / f".task.json.tmp-{DEAD}-x"]
    for p in (stale, live, *other):
        p.write_bytes(b"half")
    write_npz_atomic(path, a=np.arange(3))
    np.testing.assert_array_equal(np.load(path)["a"], np.arange(3))
    assert not stale.exists() and live.exists() and all(p.exists() for p in other)


def test_a_failed_write_leaves_the_previous_file(tmp_path):
    path = tmp_path / "task.json"
    write_text_atomic(path, "old\n")
    with pytest.raises(RuntimeError), atomic_output(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert path.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["task.json"]
