"""Ablation: what the body-frame operators are worth, measured.

The same network (same size, activation, Δ operator, data, seed and training budget) is trained
twice on data whose start poses are confined to a small region (within ±R m of the origin,
heading within ±45°): once with the free-body frame operators (the model's own), once without
them (identity frame ops: the network sees world position, world orientation and world
velocities; the quaternion is still renormalized). Both are evaluated by the standard protocol
(held-out seed) on starts inside the training range and on starts outside it (150-250 m away,
heading in the other three quarters of the circle).

    python benchmarks/frame_ablation.py --model truck --seconds 150

prints JSON: per variant, the median and p90 point error at 0.25/0.5/1/2 s in and out of range.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import neuroanimator as na
from neuroanimator.models.base import _xp
from neuroanimator.models.freebody import _set, heading


def _retarget(s: np.ndarray, teacher, rng, radius: tuple[float, float], headings: str):
    """Move and turn sampled states so that their position lies at a distance within
    ``radius`` of the origin and their heading in the ``headings`` range ("in": within ±45°,
    "out": the other three quarters)."""
    L = teacher.frame_layout
    n = s.shape[0]
    r = rng.uniform(*radius, n)
    phi = rng.uniform(-np.pi, np.pi, n)
    if headings == "in":
        psi = rng.uniform(-np.pi / 4, np.pi / 4, n)
    else:
        psi = rng.uniform(np.pi / 4, 7 * np.pi / 4, n)
    out = np.array(s, copy=True)
    turn = psi - heading(s[:, L.quat : L.quat + 4])
    for i in range(n):  # turn each state (velocities and attitude with it), then place it
        out[i] = teacher.transform_states(s[i], float(turn[i]), (0.0, 0.0))
        out[i, L.pos : L.pos + 2] = (r[i] * np.cos(phi[i]), r[i] * np.sin(phi[i]))
    return out


def variant(base, *, frame: bool, radius: tuple[float, float], headings: str):
    """A teacher of ``base``'s class with start states confined as given and, if not
    ``frame``, identity frame operators."""

    class Variant(type(base)):
        fixed_frame = False

        def sample_states(self, rng, batch):
            return _retarget(super().sample_states(rng, batch), self, rng, radius, headings)

        if not frame:

            def to_local(self, s, u, f):
                return s, u, f

            def to_local_next(self, s, s_next):
                L = self.frame_layout
                xp = _xp(s_next)
                q, q1 = s[..., L.quat : L.quat + 4], s_next[..., L.quat : L.quat + 4]
                sign = xp.where(xp.sum(q * q1, axis=-1, keepdims=True) < 0, -1.0, 1.0)
                return _set(xp, s_next, L.quat, q1 * sign)

            def to_global(self, s, y):
                L = self.frame_layout
                xp = _xp(y)
                q = y[..., L.quat : L.quat + 4]
                return _set(xp, y, L.quat, q / xp.linalg.norm(q, axis=-1, keepdims=True))

            def features(self, x):
                # the same encoding, of the world state, plus the horizontal position
                L = self.frame_layout
                xp = _xp(x)
                return xp.concatenate([x[..., L.pos : L.pos + 2], super().features(x)], -1)

    Variant.__name__ = f"{type(base).__name__}{'Frame' if frame else 'NoFrame'}"
    return Variant()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="truck", choices=("truck", "lander"))
    ap.add_argument("--trajectories", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=None, help="super steps per trajectory")
    ap.add_argument("--seconds", type=float, default=150.0, help="training budget per variant")
    ap.add_argument("--hidden", default="128,128")
    ap.add_argument("--eval-trajectories", type=int, default=256)
    args = ap.parse_args(argv)
    base = na.models.make(args.model)
    steps = args.steps or max(8, round(6.0 / base.spec.dt_super))
    hidden = tuple(int(h) for h in args.hidden.split(","))
    cfg = na.TrainConfig(
        hidden=hidden,
        activation="tanh",
        delta="kinematic",
        batch_size=512,
        steps_per_epoch=500,
        max_seconds=args.seconds,
        patience=16,
        decay_patience=8,
    )
    results = {"model": args.model, "train_range": "within 10 m, heading within ±45°"}
    with tempfile.TemporaryDirectory() as tmp:
        data_path = Path(tmp) / "confined.h5"
        confined = variant(base, frame=True, radius=(0.0, 10.0), headings="in")
        t0 = time.perf_counter()
        na.data.generate(confined, data_path, trajectories=args.trajectories, steps=steps, seed=1)
        results["data_seconds"] = time.perf_counter() - t0
        for frame in (True, False):
            name = "with_frame_ops" if frame else "without_frame_ops"
            teacher = variant(base, frame=frame, radius=(0.0, 10.0), headings="in")
            data = na.data.load_dataset(data_path, teacher)
            res = na.train(teacher, data, cfg)
            emu = res.emulator.with_metadata(data_seed=1)
            entry = {"train_seconds": res.seconds, "epochs": res.epochs, "val": res.best_val}
            for where, radius, headings in (
                ("in_range", (0.0, 10.0), "in"),
                ("out_of_range", (150.0, 250.0), "out"),
            ):
                judge = variant(base, frame=True, radius=radius, headings=headings)
                ev = na.evaluate(emu, judge, n_trajectories=args.eval_trajectories)
                entry[where] = {"horizons_s": ev["horizons_s"], "median": ev["median"],
                                "p90": ev["p90"]}  # fmt: skip
            results[name] = entry
            print(f"{name}: {json.dumps(entry)}", file=sys.stderr)
    print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
