"""Is the pendulum teacher converged, and is it the cheapest converged configuration?

Rolls 256 typical-use trajectories for 2 s with MuJoCo RK4 at several steps dividing the 50 ms
super step, and compares link tips with RK4 at 2.5 ms; prints JSON (errors as fractions of the
pendulum's length, cost in µs per super step at batch 1).

    .venv/bin/python benchmarks/pendulum_teacher_convergence.py
"""

from __future__ import annotations

import json
import time

import numpy as np

import neuroanimator as na
from neuroanimator.evaluate import point_error


def main() -> None:
    t = na.models.make("pendulum")
    rng = np.random.default_rng(12345)
    B, T = 256, 40
    s0, u, f = t.sample_states(rng, B), t.sample_controls(rng, B, T), t.sample_forces(rng, B, T)
    ref = t.variant(0.0025, "RK4").simulate(s0, u, f)
    rows = []
    for dt in (0.05 / 6, 0.01, 0.0125, 0.05 / 3, 0.025):
        v = t.variant(dt, "RK4")
        e = point_error(t, v.simulate(s0, u, f), ref)
        v.simulate(s0[:1], u[:1], f[:1])
        ts = []
        for _ in range(30):
            t0 = time.perf_counter()
            v.simulate(s0[:1], u[:1], f[:1])
            ts.append(time.perf_counter() - t0)
        rows.append(
            {
                "integrator": "RK4",
                "dt_ms": dt * 1e3,
                "median_2s": float(np.median(e[:, T])),
                "p90_2s": float(np.quantile(e[:, T], 0.9)),
                "median_1s": float(np.median(e[:, T // 2])),
                "us_per_super_step_batch1": float(np.median(ts)) / T * 1e6,
                "converged": bool(np.median(e[:, T]) < 0.01 and np.quantile(e[:, T], 0.9) < 0.01),
            }
        )
    default = t.spec.dt * 1e3
    print(json.dumps({"reference": "RK4 2.5 ms", "default_dt_ms": default, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
