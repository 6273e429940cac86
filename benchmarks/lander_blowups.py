"""Where the lander's long rollouts blow up: the held-out 10 s rollouts of ``evaluate --long``
(seed 2718282), the ones that blew up (non-finite or more than ten lengths from the teacher),
when and where each first drifted a length away, whether it left the training envelope, and
whether the teacher itself diverges as far from slightly moved starts.

    .venv/bin/python benchmarks/lander_blowups.py [--trajectories 256] [--seconds 10]

Prints JSON.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import neuroanimator as na
from neuroanimator.control.tasks.lander import VX, VZ, Z
from neuroanimator.evaluate import HELD_OUT_SEED, blown_up, held_out, point_error


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trajectories", type=int, default=256)
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()

    emu = na.load("lander")
    t = emu.teacher
    H = round(args.seconds / t.spec.dt_super)
    seed = HELD_OUT_SEED + 1  # evaluate's long rollouts
    s0, u, f = held_out(t, args.trajectories, H, seed)
    ref = t.simulate(s0, u, f)
    run = emu.rollout(s0, u, f, uncertainty=True, check_finite=False)
    out, env = np.asarray(run.states), np.asarray(run.envelope)
    err = point_error(t, out, ref)
    err = np.where(np.isfinite(err), err, np.inf)
    blown = blown_up(err)
    drift = []
    for i in np.flatnonzero(blown):
        k = int(np.argmax(err[i] > 1.0))  # the first super step a length off
        drift.append(
            {
                "rollout": int(i),
                "one_length_off_s": k * t.spec.dt_super,
                "teacher_height_m": float(ref[i, k, Z]),
                "teacher_speed_mps": float(np.linalg.norm(ref[i, k, VX : VZ + 1])),
                "envelope_max": float(np.max(env[i])),
            }
        )
    teacher = {}
    for eps in (1e-4, 1e-3, 1e-2):
        pe = point_error(t, t.simulate(t.perturb(s0, eps), u, f), ref)
        teacher[f"{eps:g}"] = {
            "blown_up": int(np.sum(blown_up(pe))),
            "median_error_at_end": float(np.median(pe[:, -1])),
        }
    print(
        json.dumps(
            {
                "trajectories": args.trajectories,
                "seconds": H * t.spec.dt_super,
                "seed": seed,
                "emulator": {
                    "blown_up": int(blown.sum()),
                    "median_error_at_end": float(np.median(err[:, -1])),
                    "left_envelope": int(np.sum(np.max(env, axis=1) > 1.0)),
                },
                "blown_up_rollouts": drift,
                "teacher_perturbed": teacher,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
