"""The accuracy protocol (DESIGN §6): emulator against teacher on held-out rollouts.

Initial states, controls and forces are drawn from the teacher's typical-use distribution with a
seed never used in training; both roll out H super steps; the error at a horizon is the mean
distance between corresponding ``points`` divided by the model's characteristic length. Beside
it stands the teacher's own sensitivity: the same teacher rollout from an initial state moved by
``perturbation`` in every position coordinate — what no emulator can be expected to beat.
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
) -> dict:
    """Point error of ``emulator`` against ``teacher`` at several horizons (fractions of length).

    Returns a dict with ``horizons_s``, ``median``, ``p90``, ``mean``,
    ``teacher_sensitivity_median``, ``teacher_sensitivity_p90`` (lists aligned with
    ``horizons_s``), ``n_trajectories``, ``seed`` and the model name.
    """
    teacher = emulator.teacher if teacher is None else teacher
    check_held_out_seed(emulator, seed)
    dts = teacher.spec.dt_super
    steps = [max(1, round(h / dts)) for h in horizons_s]
    H = max(steps)
    s0, u, f = held_out(teacher, n_trajectories, H, seed)
    ref = teacher.simulate(s0, u, f)
    out = emulator.rollout(s0, u, f)
    pert = teacher.simulate(teacher.perturb(s0, perturbation), u, f)
    err = point_error(teacher, out, ref)  # (B, H+1)
    sens = point_error(teacher, pert, ref)
    err = np.where(np.isfinite(err), err, np.inf)
    q = lambda e, p: [float(np.quantile(e[:, k], p)) for k in steps]  # noqa: E731
    return {
        "model": teacher.spec.name,
        "horizons_s": [float(k * dts) for k in steps],
        "median": q(err, 0.5),
        "p90": q(err, 0.9),
        "mean": [float(np.mean(err[:, k])) for k in steps],
        "teacher_sensitivity_median": q(sens, 0.5),
        "teacher_sensitivity_p90": q(sens, 0.9),
        "n_trajectories": int(n_trajectories),
        "seed": int(seed),
        "perturbation": perturbation,
    }
