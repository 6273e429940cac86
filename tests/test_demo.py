"""The main job runs end to end on the shipped emulators and writes its plot."""

from __future__ import annotations

import pytest

from neuroanimator.demo import run_demo, shipped


@pytest.mark.skipif(not shipped(), reason="no shipped emulator in the zoo")
def test_demo_writes_plot_and_figures(tmp_path):
    res = run_demo(tmp_path, n_trajectories=8, repeats=1, seconds=1.0)
    assert set(res) == set(shipped())
    for name, r in res.items():
        png = tmp_path / f"{name}_paths.png"
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert r["speed"]["speedup_batch1"] > 0
        assert len(r["accuracy"]["median"]) == len(r["accuracy"]["horizons_s"])
