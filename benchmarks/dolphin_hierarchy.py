"""Monolithic MLP against hierarchical emulator of the dolphin: accuracy, weights, training time.

Takes trained emulator directories (made by ``neuroanimator train dolphin ...``, with and
without ``--network hierarchy``; the commands are in the Makefile's ``zoo-dolphin`` target and
in each directory's emulator.json) and prints JSON: per emulator the network kind, number of
weights, training seconds and epochs (from its metadata), the held-out node error (fraction of
body length, median and 90th percentile at 0.25/0.5/1/2 s, ``evaluate``'s protocol) and the
emulator's cost per super step at batch 1 (40-step jitted rollout, median of repeats).

    .venv/bin/python benchmarks/dolphin_hierarchy.py runs/dolphin-mlp runs/dolphin-hier
"""

from __future__ import annotations

import argparse
import json
import time

import jax.numpy as jnp
import numpy as np

import neuroanimator as na
from neuroanimator.evaluate import HELD_OUT_SEED, held_out


def emulator_us_per_super_step(emu, steps: int = 40, repeats: int = 7) -> float:
    fn = emu.compile().rollout_arrays
    s0, u, f = (jnp.asarray(a, jnp.float32) for a in held_out(emu.teacher, 1, steps, HELD_OUT_SEED))
    fn(s0, u, f).block_until_ready()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(20):
            fn(s0, u, f).block_until_ready()
        ts.append((time.perf_counter() - t0) / 20)
    return float(np.median(ts)) / steps * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("emulators", nargs="+", help="emulator directories")
    ap.add_argument("--trajectories", type=int, default=256)
    args = ap.parse_args()
    rows = []
    for path in args.emulators:
        emu = na.load(path)
        meta = emu.metadata
        ev = na.evaluate(emu, n_trajectories=args.trajectories)
        rows.append(
            {
                "path": path,
                "network": type(emu.net).__name__,
                "n_params": emu.net.n_params,
                "train_seconds": meta.get("train_seconds"),
                "epochs": meta.get("epochs"),
                "best_val_loss": meta.get("best_val_loss"),
                "command": meta.get("command"),
                "horizons_s": ev["horizons_s"],
                "median_error": ev["median"],
                "p90_error": ev["p90"],
                "teacher_sensitivity_median": ev["teacher_sensitivity_median"],
                "emulator_us_per_super_step_batch1": emulator_us_per_super_step(emu),
            }
        )
    print(json.dumps({"model": "dolphin", "seed": HELD_OUT_SEED, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
