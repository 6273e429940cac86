"""matplotlib figures, written as PNG on the host (Agg backend, no display needed)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        Path(tmp).unlink(missing_ok=True)
    return path


def plot_point_paths(
    teacher_points: np.ndarray,
    emulator_points: np.ndarray,
    path: str | os.PathLike,
    *,
    title: str = "",
    labels: tuple[str, ...] | None = None,
    plane: tuple[int, int] = (0, 2),
    dt: float | None = None,
) -> Path:
    """Paths of key points, teacher (solid) vs emulator (dashed), in one plane.

    Args:
        teacher_points, emulator_points: (T, P, 3) point positions over time.
        plane: the two coordinates shown (default x, z).
    """
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), gridspec_kw={"width_ratios": [1.1, 1]})
    ax = axes[0]
    P = teacher_points.shape[1]
    colors = plt.cm.viridis(np.linspace(0.1, 0.85, P))
    a, b = plane
    for p in range(P):
        name = labels[p] if labels else f"point {p + 1}"
        ax.plot(
            teacher_points[:, p, a],
            teacher_points[:, p, b],
            "-",
            color=colors[p],
            lw=1.6,
            label=f"{name}: teacher",
        )
        ax.plot(
            emulator_points[:, p, a],
            emulator_points[:, p, b],
            "--",
            color=colors[p],
            lw=1.4,
            label=f"{name}: emulator",
        )
    ax.plot([0], [0], "ko", ms=4)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title or "key-point paths")
    ax = axes[1]
    err = np.linalg.norm(teacher_points - emulator_points, axis=-1)
    t = np.arange(err.shape[0]) * (dt or 1.0)
    for p in range(P):
        ax.plot(t, err[:, p], color=colors[p], label=labels[p] if labels else f"point {p + 1}")
    ax.set_xlabel("time (s)" if dt else "super step")
    ax.set_ylabel("distance teacher-emulator (m)")
    ax.set_title("error along the rollout")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)
