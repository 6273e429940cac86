"""The live viewer in headless Chromium: first load, frame rate and the emulator's step time in
the page, per zoo model; and the exported step in onnxruntime (Python) beside it.

    .venv/bin/python benchmarks/viewer.py [--seconds 3] [--models pendulum,dolphin]

Prints JSON. ``fps`` is measured at the display's pace (headless Chromium paces frames at
60 Hz); ``fps_unpaced`` with Chromium's frame-rate limit off, which shows how much headroom a
frame has (software rendering, SwiftShader, on this machine's CPU cores). ``step_ms`` is the
median time of one ``session.run`` of the super step in the page (onnxruntime-web, WebAssembly,
one thread), ``onnxruntime_us`` the same ONNX file's step from Python (onnxruntime, CPU).

Where the frames go, display-paced: ``frame_ms_p50`` / ``frame_ms_p90`` (intervals between
animation frames), ``frames_late`` (the share of intervals longer than 1.5 display frames: a
frame missed), and ``cpu_cores``, the CPU time Chromium's processes took per second of the
measurement, by process type (``gpu-process`` rasterizes and composites, in software here;
``renderer`` runs the page's JavaScript and the emulator). Unpaced, Chromium runs animation
frames without producing each one on screen, so ``fps_unpaced`` bounds the page's own work per
frame, not the rendering's.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from neuroanimator.export import OnnxStep
from neuroanimator.export.viewer import CHROMIUM_ARGS, ZOO, build_site, chromium_path, running

# the animation frames' timestamps (ms) over ``ms`` milliseconds
_FRAME_TIMES = """(ms) => new Promise((done) => {
  const t = [];
  const tick = (now) => {
    t.push(now);
    if (now - t[0] < ms) requestAnimationFrame(tick); else done(t);
  };
  requestAnimationFrame(tick);
})"""


def _browser_cpu() -> dict[str, float]:
    """CPU seconds (user + system) so far of this process's Chromium descendants, by type."""
    out: dict[str, float] = {}
    for p in psutil.Process().children(recursive=True):
        try:
            cmd = p.cmdline()
            if not cmd or "chrom" not in Path(cmd[0]).name.lower():
                continue
            kind = next((a[7:] for a in cmd if a.startswith("--type=")), "browser")
            c = p.cpu_times()
            out[kind] = out.get(kind, 0.0) + c.user + c.system
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            continue
    return out


def _page_figures(browser, url: str, model: str, seconds: float) -> dict:
    page = browser.new_page(viewport={"width": 1280, "height": 720})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    t0 = time.perf_counter()
    page.goto(f"{url}?model={model}")
    page.wait_for_function("document.body.dataset.ready === '1'", timeout=60000)
    load = time.perf_counter() - t0
    page.wait_for_timeout(1000)  # warm up
    c0, t1 = _browser_cpu(), time.perf_counter()
    times = np.asarray(page.evaluate(_FRAME_TIMES, 1000 * seconds))
    c1, wall = _browser_cpu(), time.perf_counter() - t1
    step_ms = page.evaluate("window.neuroanimator.stepMs")
    page.close()
    dt = np.diff(times)
    return {
        "first_load_s": load,
        "fps": 1000 * len(dt) / (times[-1] - times[0]),
        "frame_ms_p50": float(np.median(dt)),
        "frame_ms_p90": float(np.percentile(dt, 90)),
        "frames_late": float(np.mean(dt > 1.5 * 1000 / 60)),
        "cpu_cores": {k: round((v - c0.get(k, 0.0)) / wall, 2) for k, v in c1.items()},
        "step_ms": step_ms,
        "errors": errors,
    }


def _onnxruntime_us(path: Path, nstate: int, ncontrol: int, nforce: int, n: int = 2000) -> float:
    run = OnnxStep(path)
    s = np.zeros((1, nstate), np.float32)
    u = np.zeros((1, ncontrol), np.float32)
    f = np.zeros((1, nforce), np.float32)
    for _ in range(100):
        run.step(s, u, f)
    t = time.perf_counter()
    for _ in range(n):
        run.step(s, u, f)
    return (time.perf_counter() - t) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--models", default=",".join(ZOO))
    args = ap.parse_args()
    models = args.models.split(",")
    exe = chromium_path()
    if exe is None:
        raise SystemExit("error: no Chromium installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    out: dict = {"machine": platform.processor() or platform.machine(), "models": {}}
    with tempfile.TemporaryDirectory() as root:
        build_site(root, models)
        with running(root, 0) as server, sync_playwright() as p:
            paced = p.chromium.launch(executable_path=exe, args=list(CHROMIUM_ARGS))
            unpaced = p.chromium.launch(
                executable_path=exe,
                args=[*CHROMIUM_ARGS, "--disable-frame-rate-limit", "--disable-gpu-vsync"],
            )
            for m in models:
                r = _page_figures(paced, server.url, m, args.seconds)
                r["fps_unpaced"] = _page_figures(unpaced, server.url, m, args.seconds)["fps"]
                spec = json.loads((Path(root) / "models" / f"{m}.json").read_text())
                r["onnxruntime_us"] = _onnxruntime_us(
                    Path(root) / "models" / f"{m}.onnx",
                    len(spec["state_names"]),
                    len(spec["control_names"]),
                    len(spec["force_names"]),
                )
                out["models"][m] = r
            paced.close()
            unpaced.close()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
