"""Drawing mass-spring bodies (the dolphin) without MuJoCo: matplotlib 3-D, on the host.

``spring_frames`` turns state trajectories (already resampled to the video's frame rate) into
RGB frames with one panel per trajectory: the body as a closed surface over its nodes (the
model's own surface triangles, each shaded by the angle of its normal to the light, drawn in
depth order) in water (a blue background over a seabed grid fixed in the world, so that
swimming shows as motion over it), seen from a fixed direction by a camera that follows the
reference panel's centre of mass, so that drift between panels shows as an offset.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

WATER = "#0d3a5c"
GRID = "#3f6f8f"
BODY = (0.62, 0.72, 0.82)
LIGHT = np.array([0.4, -0.7, 0.6]) / np.linalg.norm([0.4, -0.7, 0.6])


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
        teacher: a model with ``body`` (surface ``faces`` (F, 3)) and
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
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    body = teacher.body
    pts = [np.asarray(teacher.points(np.asarray(tr, dtype=np.float64))) for tr in trajectories]
    if len({p.shape[0] for p in pts}) != 1 or len(labels) != len(pts):
        raise ValueError("trajectories must have the same length and one label each")
    half = 0.75 * teacher.spec.length if extent is None else float(extent)
    centre = pts[reference].mean(axis=1)  # (F, 3): follows the reference panel
    dpi = 100
    fig = plt.figure(figsize=(width * len(pts) / dpi, height / dpi), dpi=dpi, facecolor=WATER)
    axes = [fig.add_subplot(1, len(pts), k + 1, projection="3d") for k in range(len(pts))]
    fig.subplots_adjust(0, 0, 1, 0.94, 0.0, 0.0)
    faces = np.asarray(body.faces)
    g = None if goal is None else np.asarray(teacher.points(np.asarray(goal, np.float64)))
    step = 0.25 * teacher.spec.length  # seabed grid spacing

    def surface(ax, x, rgb, alpha: float = 1.0) -> None:
        tri = x[faces]  # (F, 3, 3)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        shade = 0.3 + 0.7 * np.abs(n @ LIGHT)  # two-sided: the flukes are sheets
        colors = np.clip(np.asarray(rgb)[None] * shade[:, None], 0, 1)
        colors = np.concatenate([colors, np.full((len(tri), 1), alpha)], axis=1)
        ax.add_collection3d(
            Poly3DCollection(tri, facecolors=colors, edgecolors=colors, linewidths=0.3)
        )

    def seabed(ax, c) -> None:
        z = c[2] - 0.6 * half
        lo = np.floor((c[:2] - half) / step) * step
        for k in np.arange(lo[0], c[0] + half + 1e-9, step):
            ax.plot([k, k], [c[1] - half, c[1] + half], [z, z], color=GRID, lw=0.6)
        for k in np.arange(lo[1], c[1] + half + 1e-9, step):
            ax.plot([c[0] - half, c[0] + half], [k, k], [z, z], color=GRID, lw=0.6)

    try:
        for f in range(pts[0].shape[0]):
            for ax, p, lab in zip(axes, pts, labels, strict=True):
                ax.cla()
                ax.set_axis_off()
                ax.set_facecolor(WATER)
                c = centre[f]
                seabed(ax, c)
                if g is not None:
                    surface(ax, g, (0.3, 0.8, 0.4), alpha=0.35)
                surface(ax, p[f], BODY)
                ax.set_xlim(c[0] - half, c[0] + half)
                ax.set_ylim(c[1] - half, c[1] + half)
                ax.set_zlim(c[2] - half, c[2] + half)
                ax.set_box_aspect((1, 1, 1), zoom=1.6)
                ax.view_init(elev=elev, azim=azim)
                ax.set_title(lab, fontsize=9, color="white")
            fig.canvas.draw()
            rgba = np.asarray(fig.canvas.buffer_rgba())
            yield np.ascontiguousarray(rgba[..., :3])
    finally:
        plt.close(fig)
