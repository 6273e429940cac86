"""The compiled handle: ``emulator.compile()`` -> ``CompiledEmulator``, held by the caller.

It holds the folded emulator (``fold``) as flat arrays and calls module-level ``jax.jit``
functions with them: passing a few pre-flattened arrays keeps the per-call dispatch at
~37 µs at batch 1 (one super step), against ~71 µs for ``eqx.filter_jit`` and ~72 µs for a
``jax.jit`` closing over the weights; closing over them also makes XLA constant-fold the
weights, which doubled the compile time and, at batch 1024, the run time (measured, JAX 0.10,
2 CPU cores). JAX's compilation cache, keyed by the emulator's structure and the shapes,
serves every handle; nothing else is cached.

Two backends run the same folded chain. The host kernel (``kernel.StepKernel``: numba code
translated from the traced folded step, compiled for this CPU on first use and cached on disk)
serves ``step`` and small batches, where XLA's per-op and per-call dispatch would dominate,
and, with its batched form (32 or 128 samples per pass, on every core), large batches too
where it measures faster. XLA (``_rollout_xla``, ``_step_xla``) is the fallback and serves
large batches where it wins. ``backend="auto"`` (the default) uses the kernel for batches up to
``kernel_max_batch`` when numba is present, ``NEUROANIMATOR_KERNEL`` is not ``xla`` and the
step translates (else it warns once and stays on XLA), and above that the kernel unless XLA
measured clearly faster on the first rollout of that batch size (``_measure``); ``"xla"`` and
``"kernel"`` force one.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
import warnings
from typing import TYPE_CHECKING

import jax
import numpy as np

from ..errors import ConfigError
from ..models.base import ModelError
from . import kernel
from .rollout import batch_rollout, fold, host_inputs, require_finite
from .uncertainty import step_envelope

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

    Args:
        backend: "auto", "kernel" (the host kernel, an error where it cannot be had) or "xla".
        kernel_max_batch: with "auto", the largest batch the kernel runs without measuring it
            against XLA first (at batch 32 and below the kernel was faster for every zoo
            model, on 2 cores).

    Attributes:
        emulator: the emulator as given; folded: ``fold(emulator)`` without its uncertainty
            model (which the step does not use: its arrays would only add to every call's
            dispatch), what runs.
    """

    def __init__(self, emulator: Emulator, backend: str = "auto", kernel_max_batch: int = 32):
        if backend not in ("auto", "kernel", "xla"):
            raise ConfigError(f"unknown backend {backend!r}; choose auto, kernel or xla")
        self.emulator = emulator
        self.folded = dataclasses.replace(fold(emulator), uncertainty=None)
        self._leaves, self._treedef = jax.tree_util.tree_flatten(self.folded)
        sp = emulator.spec
        self._low = np.asarray(sp.control_low, np.float32)
        self._high = np.asarray(sp.control_high, np.float32)
        self.backend = backend
        self.kernel_max_batch = int(kernel_max_batch)
        self._kernel: kernel.StepKernel | None = None
        self._stepper = None  # the one-step function, resolved on the first ``step``
        self._enveloper = None  # the one-step envelope score, resolved on the first ``envelope``
        self._measured: dict[int, str] = {}  # batch -> the faster backend, measured
        self._threads = os.cpu_count() or 1
        self._shapes = ((sp.nstate,), (sp.ncontrol,), (sp.nforce,))
        self._no_force = np.zeros(sp.nforce, np.float32)
        self._kernel_failed = backend == "xla" or (backend == "auto" and not kernel.enabled())
        if backend == "kernel" and not kernel.enabled():
            raise ConfigError(
                "the host kernel needs numba and NEUROANIMATOR_KERNEL not set to 'xla'"
            )

    # ---- the host-kernel backend -------------------------------------------------------------
    def host_kernel(self) -> kernel.StepKernel | None:
        """The host kernel of the folded step (translated and compiled on first use), or None
        where this handle runs on XLA only."""
        if self._kernel is None and not self._kernel_failed:
            sp = self.emulator.spec
            try:
                self._kernel = kernel.StepKernel(
                    lambda s, u, f: self.folded.step(s, u, f),
                    sp.nstate,
                    sp.ncontrol,
                    sp.nforce,
                    control_bounds=(self._low, self._high),
                )
            except kernel.Unsupported as e:
                if self.backend == "kernel":
                    raise ConfigError(f"no host kernel for this emulator: {e}") from None
                warnings.warn(f"{e}; running on XLA only", stacklevel=2)
                self._kernel_failed = True
        return self._kernel

    def backend_for(self, batch: int) -> str:
        """The backend that runs a rollout of ``batch`` samples: "kernel" or "xla". Above
        ``kernel_max_batch`` with backend "auto", the one ``_measure`` chose on the first such
        rollout of a batch of that size (the kernel then runs on every core)."""
        if self._kernel_failed:
            return "xla"
        if self.backend == "kernel" or batch <= self.kernel_max_batch:
            return "kernel" if self.host_kernel() is not None else "xla"
        return self._measured.get(batch, "xla")

    #: timed rounds per backend when "auto" measures a batch size (alternating, best kept)
    MEASURE_ROUNDS = 5
    #: super steps of each timed rollout (fewer if the rollout is shorter)
    MEASURE_STEPS = 8
    #: XLA replaces the kernel only where its best time is below this share of the kernel's
    XLA_MARGIN = 0.8

    def _measure(self, s0, u, f) -> None:
        """Time both backends on up to ``MEASURE_STEPS`` super steps of this batch (after
        compiling each), alternating them for ``MEASURE_ROUNDS`` rounds, and keep XLA for this
        batch size only where its best time is clearly (``XLA_MARGIN``) below the kernel's.
        One timing each, as before, let a moment of load pick XLA at batch 1024 at half the
        kernel's speed; the kernel is what wins there on the machines measured."""
        B = s0.shape[0]
        if self._kernel_failed or B in self._measured or self.host_kernel() is None:
            return
        a = tuple(np.ascontiguousarray(x[:, : self.MEASURE_STEPS]) for x in (u, f))
        runs = {
            "kernel": lambda: self._kernel.rollout(s0, *a, threads=self._threads),
            "xla": lambda: np.asarray(self._rollout_xla(s0, *a)),
        }
        for fn in runs.values():
            fn()  # compile and warm
        best = dict.fromkeys(runs, float("inf"))
        for _ in range(self.MEASURE_ROUNDS):
            for name, fn in runs.items():
                t0 = time.perf_counter()
                fn()
                best[name] = min(best[name], time.perf_counter() - t0)
        faster = best["xla"] < self.XLA_MARGIN * best["kernel"]
        self._measured[B] = "xla" if faster else "kernel"

    # ---- the XLA backend ---------------------------------------------------------------------
    def _rollout_xla(self, s0, u, f):
        return _rollout_flat(self._treedef, self._leaves, s0, u, f)

    def _step_xla(self, s, u, f):
        return _step_flat(self._treedef, self._leaves, s, u, f)

    # ---- public API --------------------------------------------------------------------------
    def rollout_arrays(self, s0, u, f):
        """s0 (B, S), u (B, T, U), f (B, T, F) float32 jax arrays -> (B, T+1, S) device array,
        on XLA, without checks or clipping."""
        return self._rollout_xla(s0, u, f)

    def rollout_raw(self, s0: np.ndarray, u: np.ndarray, f: np.ndarray) -> np.ndarray:
        """s0 (B, S), u (B, T, U), f (B, T, F) C-contiguous float32 numpy arrays ->
        (B, T+1, S) float32 numpy, on the backend ``backend_for(B)``, without checks or
        clipping (what the host API runs after its checks, and what a benchmark times)."""
        B = s0.shape[0]
        if self.backend == "auto" and B > self.kernel_max_batch and B not in self._measured:
            self._measure(s0, u, f)
        if self.backend_for(B) == "kernel":
            threads = 1 if B <= self.kernel_max_batch else self._threads
            return self._kernel.rollout(s0, u, f, threads=threads)
        return np.asarray(self._rollout_xla(s0, u, f))

    def rollout(self, s0, u, f=None, *, check_finite: bool = True) -> np.ndarray:
        """Host API, as ``Emulator.rollout``: numpy (B, S), (B, T, U), (B, T, F) (f optional)
        in, checked and the controls clipped as the teacher does; (B, T+1, S) float64 out; a
        rollout that turns non-finite raises ModelError naming the step unless
        ``check_finite`` is False."""
        s0, u, f = host_inputs(self.emulator.teacher, s0, u, f)
        out = self.rollout_raw(*(np.ascontiguousarray(a) for a in (s0, u, f)))
        out = out.astype(np.float64)
        return require_finite(self.emulator.spec, out) if check_finite else out

    def _checked_xla(self, fn):
        """``fn(s, u, f)`` (float32 arrays of one sample, u within bounds; XLA) as a host
        function with ``step``'s checks in numpy: ``BadShape``, None where an input is not
        finite, else its output as float64 with u clipped first."""

        def checked(s, u, f):
            s, u, f = (np.asarray(x, np.float32) for x in (s, u, f))
            if (s.shape, u.shape, f.shape) != self._shapes:
                raise kernel.BadShape(s.shape, u.shape, f.shape)
            if np.isfinite(s).all() and np.isfinite(u).all() and np.isfinite(f).all():
                return np.asarray(fn(s, np.clip(u, self._low, self._high), f), np.float64)
            return None

        return checked

    def _one_sample(self, fn, nout: int):
        """``fn(s, u, f)`` of one sample (output (nout,)) as a checked host function (see
        ``_call_one``): its own host kernel where this handle runs one, else jitted XLA."""
        if self.backend_for(1) == "kernel":
            sp = self.emulator.spec
            try:
                bounds = (self._low, self._high)
                k = kernel.StepKernel(fn, sp.nstate, sp.ncontrol, sp.nforce, bounds, nout=nout)
                return k.step
            except kernel.Unsupported as e:
                warnings.warn(f"{e}; running on XLA", stacklevel=3)
        return self._checked_xla(jax.jit(fn))

    def _call_one(self, fn, s, u, f):
        try:
            out = fn(s, u, self._no_force if f is None else f)
        except kernel.BadShape as e:
            sp = self.emulator.spec
            got = ", ".join(str(tuple(x)) for x in e.args)
            raise ModelError(
                f"{sp.name}: one step takes s ({sp.nstate},), u ({sp.ncontrol},) and f "
                f"({sp.nforce},), got {got}"
            ) from None
        if out is None:
            sp = self.emulator.spec
            raise ModelError(f"{sp.name}: state, controls or forces contain NaN or inf")
        return out

    def envelope(self, s, u, f=None) -> float:
        """The envelope score of one super step of one sample (``uncertainty.step_envelope``:
        above 1, its input is outside the data the emulator's uncertainty model was fitted on),
        inputs checked and the controls clipped as in ``step``, on the host kernel where this
        handle has one (a few microseconds a call, against tens for a jitted call). Refused
        (``ConfigError``) for an emulator without an uncertainty model."""
        if self._enveloper is None:
            emu = self.emulator
            self._enveloper = self._one_sample(lambda a, b, c: step_envelope(emu, a, b, c)[None], 1)
        return float(self._call_one(self._enveloper, s, u, f)[0])

    def step(self, s, u, f=None) -> np.ndarray:
        """One super step of one sample: s (S,), u (U,), f (F,) or None (no force) ->
        s' (S,) float64. Shapes and finiteness are checked and the controls clipped as in
        ``rollout``; on the host kernel the checks and the clipping run inside it, and
        float32 arrays go in without a copy (this is the one-call-per-super-step path, a few
        microseconds a call)."""
        if self._stepper is None:
            kern = self._kernel if self.backend_for(1) == "kernel" else None
            self._stepper = kern.step if kern is not None else self._checked_xla(self._step_xla)
        return self._call_one(self._stepper, s, u, f)
