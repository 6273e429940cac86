"""Rendering: videos decode with the expected frames, size and motion; the CLI's render command;
one-line errors (bad file name, no OpenGL, a model that cannot be drawn); the plots; the demo
page links only files that exist."""

from __future__ import annotations

import json
import types
from pathlib import Path

import imageio_ffmpeg
import numpy as np
import pytest
from PIL import Image
from test_cli import cli  # the one subprocess runner of the CLI tests

import neuroanimator as na
from neuroanimator.demo import shipped
from neuroanimator.evaluate import held_out
from neuroanimator.render import RenderError
from neuroanimator.render.plots import plot_error_vs_horizon, plot_training_curves
from neuroanimator.render.scene import check_renderable, gl_context
from neuroanimator.render.video import check_video_path, render_comparison, render_trajectories

pytestmark = pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # ffmpeg subprocesses
needs_zoo = pytest.mark.skipif("pendulum" not in shipped(), reason="no shipped pendulum emulator")
PNG = b"\x89PNG\r\n\x1a\n"


def read_mp4(path: Path) -> tuple[dict, np.ndarray]:
    """(metadata, frames (F, H, W, 3)) of a video, decoded by ffmpeg."""
    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    frames = np.stack([np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in gen])
    return meta, frames


def assert_moves(frames: np.ndarray, panel_height: int) -> None:
    """The picture (above the caption band) changes over the clip, and not only by noise."""
    pics = frames[:, :panel_height].astype(np.int16)
    steps = np.abs(np.diff(pics, axis=0)).mean(axis=(1, 2, 3))
    assert (steps > 0.05).sum() >= len(steps) // 2, steps
    assert np.abs(pics[-1] - pics[0]).max() > 100


@needs_zoo
def test_side_by_side_mp4_decodes_with_expected_frames_size_and_motion(tmp_path):
    emu = na.load("pendulum")
    out = tmp_path / "clip.mp4"
    res = render_comparison(emu, out, seconds=0.5, fps=10, width=96, height=80)
    assert res["frames"] == 6  # t = 0, 0.1, ..., 0.5
    assert res["panels"] == ["teacher", "emulator"]
    assert 0 <= res["max_error"]["emulator"] < 1
    meta, frames = read_mp4(out)
    assert meta["codec"] == "h264"
    assert frames.shape[0] == 6
    assert meta["size"] == (res["width"], res["height"]) == (2 * 96, res["height"])
    assert res["height"] >= 80 and res["height"] % 2 == 0
    assert_moves(frames, 80)
    # both panels show the pendulum (not the flat background) in the first frame
    for panel in (frames[0, :80, :96], frames[0, :80, 96:]):
        assert panel.std() > 5
    assert [p.name for p in tmp_path.iterdir()] == ["clip.mp4"]  # no temporary file left


def test_teacher_trajectories_to_gif(tmp_path):
    """render_trajectories on two teacher rollouts (the controller case): a GIF, one label per
    panel, the error against the reference panel."""
    t = na.models.make("pendulum")
    s0, u, f = held_out(t, 1, 6, seed=5)
    a = t.simulate(s0, u, f)[0]
    b = t.simulate(s0, np.zeros_like(u), f)[0]
    out = tmp_path / "two.gif"
    seen = []
    res = render_trajectories(
        t,
        [a, b],
        ["given", "no control"],
        out,
        fps=20,
        width=64,
        height=48,
        progress_fn=lambda k, n: seen.append((k, n)),
    )
    n = res["frames"]
    assert n == 7 and seen[-1] == (n, n)  # 0.3 s at 20 frames/s
    assert res["final_error"]["no control"] > 0
    with Image.open(out) as im:
        assert im.n_frames == n
        assert im.size == (res["width"], res["height"]) == (128, res["height"])
        frames = []
        for k in range(n):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")))
    assert_moves(np.stack(frames), 48)


def test_bad_file_name_and_unrenderable_models(tmp_path, monkeypatch):
    for bad in ("clip.avi", "clip", "clip.mp4.tmp"):
        with pytest.raises(RenderError, match=r"\.mp4 or \.gif"):
            check_video_path(tmp_path / bad)
    t = na.models.make("pendulum")
    x = np.zeros((3, t.spec.nstate))
    with pytest.raises(RenderError, match=r"\.mp4 or \.gif"):
        render_trajectories(t, [x], ["a"], tmp_path / "clip.webm")
    with pytest.raises(RenderError, match="one label per trajectory"):
        render_trajectories(t, [x, x], ["a"], tmp_path / "clip.mp4")
    toy = types.SimpleNamespace(
        spec=types.SimpleNamespace(name="toy", nstate=2), mujoco_model=lambda: None
    )
    with pytest.raises(RenderError, match="MuJoCo-backed"):
        check_renderable(toy)
    monkeypatch.setenv("MUJOCO_GL", "nonsense")
    with pytest.raises(RenderError, match="MUJOCO_GL='nonsense'"):
        gl_context(8, 8)
    monkeypatch.setenv("MUJOCO_GL", "egl")
    import mujoco.egl

    def no_egl(*a, **k):
        raise RuntimeError("Cannot initialize a EGL device display")

    monkeypatch.setattr(mujoco.egl, "GLContext", no_egl)
    with pytest.raises(RenderError, match="needs EGL .* MUJOCO_GL=osmesa") as e:
        gl_context(8, 8)
    assert "\n" not in str(e.value)
    assert list(tmp_path.iterdir()) == []


@needs_zoo
def test_cli_render(tmp_path):
    r = cli(
        "render",
        "pendulum",
        "--out",
        "e.mp4",
        "--no-teacher",
        "--seconds",
        "0.3",
        "--fps",
        "10",
        "--width",
        "64",
        "--height",
        "64",
        "--json",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["panels"] == ["emulator"] and "max_error" not in res
    meta, frames = read_mp4(tmp_path / "e.mp4")
    assert len(frames) == res["frames"] == 4 and meta["size"] == (64, res["height"])
    r = cli("render", "pendulum", "--out", "x.avi", cwd=tmp_path)
    assert r.returncode == 1
    assert r.stderr.strip().startswith("error:") and len(r.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.mp4"]


def test_plots(tmp_path):
    acc = {
        "model": "toy",
        "horizons_s": [0.25, 0.5, 1.0],
        "median": [0.01, 0.02, 0.05],
        "p90": [0.03, 0.06, 0.2],
        "teacher_sensitivity_median": [1e-6, 2e-6, 5e-6],
        "teacher_sensitivity_p90": [2e-6, 4e-6, 9e-6],
        "n_trajectories": 8,
        "perturbation": 1e-6,
    }
    p = plot_error_vs_horizon(acc, tmp_path / "err.png")
    assert p.read_bytes()[:8] == PNG
    hist = [{"epoch": k, "train_loss": 1 / k, "val_loss": 1.2 / k} for k in range(1, 6)]
    p = plot_training_curves([("stage 1", hist), ("stage 2", hist)], tmp_path / "tr.png")
    assert p.read_bytes()[:8] == PNG


@needs_zoo
def test_cli_control_video_shows_the_goal_in_green(tmp_path):
    r = cli(
        "control", "pendulum", "--task", "reach", "--iterations", 50, "--restarts", 2,
        "--out", "C", "--video", "--json", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    _, frames = read_mp4(tmp_path / "C" / "control.mp4")
    assert res["video"].endswith("control.mp4") and len(frames) > 10
    f = frames[0].astype(int)  # at the start the pendulum hangs; the goal (an L) is elsewhere
    green = (f[..., 1] > f[..., 0] + 40) & (f[..., 1] > f[..., 2] + 40)
    assert green.sum() > 200, green.sum()  # the goal pose, drawn in both panels
