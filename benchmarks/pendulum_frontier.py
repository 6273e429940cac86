"""Speed/accuracy frontier of emulator sizes on the pendulum; prints JSON.

Trains each network size on the same dataset with the project's own training (the same time
budget each, one-step loss),
then runs the accuracy protocol (held-out seed) and the speed protocol on each, so the cost of
every extra weight is visible. The paper's one-hidden-layer sigmoid network is among them.

    .venv/bin/python benchmarks/pendulum_frontier.py --data runs/pendulum.h5 --seconds 240

The dataset is made with ``neuroanimator generate pendulum`` if it does not exist.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import neuroanimator as na
from neuroanimator.data import generate, load_dataset

SIZES = [
    {"hidden": (64,), "activation": "sigmoid", "delta": "plain", "label": "paper: 1×64 sigmoid"},
    {"hidden": (256,), "activation": "sigmoid", "delta": "plain", "label": "1×256 sigmoid"},
    {
        "hidden": (64, 64),
        "activation": "tanh",
        "delta": "kinematic",
        "label": "2×64 tanh, kinematic Δ",
    },
    {
        "hidden": (128, 128),
        "activation": "tanh",
        "delta": "kinematic",
        "label": "2×128 tanh, kinematic Δ",
    },
    {
        "hidden": (128, 128),
        "activation": "softsign",
        "delta": "kinematic",
        "label": "2×128 softsign, kinematic Δ",
    },
    {
        "hidden": (128, 128),
        "activation": "relu",
        "delta": "kinematic",
        "label": "2×128 ReLU, kinematic Δ",
    },
    {
        "hidden": (64, 64),
        "activation": "softsign",
        "delta": "kinematic",
        "label": "2×64 softsign, kinematic Δ",
    },
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=Path("runs/pendulum.h5"))
    ap.add_argument("--seconds", type=float, default=240.0, help="training budget per size")
    ap.add_argument("--trajectories", type=int, default=32768)
    ap.add_argument("--out", type=Path, default=Path("runs/frontier"))
    ap.add_argument("--only", type=int, nargs="*", help="indices of SIZES to run")
    args = ap.parse_args()
    teacher = na.models.make("pendulum")
    if not args.data.exists():
        generate(teacher, args.data, trajectories=args.trajectories, steps=40, seed=1, chunk=1024)
    data = load_dataset(args.data, teacher)
    rows = []
    for i, size in enumerate(SIZES):
        if args.only and i not in args.only:
            continue
        cfg = na.TrainConfig(
            hidden=size["hidden"],
            activation=size["activation"],
            delta=size["delta"],
            batch_size=512,
            steps_per_epoch=500,
            max_seconds=args.seconds,
            decay_patience=8,
            patience=16,
        )
        res = na.train(teacher, data, cfg)
        emu = res.emulator.with_metadata(data_seed=data.settings["seed"])
        na.save(emu, args.out / f"size{i}")
        acc = na.evaluate(emu)
        spd = na.bench(emu, repeats=5)
        row = {
            "label": size["label"],
            "hidden": list(size["hidden"]),
            "activation": size["activation"],
            "delta": size["delta"],
            "n_params": emu.net.n_params,
            "train_seconds": res.seconds,
            "epochs": res.epochs,
            "stopped_because": res.stopped_because,
            "horizons_s": acc["horizons_s"],
            "median": acc["median"],
            "p90": acc["p90"],
            "speedup_batch1": spd["speedup_batch1"],
            "speedup_batch1024": spd["speedup_batch1024"],
            "emulator_us_per_super_step_batch1": spd["by_batch"]["1"]["emulator_us_per_super_step"],
            "emulator_us_per_super_step_batch1024": spd["by_batch"]["1024"][
                "emulator_us_per_super_step"
            ],
            "call_latency_us": spd["call_latency_us"],
            "teacher_config": spd["teacher_config"],
        }
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    print(json.dumps({"model": "pendulum", "frontier": rows}, indent=1))


if __name__ == "__main__":
    main()
