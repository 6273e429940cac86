"""The operators around the network: input structures and the normalizers T_x^σ, T_y^σ.

The frame operators T_x⁰ / T_y⁰ belong to the teacher (``to_local``/``to_global``), since only
the model knows its own frame; the Δ-state operator T_y^Δ is the addition in ``Emulator.step``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

#: Which groups feed the network for each of the paper's input structures.
STRUCTURES: dict[str, tuple[str, ...]] = {
    "suf": ("s", "u", "f"),
    "sf": ("s", "f"),
    "su": ("s", "u"),
    "s": ("s",),
}


def check_structure(structure: str) -> tuple[str, ...]:
    if structure not in STRUCTURES:
        raise ValueError(
            f"unknown input structure {structure!r}; choose from {', '.join(STRUCTURES)}"
        )
    return STRUCTURES[structure]


class Normalizer(eqx.Module):
    """Zero mean, unit variance per component: z = (x - mean) / std, fitted on data."""

    mean: jnp.ndarray
    std: jnp.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, floor: float = 1e-6) -> Normalizer:
        """Fit on samples ``x`` (N, D). Components that never vary get std 1 (left as is)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, x.shape[-1])
        mean = x.mean(axis=0)
        std = x.std(axis=0)
        std = np.where(std < floor, 1.0, std)
        return cls(jnp.asarray(mean, jnp.float32), jnp.asarray(std, jnp.float32))

    def __call__(self, x):
        return (x - self.mean) / self.std

    def inverse(self, z):
        return z * self.std + self.mean

    def to_json(self) -> dict:
        return {"mean": np.asarray(self.mean).tolist(), "std": np.asarray(self.std).tolist()}

    @classmethod
    def from_json(cls, d: dict) -> Normalizer:
        return cls(jnp.asarray(d["mean"], jnp.float32), jnp.asarray(d["std"], jnp.float32))
