"""The accuracy protocol (DESIGN §6): emulator against teacher on held-out rollouts.

Initial states, controls and forces are drawn from the teacher's typical-use distribution with a
seed never used in training; both roll out H super steps; the error at a horizon is the mean
distance between corresponding ``points`` divided by the model's characteristic length. Beside
it stands the teacher's own sensitivity: the same teacher rollout from an initial state moved by
``perturbation`` (``teacher.perturb``: ±eps in the positions and velocities, orientations
turned by eps) — what no emulator can be expected to beat.
"""

from __future__ import annotations

import numpy as np

from .emulator.emulator import Emulator
from .errors import NeuroAnimatorError
from .models.base import AbstractTeacher

HELD_OUT_SEED = 2_718_281
HORIZONS_S = (0.25, 0.5, 1.0, 2.0)


def point_error(teacher: AbstractTeacher, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean point distance between states a and b (..., S), as a fraction of the length."""
    pa, pb = np.asarray(teacher.points(a)), np.asarray(teacher.points(b))
    return np.linalg.norm(pa - pb, axis=-1).mean(axis=-1) / teacher.spec.length


def check_held_out_seed(emulator: Emulator, seed: int) -> None:
    """Refuse a "held-out" seed that generated the emulator's training data."""
    train_seed = emulator.metadata.get("data_seed")
    if train_seed is not None and int(train_seed) == int(seed):
        raise NeuroAnimatorError(f"seed {seed} generated the training data: pick another")


def held_out(teacher: AbstractTeacher, n: int, steps: int, seed: int):
    rng = np.random.default_rng(seed)
    return (
        teacher.sample_states(rng, n),
        teacher.sample_controls(rng, n, steps),
        teacher.sample_forces(rng, n, steps),
    )


def evaluate(
    emulator: Emulator,
    teacher: AbstractTeacher | None = None,
    *,
    n_trajectories: int = 256,
    horizons_s: tuple[float, ...] = HORIZONS_S,
    seed: int = HELD_OUT_SEED,
    perturbation: float = 1e-6,
    long_horizons_s: tuple[float, ...] = (),
    n_long: int = 32,
    progress_fn=None,
) -> dict:
    """Point error of ``emulator`` against ``teacher`` at several horizons (fractions of length).

    Returns a dict with ``horizons_s``, ``median``, ``p90``, ``mean``,
    ``teacher_sensitivity_median``, ``teacher_sensitivity_p90`` (lists aligned with
    ``horizons_s``), ``blowup_fraction`` (rollouts that turned non-finite or strayed more than
    ``BLOWUP_LENGTHS`` lengths from the teacher within the longest horizon),
    ``n_trajectories``, ``seed`` and the model name. With ``long_horizons_s`` (e.g. 5 and
    10 s) also ``long``: the same errors and blow-up fraction over ``n_long`` longer held-out
    rollouts, and ``passive``: from the same starts with zero controls and forces, the final
    key-point speed of emulator and teacher (m/s) and the final point error — whether the
    model comes to rest where its teacher does. ``progress_fn(message)``, if given, is
    called as each stage starts.
    """
    teacher = emulator.teacher if teacher is None else teacher
    check_held_out_seed(emulator, seed)
    dts = teacher.spec.dt_super
    say = progress_fn if progress_fn is not None else (lambda msg: None)
    steps = [max(1, round(h / dts)) for h in horizons_s]
    s0, u, f = held_out(teacher, n_trajectories, max(steps), seed)
    say(f"{n_trajectories} held-out rollouts of {max(steps) * dts:g} s")
    err, _, ref = _rollout_errors(emulator, teacher, s0, u, f)  # (B, H+1)
    pert = teacher.simulate(teacher.perturb(s0, perturbation), u, f)
    sens = point_error(teacher, pert, ref)
    q = lambda e, p, ks: [_quantile(e[:, k], p) for k in ks]  # noqa: E731
    res = {
        "model": teacher.spec.name,
        "horizons_s": [float(k * dts) for k in steps],
        "median": q(err, 0.5, steps),
        "p90": q(err, 0.9, steps),
        "mean": [float(np.mean(err[:, k])) for k in steps],
        "teacher_sensitivity_median": q(sens, 0.5, steps),
        "teacher_sensitivity_p90": q(sens, 0.9, steps),
        "blowup_fraction": blowup_fraction(err),
        "n_trajectories": int(n_trajectories),
        "seed": int(seed),
        "perturbation": perturbation,
    }
    if long_horizons_s:
        ls = [max(1, round(h / dts)) for h in long_horizons_s]
        check_held_out_seed(emulator, seed + 1)
        s0, u, f = held_out(teacher, n_long, max(ls), seed + 1)
        say(f"{n_long} long rollouts of {max(ls) * dts:g} s")
        err, _, _ = _rollout_errors(emulator, teacher, s0, u, f)
        res["long"] = {
            "horizons_s": [float(k * dts) for k in ls],
            "median": q(err, 0.5, ls),
            "p90": q(err, 0.9, ls),
            "blowup_fraction": blowup_fraction(err),
            "n_trajectories": int(n_long),
            "seed": int(seed + 1),
        }
        say(f"{n_long} passive rollouts (no controls or forces)")
        err, out, ref = _rollout_errors(emulator, teacher, s0, np.zeros_like(u), np.zeros_like(f))
        res["passive"] = {
            "seconds": float(max(ls) * dts),
            "final_speed_emulator_median": float(np.median(_final_speed(teacher, out))),
            "final_speed_teacher_median": float(np.median(_final_speed(teacher, ref))),
            "final_error_median": float(np.median(err[:, -1])),
        }
    return res


#: a rollout further than this many model lengths from its teacher has blown up
BLOWUP_LENGTHS = 10.0


def _rollout_errors(emulator: Emulator, teacher: AbstractTeacher, s0, u, f):
    """(point error (B, H+1) with non-finite as inf, emulator rollout, teacher rollout)."""
    ref = teacher.simulate(s0, u, f)
    out = emulator.rollout(s0, u, f, check_finite=False)
    err = point_error(teacher, out, ref)
    return np.where(np.isfinite(err), err, np.inf), out, ref


def _quantile(e: np.ndarray, p: float) -> float:
    """The p-quantile; inf where it falls among rollouts that blew up (interpolating between
    two infinite errors would give NaN)."""
    with np.errstate(invalid="ignore"):
        v = float(np.quantile(e, p))
    return np.inf if np.isnan(v) else v


def blowup_fraction(err: np.ndarray) -> float:
    """Fraction of rollouts (rows of a (B, H+1) point-error array, lengths) that turned
    non-finite or strayed more than ``BLOWUP_LENGTHS`` lengths from the teacher."""
    return float(np.mean(np.any(err > BLOWUP_LENGTHS, axis=1)))


def _final_speed(teacher: AbstractTeacher, traj: np.ndarray) -> np.ndarray:
    """Mean key-point speed (m/s) over each rollout's last super step."""
    p = np.asarray(teacher.points(traj[:, -2:]))
    v = np.linalg.norm(p[:, 1] - p[:, 0], axis=-1).mean(axis=-1) / teacher.spec.dt_super
    return np.where(np.isfinite(v), v, np.inf)
