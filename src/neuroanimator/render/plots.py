"""matplotlib figures, written as PNG on the host (Agg backend, no display needed)."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

from ..atomic import atomic_output

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: str | os.PathLike) -> Path:
    try:
        with atomic_output(path, ".png") as tmp:
            fig.savefig(tmp, dpi=110, format="png")
    finally:
        plt.close(fig)
    return Path(path)


def representative_points(points: np.ndarray, k: int = 4) -> list[int]:
    """Up to ``k`` key points that stand for all (T, P, 3): greedily the one farthest from
    those already chosen (by mean position), starting from the one that travels farthest."""
    P = points.shape[1]
    if P <= k:
        return list(range(P))
    mean = points.mean(axis=0)
    travel = np.linalg.norm(np.diff(points, axis=0), axis=-1).sum(axis=0)
    chosen = [int(np.argmax(travel))]
    while len(chosen) < k:
        d = np.min(np.linalg.norm(mean[:, None] - mean[chosen][None], axis=-1), axis=1)
        chosen.append(int(np.argmax(d)))
    return sorted(chosen)


def plot_point_paths(
    teacher_points: np.ndarray,
    emulator_points: np.ndarray,
    path: str | os.PathLike,
    *,
    title: str = "",
    labels: tuple[str, ...] | None = None,
    plane: tuple[int, int] | None = None,
    dt: float | None = None,
    max_points: int = 4,
) -> Path:
    """Paths of key points, teacher (solid) vs emulator (dashed), in one plane, and their
    distance along the rollout.

    Args:
        teacher_points, emulator_points: (T, P, 3) point positions over time.
        plane: the two coordinates shown; default the two along which the teacher's points
            spread most (x-z for the pendulum's plane, x-y for what moves on the ground or
            swims), drawn at equal scale.
        max_points: at most this many representative points are drawn and named (see
            ``representative_points``); with more, the distance panel also shows the median
            and the range over all of them.
    """
    P = teacher_points.shape[1]
    if plane is None:
        spread = np.ptp(teacher_points.reshape(-1, 3), axis=0)
        plane = tuple(sorted(np.argsort(spread)[-2:].tolist()))
    a, b = plane
    shown = representative_points(teacher_points, max_points)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), gridspec_kw={"width_ratios": [1.1, 1]})
    ax = axes[0]
    colors = plt.cm.viridis(np.linspace(0.1, 0.85, len(shown)))
    name = lambda p: labels[p] if labels else f"point {p + 1}"  # noqa: E731
    for c, p in zip(colors, shown, strict=True):
        ax.plot(teacher_points[:, p, a], teacher_points[:, p, b], "-", color=c, lw=1.6)
        ax.plot(emulator_points[:, p, a], emulator_points[:, p, b], "--", color=c, lw=1.4)
        ax.plot([], [], "s", color=c, label=name(p))
    ax.plot([], [], "k-", label="teacher")
    ax.plot([], [], "k--", label="emulator")
    ax.set_aspect("equal", adjustable="datalim")  # widen the limits, not shrink the axes
    ax.set_xlabel(f"{'xyz'[a]} (m)")
    ax.set_ylabel(f"{'xyz'[b]} (m)")
    ax.legend(fontsize=7, loc="best", ncol=2 if len(shown) > 2 else 1)
    ax.set_title(title or "key-point paths")
    if len(shown) < P:
        ax.text(0.01, 0.01, f"{len(shown)} of {P} key points", transform=ax.transAxes, fontsize=7)
    ax = axes[1]
    err = np.linalg.norm(teacher_points - emulator_points, axis=-1)
    t = np.arange(err.shape[0]) * (dt or 1.0)
    if len(shown) < P:
        ax.fill_between(t, err.min(axis=1), err.max(axis=1), color="0.85", label=f"all {P}")
        ax.plot(t, np.median(err, axis=1), color="0.35", lw=1.2, label="median")
    for c, p in zip(colors, shown, strict=True):
        ax.plot(t, err[:, p], color=c, label=name(p))
    ax.set_xlabel("time (s)" if dt else "super step")
    ax.set_ylabel("distance teacher-emulator (m)")
    ax.set_title("error along the rollout")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def plot_error_vs_horizon(acc: dict, path: str | os.PathLike, *, title: str = "") -> Path:
    """Point error against horizon: the emulator's median and 90th percentile beside the
    teacher's own sensitivity (the teacher from a perturbed initial state), log scale.

    Args:
        acc: ``evaluate()``'s dict (horizons_s, median, p90, teacher_sensitivity_median,
            teacher_sensitivity_p90, n_trajectories, perturbation, model).
    """
    h = np.asarray(acc["horizons_s"], dtype=float)
    pct = lambda k: 100 * np.asarray(acc[k], dtype=float)  # noqa: E731
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.fill_between(h, pct("median"), pct("p90"), color="C0", alpha=0.15, lw=0)
    ax.plot(h, pct("median"), "o-", color="C0", lw=1.8, label="emulator, median")
    ax.plot(h, pct("p90"), "s--", color="C0", lw=1.4, label="emulator, 90th percentile")
    ax.fill_between(
        h,
        pct("teacher_sensitivity_median"),
        pct("teacher_sensitivity_p90"),
        color="0.5",
        alpha=0.15,
        lw=0,
    )
    eps = acc.get("perturbation")
    what = f"teacher from a start moved by {eps:g}" if eps else "teacher sensitivity"
    ax.plot(
        h, pct("teacher_sensitivity_median"), "o-", color="0.35", lw=1.4, label=f"{what}, median"
    )
    ax.plot(
        h, pct("teacher_sensitivity_p90"), "s--", color="0.35", lw=1.2, label=f"{what}, 90th pct."
    )
    ax.set_yscale("log")
    ax.set_xlabel("horizon (s)")
    ax.set_ylabel("point error (% of length)")
    ax.set_xticks(h)
    ax.set_xticklabels([f"{x:g}" for x in h])
    ax.grid(True, which="both", alpha=0.25)
    n = acc.get("n_trajectories")
    ax.set_title(
        title
        or f"{acc.get('model', '')}: error against horizon"
        + (f" ({n} held-out rollouts)" if n else "")
    )
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def plot_training_curves(
    histories: list[tuple[str, list[dict]]], path: str | os.PathLike, *, title: str = ""
) -> Path:
    """Training and validation loss per epoch, one pair of curves per training stage.

    Args:
        histories: (stage label, records) pairs; a record has ``epoch``, ``val_loss`` and
            optionally ``train_loss`` (what ``train``'s progress_fn receives).
    """
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    offset = 0
    for k, (label, recs) in enumerate(histories):
        if not recs:
            continue
        ep = offset + np.array([r["epoch"] for r in recs], dtype=float)
        if all("train_loss" in r for r in recs):
            ax.plot(
                ep,
                [r["train_loss"] for r in recs],
                "-",
                color=f"C{k}",
                lw=1.0,
                alpha=0.6,
                label=f"{label}: training",
            )
        ax.plot(
            ep,
            [r["val_loss"] for r in recs],
            "-",
            color=f"C{k}",
            lw=1.8,
            label=f"{label}: validation",
        )
        offset = ep[-1]
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (normalized Δ, mean squared)")
    ax.grid(True, which="both", alpha=0.25)
    ax.set_title(title or "training curves")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_control_objective(curves: list[dict], path: str | os.PathLike, *, title: str = "") -> Path:
    """The task objective against wall-clock time, one curve per method, log scales.

    Args:
        curves: per method {"label", "t" (s), "objective", "on" ("teacher" or
            "emulator": which model the objective was measured on), and optionally "curve"
            (what the curve's points are, e.g. "best so far") and "final": (t, teacher
            objective, success) — the verdict, drawn as a star (filled: success)}.
    """
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for k, c in enumerate(curves):
        color = f"C{k}"
        if len(c.get("t", ())):
            style = "-" if c.get("on") == "teacher" else "--"
            on = c.get("on", "teacher")
            ax.step(c["t"], c["objective"], style, where="post", color=color, lw=1.6)
            ax.plot(
                c["t"],
                c["objective"],
                "o",
                ms=3.5,
                color=color,
                label=f"{c['label']}{': ' + c['curve'] if c.get('curve') else ''} (on the {on}; "
                f"{len(c['t'])} point{'s' * (len(c['t']) != 1)})",
            )
        if c.get("final") is not None:
            t, obj, ok = c["final"]
            ax.plot(
                [t],
                [obj],
                "*",
                ms=13,
                color=color,
                mfc=color if ok else "white",
                label=f"{c['label']}: {'success' if ok else 'failure'} on the teacher",
            )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall-clock time (s)")
    ax.set_ylabel("task objective")
    ax.set_title(title or "control: objective against time")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.25)
    fig.tight_layout()
    return _save(fig, path)
