"""From super steps to animation frames: linear (the paper) or cubic Hermite interpolation.

Cubic Hermite uses the emulated velocities as the tangents of the positions, which is what
makes the curve smooth at the super-step boundaries; velocities themselves are interpolated
linearly. Both work on (..., T+1, S) arrays on the host.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError


def frame_times(n_super: int, dt_super: float, fps: float) -> np.ndarray:
    """Frame times 0, 1/fps, ... up to the end of ``n_super`` super steps."""
    if fps <= 0:
        raise ConfigError("fps must be positive")
    n = int(np.floor(n_super * dt_super * fps + 1e-9)) + 1
    return np.arange(n) / fps


def interpolate(
    states: np.ndarray,
    dt_super: float,
    fps: float,
    method: str = "linear",
    velocity_index: tuple[tuple[int, int], ...] = (),
    quaternion_index: tuple[int, ...] = (),
) -> tuple[np.ndarray, np.ndarray]:
    """Resample states (..., T+1, S) taken every ``dt_super`` seconds at ``fps`` frames/s.

    Args:
        method: "linear" or "cubic" (Hermite).
        velocity_index: (position index, velocity index) pairs used as tangents by "cubic".
        quaternion_index: start indices of unit quaternions (4 components), interpolated
            linearly and renormalized (nlerp) by either method.
    Returns:
        (times (F,), frames (..., F, S)).
    """
    if method not in ("linear", "cubic"):
        raise ConfigError(f"unknown interpolation {method!r}; choose linear or cubic")
    states = np.asarray(states, dtype=np.float64)
    T = states.shape[-2] - 1
    t = frame_times(T, dt_super, fps)
    x = t / dt_super
    k = np.minimum(np.floor(x).astype(int), max(T - 1, 0))
    a = (x - k)[:, None]
    s0 = states[..., k, :]
    s1 = states[..., np.minimum(k + 1, T), :]
    out = (1 - a) * s0 + a * s1
    for iq in quaternion_index:
        q = out[..., iq : iq + 4]
        out[..., iq : iq + 4] = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
    if method == "linear":
        return t, out
    if method != "cubic":
        raise ConfigError(f"unknown interpolation {method!r}; choose linear or cubic")
    h00 = 2 * a**3 - 3 * a**2 + 1
    h10 = a**3 - 2 * a**2 + a
    h01 = -2 * a**3 + 3 * a**2
    h11 = a**3 - a**2
    for ip, iv in velocity_index:
        p0, p1 = s0[..., ip], s1[..., ip]
        v0, v1 = s0[..., iv] * dt_super, s1[..., iv] * dt_super
        out[..., ip] = h00[:, 0] * p0 + h10[:, 0] * v0 + h01[:, 0] * p1 + h11[:, 0] * v1
    return t, out
