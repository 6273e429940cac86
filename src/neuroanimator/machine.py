"""The machine's floor, for measuring speed against it (DESIGN §4): the CPU and its ISA, its
measured fp32 matmul peak, and the arithmetic of a traced function."""

from __future__ import annotations

import functools
import os
import platform
import time

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np

#: ISA features that decide which vector code runs (reported, not required)
_ISA = ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "neon", "asimd")


@functools.cache
def cpu_model_and_flags() -> tuple[str, frozenset[str]]:
    """The CPU's model name and every feature flag it reports (from /proc/cpuinfo on Linux;
    elsewhere the platform's processor name and no flags)."""
    model, flags = platform.processor() or platform.machine(), frozenset()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, val = line.partition(":")
                key = key.strip()
                if key in ("model name", "Model") and model in ("", platform.machine()):
                    model = val.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = frozenset(val.split())
    except OSError:
        pass
    return model, flags


@functools.cache
def cpu() -> dict:
    """CPU model, logical cores and the ISA features present (from /proc/cpuinfo on Linux)."""
    model, flags = cpu_model_and_flags()
    return {
        "model": model,
        "cores": os.cpu_count(),
        "isa": [f for f in _ISA if f in flags],
        "jax": jax.__version__,
        "numpy": np.__version__,
    }


def peak_gflops(n: int = 2048, repeats: int = 5) -> float:
    """Measured fp32 matmul throughput (GFLOP/s) of an n×n×n product in XLA, best of
    ``repeats``: what this machine's arithmetic gives when nothing else costs."""
    a = jnp.ones((n, n), jnp.float32)
    mm = jax.jit(lambda x, y: x @ y)
    mm(a, a).block_until_ready()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        mm(a, a).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n**3 / best / 1e9


def flops(fn, *args) -> int:
    """Multiply-adds ×2 of every ``dot_general`` in ``fn(*args)``'s jaxpr (nested calls
    included): the network's arithmetic per call, ignoring elementwise work."""

    def count(jaxpr) -> int:
        total = 0
        for eqn in jaxpr.eqns:
            if eqn.primitive.name == "dot_general":
                (lc, _), (lb, _) = eqn.params["dimension_numbers"]
                out = int(np.prod(eqn.outvars[0].aval.shape, dtype=np.int64))
                k = int(np.prod([eqn.invars[0].aval.shape[d] for d in lc], dtype=np.int64))
                total += 2 * out * k
            for p in eqn.params.values():
                if isinstance(p, jax.extend.core.ClosedJaxpr):
                    total += count(p.jaxpr)
                elif isinstance(p, jax.extend.core.Jaxpr):
                    total += count(p)
        return total

    return count(jax.make_jaxpr(fn)(*args).jaxpr)
