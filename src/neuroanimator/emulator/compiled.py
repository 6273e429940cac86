"""The compiled handle: ``emulator.compile()`` -> ``CompiledEmulator``, held by the caller.

It holds the folded emulator (``fold``) as flat arrays and calls module-level ``jax.jit``
functions with them: passing a few pre-flattened arrays keeps the per-call dispatch at
~37 µs at batch 1 (one super step), against ~71 µs for ``eqx.filter_jit`` and ~72 µs for a
``jax.jit`` closing over the weights; closing over them also makes XLA constant-fold the
weights, which doubled the compile time and, at batch 1024, the run time (measured, JAX 0.10,
2 CPU cores). JAX's compilation cache, keyed by the emulator's structure and the shapes,
serves every handle; nothing else is cached.

Each public method calls a backend method (``_rollout_xla``, ``_step_xla``: the chain
compiled by XLA), so another backend (a compiled host kernel for small batches and ``step``)
can take over some calls without changing the API.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import jax
import numpy as np

from ..models.base import ModelError
from .rollout import batch_rollout, fold, host_inputs

if TYPE_CHECKING:
    from .emulator import Emulator


@functools.partial(jax.jit, static_argnums=0)
def _rollout_flat(treedef, leaves, s0, u, f):
    return batch_rollout(jax.tree_util.tree_unflatten(treedef, leaves), s0, u, f)


@functools.partial(jax.jit, static_argnums=0)
def _step_flat(treedef, leaves, s, u, f):
    return jax.tree_util.tree_unflatten(treedef, leaves).step(s, u, f)


class CompiledEmulator:
    """An emulator compiled for repeated calls: ``rollout`` (host arrays, checked),
    ``rollout_arrays`` (device arrays, unchecked) and ``step`` (one super step of one sample).

    Attributes:
        emulator: the emulator as given; folded: ``fold(emulator)``, what runs.
    """

    def __init__(self, emulator: Emulator):
        self.emulator = emulator
        self.folded = fold(emulator)
        self._leaves, self._treedef = jax.tree_util.tree_flatten(self.folded)
        sp = emulator.spec
        self._low = np.asarray(sp.control_low, np.float32)
        self._high = np.asarray(sp.control_high, np.float32)

    # ---- the XLA backend ---------------------------------------------------------------------
    def _rollout_xla(self, s0, u, f):
        return _rollout_flat(self._treedef, self._leaves, s0, u, f)

    def _step_xla(self, s, u, f):
        return _step_flat(self._treedef, self._leaves, s, u, f)

    # ---- public API --------------------------------------------------------------------------
    def rollout_arrays(self, s0, u, f):
        """s0 (B, S), u (B, T, U), f (B, T, F) float32 jax arrays -> (B, T+1, S) device array,
        without checks or clipping (what a benchmark times)."""
        return self._rollout_xla(s0, u, f)

    def rollout(self, s0, u, f=None) -> np.ndarray:
        """Host API, as ``Emulator.rollout``: numpy (B, S), (B, T, U), (B, T, F) (f optional)
        in, checked and the controls clipped as the teacher does; (B, T+1, S) float64 out."""
        s0, u, f = host_inputs(self.emulator.teacher, s0, u, f)
        return np.asarray(self.rollout_arrays(s0, u, f), dtype=np.float64)

    def step(self, s, u, f=None) -> np.ndarray:
        """One super step of one sample: s (S,), u (U,), f (F,) or None (no force) ->
        s' (S,) float64. Shapes and finiteness are checked and the controls clipped as in
        ``rollout``, with lighter code (this is the one-call-per-super-step path)."""
        sp = self.emulator.spec
        s = np.asarray(s, np.float32)
        u = np.asarray(u, np.float32)
        f = np.zeros(sp.nforce, np.float32) if f is None else np.asarray(f, np.float32)
        if s.shape != (sp.nstate,) or u.shape != (sp.ncontrol,) or f.shape != (sp.nforce,):
            raise ModelError(
                f"{sp.name}: one step takes s ({sp.nstate},), u ({sp.ncontrol},) and f "
                f"({sp.nforce},), got {s.shape}, {u.shape}, {f.shape}"
            )
        if not (np.isfinite(s).all() and np.isfinite(u).all() and np.isfinite(f).all()):
            raise ModelError(f"{sp.name}: state, controls or forces contain NaN or inf")
        u = np.clip(u, self._low, self._high)
        return np.asarray(self._step_xla(s, u, f), dtype=np.float64)
