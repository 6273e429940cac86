"""The live viewer: its manifests, its server (one folder, loopback only) and, in headless
Chromium (Debian's package, driven by Playwright), the page itself: it loads without errors,
its emulator matches the Python rollout, and a held key changes what is drawn."""

from __future__ import annotations

import http.client
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import neuroanimator as na
from neuroanimator.errors import ConfigError
from neuroanimator.export import OnnxStep
from neuroanimator.export.viewer import (
    CHROMIUM_ARGS,
    ZOO,
    ViewerServer,
    app_dir,
    build_site,
    chromium_path,
    manifest,
    running,
)

CHROMIUM = chromium_path()
BUILT = (app_dir() / "index.html").is_file()
needs_app = pytest.mark.skipif(not BUILT, reason="the viewer is not built (make web)")
SHOTS = (
    Path(os.environ.get("NEUROANIMATOR_SHOTS", ""))
    if os.environ.get("NEUROANIMATOR_SHOTS")
    else None
)


@pytest.mark.parametrize("model", ZOO)
def test_manifest_is_consistent(model):
    emu = na.load(model)
    m = manifest(emu, model)
    sp = emu.spec
    P = len(m["point_names"])
    assert len(m["start"]) == sp.nstate and np.isfinite(m["start"]).all()
    assert np.asarray(m["start_points"]).shape == (P, 3)
    bounds = zip(sp.control_low, m["rest_controls"], sp.control_high, strict=True)
    assert all(lo <= x <= hi for lo, x, hi in bounds)
    for b in m["sketch"]["keys"]:
        assert 0 <= b["control"] < sp.ncontrol
        assert sp.control_low[b["control"]] <= b["value"] <= sp.control_high[b["control"]]
    n_all = P + len(m["sketch"].get("anchors", []))
    sk = m["sketch"]
    indices = [i for e in sk.get("links", []) for i in e] + sk.get("spheres", [])
    for s in sk.get("solids", []):
        indices += [s["points"][j] for tri in s["faces"] for j in tri]
    if "surface" in sk:
        faces = np.asarray(sk["surface"]["faces"])
        assert faces.shape[1] == 3
        indices += faces.ravel().tolist()
    assert indices and all(0 <= i < n_all for i in indices)
    clip = m["compare"]
    T = len(clip["controls"])
    assert T * sp.dt_super == pytest.approx(8.0, abs=sp.dt_super)
    assert np.asarray(clip["teacher_points"]).shape == (T + 1, P, 3)
    # the clip starts where the live mode starts
    np.testing.assert_allclose(clip["teacher_points"][0], m["start_points"], atol=1e-4)


def test_dolphin_surface_is_closed():
    """Every edge of the dolphin's surface is shared by an even number of faces (the flukes are
    two-sided sheets), so the drawn body has no holes."""
    m = manifest(na.load("dolphin"), "dolphin")
    edges: dict[tuple[int, int], int] = {}
    for a, b, c in m["sketch"]["surface"]["faces"]:
        for e in ((a, b), (b, c), (c, a)):
            k = tuple(sorted(e))
            edges[k] = edges.get(k, 0) + 1
    assert all(n % 2 == 0 for n in edges.values())
    assert {i for e in edges for i in e} == set(range(len(m["point_names"])))


# ---- the server ------------------------------------------------------------------------------
def _get(url_base: str, path: str) -> int:
    host, port = url_base.removeprefix("http://").rstrip("/").split(":")
    c = http.client.HTTPConnection(host, int(port), timeout=5)
    c.putrequest("GET", path, skip_host=False, skip_accept_encoding=True)
    c.endheaders()
    status = c.getresponse().status
    c.close()
    return status


def _other_address() -> str | None:
    """A non-loopback IPv4 address of this machine, if it has one."""
    try:
        out = subprocess.run(["hostname", "-I"], capture_output=True, text=True, timeout=5).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    addrs = [a for a in out.split() if "." in a and not a.startswith("127.")]
    return addrs[0] if addrs else None


def test_server_serves_only_its_folder(tmp_path):
    root = tmp_path / "site"
    root.mkdir()
    (root / "index.html").write_text("<p>hi</p>")
    (root / "sub").mkdir()
    (root / "sub" / "a.txt").write_text("a")
    (tmp_path / "secret.txt").write_text("no")
    os.symlink(tmp_path / "secret.txt", root / "link.txt")
    with running(root, 0) as srv:
        assert srv.server_address[0] == "127.0.0.1"
        assert _get(srv.url, "/") == 200
        assert _get(srv.url, "/sub/a.txt") == 200
        for bad in (
            "/../secret.txt",
            "/sub/../../secret.txt",
            "/%2e%2e/secret.txt",
            "/sub/%2E%2E/%2e%2e/secret.txt",
            "//etc/passwd",
            "/..%2fsecret.txt",
            "/link.txt",  # a symlink out of the folder
            "/sub\\..\\..\\secret.txt",
        ):
            assert _get(srv.url, bad) in (403, 404), bad
        other = _other_address()
        if other is not None:  # not reachable on another interface
            with pytest.raises(OSError):
                socket.create_connection((other, srv.server_address[1]), timeout=2).close()


def test_server_refuses_a_busy_port(tmp_path):
    with running(tmp_path, 0) as srv, pytest.raises(ConfigError, match="cannot listen"):
        ViewerServer(tmp_path, srv.server_address[1])


def test_build_site_needs_the_built_app(tmp_path, monkeypatch):
    monkeypatch.setattr("neuroanimator.export.viewer.app_dir", lambda: tmp_path / "missing")
    with pytest.raises(ConfigError, match="make web"):
        build_site(tmp_path / "site", ["pendulum"])


# ---- the page in a real browser ----------------------------------------------------------------
@pytest.fixture(scope="module")
def site(tmp_path_factory):
    if not BUILT:
        pytest.skip("the viewer is not built (make web)")
    return build_site(tmp_path_factory.mktemp("viewer"), ZOO)


@pytest.fixture(scope="module")
def browser(site):
    if CHROMIUM is None:
        pytest.skip("no chromium (Debian's package) installed")
    sync_api = pytest.importorskip("playwright.sync_api")
    with running(site, 0) as srv, sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=list(CHROMIUM_ARGS))
        yield b, srv.url
        b.close()


#: a page condition: at least this many seconds simulated since the last (re)start
SIMTIME = "parseFloat(document.getElementById('simtime').textContent)"
SIMULATED_S = SIMTIME + " >= {}"


def _problem(message) -> bool:
    """A console error or warning of the page's, not the GL driver's note that software
    compositing reads each WebGL frame back ("GPU stall due to ReadPixels", a performance
    message that CHROMIUM_ARGS's --disable-gpu-compositing brings with it)."""
    if message.type not in ("error", "warning"):
        return False
    return not ("GL Driver Message" in message.text and "Performance" in message.text)


def _open(browser, model: str, mode: str = "live"):
    b, url = browser
    page = b.new_page(viewport={"width": 1280, "height": 720})
    problems: list[str] = []
    page.on("console", lambda m: problems.append(m.text) if _problem(m) else None)
    page.on("pageerror", lambda e: problems.append(str(e)))
    t0 = time.perf_counter()
    page.goto(f"{url}?model={model}&mode={mode}")
    page.wait_for_function("document.body.dataset.ready === '1'", timeout=30000)
    return page, problems, time.perf_counter() - t0


@needs_app
@pytest.mark.parametrize("model", ZOO)
@pytest.mark.parametrize("mode", ["live", "compare"])
def test_page_runs_every_model(browser, model, mode):
    page, problems, _ = _open(browser, model, mode)
    # it animates: half a second simulated (waited for, not timed: the frame rate is the
    # viewer benchmark's business, and it falls on a machine busy with other tests)
    page.wait_for_function(SIMULATED_S.format(0.5), timeout=60000)
    api = page.evaluate(
        "({fps: window.neuroanimator.fps, ms: window.neuroanimator.stepMs, "
        "errors: window.neuroanimator.errors, t: document.getElementById('simtime').textContent,"
        " env: document.getElementById('envelope').textContent})"
    )
    assert problems == [] and api["errors"] == []
    # the shipped emulators carry an uncertainty model: the page shows where the motion is
    assert api["env"].split()[0] in ("inside", "outside"), api["env"]
    # a frame rate and a step time shown (how fast is `benchmarks/viewer.py`'s to measure:
    # beside another test file's workers the truck's step took 120-250 ms here, 20 alone)
    assert api["fps"] > 0 and 0 < api["ms"] < 1000
    if SHOTS is not None:
        SHOTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SHOTS / f"viewer-{model}-{mode}.png"))
    page.close()


@needs_app
def test_page_warns_outside_the_training_envelope(browser):
    """The page's envelope score of a step (what its warning shows) is Python's: at most 1 for
    a typical start, above 1 far outside the data."""
    emu = na.load("pendulum")
    t = emu.teacher
    inside = t.sample_states(np.random.default_rng(3), 1)[0]
    outside = inside.copy()
    outside[3:] = 60.0  # rad/s: far beyond typical use's 3-4 rad/s
    page, problems, _ = _open(browser, "pendulum")
    u, f = [0.0] * t.spec.ncontrol, [0.0] * t.spec.nforce
    scores = [
        page.evaluate(
            "([s, u, f]) => window.neuroanimator.step(s, u, f).then((o) => o.envelope)",
            [s.tolist(), u, f],
        )
        for s in (inside, outside)
    ]
    want = emu.rollout(
        np.stack([inside, outside]), np.zeros((2, 1, t.spec.ncontrol)), uncertainty=True
    ).envelope[:, 0]
    np.testing.assert_allclose(scores, want, rtol=1e-3)
    assert scores[0] <= 1.0 < scores[1]
    page.close()
    assert problems == []


@needs_app
@pytest.mark.parametrize("model", ["pendulum", "dolphin"])
def test_page_emulator_matches_python(browser, site, model):
    """A fixed control sequence through the page's emulator (onnxruntime-web) against the same
    ONNX file in onnxruntime and against the JAX rollout."""
    emu = na.load(model)
    t = emu.teacher
    T = round(2.0 / t.spec.dt_super)
    rng = np.random.default_rng(11)
    s0 = t.sample_states(rng, 1).astype(np.float32)
    u = np.clip(t.sample_controls(rng, 1, T), t.spec.control_low, t.spec.control_high)
    u = u.astype(np.float32)
    f = t.sample_forces(rng, 1, T).astype(np.float32)
    page, problems, _ = _open(browser, model)
    states = np.asarray(
        page.evaluate(
            "([s, u, f]) => window.neuroanimator.rollout(s, u, f)",
            [s0[0].tolist(), u[0].tolist(), f[0].tolist()],
        )
    )
    page.close()
    assert problems == []
    ort = OnnxStep(Path(site) / "models" / f"{model}.onnx").rollout(s0, u, f)[0]
    jax = emu.rollout(s0, u, f)[0]
    L = t.spec.length
    pts = lambda s: np.asarray(t.points(np.asarray(s, np.float64)))  # noqa: E731
    assert np.abs(pts(states) - pts(ort)).max() < 1e-4 * L
    assert np.abs(pts(states) - pts(jax)).max() < 1e-3 * L


@needs_app
def test_holding_a_key_changes_what_is_drawn(browser):
    page, problems, _ = _open(browser, "truck")
    page.wait_for_function(SIMULATED_S.format(1.5), timeout=60000)
    idle = np.asarray(page.evaluate("window.neuroanimator.drawnPoints()"))
    page.keyboard.press("r")
    page.keyboard.down("ArrowUp")
    # 1.5 s of simulated driving after the restart, however fast this machine draws it
    page.wait_for_function(SIMULATED_S.replace(">=", "<").format(0.5), timeout=60000)
    page.wait_for_function(SIMULATED_S.format(1.5), timeout=60000)
    shown = page.evaluate("document.getElementById('uo0').textContent")
    driven = np.asarray(page.evaluate("window.neuroanimator.drawnPoints()"))
    page.keyboard.up("ArrowUp")
    page.close()
    assert problems == []
    assert shown == "1.00"  # the control in use is on screen
    # standing still vs driving forward for 1.5 s: the drawn truck moved
    assert np.linalg.norm(driven.reshape(-1, 3).mean(0) - idle.reshape(-1, 3).mean(0)) > 0.5


@needs_app
def test_page_loads_fast(browser):
    page, problems, seconds = _open(browser, "pendulum")
    page.close()
    assert problems == []
    print(json.dumps({"first_load_s": seconds}))


@needs_app
def test_cli_view_serves_the_page(tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "COLUMNS": "200"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "neuroanimator.cli", "view", "pendulum", "--no-open", "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    try:
        line = ""
        deadline = time.time() + 120
        while "http://" not in line and time.time() < deadline:
            line = proc.stdout.readline()
        url = line[line.index("http://") :].split()[0]
        assert url.startswith("http://127.0.0.1:")
        assert _get(url, "/") == 200
        assert _get(url, "/models/pendulum.onnx") == 200
        assert _get(url, "/../etc/passwd") in (403, 404)
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    r = subprocess.run(
        [sys.executable, "-m", "neuroanimator.cli", "view", "no-such", "--no-open"],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode == 1 and "Traceback" not in r.stderr


@needs_app
def test_dragging_a_link_pushes_it(browser):
    """Pressing on the pendulum's last tip and dragging sideways applies a force to that link
    (shown by the page) and moves the drawn tip towards the mouse. The waits are on the page's
    simulated time, not on wall time: under a parallel suite's load the page runs late."""
    page, problems, _ = _open(browser, "pendulum")
    page.wait_for_function(SIMULATED_S.format(0.3), timeout=60000)
    still = np.asarray(page.evaluate("window.neuroanimator.drawnPoints()")).reshape(-1, 3)
    tip = page.evaluate("window.neuroanimator.screenOf(2)")
    page.mouse.move(tip["x"], tip["y"])
    page.mouse.down()
    page.mouse.move(tip["x"] + 150, tip["y"], steps=5)
    t0 = float(page.evaluate(SIMTIME))
    # the next super steps' force, before the tip catches up
    page.wait_for_function(SIMULATED_S.format(t0 + 0.15), timeout=60000)
    forces = page.evaluate("window.neuroanimator.forces")
    # half a second of pushing: the tip swings towards the mouse (a P-drag of 0.3-1 m from rest,
    # stepped on the emulator and on the teacher alike, has moved it +0.37 to +0.80 m by then,
    # near its first swing's crest)
    page.wait_for_function(SIMULATED_S.format(t0 + 0.5), timeout=60000)
    pushed = np.asarray(page.evaluate("window.neuroanimator.drawnPoints()")).reshape(-1, 3)
    t1 = float(page.evaluate(SIMTIME))
    page.mouse.up()
    page.close()
    assert problems == []
    assert forces[4] > 1.0 and forces[0] == forces[2] == 0.0, forces  # link 3's x force, only
    # the tip went the mouse's way (+x on screen)
    moved = pushed[2, 0] - still[2, 0]
    assert moved > 0.05, f"tip moved {moved:+.3f} m from {t0:.2f} s to {t1:.2f} s, forces {forces}"


def test_manifest_of_a_fitted_model(generic_emulator_dir):
    """A model made from an MJCF file gets the generic sketch (its key points) and sliders,
    never a zoo model's drawing, and a typical-use start."""
    emu = na.load(generic_emulator_dir)
    m = manifest(emu, "chain")
    P = len(m["point_names"])
    assert m["sketch"]["spheres"] == list(range(P)) and m["sketch"]["keys"] == []
    assert np.asarray(m["compare"]["teacher_points"]).shape[1:] == (P, 3)
