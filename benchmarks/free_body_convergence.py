"""Is the truck's / lander's simulator step converged? Rollouts at candidate steps against a
reference at a quarter of the finest one, on typical-use inputs.

    python benchmarks/free_body_convergence.py --model truck --dt 0.005 0.0025
    python benchmarks/free_body_convergence.py --model lander --dt 0.005 0.0025

prints JSON: per step, the median and 90th-percentile point error (fraction of the length) at
1 s and 2 s, the teacher's cost per simulated second at batch 1, and the teacher's own
sensitivity (the same rollouts from starts moved by 1e-6 m).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import neuroanimator as na
from neuroanimator.evaluate import point_error


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="truck", choices=("truck", "lander"))
    ap.add_argument("--dt", type=float, nargs="+", default=[0.005, 0.0025])
    ap.add_argument("--trajectories", type=int, default=256)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    t = na.models.make(args.model)
    T = round(2.0 / t.spec.dt_super)
    rng = np.random.default_rng(args.seed)
    s0, u, f = t.sample_typical(rng, args.trajectories, T)
    ref_dt = min(args.dt) / 4
    ref = t.variant(ref_dt, t.spec.integrator).simulate(s0, u, f)

    def summary(a):
        e = point_error(t, a, ref)
        return {
            f"{h}s": {"median": float(np.median(e[:, k])), "p90": float(np.quantile(e[:, k], 0.9))}
            for h, k in ((1, T // 2), (2, T))
        }

    out = {"model": args.model, "integrator": t.spec.integrator, "reference_dt": ref_dt}
    out["steps"] = {}
    for dt in args.dt:
        v = t.variant(dt, t.spec.integrator)
        v.simulate(s0[:1], u[:1], f[:1])
        t0 = time.perf_counter()
        for _ in range(3):
            v.simulate(s0[:1], u[:1], f[:1])
        cost = (time.perf_counter() - t0) / 3 / (T * t.spec.dt_super)
        out["steps"][str(dt)] = {**summary(v.simulate(s0, u, f)), "s_per_sim_s_batch1": cost}
    pert = t.simulate(t.perturb(s0, 1e-6), u, f)
    e = point_error(t, pert, t.simulate(s0, u, f))
    out["teacher_sensitivity_2s"] = {
        "median": float(np.median(e[:, T])),
        "p90": float(np.quantile(e[:, T], 0.9)),
    }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
