"""The live viewer: the emulators run in a web page (onnxruntime-web), drawn with three.js.

``build_site(root, models)`` assembles what the page needs in one folder: the built web app
(``web/``, built by ``make web`` into ``neuroanimator/viewer_app``), and per model its
exported super step (``onnx_step.py``) and a manifest (``models/NAME.json``): the spec, a start
state, how to draw the key points (boxes, links, spheres, the dolphin's surface), the key
bindings of the controls, and a precomputed teacher clip from the same start and controls for
the page's "compare" mode. ``serve(root)`` serves that folder, and nothing else, on 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import functools
import http.server
import json
import os
import shutil
import threading
import urllib.parse
from importlib import resources
from pathlib import Path

import numpy as np

from ..atomic import atomic_output
from ..errors import ConfigError

COMPARE_SEED = 3141592  # the compare clips' controls, never a training seed
COMPARE_SECONDS = 8.0
ZOO = ("pendulum", "truck", "lander", "dolphin")


def app_dir() -> Path:
    """The built web app shipped in the package (``make web`` builds it)."""
    return Path(str(resources.files("neuroanimator") / "viewer_app"))


def _require_app() -> Path:
    d = app_dir()
    if not (d / "index.html").is_file():
        raise ConfigError(
            f"the viewer is not built ({d} has no index.html): run `make web` (needs node and npm)"
        )
    return d


# ---- what the page draws and which keys drive what ------------------------------------------
def _hull_faces(points: np.ndarray) -> list[list[int]]:
    """Triangles of the convex hull of ``points`` (P, 3): a rigid body's box drawn as a solid."""
    from scipy.spatial import ConvexHull

    return ConvexHull(points).simplices.astype(int).tolist()


def _key(key: str, control: int, value: float, label: str) -> dict:
    return {"key": key, "control": control, "value": value, "label": label}


def _sketch_pendulum(teacher, p0: np.ndarray) -> dict:
    n = len(teacher.point_names)
    return {
        "up": [0, 0, 1],
        "anchors": [[0.0, 0.0, 0.0]],  # the pivot, drawn as point index n
        "links": [[n, 0]] + [[i, i + 1] for i in range(n - 1)],
        "spheres": list(range(n)),
        "ground": False,
        "follow": False,
        # dragging a link's tip with the mouse pushes that link: force components (x, z)
        "drag": {
            "plane": "xz",
            "points": list(range(n)),
            "forces": [[2 * i, 2 * i + 1] for i in range(n)],
        },
        "keys": [
            _key(k, j, v, f"motor {j + 1} {'+' if v > 0 else '−'}")
            for j, (a, b) in enumerate((("q", "a"), ("w", "s"), ("e", "d")))
            for k, v in ((a, 1.0), (b, -1.0))
        ],
    }


def _sketch_truck(teacher, p0: np.ndarray) -> dict:
    return {
        "up": [0, 0, 1],
        "solids": [{"points": list(range(8)), "faces": _hull_faces(p0[:8]), "color": "#d9822b"}],
        "ground": True,
        "follow": True,
        "keys": [
            _key("ArrowUp", 0, 1.0, "drive forward"),
            _key("ArrowDown", 0, -1.0, "reverse"),
            _key("ArrowLeft", 1, 1.0, "steer left"),
            _key("ArrowRight", 1, -1.0, "steer right"),
        ],
    }


def _sketch_lander(teacher, p0: np.ndarray) -> dict:
    hull = list(range(8))
    low = sorted(hull, key=lambda i: p0[i, 2])[:4]
    legs = []
    for foot in range(8, 12):  # each foot to the nearest lower hull corner
        legs.append([min(low, key=lambda i: np.linalg.norm(p0[i] - p0[foot])), foot])
    return {
        "up": [0, 0, 1],
        "solids": [{"points": hull, "faces": _hull_faces(p0[:8]), "color": "#c0c6cf"}],
        "links": legs,
        "spheres": list(range(8, 12)),
        "ground": True,
        "follow": True,
        "keys": [
            _key(" ", 0, 1.0, "main engine"),
            _key("ArrowUp", 0, 1.0, "main engine"),
            _key("a", 1, -1.0, "roll −"),
            _key("d", 1, 1.0, "roll +"),
            _key("w", 2, 1.0, "pitch +"),
            _key("s", 2, -1.0, "pitch −"),
            _key("q", 3, 1.0, "yaw +"),
            _key("e", 3, -1.0, "yaw −"),
        ],
    }


def _sketch_dolphin(teacher, p0: np.ndarray) -> dict:
    body = teacher.spring_body()
    muscles = (("q", 0), ("a", 1), ("w", 2), ("s", 3), ("e", 4), ("d", 5))
    return {
        "up": [0, 0, 1],
        "surface": {"faces": np.asarray(body.faces).astype(int).tolist(), "color": "#5b7a99"},
        "ground": False,
        "water": True,
        "follow": True,
        "keys": [_key(k, j, 1.0, f"{teacher.spec.control_names[j]} muscle") for k, j in muscles],
    }


def _sketch_points(teacher, p0: np.ndarray) -> dict:
    """Any other model (a fitted MJCF file): its key points as spheres; controls by slider."""
    return {
        "up": [0, 0, 1],
        "spheres": list(range(len(p0))),
        "ground": True,
        "follow": True,
        "keys": [],
    }


def _zoo_model(teacher) -> str | None:
    """The zoo model a teacher is (a registered one), or None (a model made from a file, even
    one whose file is named like a zoo model)."""
    rec = teacher.record()
    return rec["name"] if rec.get("kind") == "registered" and rec["name"] in ZOO else None


_SKETCHES = {
    "pendulum": _sketch_pendulum,
    "truck": _sketch_truck,
    "lander": _sketch_lander,
    "dolphin": _sketch_dolphin,
}


def _start(emulator) -> tuple[np.ndarray, np.ndarray]:
    """A start state and the controls held when no key is pressed: the model's default control
    task's start and nominal plan where it has one, else a typical-use start and zero
    controls (within bounds)."""
    from ..control.tasks import get_task

    t = emulator.teacher
    sp = t.spec
    low, high = np.asarray(sp.control_low), np.asarray(sp.control_high)
    if _zoo_model(t):
        task = get_task(sp.name)
        rest = np.asarray(task.nominal if task.nominal is not None else np.zeros(sp.ncontrol))
        return task.start_state(), np.clip(rest, low, high)
    s0 = t.sample_states(np.random.default_rng(COMPARE_SEED), 1)[0]
    return s0, np.clip(np.zeros(sp.ncontrol), low, high)


def manifest(emulator, name: str) -> dict:
    """What the page needs to run and draw ``emulator`` (besides its ONNX file)."""
    t = emulator.teacher
    sp = t.spec
    s0, rest = _start(emulator)
    p0 = np.asarray(t.points(s0[None]))[0]
    sketch = _SKETCHES.get(_zoo_model(t), _sketch_points)(t, p0)
    # the compare clip: the teacher from the same start under typical-use controls
    T = max(1, round(COMPARE_SECONDS / sp.dt_super))
    rng = np.random.default_rng(COMPARE_SEED)
    u = np.clip(t.sample_controls(rng, 1, T), sp.control_low, sp.control_high)
    f = np.zeros((1, T, sp.nforce))
    clip = t.simulate(s0[None], u, f)
    return {
        "name": name,
        "model": sp.name,
        "onnx": f"{name}.onnx",
        "dt_super": sp.dt_super,
        "length": sp.length,
        "state_names": list(sp.state_names),
        "control_names": list(sp.control_names),
        "control_low": list(sp.control_low),
        "control_high": list(sp.control_high),
        "force_names": list(sp.force_names),
        "force_scale": list(sp.force_scale),
        "point_names": list(t.point_names),
        "start": s0.astype(np.float32).tolist(),
        "start_points": p0.round(5).tolist(),
        "rest_controls": rest.tolist(),
        "sketch": sketch,
        "compare": {
            "seed": COMPARE_SEED,
            "controls": u[0].round(6).tolist(),
            "teacher_points": np.asarray(t.points(clip[0])).round(5).tolist(),
            "teacher": f"{type(t).__name__} simulator, precomputed",
        },
    }


def build_site(root: str | os.PathLike, models=ZOO, progress=None) -> Path:
    """Assemble the viewer in ``root``: the built app plus, per model (a shipped name or an
    emulator directory), ``models/NAME.onnx`` and ``models/NAME.json``, and
    ``models/index.json`` listing them. ``progress(name)`` is called before each model."""
    from ..emulator.io import load
    from .onnx_step import export_onnx

    app = _require_app()
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    shutil.copytree(app, root, dirs_exist_ok=True)
    mdir = root / "models"
    mdir.mkdir(exist_ok=True)
    names = []
    for m in models:
        if progress is not None:
            progress(str(m))
        emu = load(m)
        name = emu.spec.name if str(m) in ZOO else Path(str(m)).name or emu.spec.name
        name = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
        if name in names:  # two directories of the same name
            name = f"{name}-{len(names)}"
        # the page steps one sample at a time: a graph for batch 1 has no shape arithmetic;
        # optimized here, so that the page's session starts with no optimization pass
        export_onnx(emu, mdir / f"{name}.onnx", source=str(m), batch=1, optimize=True)
        (mdir / f"{name}.json").write_text(json.dumps(manifest(emu, name)))
        names.append(name)
    (mdir / "index.json").write_text(json.dumps({"models": names}))
    return root


# ---- the server: one folder, loopback only ------------------------------------------------
class _Handler(http.server.SimpleHTTPRequestHandler):
    """Serves files under ``directory`` only: a request path with ``..`` segments, an absolute
    path inside it (``//etc``), a backslash or a NUL is refused with 403 before any file is
    looked up, and what it names must resolve inside the folder (symlinks included)."""

    def log_message(self, format, *args):  # quiet: the CLI prints the address once
        pass

    def end_headers(self):
        self.send_header("Cache-Control", "no-cache")
        self.send_header("X-Content-Type-Options", "nosniff")
        super().end_headers()

    def _refused(self) -> bool:
        raw = self.path.split("?", 1)[0].split("#", 1)[0]
        path = urllib.parse.unquote(raw)
        segments = path.split("/")
        bad = (
            not path.startswith("/")
            or path.startswith("//")
            or "\\" in path
            or "\x00" in path
            or any(s in ("..", ".") for s in segments)
        )
        if not bad:
            root = Path(self.directory).resolve()
            target = (root / path.lstrip("/")).resolve()
            bad = target != root and root not in target.parents
        if bad:
            self.send_error(403, "outside the viewer's folder")
        return bad

    def do_GET(self):
        if not self._refused():
            super().do_GET()

    def do_HEAD(self):
        if not self._refused():
            super().do_HEAD()


class ViewerServer(http.server.ThreadingHTTPServer):
    """An HTTP server of one folder on 127.0.0.1 (never another interface)."""

    daemon_threads = True

    def __init__(self, root: str | os.PathLike, port: int = 0):
        self.root = Path(root).resolve()
        handler = functools.partial(_Handler, directory=str(self.root))
        try:
            super().__init__(("127.0.0.1", int(port)), handler)
        except OSError as e:
            raise ConfigError(f"cannot listen on 127.0.0.1:{port}: {e.strerror or e}") from None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}/"


@contextlib.contextmanager
def running(root: str | os.PathLike, port: int = 0):
    """Serve ``root`` in a background thread for the duration of the block; yields the
    server (``server.url``)."""
    server = ViewerServer(root, port)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()


# ---- screenshots (the demo page shows them) ----------------------------------------------------
def chromium_path() -> str | None:
    """Debian's Chromium, the browser the tests and screenshots use (none is downloaded)."""
    return shutil.which("chromium") or shutil.which("chromium-browser")


# WebGL on SwiftShader (this machine has no GPU), and the page composited in software, as
# Chromium does where it finds no usable GPU: compositing through SwiftShader as well took
# 1.4-1.8 of the 2 cores at 60 Hz for any scene (benchmarks/viewer.py, 2026-12-20).
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-gpu-compositing",
)


def screenshots(
    out_dir: str | os.PathLike,
    models=ZOO,
    *,
    size: tuple[int, int] = (1280, 720),
    mode: str = "compare",
    seconds: float = 2.0,
) -> dict[str, str]:
    """PNG screenshots ``out_dir/viewer-NAME.png`` of the page running each model for
    ``seconds`` in ``mode``, taken in headless Chromium. Returns {name: path}.

    Raises:
        ConfigError: the viewer is not built, or no Chromium or Playwright is installed.
    """
    import tempfile

    exe = chromium_path()
    if exe is None:
        raise ConfigError("no Chromium installed (apt-get install chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise ConfigError("screenshots need playwright (pip install playwright)") from None
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    shots: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="neuroanimator-view-") as root:
        build_site(root, models)
        names = json.loads((Path(root) / "models" / "index.json").read_text())["models"]
        with running(root, 0) as server, sync_playwright() as p:
            browser = p.chromium.launch(executable_path=exe, args=list(CHROMIUM_ARGS))
            try:
                page = browser.new_page(viewport={"width": size[0], "height": size[1]})
                for name in names:
                    page.goto(f"{server.url}?model={name}&mode={mode}")
                    page.wait_for_function("document.body.dataset.ready === '1'", timeout=60000)
                    page.wait_for_timeout(int(1000 * seconds))
                    path = out_dir / f"viewer-{name}.png"
                    with atomic_output(path, ".png") as tmp:
                        page.screenshot(path=str(tmp))
                    shots[name] = str(path)
            finally:
                browser.close()
    return shots
