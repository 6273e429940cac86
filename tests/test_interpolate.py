"""From super steps to frames: linear and cubic Hermite interpolation against exact answers."""

from __future__ import annotations

import numpy as np
import pytest

import neuroanimator as na
from neuroanimator.emulator.interpolate import frame_times

DT = 0.05


def _states(batch=(2,), T=6, S=3, seed=0):
    return np.random.default_rng(seed).normal(size=(*batch, T + 1, S))


def test_linear_reproduces_super_steps():
    s = _states()
    t, frames = na.interpolate(s, DT, fps=1 / DT, method="linear")
    assert t.shape == (7,) and frames.shape == s.shape
    np.testing.assert_allclose(t, np.arange(7) * DT, rtol=0, atol=1e-12)
    np.testing.assert_allclose(frames, s, rtol=0, atol=1e-12)


def test_linear_midpoints_at_twice_the_rate():
    s = _states(T=5)
    t, frames = na.interpolate(s, DT, fps=2 / DT, method="linear")
    assert frames.shape == (2, 11, 3)
    np.testing.assert_allclose(frames[:, ::2], s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(frames[:, 1::2], 0.5 * (s[:, :-1] + s[:, 1:]), rtol=0, atol=1e-12)


def test_linear_is_linear_between_steps():
    T = 4
    s = np.linspace(0, T * DT, T + 1)[:, None] * np.array([[2.0, -3.0]]) + np.array([[1.0, 0.5]])
    t, frames = na.interpolate(s, DT, fps=37.0)
    np.testing.assert_allclose(
        frames, t[:, None] * np.array([2.0, -3.0]) + np.array([1.0, 0.5]), atol=1e-12
    )


def _cubic(t, c):
    a, b, cc, d = c
    return a + b * t + cc * t**2 + d * t**3, b + 2 * cc * t + 3 * d * t**2


@pytest.mark.parametrize("fps", [30.0, 24.0, 60.0, 7.0])
def test_cubic_hermite_exact_for_cubic_motion(fps):
    T = 8
    ts = np.arange(T + 1) * DT
    coef1 = (0.3, -2.0, 5.0, -11.0)
    coef2 = (-1.0, 0.7, -3.0, 20.0)
    x1, v1 = _cubic(ts, coef1)
    x2, v2 = _cubic(ts, coef2)
    extra = np.cos(ts)  # a component without a tangent: interpolated linearly
    # state layout: (x1, x2, extra, v1, v2)
    s = np.stack([x1, x2, extra, v1, v2], axis=-1)[None]  # (1, T+1, 5)
    t, frames = na.interpolate(s, DT, fps, method="cubic", velocity_index=((0, 3), (1, 4)))
    assert frames.shape == (1, len(t), 5)
    np.testing.assert_allclose(frames[0, :, 0], _cubic(t, coef1)[0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(frames[0, :, 1], _cubic(t, coef2)[0], rtol=0, atol=1e-10)
    _, lin = na.interpolate(s, DT, fps, method="linear")
    np.testing.assert_allclose(frames[0, :, 2:], lin[0, :, 2:], rtol=0, atol=1e-12)
    # and linear interpolation is not exact here (the check above is not vacuous)
    if fps not in (1 / DT, 2 / DT):
        assert np.max(np.abs(lin[0, :, 0] - _cubic(t, coef1)[0])) > 1e-4


def test_cubic_without_tangents_is_linear():
    s = _states(batch=(3, 2))
    _, a = na.interpolate(s, DT, 30.0, method="cubic")
    _, b = na.interpolate(s, DT, 30.0, method="linear")
    np.testing.assert_array_equal(a, b)
    assert a.shape[:2] == (3, 2)


def test_cubic_passes_through_super_steps_with_teacher_tangents():
    teacher = na.models.make("pendulum")
    rng = np.random.default_rng(0)
    s0 = teacher.sample_states(rng, 2)
    s = teacher.simulate(s0, teacher.sample_controls(rng, 2, 10) * 0, np.zeros((2, 10, 6)))
    t, frames = na.interpolate(
        s, teacher.spec.dt_super, 1 / teacher.spec.dt_super, "cubic", teacher.velocity_pairs()
    )
    np.testing.assert_allclose(frames, s, rtol=0, atol=1e-10)


@pytest.mark.parametrize(
    "T,dt,fps,n",
    [
        (40, 0.05, 30.0, 61),
        (10, 0.05, 24.0, 13),
        (3, 0.05, 30.0, 5),
        (1, 0.05, 20.0, 2),
        (7, 0.1, 10.0, 8),
        (0, 0.05, 30.0, 1),
    ],
)
def test_frame_count(T, dt, fps, n):
    s = _states(T=T)
    t, frames = na.interpolate(s, dt, fps)
    assert len(t) == n and frames.shape == (2, n, 3)
    np.testing.assert_allclose(np.diff(t), 1 / fps, rtol=1e-12)
    assert t[0] == 0 and t[-1] <= T * dt + 1e-12
    assert T * dt - t[-1] < 1 / fps
    np.testing.assert_array_equal(frame_times(T, dt, fps), t)


def test_unknown_method_and_bad_fps():
    s = _states()
    with pytest.raises(ValueError):
        na.interpolate(s, DT, 30.0, method="quintic")
    with pytest.raises(ValueError):
        na.interpolate(s, DT, 0.0)
    with pytest.raises(ValueError):
        na.interpolate(s, DT, -5.0)
