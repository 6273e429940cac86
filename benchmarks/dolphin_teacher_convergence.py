"""Is the dolphin teacher converged, and is it the cheapest converged configuration?

Rolls typical-use trajectories for 2 s with backward Euler at several steps dividing the
0.125 s super step and compares node positions with the same integrator at a quarter of each
step; prints JSON (errors as fractions of the body length, the teacher's own
sensitivity beside them, cost in µs per step at batch 1).

    .venv/bin/python benchmarks/dolphin_teacher_convergence.py [--batch 128]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import neuroanimator as na
from neuroanimator.evaluate import point_error
from neuroanimator.models.dolphin import Dolphin


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--n", type=int, nargs="+", default=[20, 25, 40, 50])
    args = ap.parse_args()
    t = na.models.make("dolphin")
    sup = t.spec.dt_super
    T = round(2.0 / sup)
    rng = np.random.default_rng(args.seed)
    B = args.batch
    s0, u, f = t.sample_states(rng, B), t.sample_controls(rng, B, T), t.sample_forces(rng, B, T)
    pert = point_error(t, t.simulate(t.perturb(s0, 1e-6), u, f), t.simulate(s0, u, f))
    rows = []
    for n in args.n:
        v = Dolphin(dt=sup / n, n=n)
        ref = Dolphin(dt=sup / (4 * n), n=4 * n).simulate(s0, u, f)
        e = point_error(t, v.simulate(s0, u, f), ref)
        v.simulate(s0[:1], u[:1], f[:1])
        ts = []
        for _ in range(5):
            t0 = time.perf_counter()
            v.simulate(s0[:1], u[:1], f[:1])
            ts.append(time.perf_counter() - t0)
        rows.append(
            {
                "dt_ms": sup / n * 1e3,
                "n": n,
                "median_2s": float(np.median(e[:, T])),
                "p90_2s": float(np.quantile(e[:, T], 0.9)),
                "median_1s": float(np.median(e[:, T // 2])),
                "p90_1s": float(np.quantile(e[:, T // 2], 0.9)),
                "us_per_step_batch1": float(np.median(ts)) / (T * n) * 1e6,
                "converged": bool(np.median(e[:, T]) < 0.01 and np.quantile(e[:, T], 0.9) < 0.01),
            }
        )
    out = {
        "reference": "backward Euler at a quarter of each row's step",
        "default_dt_ms": t.spec.dt * 1e3,
        "super_step_s": sup,
        "batch": B,
        "sensitivity_1e-6_median_2s": float(np.median(pert[:, T])),
        "rows": rows,
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
