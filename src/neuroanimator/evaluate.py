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
from .errors import ConfigError, NeuroAnimatorError
from .models.base import AbstractTeacher

HELD_OUT_SEED = 2_718_281
HORIZONS_S = (0.25, 0.5, 1.0, 2.0)


def point_error(teacher: AbstractTeacher, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean point distance between states a and b (..., S), as a fraction of the length
    (``teacher.point_error``)."""
    return np.asarray(teacher.point_error(np.asarray(a), np.asarray(b)))


def check_held_out_seed(
    emulator: Emulator, seed: int, uses: tuple[str, ...] = ("training", "uncertainty")
) -> None:
    """Refuse a "held-out" seed that generated the emulator's training data, or the data its
    uncertainty model was fitted on (``uses``: which of the two to refuse)."""
    md = emulator.metadata
    used = {
        "training": md.get("data_seed"),
        "uncertainty": md.get("uncertainty", {}).get("data_seed"),
    }
    for what in uses:
        if used[what] is not None and int(used[what]) == int(seed):
            raise NeuroAnimatorError(f"seed {seed} generated the {what} data: pick another")


def held_out(teacher: AbstractTeacher, n: int, steps: int, seed: int):
    return teacher.sample_typical(np.random.default_rng(seed), n, steps)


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
    uncertainty: bool = False,
    error_threshold: float = 0.1,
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
    key-point speed of emulator and teacher (m/s, medians), the gap between the two per rollout
    (90th percentile, largest), the fraction of rollouts within ``REST_TOLERANCE_MPS`` of the
    teacher's speed (``rest_fraction``) and the final point error — whether the model comes to
    rest where its teacher does. With ``uncertainty`` (an emulator with an
    uncertainty model) also ``uncertainty``: how well its predicted error ranks the real one
    (``uncertainty_report``). ``progress_fn(done, total, stage)``, if
    given, counts the rollouts simulated (teacher, emulator and perturbed teacher alike).
    """
    teacher = emulator.teacher if teacher is None else teacher
    for name, n in (("held-out trajectories", n_trajectories), ("long trajectories", n_long)):
        if int(n) < 1:
            raise ConfigError(f"{name} must be at least 1, got {n}")
    check_held_out_seed(emulator, seed)
    dts = teacher.spec.dt_super
    total = 3 * n_trajectories + (4 * n_long if long_horizons_s else 0)
    total += 4 * n_trajectories if uncertainty else 0  # outside: teacher, emulator; 2 predictions
    run = _Counted(progress_fn, total)
    steps = [max(1, round(h / dts)) for h in horizons_s]
    s0, u, f = held_out(teacher, n_trajectories, max(steps), seed)
    run.stage = f"{max(steps) * dts:g} s rollouts"
    err, _, ref = _rollout_errors(emulator, teacher, s0, u, f, run)  # (B, H+1)
    pert = run(teacher.simulate, teacher.perturb(s0, perturbation), u, f)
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
    if uncertainty:
        res["uncertainty"] = uncertainty_report(
            emulator, teacher, (s0, u, f, err), seed + 2, error_threshold, run
        )
    if long_horizons_s:
        ls = [max(1, round(h / dts)) for h in long_horizons_s]
        check_held_out_seed(emulator, seed + 1)
        s0, u, f = held_out(teacher, n_long, max(ls), seed + 1)
        run.stage = f"{max(ls) * dts:g} s rollouts"
        err, _, _ = _rollout_errors(emulator, teacher, s0, u, f, run)
        res["long"] = {
            "horizons_s": [float(k * dts) for k in ls],
            "median": q(err, 0.5, ls),
            "p90": q(err, 0.9, ls),
            "blowup_fraction": blowup_fraction(err),
            "n_trajectories": int(n_long),
            "seed": int(seed + 1),
        }
        run.stage = "passive rollouts"
        zu, zf = np.zeros_like(u), np.zeros_like(f)
        err, out, ref = _rollout_errors(emulator, teacher, s0, zu, zf, run)
        v_emu, v_ref = _final_speed(teacher, out), _final_speed(teacher, ref)
        gap = np.nan_to_num(np.abs(v_emu - v_ref), nan=np.inf)  # both blown up: inf too
        res["passive"] = {
            "seconds": float(max(ls) * dts),
            "final_speed_emulator_median": float(np.median(v_emu)),
            "final_speed_teacher_median": float(np.median(v_ref)),
            "final_speed_gap_p90": _quantile(gap, 0.9),
            "final_speed_gap_max": float(np.max(gap)),
            "rest_tolerance_mps": REST_TOLERANCE_MPS,
            "rest_fraction": float(np.mean(gap <= REST_TOLERANCE_MPS)),
            "final_error_median": float(np.median(err[:, -1])),
        }
    return res


def roc_auc(score: np.ndarray, label: np.ndarray) -> float | None:
    """Area under the ROC curve of ``score`` ranking the True ``label``s first (the
    Mann-Whitney statistic, ties counted half), or None where a class is empty."""
    from scipy.stats import rankdata

    label = np.asarray(label, bool)
    npos, nneg = int(label.sum()), int((~label).sum())
    if npos == 0 or nneg == 0:
        return None
    r = rankdata(np.nan_to_num(score, nan=np.inf))
    return float((r[label].sum() - npos * (npos + 1) / 2) / (npos * nneg))


UNCERTAINTY_HORIZONS_S = (1.0, 2.0)


def uncertainty_report(emulator, teacher, typical, seed: int, threshold: float, run) -> dict:
    """How well the emulator's predicted error (``rollout(..., uncertainty=True)``) tells
    rollouts whose real error exceeds ``threshold`` lengths from the rest, at 1 s and 2 s:
    on the held-out typical rollouts ``typical`` = (s0, u, f, their point errors) and on as
    many from starts outside typical use (``teacher.sample_states_outside``, inputs typical,
    ``seed``). Per set (``typical``, ``outside``, ``all``): the ROC AUC, the median predicted
    and real error, and the fraction of rollouts that leave the envelope."""
    check_held_out_seed(emulator, seed)
    dts = teacher.spec.dt_super
    s0, u, f, err = typical
    n = len(s0)
    so, uo, fo = teacher.sample_typical(np.random.default_rng(seed), n, u.shape[1], outside=True)
    run.stage = "outside typical use"
    err_o, _, _ = _rollout_errors(emulator, teacher, so, uo, fo, run)
    run.stage = "uncertainty"

    def predict(*a):
        r = emulator.rollout(*a, uncertainty=True, check_finite=False)
        return r.predicted_error, r.left_envelope()

    sets = {
        "typical": (err, *run(predict, s0, u, f)),
        "outside": (err_o, *run(predict, so, uo, fo)),
    }
    sets["all"] = tuple(np.concatenate(c) for c in zip(*sets.values(), strict=True))
    ks = [min(err.shape[1] - 1, max(1, round(h / dts))) for h in UNCERTAINTY_HORIZONS_S]
    out = {
        "threshold": threshold,
        "horizons_s": [float(k * dts) for k in ks],
        "n_trajectories": n,
        "seed_outside": int(seed),
        "outside_starts": teacher.outside_description,
    }
    for name, (e, pred, left) in sets.items():
        out[name] = {
            "auc": [roc_auc(pred[:, k], e[:, k] > threshold) for k in ks],
            "positive_fraction": [float(np.mean(e[:, k] > threshold)) for k in ks],
            "real_median": [_quantile(e[:, k], 0.5) for k in ks],
            "predicted_median": [float(np.median(pred[:, k])) for k in ks],
            "left_envelope_fraction": float(np.mean(left >= 0)),
        }
    return out


def uncertainty_table(un: dict) -> tuple[list[str], list[list[str]]]:
    """``uncertainty_report``'s figures as a table (header, rows of text), one row per set of
    starts: what ``evaluate --uncertainty``, the ``fit`` report and the demo page show."""
    pct = lambda x: f"{100 * x:.1f} %" if np.isfinite(x) else "diverged"  # noqa: E731
    hs = un["horizons_s"]
    head = (
        ["starts"]
        + [f"ROC AUC {h:g} s" for h in hs]
        + [f"real / predicted median {h:g} s" for h in hs]
        + ["left the training envelope"]
    )
    rows = []
    for name in ("typical", "outside", "all"):
        x = un[name]
        rows.append(
            [name]
            + ["–" if a is None else f"{a:.2f}" for a in x["auc"]]
            + [
                f"{pct(a)} / {pct(b)}"
                for a, b in zip(x["real_median"], x["predicted_median"], strict=True)
            ]
            + [f"{100 * x['left_envelope_fraction']:.0f} %"]
        )
    return head, rows


#: a passive rollout comes to rest as its teacher does where its final key-point speed is
#: within this many m/s of the teacher's
REST_TOLERANCE_MPS = 0.02

#: a rollout further than this many model lengths from its teacher has blown up
BLOWUP_LENGTHS = 10.0


def _rollout_errors(emulator: Emulator, teacher: AbstractTeacher, s0, u, f, run):
    """(point error (B, H+1) with non-finite as inf, emulator rollout, teacher rollout)."""
    ref = run(teacher.simulate, s0, u, f)
    out = run(lambda *a: emulator.rollout(*a, check_finite=False), s0, u, f)
    err = point_error(teacher, out, ref)
    return np.where(np.isfinite(err), err, np.inf), out, ref


class _Counted:
    """Runs batched rollouts ``fn(s0, u, f)`` in chunks of at most ``CHUNK`` (the last padded
    to the same size, so that nothing compiles twice) and reports the rollouts done to
    ``progress_fn(done, total, stage)``. Chunked whether or not anyone listens, so that a run
    gives the same figures with and without a progress bar."""

    CHUNK = 32

    def __init__(self, progress_fn, total: int):
        self.progress_fn, self.total, self.done, self.stage = progress_fn, total, 0, ""

    def __call__(self, fn, s0, u, f):
        """``fn``'s batched result (an array, or a tuple of arrays) over all of s0, u, f."""
        B = len(s0)
        parts, single = [], False
        for i in range(0, B, self.CHUNK):
            # a batch of at most CHUNK as it is; else chunks, the last padded with its last row
            pad = np.minimum(np.arange(i, i + self.CHUNK), B - 1)
            idx = pad if B > self.CHUNK else slice(None)
            got = fn(s0[idx], u[idx], f[idx])
            single = not isinstance(got, tuple)
            n = min(self.CHUNK, B - i)
            parts.append(tuple(np.asarray(g)[:n] for g in ((got,) if single else got)))
            self._tick(n)
        out = tuple(np.concatenate(c) for c in zip(*parts, strict=True))
        return out[0] if single else out

    def _tick(self, n: int) -> None:
        self.done += n
        if self.progress_fn is not None:
            self.progress_fn(self.done, self.total, self.stage)


def _quantile(e: np.ndarray, p: float) -> float:
    """The p-quantile; inf where it falls among rollouts that blew up (interpolating between
    two infinite errors would give NaN)."""
    with np.errstate(invalid="ignore"):
        v = float(np.quantile(e, p))
    return np.inf if np.isnan(v) else v


def blown_up(err: np.ndarray) -> np.ndarray:
    """Which rollouts (rows of a (B, H+1) point-error array, lengths) turned non-finite or
    strayed more than ``BLOWUP_LENGTHS`` lengths from the teacher: (B,) bool."""
    return np.any(~np.isfinite(err) | (err > BLOWUP_LENGTHS), axis=1)


def blowup_fraction(err: np.ndarray) -> float:
    """Fraction of rollouts that blew up (``blown_up``)."""
    return float(np.mean(blown_up(err)))


def _final_speed(teacher: AbstractTeacher, traj: np.ndarray) -> np.ndarray:
    """Mean key-point speed (m/s) over each rollout's last super step."""
    p = np.asarray(teacher.points(traj[:, -2:]))
    v = np.linalg.norm(p[:, 1] - p[:, 0], axis=-1).mean(axis=-1) / teacher.spec.dt_super
    return np.where(np.isfinite(v), v, np.inf)
