"""Teacher and emulator cost against the number of nodes: the same dolphin body refined 1x, 2x,
4x (23, 43, 83 nodes).

Teacher: the jitted backward-Euler scan (dense Cholesky, float64) through ``simulate``.
Emulator: an *untrained* one-hidden-layer MLP of the size a trained one would have (inputs:
the local state, controls and push, 6N + 9; outputs 6N; hidden width 128·N/23, i.e. growing
with N as the state does), rolled out by the jitted ``rollout`` path the shipped emulators use;
its cost does not depend on the weights' values (its output layer is zeroed, so that the
states stay finite and normal), so an untrained network times it honestly.
Both give seconds of wall time per simulated second of one trajectory at batch 1 and per
sample at a larger batch (medians of alternating repeats, one process), and the fitted
exponent p of cost ~ N^p (the paper: O(N³) for the implicit teacher, O(N²) for the emulator).

    .venv/bin/python benchmarks/dolphin_scaling.py [--refine 1 2 4] [--teacher-batch 16]
"""

from __future__ import annotations

import os

# jaxlib's CPU LAPACK is OpenBLAS: its threads, on a busy machine, made single factorizations of
# 128-160 unknowns take 0.3-0.8 s (measured); one thread per factorization is the fast path
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from neuroanimator.emulator import Emulator, Normalizer  # noqa: E402
from neuroanimator.emulator.networks import MLP  # noqa: E402
from neuroanimator.models.dolphin import Dolphin  # noqa: E402


def _median_time(fn, repeats: int) -> float:
    fn()  # compile / warm
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def untrained_emulator(t: Dolphin, hidden: int) -> Emulator:
    """A sigmoid MLP emulator of ``t`` with identity normalizers and random weights."""
    N = t.body.nnode
    n_in, n_out = 6 * N + t.spec.ncontrol + t.spec.nforce, 6 * N
    net = MLP(n_in, n_out, (hidden,), "sigmoid", True, key=jax.random.key(0))
    # a zero output layer keeps the rolled-out states tame (random ones run off to huge or
    # subnormal numbers, which time differently); the products cost the same for any values
    net = eqx.tree_at(lambda m: m.weights[-1], net, jnp.zeros_like(net.weights[-1]))
    ident = lambda n: Normalizer(jnp.zeros(n), jnp.ones(n))  # noqa: E731
    return Emulator(net, ident(n_in), ident(n_out), t, "suf", delta="kinematic")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--refine", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--teacher-batch", type=int, default=16)
    ap.add_argument("--emulator-batch", type=int, default=1024)
    ap.add_argument("--teacher-steps", type=int, default=1, help="super steps per teacher run")
    ap.add_argument("--emulator-steps", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    rows = []
    for r in args.refine:
        t = Dolphin(refine=r)
        N = t.body.nnode
        hidden = int(round(128 * N / 23))
        emu = untrained_emulator(t, hidden)
        fn = emu.compile().rollout_arrays
        rng = np.random.default_rng(0)
        dts = t.spec.dt_super
        row = {
            "refine": r,
            "nodes": N,
            "springs": t.body.nspring,
            "dofs": 3 * N,
            "emulator_hidden": hidden,
            "emulator_params": emu.net.n_params,
        }
        for B, key in ((1, "batch1"), (args.teacher_batch, f"batch{args.teacher_batch}")):
            T = args.teacher_steps
            s0, u, f = (
                t.sample_states(rng, B),
                t.sample_controls(rng, B, T),
                t.sample_forces(rng, B, T),
            )
            sec = _median_time(lambda: t.simulate(s0, u, f), args.repeats)  # noqa: B023
            row[f"teacher_s_per_sim_s_per_sample_{key}"] = sec / (T * dts) / B
        for B in (1, args.emulator_batch):
            T = args.emulator_steps
            s0, u, f = (
                jnp.asarray(a, jnp.float32)
                for a in (
                    t.sample_states(rng, B),
                    t.sample_controls(rng, B, T),
                    t.sample_forces(rng, B, T),
                )
            )
            sec = _median_time(
                lambda: fn(s0, u, f).block_until_ready(),  # noqa: B023
                max(args.repeats, 5),
            )
            row[f"emulator_s_per_sim_s_per_sample_batch{B}"] = sec / (T * dts) / B
        row["speedup_batch1"] = (
            row["teacher_s_per_sim_s_per_sample_batch1"]
            / row["emulator_s_per_sim_s_per_sample_batch1"]
        )
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {
        "dt_ms": Dolphin().spec.dt * 1e3,
        "teacher_solver": "dense Cholesky (float64), system assembled by a constant gather",
        "emulator": "untrained 1-hidden-layer sigmoid MLP, hidden = 128·N/23 (timing only)",
        "rows": rows,
    }
    if len(rows) > 1:
        n = np.log([r["nodes"] for r in rows])
        for k in rows[0]:
            if k.endswith(tuple(f"batch{b}" for b in (1, args.teacher_batch, args.emulator_batch))):
                if "s_per_sim_s" in k:
                    c = np.log([r[k] for r in rows])
                    out[f"exponent_{k}"] = float(np.polyfit(n, c, 1)[0])
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
