"""A/B of two versions of the host kernel's translator on one model's folded step, in one
process: both one-sample kernels are built from the same step and timed in alternating rounds
(the best round of each), which separates a code change from this VM's run-to-run noise.

    git show REV:src/neuroanimator/emulator/kernel.py > /tmp/kernel_old.py
    python benchmarks/kernel_ab.py pendulum /tmp/kernel_old.py src/neuroanimator/emulator/kernel.py

Prints JSON: µs per super step at batch 1 for A and B, the rounds and steps. ``--batch B``
(B >= the kernel's LANE_MIN) times the batched kernel instead, on one thread (``--threads N``:
the batch split over N, as ``emu.compile()`` runs it on every core), from typical-use starts and
controls: µs per sample-step (``--steps`` then counts super steps of the batch).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time

import numpy as np

import neuroanimator as na
from neuroanimator.emulator import fold, kernel
from neuroanimator.evaluate import held_out


def _kernel(path: str, tag: str, emu):
    # named inside the package, so that the file's relative imports resolve
    spec = importlib.util.spec_from_file_location(f"neuroanimator.emulator._kernel_ab_{tag}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    folded, sp = fold(emu), emu.spec
    return mod.StepKernel(lambda s, u, f: folded.step(s, u, f), sp.nstate, sp.ncontrol, sp.nforce)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("a", help="kernel.py of version A")
    ap.add_argument("b", help="kernel.py of version B")
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1, help="the batch split over this many")
    args = ap.parse_args()
    emu = na.load(args.model)
    sp = emu.spec
    kernels = {"A": _kernel(args.a, "a", emu), "B": _kernel(args.b, "b", emu)}
    B, T = args.batch, args.steps
    if B == 1:
        s0 = np.zeros((1, sp.nstate), np.float32)
        u = np.zeros((1, T, sp.ncontrol), np.float32)
        f = np.zeros((1, T, sp.nforce), np.float32)
    else:
        typical = held_out(emu.teacher, B, T, seed=0)
        s0, u, f = (np.asarray(a, np.float32) for a in typical)
    # BLAS on one thread inside each of ours (the kernels' np.dot is scipy's BLAS, which
    # would otherwise start threads of its own)
    blas = kernel._blas_controller().limit(limits=1, user_api="blas")
    best = dict.fromkeys(kernels, np.inf)
    for k in kernels.values():
        k.rollout(s0, u, f, threads=args.threads)  # compile
    for _ in range(args.rounds):
        for tag, k in kernels.items():
            t0 = time.perf_counter()
            k.rollout(s0, u, f, threads=args.threads)
            best[tag] = min(best[tag], time.perf_counter() - t0)
    blas.unregister()
    us = {tag: b / (B * T) * 1e6 for tag, b in best.items()}
    out = {"model": args.model, "us_per_step_a": us["A"], "us_per_step_b": us["B"]}
    extra = {"batch": B, "threads": args.threads, "rounds": args.rounds, "steps": T}
    print(json.dumps(out | extra, indent=1))


if __name__ == "__main__":
    main()
