"""Teacher cost against the number of nodes: the same dolphin body refined ~1x, 2x, 4x.

Times the jitted backward-Euler scan (dense Cholesky) per simulated second at batch 1 and per
sample at a larger batch, median of repeats, at the default step; prints JSON with the fitted
exponent of cost ~ N^p (the paper's O(N³) claim for the implicit teacher).

    .venv/bin/python benchmarks/dolphin_scaling.py [--batch 256] [--refine 1 2 4]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from neuroanimator.models.dolphin import Dolphin


def _time(t: Dolphin, s0, u, repeats: int) -> float:
    t.simulate(s0, u)  # compile
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        t.simulate(s0, u)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--refine", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--steps", type=int, default=4, help="super steps per timed rollout")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    rows = []
    for r in args.refine:
        t = Dolphin(refine=r)
        rng = np.random.default_rng(0)
        sim_s = args.steps * t.spec.dt_super
        row = {
            "refine": r,
            "nodes": t.body.nnode,
            "springs": t.body.nspring,
            "dofs": 3 * t.body.nnode,
        }
        for B in (1, args.batch):
            s0 = t.sample_states(rng, B)
            u = t.sample_controls(rng, B, args.steps)
            sec = _time(t, s0, u, args.repeats)
            row[f"s_per_sim_s_batch{B}"] = sec / sim_s
            row[f"s_per_sim_s_per_sample_batch{B}"] = sec / sim_s / B
            row[f"us_per_step_per_sample_batch{B}"] = sec / (args.steps * t.spec.n) / B * 1e6
        rows.append(row)
    out = {"dt_ms": Dolphin().spec.dt * 1e3, "solver": "dense Cholesky (float64)", "rows": rows}
    if len(rows) > 1:
        n = np.log([r["nodes"] for r in rows])
        for B in (1, args.batch):
            c = np.log([r[f"s_per_sim_s_per_sample_batch{B}"] for r in rows])
            out[f"exponent_batch{B}"] = float(np.polyfit(n, c, 1)[0])
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
