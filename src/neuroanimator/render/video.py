"""Videos of trajectories: MuJoCo images side by side, a caption, written as .mp4 or .gif.

``render_trajectories`` draws any number of super-step trajectories of one teacher side by side
(teacher and emulator, or a teacher under two control sequences), each panel interpolated to the
frame rate, with the key points marked and, against a reference panel, the reference's points as
translucent ghosts and the point error in the caption. ``render_comparison`` is the
``neuroanimator render`` command: teacher and emulator from the same held-out initial state,
controls and forces.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from PIL import Image, ImageDraw, ImageFont  # noqa: E402

from ..atomic import atomic_output
from ..emulator.interpolate import interpolate  # noqa: E402
from ..evaluate import HELD_OUT_SEED, check_held_out_seed, held_out, point_error  # noqa: E402
from ..models.base import AbstractTeacher  # noqa: E402
from .errors import RenderError  # noqa: E402
from .scene import (  # noqa: E402
    Camera,
    Marker,
    SceneRenderer,
    check_renderable,
    fit_camera,
    qpos_map,
)

VIDEO_SUFFIXES = (".mp4", ".gif")
BACKGROUND = ((46, 52, 64), (18, 20, 26))  # top and bottom of the background gradient
POINT_RGBA = (1.0, 0.72, 0.2, 1.0)
GHOST_RGBA = (0.92, 0.92, 0.92, 0.3)  # the reference pose, overlaid on the other panels
ANCHOR_RGBA = (0.55, 0.58, 0.62, 1.0)  # where the model is fixed to the world
GOAL_RGBA = (0.2, 0.85, 0.3, 0.3)  # a control task's goal pose


def check_video_path(path: str | os.PathLike) -> str:
    """The suffix of ``path`` (.mp4 or .gif); a RenderError for anything else."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise RenderError(
            f"cannot write video {str(path)!r}: the file name must end in .mp4 or .gif"
        )
    return suffix


# ---- writing ---------------------------------------------------------------------------------
def _even(frame: np.ndarray) -> np.ndarray:
    """Pad a frame by a row/column of its edge so both sides are even (H.264, yuv420p)."""
    h, w = frame.shape[:2]
    if h % 2 or w % 2:
        frame = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return np.ascontiguousarray(frame)


def _write_mp4(frames: Iterator[np.ndarray], path: str, fps: float) -> int:
    import imageio_ffmpeg

    first = _even(next(frames))
    h, w = first.shape[:2]
    writer = imageio_ffmpeg.write_frames(
        path,
        (w, h),
        fps=fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        quality=None,
        macro_block_size=1,
        ffmpeg_log_level="error",
        output_params=["-crf", "20", "-preset", "veryfast", "-movflags", "+faststart"],
    )
    with warnings.catch_warnings():  # JAX warns of any fork; this one execs ffmpeg at once
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        writer.send(None)
    n = 0
    try:
        for fr in itertools.chain([first], frames):
            fr = _even(fr)
            if fr.shape != first.shape:
                raise RenderError(f"frame of size {fr.shape} in a video of {first.shape}")
            writer.send(fr)
            n += 1
    finally:
        writer.close()
    return n


def _write_gif(frames: Iterator[np.ndarray], path: str, fps: float) -> int:
    images = [
        Image.fromarray(f).quantize(colors=255, method=Image.Quantize.MEDIANCUT) for f in frames
    ]
    images[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=max(20, round(1000 / fps)),
        loop=0,
    )
    return len(images)


def write_video(frames: Iterable[np.ndarray], path: str | os.PathLike, fps: float) -> Path:
    """Write RGB frames (H, W, 3) uint8 to ``path`` (.mp4: H.264 yuv420p; .gif) atomically:
    through a temporary file in the same folder and a rename."""
    suffix = check_video_path(path)
    if fps <= 0:
        raise RenderError("fps must be positive")
    with atomic_output(path, suffix) as tmp:
        try:
            n = (_write_mp4 if suffix == ".mp4" else _write_gif)(iter(frames), str(tmp), fps)
        except StopIteration:
            raise RenderError("no frames to write") from None
        if n == 0:
            raise RenderError("no frames to write")
    return Path(path)


# ---- composing -------------------------------------------------------------------------------
def _font(size: int):
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow < 10.1 or without FreeType: the bitmap font
        return ImageFont.load_default()


def _background(height: int, width: int) -> np.ndarray:
    top, bottom = (np.asarray(c, dtype=np.float32) for c in BACKGROUND)
    a = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None, None]
    return np.broadcast_to((1 - a) * top + a * bottom, (height, width, 3)).astype(np.uint8)


class _Composer:
    """Panels side by side over a gradient background, labels on the panels, a caption band."""

    def __init__(self, n_panels: int, width: int, height: int):
        self.n, self.w, self.h = n_panels, width, height
        self.band = max(20, round(height / 14))
        self.font = _font(max(11, round(self.band * 0.58)))
        self.label_font = _font(max(11, round(self.band * 0.62)))
        self.bg = _background(height, width)

    def __call__(self, panels: Sequence[np.ndarray], labels: Sequence[str], caption: str):
        out = np.empty((self.h + self.band, self.n * self.w, 3), dtype=np.uint8)
        for i, img in enumerate(panels):
            # MuJoCo clears to black where there is no skybox: show the gradient there
            empty = (img == 0).all(axis=-1, keepdims=True)
            out[: self.h, i * self.w : (i + 1) * self.w] = np.where(empty, self.bg, img)
        out[self.h :] = (10, 11, 14)
        im = Image.fromarray(out)
        draw = ImageDraw.Draw(im)
        pad = max(4, self.band // 4)
        for i, label in enumerate(labels):
            draw.text(
                (i * self.w + pad, pad),
                label,
                fill=(235, 235, 235),
                font=self.label_font,
                stroke_width=1,
                stroke_fill=(0, 0, 0),
            )
            if i:
                out_x = i * self.w
                draw.line([(out_x, 0), (out_x, self.h - 1)], fill=(90, 90, 90), width=1)
        top, bottom = draw.textbbox((0, 0), "pt = 0.0 %", font=self.font)[1::2]
        y = self.h + (self.band - (bottom + top)) // 2  # centred in the band
        draw.text((pad, y), caption, fill=(230, 230, 230), font=self.font)
        return np.asarray(im)


def _drawn_as_springs(teacher: AbstractTeacher) -> bool:
    """A body of point masses and springs without an MJCF model (the dolphin) is drawn by the
    spring renderer (render/springs.py) instead of MuJoCo's."""
    return teacher.mujoco_model() is None and teacher.spring_body() is not None


def render_trajectories(
    teacher: AbstractTeacher,
    trajectories: Sequence[np.ndarray],
    labels: Sequence[str],
    path: str | os.PathLike,
    *,
    fps: float = 30.0,
    dt_super: float | None = None,
    method: str = "cubic",
    width: int = 400,
    height: int = 400,
    camera: Camera | None = None,
    reference: int | None = 0,
    title: str | None = None,
    markers: bool = True,
    decorate: Callable[[SceneRenderer, int, int], None] | None = None,
    goal: np.ndarray | None = None,
    progress_fn: Callable[[int, int], None] | None = None,
) -> dict:
    """Render trajectories of ``teacher`` side by side into a video (.mp4 or .gif).

    Args:
        trajectories: one (T+1, nstate) array per panel, states at the super steps (every
            ``dt_super`` s, default the teacher's super step), all of the same length;
            resampled at ``fps`` by ``method`` interpolation ("cubic": Hermite on the
            velocities, or "linear").
        labels: one label per panel, drawn on it.
        width, height: size of one panel in pixels.
        camera: fixed camera (default: fitted to all panels' poses, and to the teacher's
            typical poses where the model is fixed in the world, so that clips share a scale;
            for a free body, a camera that follows the reference panel's body, at a distance
            fitted to the body, so all panels share it and drift shows as an offset).
        reference: index of the panel the others are compared to: the point error (mean
            key-point distance / length) goes in the caption and the reference's key points are
            drawn, translucent, in the other panels; None for no comparison.
        title: caption prefix (default the model name).
        markers: mark each panel's key points (``teacher.points``).
        decorate: called as decorate(renderer, panel, frame) after the scene of a panel is
            built and before it is drawn, to add geoms (e.g. a target) to ``renderer.scene``.
        goal: a state (nstate,) drawn in every panel as a translucent green copy of the model
            (a control task's goal pose).
        progress_fn: called as progress_fn(frames done, frames in all).
    Returns:
        dict: path, frames, fps, seconds (simulated), width, height (of the video frame),
        render_seconds, frames_per_second (composed frames per second of wall time), renderer
        (what drew the frames, in words) and, with a
        reference, max_error and final_error (fractions of the length) per compared panel.
    """
    check_video_path(path)
    springs = _drawn_as_springs(teacher)
    model = None if springs else check_renderable(teacher)
    if len(trajectories) < 1 or len(labels) != len(trajectories):
        raise RenderError("give one label per trajectory, and at least one trajectory")
    trajs = [np.asarray(x, dtype=np.float64) for x in trajectories]
    trajs = [x[0] if x.ndim == 3 and x.shape[0] == 1 else x for x in trajs]
    S = teacher.spec.nstate
    for x in trajs:
        if x.ndim != 2 or x.shape[1] != S or x.shape[0] != trajs[0].shape[0]:
            raise RenderError(
                f"trajectories must be (T+1, {S}) arrays of one length, got "
                f"{[tuple(t.shape) for t in trajs]}"
            )
    if reference is not None and not 0 <= reference < len(trajs):
        raise RenderError(f"reference panel {reference} out of range")
    dt_super = teacher.spec.dt_super if dt_super is None else float(dt_super)
    vel = teacher.velocity_pairs()
    quats = teacher.quaternion_index()
    times, frames = interpolate(np.stack(trajs), dt_super, fps, method, vel, quats)  # (N, F, S)
    bad = ~np.isfinite(frames).all(axis=-1)  # a diverged rollout: hold its last finite pose
    for i in range(len(trajs)):
        for k in np.flatnonzero(bad[i]):
            frames[i, k] = frames[i, k - 1] if k else trajs[0][0]
    to_qpos = None if springs else qpos_map(teacher)
    fixed = teacher.fixed_frame
    pts = np.asarray(teacher.points(frames))  # (N, F, P, 3)
    follow = None
    if camera is None and not fixed and not springs:
        # a camera that follows the body: fitted to one pose at the origin, then moved along
        # with the centre of the (reference) panel's key points, smoothed over ~0.3 s
        pose = to_qpos(trajs[0][0])[None]
        camera = fit_camera(model, pose, aspect=width / height, azimuth=135.0, elevation=-20.0)
        camera = dataclasses.replace(camera, distance=camera.distance * 1.4)
        ref = 0 if reference is None else reference
        centre = pts[ref].mean(axis=1)  # (F, 3)
        k = max(1, round(0.3 * fps))
        pad = np.concatenate([np.repeat(centre[:1], k, 0), centre, np.repeat(centre[-1:], k, 0)])
        kernel = np.ones(2 * k + 1) / (2 * k + 1)
        follow = np.stack([np.convolve(pad[:, j], kernel, "valid") for j in range(3)], -1)
    elif camera is None and not springs:
        poses = to_qpos(frames).reshape(-1, model.nq)[:: max(1, frames.shape[1] // 60)]
        if fixed:
            typical = to_qpos(teacher.sample_states(np.random.default_rng(0), 64))
            poses = np.concatenate([poses, typical])
        camera = fit_camera(model, poses, aspect=width / height)
    err = None
    if reference is not None and len(trajs) > 1:
        err = point_error(teacher, frames, frames[reference][None])  # (N, F)
    radius = teacher.spec.length / 30
    name = title or teacher.spec.name
    compared = [i for i in range(len(trajs)) if err is not None and i != reference]
    n_frames = len(times)
    composer = _Composer(len(trajs), width, height)
    t0 = time.perf_counter()

    def captions(k: int, t: float) -> tuple[list[str], str]:
        labs = [
            f"{lab} (grey: {labels[reference]})" if i in compared and not springs else lab
            for i, lab in enumerate(labels)
        ]
        caption = f"{name}   t = {t:.2f} s"
        if len(compared) == 1:
            caption += f"   point error {100 * err[compared[0], k]:.2f} % of length"
        elif compared:
            for i in compared:
                labs[i] += f": error {100 * err[i, k]:.2f} %"
            caption += f"   point error vs {labels[reference]}, % of length"
        return labs, caption

    def spring_iter() -> Iterator[np.ndarray]:
        from .springs import spring_frames

        rows = spring_frames(
            teacher,
            list(frames),
            [""] * len(trajs),
            width=width,
            height=height,
            reference=reference or 0,
            goal=goal,
        )
        for k, (t, row) in enumerate(zip(times, rows, strict=True)):
            panels = [row[:, i * width : (i + 1) * width] for i in range(len(trajs))]
            yield composer(panels, *captions(k, t))
            if progress_fn is not None:
                progress_fn(k + 1, n_frames)

    def frames_iter() -> Iterator[np.ndarray]:
        if springs:
            yield from spring_iter()
            return
        with SceneRenderer(model, width, height, camera, to_qpos=to_qpos) as r:
            for k, t in enumerate(times):
                if follow is not None:
                    r.look_at(follow[k])
                panels = []
                for i in range(len(trajs)):
                    mk: list[Marker] = []
                    ghost = frames[reference, k] if i in compared else None
                    if markers:
                        r.set_state(frames[i, k])
                        mk += [(p, 1.4 * radius, ANCHOR_RGBA) for p in r.anchors()]
                        mk += [(p, radius, POINT_RGBA) for p in pts[i, k]]
                        if ghost is not None:
                            mk += [(p, radius, GHOST_RGBA) for p in pts[reference, k]]
                    r.update_scene(frames[i, k], mk, ghost, GHOST_RGBA)
                    if goal is not None:
                        r.add_ghost(goal, GOAL_RGBA)
                    if decorate is not None:
                        decorate(r, i, k)
                    panels.append(r.draw())
                yield composer(panels, *captions(k, t))
                if progress_fn is not None:
                    progress_fn(k + 1, n_frames)

    out = write_video(frames_iter(), path, fps)
    seconds = time.perf_counter() - t0
    fw, fh = len(trajs) * width, height + composer.band
    res = {
        "path": str(out),
        "frames": int(n_frames),
        "fps": float(fps),
        "seconds": float(times[-1]),
        "width": fw + (fw % 2 if out.suffix == ".mp4" else 0),
        "height": fh + (fh % 2 if out.suffix == ".mp4" else 0),
        "panels": list(labels),
        "render_seconds": seconds,
        "frames_per_second": n_frames / seconds,
        "renderer": (
            "matplotlib 3-D (the body's surface triangles, shaded)"
            if springs
            else f"MuJoCo offscreen (OpenGL via {os.environ.get('MUJOCO_GL', 'default')})"
        ),
    }
    if compared:
        res["max_error"] = {labels[i]: float(np.max(err[i])) for i in compared}
        res["final_error"] = {labels[i]: float(err[i, -1]) for i in compared}
    return res


def render_comparison(
    emulator,
    path: str | os.PathLike,
    *,
    seconds: float = 2.0,
    fps: float = 30.0,
    with_teacher: bool = True,
    seed: int = HELD_OUT_SEED,
    width: int = 400,
    height: int = 400,
    method: str = "cubic",
    progress_fn: Callable[[int, int], None] | None = None,
) -> dict:
    """Video of ``emulator`` beside its teacher from the same held-out initial state, controls
    and forces (``evaluate.held_out(teacher, 1, T, seed)``), or of the emulator alone
    (``with_teacher=False``: the teacher is not simulated, there is no error to show).

    Returns ``render_trajectories``' dict plus model, seed and super_steps.
    """
    check_video_path(path)
    if seconds <= 0 or fps <= 0:
        raise RenderError("seconds and fps must be positive")
    if width < 16 or height < 16:
        raise RenderError(f"panel size must be at least 16×16 pixels, got {width}×{height}")
    t = emulator.teacher
    if not _drawn_as_springs(t):
        check_renderable(t)
    check_held_out_seed(emulator, seed)
    T = max(1, round(seconds / t.spec.dt_super))
    s0, u, f = held_out(t, 1, T, seed)
    out = np.asarray(emulator.rollout(s0, u, f))[0]
    if with_teacher:
        trajs, labels, ref = [t.simulate(s0, u, f)[0], out], ["teacher", "emulator"], 0
    else:
        trajs, labels, ref = [out], ["emulator"], None
    res = render_trajectories(
        t,
        trajs,
        labels,
        path,
        fps=fps,
        method=method,
        width=width,
        height=height,
        reference=ref,
        progress_fn=progress_fn,
    )
    return {"model": t.spec.name, "seed": int(seed), "super_steps": T, **res}
