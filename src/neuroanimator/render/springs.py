"""Drawing mass-spring bodies (the dolphin) without MuJoCo: matplotlib 3-D, on the host.

``spring_frames`` turns state trajectories (already resampled to the video's frame rate) into
RGB frames with one panel per trajectory: every spring a line, every node a dot (the nose and
fluke tips marked), seen from a fixed direction by a camera that follows the reference
panel's centre of mass, so that drift between panels shows as an offset.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np


def spring_frames(
    teacher,
    trajectories: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    width: int = 400,
    height: int = 400,
    reference: int = 0,
    elev: float = 25.0,
    azim: float = -60.0,
    extent: float | None = None,
    goal: np.ndarray | None = None,
) -> Iterator[np.ndarray]:
    """Yield RGB frames (height, width·P, 3) uint8, one per row of the trajectories.

    Args:
        teacher: a model with ``body`` (``springs`` (S, 2), ``nose``, ``flukes``) and
            ``points(s) -> (..., N, 3)``, like ``models.dolphin.Dolphin``.
        trajectories: P arrays (F, nstate) of states at the frames, all of the same length.
        labels: P panel captions.
        reference: panel whose centre of mass the camera follows (in every panel).
        elev, azim: viewing direction (degrees, matplotlib's convention).
        extent: half-width of the view box in metres (default: 0.75 of the body length).
        goal: a state (nstate,) drawn in every panel in translucent green (a goal pose).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    body = teacher.body
    pts = [np.asarray(teacher.points(np.asarray(tr, dtype=np.float64))) for tr in trajectories]
    if len({p.shape[0] for p in pts}) != 1 or len(labels) != len(pts):
        raise ValueError("trajectories must have the same length and one label each")
    half = 0.75 * teacher.spec.length if extent is None else float(extent)
    centre = pts[reference].mean(axis=1)  # (F, 3): follows the reference panel
    dpi = 100
    fig = plt.figure(figsize=(width * len(pts) / dpi, height / dpi), dpi=dpi)
    axes = [fig.add_subplot(1, len(pts), k + 1, projection="3d") for k in range(len(pts))]
    i, j = body.springs[:, 0], body.springs[:, 1]
    marks = [body.nose, *body.flukes]
    g = None if goal is None else np.asarray(teacher.points(np.asarray(goal, np.float64)))

    def springs(ax, x, **style) -> None:
        for a, b in np.stack([x[i], x[j]], axis=1):  # (S, 2, 3)
            ax.plot(*np.stack([a, b]).T, **style)

    try:
        for f in range(pts[0].shape[0]):
            for ax, p, lab in zip(axes, pts, labels, strict=True):
                ax.cla()
                x = p[f]
                springs(ax, x, color="tab:blue", lw=0.8)
                ax.scatter(*x.T, s=6, color="k")
                ax.scatter(*x[marks].T, s=18, color="tab:red")
                if g is not None:
                    springs(ax, g, color="tab:green", lw=0.8, alpha=0.35)
                c = centre[f]
                ax.set_xlim(c[0] - half, c[0] + half)
                ax.set_ylim(c[1] - half, c[1] + half)
                ax.set_zlim(c[2] - half, c[2] + half)
                ax.set_box_aspect((1, 1, 1))
                ax.view_init(elev=elev, azim=azim)
                ax.set_title(lab, fontsize=9)
                ax.set_xticklabels([])
                ax.set_yticklabels([])
                ax.set_zticklabels([])
            fig.canvas.draw()
            rgba = np.asarray(fig.canvas.buffer_rgba())
            yield np.ascontiguousarray(rgba[..., :3])
    finally:
        plt.close(fig)
