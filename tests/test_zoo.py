"""The shipped emulators: reproducible from their metadata and accurate on unseen data."""

from __future__ import annotations

import pytest

import neuroanimator as na
from neuroanimator.demo import shipped


@pytest.mark.parametrize("name", shipped())
def test_metadata_records_how_to_retrain(name):
    md = na.load(name).metadata
    assert md["command"].startswith(f"neuroanimator train {name} ")
    assert isinstance(md["data_seed"], int)
    assert md["data_settings"]["model"] == name


@pytest.mark.parametrize("name", shipped())
def test_accurate_on_unseen_rollouts(name):
    """A regression guard well above the measured figures (see benchmarks/RESULTS.md): far
    better than holding the state still, and finite over 2 s."""
    emu = na.load(name)
    res = na.evaluate(emu, n_trajectories=48, seed=424242, horizons_s=(0.25, 0.5, 2.0))
    assert res["median"][0] < 0.04
    assert res["median"][1] < 0.08
    assert all(m < float("inf") for m in res["median"])
    # the teacher's own sensitivity measures something: it grows with the horizon (a nudge to
    # the shape, velocities and orientation, not a translation the dynamics ignore)
    sens = res["teacher_sensitivity_median"]
    assert sens[-1] > 1.5 * sens[0] > 0
    assert res["teacher_sensitivity_p90"][-1] > sens[-1]
