"""Building blocks of typical-use distributions shared by the teachers."""

from __future__ import annotations

import numpy as np


def piecewise_constant(
    rng: np.random.Generator, batch: int, steps: int, dim: int, max_hold: int
) -> np.ndarray:
    """(batch, steps, dim) integer segment ids: each component changes value after a hold of
    1..max_hold super steps, drawn independently per trajectory and component."""
    hold = rng.integers(1, max_hold + 1, size=(batch, steps, dim))
    change = np.zeros((batch, steps, dim), dtype=bool)
    change[:, 0] = True
    # a new segment starts where the running count of holds exceeds the step index
    for b in range(batch):
        for d in range(dim):
            t = 0
            while t < steps:
                change[b, t, d] = True
                t += int(hold[b, t, d])
    return np.cumsum(change, axis=1) - 1


def held_values(
    rng: np.random.Generator,
    batch: int,
    steps: int,
    dim: int,
    max_hold: int,
    low: float = -1.0,
    high: float = 1.0,
    p: tuple[float, float, float] = (0.5, 0.2, 0.3),
    rest: float = 0.0,
) -> np.ndarray:
    """(batch, steps, dim) piecewise-constant control values: each held for 1..max_hold super
    steps, uniform in [low, high] (probability p[0]), saturated at low or high (p[1]) or at
    ``rest`` (p[2]) — smooth and bang-bang controllers, as control synthesis produces."""
    seg = piecewise_constant(rng, batch, steps, dim, max_hold)
    kind = rng.choice(3, size=(batch, steps, dim), p=p)
    val = np.where(
        kind == 0,
        rng.uniform(low, high, size=kind.shape),
        np.where(kind == 1, rng.choice([low, high], size=kind.shape), rest),
    )
    return np.take_along_axis(val, seg, axis=1)


def held_pushes(
    rng: np.random.Generator,
    batch: int,
    steps: int,
    groups: int,
    size: int,
    std: float,
    p_on: float,
    max_hold: int,
) -> np.ndarray:
    """(batch, steps, groups*size) pushes: each group of ``size`` components is on with
    probability ``p_on`` (normal, standard deviation ``std``) or zero, held 1..max_hold steps."""
    seg = piecewise_constant(rng, batch, steps, groups, max_hold)
    on = rng.random((batch, steps, groups)) < p_on
    val = rng.normal(scale=std, size=(batch, steps, groups, size)) * on[..., None]
    seg = np.repeat(seg[..., None], size, axis=-1)
    return np.take_along_axis(val, seg, axis=1).reshape(batch, steps, groups * size)
