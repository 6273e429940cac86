"""The main job: every shipped emulator against its teacher — speed, error, pictures, a video,
and a page (``index.html``) that shows them all."""

from __future__ import annotations

import datetime
import html
import os
import platform
from pathlib import Path

import numpy as np

from .atomic import atomic_output
from .bench import bench
from .emulator.interpolate import interpolate
from .emulator.io import library_versions, load, zoo_path
from .evaluate import HELD_OUT_SEED, evaluate, held_out, uncertainty_table
from .models import names
from .render.errors import RenderError
from .render.plots import plot_error_vs_horizon, plot_point_paths, plot_training_curves


def shipped() -> list[str]:
    """Models with a pretrained emulator in the zoo."""
    return [n for n in names() if (zoo_path(n) / "emulator.json").is_file()]


def training_histories(metadata: dict) -> list[tuple[str, list[dict]]]:
    """Per-epoch training records of an emulator and of the runs it was fine-tuned from
    (earliest first), where its metadata holds them (``history`` lists); often none."""
    stages, md = [], metadata
    while isinstance(md, dict):
        h = md.get("history")
        if isinstance(h, list) and h and all(isinstance(r, dict) and "val_loss" in r for r in h):
            stages.append(h)
        md = md.get("previous_training")
    stages.reverse()
    return [(f"stage {i + 1}" if len(stages) > 1 else "training", h) for i, h in enumerate(stages)]


def run_demo(
    out_dir: str | os.PathLike = "demo-output",
    console=None,
    seconds: float = 2.0,
    n_trajectories: int = 128,
    repeats: int = 3,
    *,
    bench_steps: int = 40,
    video: bool = True,
    fps: float = 30.0,
    video_size: tuple[int, int] = (400, 400),
    viewer: bool = True,
    control: bool = True,
    baseline_s: float = 4.0,
    control_iterations: int | None = None,
) -> dict:
    """For each shipped emulator: one held-out rollout by teacher and emulator, plotted and
    rendered side by side (``seconds`` long, ``fps`` frames/s, panels of ``video_size`` =
    (width, height) pixels); the accuracy protocol on ``n_trajectories`` held-out rollouts,
    plotted against the horizon; the speed protocol (``bench``: ``repeats`` repeats over
    ``bench_steps`` super steps); training curves where the emulator's
    metadata has them; with ``control``, the model's default control task solved through the
    emulator by its own method (``control.solve``, seed 0), judged on the teacher, and a clip of
    the teacher under those controls with the goal drawn, and, with ``baseline_s`` > 0, the
    search baselines (CMA-ES, simulated annealing) on the teacher for that long together,
    their objectives plotted against time beside the gradient method's (``control_iterations``:
    optimizer steps of the first plan, a quarter of them per MPC re-plan; None: what
    ``neuroanimator control`` runs); with ``viewer``,
    screenshots of the live viewer (``neuroanimator view``) in headless Chromium where it is
    installed; and
    ``out_dir/index.html`` showing it all, a summary table first.

    Returns:
        {model name: {"plot", "error_plot", "training_plot", "video", "accuracy", "speed",
        "control", "page"}}: paths of the files written (None where there is nothing), the video's
        ``render_trajectories`` dict (or {"error": message} where rendering is not possible),
        ``evaluate``'s and ``bench``'s dicts, and the path of the page.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    for name in shipped():
        emu = load(name)
        t = emu.teacher
        T = max(1, round(seconds / t.spec.dt_super))
        s0, u, f = held_out(t, 1, T, HELD_OUT_SEED + 17)
        ref = t.simulate(s0, u, f)
        out = emu.rollout(s0, u, f)
        # paths drawn at 60 frames/s from the super steps (cubic Hermite on the velocities)
        frames = [
            interpolate(
                x[0], t.spec.dt_super, 60.0, "cubic", t.velocity_pairs(), t.quaternion_index()
            )[1]
            for x in (ref, out)
        ]
        png = plot_point_paths(
            np.asarray(t.points(frames[0])),
            np.asarray(t.points(frames[1])),
            out_dir / f"{name}_paths.png",
            title=f"{name}: {seconds:g} s held-out rollout, 60 fps",
            labels=t.point_names or None,
            dt=1 / 60,
        )
        vid: dict | None = None
        if video:
            from .render.video import render_trajectories

            try:
                vid = render_trajectories(
                    t,
                    [ref[0], np.asarray(out)[0]],
                    ["teacher", "emulator"],
                    out_dir / f"{name}.mp4",
                    fps=fps,
                    width=video_size[0],
                    height=video_size[1],
                )
            except RenderError as e:  # no OpenGL here, or a model that cannot be drawn yet
                vid = {"error": str(e)}
                if console is not None:
                    console.print(f"[yellow]no video of {name}:[/] {e}", highlight=False)
        acc = evaluate(emu, n_trajectories=n_trajectories, uncertainty=emu.uncertainty is not None)
        err_png = plot_error_vs_horizon(acc, out_dir / f"{name}_error.png")
        hist = training_histories(emu.metadata)
        curves = (
            plot_training_curves(hist, out_dir / f"{name}_training.png", title=f"{name}: training")
            if hist
            else None
        )
        spd = bench(emu, repeats=repeats, steps=bench_steps)
        ctl = (
            _control(
                emu, out_dir, name, fps, video_size, video, baseline_s, console, control_iterations
            )
            if control
            else None
        )
        results[name] = {
            "plot": str(png),
            "error_plot": str(err_png),
            "training_plot": str(curves) if curves else None,
            "video": vid,
            "accuracy": acc,
            "speed": spd,
            "emulator": _emulator_info(emu),
            "control": ctl,
            "description": t.describe(),
        }
        if console is not None:
            from rich.table import Table

            tab = Table(title=f"{name} — emulator vs teacher ({spd['teacher_config']})")
            tab.add_column("measure")
            tab.add_column("value", justify="right")
            tab.add_row("speedup, batch 1", f"{spd['speedup_batch1']:.1f}×")
            tab.add_row("speedup, batch 1024", f"{spd['speedup_batch1024']:.1f}×")
            for h, m, p in zip(acc["horizons_s"], acc["median"], acc["p90"], strict=True):
                tab.add_row(
                    f"point error at {h:g} s (median / p90)", f"{100 * m:.1f} % / {100 * p:.1f} %"
                )
            console.print(tab)
            files = [png, err_png] + ([curves] if curves else [])
            if vid and "path" in vid:
                files.append(vid["path"])
            console.print("files: " + ", ".join(str(p) for p in files), highlight=False)
    shots = _viewer_shots(out_dir, list(results), console) if viewer and results else {}
    page = write_index(out_dir, results, shots)
    for r in results.values():
        r["page"] = str(page)
    if console is not None:
        console.print(f"demo page: {page.resolve()}", highlight=False)
    return results


CONTROL_CLIP_FPS = 20.0


def _control(
    emu,
    out_dir: Path,
    name: str,
    fps: float,
    size,
    video: bool,
    baseline_s: float,
    console,
    iterations: int | None = None,
) -> dict:
    """The model's default task solved through the emulator, judged on the teacher; its clip
    (the teacher under the controls, the goal in green); the search baselines on the teacher,
    ``baseline_s`` seconds shared between them, and the objective of each against time."""
    import jax

    from .control import BASELINES, BaselineConfig, get_task, plan_for, solve
    from .render.plots import plot_control_objective

    task = get_task(emu.spec.name)
    plan = None
    if iterations is not None:
        n = max(1, iterations)
        plan = plan_for(task.closed_loop, iterations=n, replan_iterations=max(1, n // 4))
    sol = solve(emu, task, plan, key=jax.random.key(0))
    res = {"task": task.name, "description": task.description, **sol.summary(), "seed": 0}
    mpc = sol.method.endswith("-mpc")  # closed loop: gradient MPC or an iLQR law
    curves = [
        {
            "label": sol.method,
            "curve": "predicted at each re-plan" if mpc else "best restart",
            "t": sol.figures.get("history_s", []),
            "objective": sol.figures.get("history", []),
            "on": "emulator",
            "final": (sol.wall_s, sol.verdict.objective, sol.verdict.success),
        }
    ]
    res["baselines"] = []
    for method, search in BASELINES.items() if baseline_s > 0 else ():
        budget = baseline_s / len(BASELINES)
        base = search(emu.teacher, task, BaselineConfig(budget_s=budget, seed=0))
        res["baselines"].append(
            {
                "method": base.method,
                "success": bool(base.verdict.success),
                "objective": float(base.verdict.objective),
                "wall_s": float(base.wall_s),
                "teacher_evaluations": int(base.teacher_evaluations),
                "stopped_because": base.stopped_because,
                "budget_s": budget,
            }
        )
        t, obj = zip(*base.trace, strict=True) if base.trace else ((), ())
        curves.append(
            {
                "label": method,
                "curve": "best so far",
                "t": list(t),
                "objective": list(obj),
                "on": "teacher",
                "final": (base.wall_s, base.verdict.objective, base.verdict.success),
            }
        )
    res["objective_plot"] = str(
        plot_control_objective(
            curves, out_dir / f"{name}_control_objective.png", title=f"{name} {task.name}"
        )
    )
    if video:
        from .render.video import render_trajectories

        goal = None if task.target is None else np.asarray(task.target, dtype=np.float64)
        try:
            res["video"] = render_trajectories(
                emu.teacher,
                [sol.verdict.states],
                [f"teacher under the {sol.method} controls"],
                out_dir / f"{name}_control.mp4",
                fps=min(fps, CONTROL_CLIP_FPS),  # whole tasks, 6-12 s: fewer frames
                width=size[0],
                height=size[1],
                title=f"{name} {task.name}" + ("" if goal is None else "; green: the goal"),
                goal=goal,
            )
        except RenderError as e:
            res["video"] = {"error": str(e)}
    if console is not None:
        word = "success" if res["success"] else "failure"
        console.print(
            f"{name} {task.name} ({sol.method}): {word} on the teacher in {sol.wall_s:.1f} s",
            highlight=False,
        )
    return res


def _viewer_shots(out_dir: Path, names: list[str], console) -> dict:
    """Screenshots of the live viewer, or {"error": why} where they cannot be taken."""
    from .errors import ConfigError
    from .export.viewer import screenshots

    try:
        return {"shots": screenshots(out_dir, names, seconds=1.5)}
    except ConfigError as e:
        if console is not None:
            console.print(f"[yellow]no viewer screenshots:[/] {e}", highlight=False)
        return {"error": str(e)}


SUMMARY_HORIZONS = (0.5, 1.0, 2.0)


def summary_rows(results: dict) -> list[dict]:
    """The summary table's figures, per model, from ``run_demo``'s results (the page shows
    them rounded; the tests check them against the JSON)."""
    rows = []
    for name, r in results.items():
        acc, spd, ctl = r["accuracy"], r["speed"], r.get("control")
        hz = [round(h, 6) for h in acc["horizons_s"]]
        rows.append(
            {
                "model": name,
                "speedup_batch1": spd["speedup_batch1"],
                "speedup_batch1024": spd["speedup_batch1024"],
                **{
                    f"median_{h:g}s": acc["median"][hz.index(h)]
                    for h in SUMMARY_HORIZONS
                    if h in hz
                },
                "task": ctl["task"] if ctl else None,
                "success": ctl["success"] if ctl else None,
                "control_wall_s": ctl["wall_s"] if ctl else None,
            }
        )
    return rows


def _summary(results: dict) -> str:
    e = html.escape
    head = ["model", "speedup, batch 1", "batch 1024"]
    head += [f"error at {h:g} s" for h in SUMMARY_HORIZONS] + ["control task", "on the teacher"]
    out = ['<h2 id="summary">Summary</h2><table class="summary"><tr>']
    out += [f"<th>{e(h)}</th>" for h in head] + ["</tr>"]
    for row in summary_rows(results):
        n = row["model"]
        cells = [f'<a href="#{e(n)}">{e(n)}</a>']
        cells += [f"{row['speedup_batch1']:.0f}×", f"{row['speedup_batch1024']:.0f}×"]
        cells += [e(_pct(row.get(f"median_{h:g}s", np.nan))) for h in SUMMARY_HORIZONS]
        if row["task"] is None:
            cells += ["–", "–"]
        else:
            word = "success" if row["success"] else "failure"
            cells += [
                f'<a href="#control-{e(n)}">{e(row["task"])}</a>',
                f'<span class="{"ok" if row["success"] else "bad"}">{word}</span> in '
                f"{row['control_wall_s']:.1f} s",
            ]
        out.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    out.append("</table>")
    out.append(
        '<p class="note">Speedup: teacher time over emulator time per simulated second (see each '
        "model's speed table). Error: median key-point distance between emulator and teacher, "
        "in % of the model's length, on held-out rollouts. Control: the model's default task "
        "solved through the emulator by its own method (an iLQR feedback law, gradient MPC or "
        "one open-loop plan by gradient descent), judged on the teacher; the time includes "
        "compilation. The search baselines "
        "(CMA-ES, simulated annealing on the teacher) get a few seconds each here (see the "
        "control section) and minutes in <code>benchmarks/control.py</code>.</p>"
    )
    return "\n".join(out)


_BASELINE_NAMES = {"cma-es": "CMA-ES", "annealing": "Simulated annealing"}


def _control_section(results: dict, base: Path) -> str:
    e = html.escape
    parts = ['<h2 id="control">Control through the emulator</h2>']
    for name, r in results.items():
        c = r.get("control")
        if not c:
            continue
        word = "success" if c["success"] else "failure"
        errs = ", ".join(f"{k} {v:.3g}" for k, v in c["errors"].items())
        parts.append(
            f'<h3 id="control-{e(name)}">{e(name)}: {e(c["task"])}</h3>'
            f"<p>{e(c['description'])}</p>"
            f'<p><span class="{"ok" if c["success"] else "bad"}">{word}</span> on the teacher '
            f"({e(c['method'])}, {c['wall_s']:.1f} s, seed {c['seed']}): {e(errs)}.</p>"
        )
        for b in c.get("baselines", ()):
            bword = "succeeded" if b["success"] else "did not succeed"
            parts.append(
                f"<p>{e(_BASELINE_NAMES.get(b['method'], b['method']))} on the teacher, given "
                f"{b['budget_s']:g} s here, {bword} ({b['teacher_evaluations']} teacher rollouts, "
                f"{b['wall_s']:.1f} s, stopped: {e(b['stopped_because'])}; best objective "
                f"{b['objective']:.4g} against the gradient method's {c['objective']:.4g}).</p>"
            )
        vid = c.get("video") or {}
        if c.get("objective_plot"):
            p = c["objective_plot"]
            parts.append(
                f'<div class="figs"><a href="{_rel(p, base)}"><img src="{_rel(p, base)}" '
                f'alt="objective against time"></a></div><p class="note">The task objective '
                "against wall-clock time (log scales). Dashed, on the emulator: one open-loop "
                "plan's best restart per chunk of iterations, or for MPC the objective the "
                "emulator predicts at each re-plan (the controls executed so far followed by the "
                "new plan, from the teacher's state). Solid, on the teacher: the best so far of "
                "CMA-ES and simulated annealing. Stars: each verdict on the teacher (filled: "
                "success).</p>"
            )
        if "path" in vid:
            parts.append(
                f'<video class="clip" controls loop muted autoplay playsinline '
                f'src="{_rel(vid["path"], base)}"></video><p class="note">The teacher under the '
                "synthesized controls (the physics, not the emulator); the goal in translucent "
                "green where the task has a goal pose.</p>"
            )
        elif "error" in vid:
            parts.append(f'<p class="note">No video: {e(vid["error"])}</p>')
    return "\n".join(parts)


def _viewer_section(shots: dict, base: Path) -> str:
    e = html.escape
    parts = [
        '<h2 id="viewer">Live in the browser</h2>',
        "<p>The same emulators run live in a web page: <code>neuroanimator view</code> exports "
        "each one to ONNX, serves the viewer on "
        '<a href="http://127.0.0.1:8765/">http://127.0.0.1:8765/</a> (this machine only) and '
        "opens it. The page runs the emulator with onnxruntime-web at the display's frame rate, "
        "interpolating between super steps; drive the truck with the arrow keys, fire the "
        "lander's engines, contract the dolphin's muscles, push the pendulum's links with the "
        "mouse; the <em>compare</em> mode plays a teacher clip beside the emulator from the same "
        "start and controls.</p>",
    ]
    if shots.get("shots"):
        parts.append('<div class="figs">')
        for name, p in shots["shots"].items():
            parts.append(
                f'<figure><a href="{_rel(p, base)}"><img src="{_rel(p, base)}" alt="{e(name)} '
                f'in the viewer"></a><figcaption class="note">{e(name)}, compare mode, '
                "headless Chromium (software rendering)</figcaption></figure>"
            )
        parts.append("</div>")
    elif shots.get("error"):
        parts.append(f'<p class="note">No screenshots here: {e(shots["error"])}</p>')
    return "\n".join(parts)


def _emulator_info(emu) -> dict:
    md = emu.metadata
    return {
        "hidden": list(emu.net.hidden),
        "activation": emu.net.activation,
        "n_params": int(emu.net.n_params),
        "structure": emu.structure,
        "super_step_s": emu.spec.dt_super,
        "train_seconds": md.get("train_seconds"),
        "command": md.get("command"),
    }


# ---- the page --------------------------------------------------------------------------------
_CSS = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 980px;
       padding: 0 1em; color: #1d2026; }
h1 { font-size: 1.6em; margin-bottom: .2em; } h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
.sub { color: #555; } video, img { max-width: 100%; border: 1px solid #ddd; }
table { border-collapse: collapse; margin: .6em 0 1.2em; }
td, th { border: 1px solid #ccc; padding: .25em .7em; text-align: right; }
th { background: #f1f3f6; } td:first-child, th:first-child { text-align: left; }
.note { color: #555; font-size: .9em; } code { background: #f1f3f6; padding: 0 .2em; }
.figs { display: flex; flex-wrap: wrap; gap: 1em; } .figs img { flex: 1 1 440px; }
.figs figure { flex: 1 1 440px; margin: 0; } .figs figure img { width: 100%; }
video.clip { width: 100%; height: auto; } details { margin: .4em 0 1em; }
summary { cursor: pointer; color: #345; } td a { color: inherit; }
.ok { color: #17612b; font-weight: 600; } .bad { color: #9b1c1c; font-weight: 600; }
"""


def _rel(path: str | os.PathLike, base: Path) -> str:
    return html.escape(os.path.relpath(Path(path).resolve(), base.resolve()).replace(os.sep, "/"))


def _table(head: list[str], rows: list[list[str]]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{h}</tr>{b}</table>"


def _pct(x: float) -> str:
    return f"{100 * x:.3g} %" if np.isfinite(x) else "diverged"


def _uncertainty_part(un: dict) -> str:
    """The emulator's own error prediction against the real error (``evaluate``'s report)."""
    e = html.escape
    head, rows = uncertainty_table(un)
    return (
        "<h3>Knowing when it is lost</h3>"
        + _table(head, rows)
        + f'<p class="note">The emulator predicts its own key-point error from noisy copies of '
        f"itself (its error model, fitted on teacher data it was not trained on) and scores "
        f"every step against the envelope of that data. ROC AUC: how well the prediction tells "
        f"the rollouts whose real error exceeds {100 * un['threshold']:g} % of the length from "
        f"the rest (0.5 is chance; –: none or all do), on {un['n_trajectories']} held-out "
        f"typical rollouts and as many starting outside typical use: "
        f"{e(un['outside_starts'])}</p>"
    )


def _section(name: str, r: dict, base: Path) -> str:
    acc, spd, emu = r["accuracy"], r["speed"], r["emulator"]
    e = html.escape
    parts = [f'<h2 id="{e(name)}">{e(name)}</h2>']
    vid = r.get("video")
    if vid and "path" in vid:
        cap = (
            f"Teacher (left) and emulator (right) from the same held-out initial state, controls "
            f"and forces, {vid['seconds']:g} s at {vid['fps']:g} frames/s from cubic-interpolated "
            f"super steps; the teacher's pose in grey on the emulator's panel, key points in "
            f"orange. Rendered at {vid['frames_per_second']:.0f} frames/s by {vid['renderer']}."
        )
        parts.append(
            f'<video class="clip" controls loop muted autoplay playsinline '
            f'src="{_rel(vid["path"], base)}"></video><p class="note">{e(cap)}</p>'
        )
    elif vid and "error" in vid:
        parts.append(f'<p class="note">No video: {e(vid["error"])}</p>')
    parts.append(f"<details><summary>The model</summary><p>{e(r['description'])}</p></details>")
    parts.append("<h3>Speed</h3>")
    rows = []
    for b in spd["batches"]:
        x = spd["by_batch"][str(b)]
        rows.append(
            [
                str(b),
                f"{x['teacher_s_per_sim_s']:.3g}",
                f"{x['emulator_s_per_sim_s']:.3g}",
                f"{x['speedup']:.1f}×",
                f"{x['backend']}, {x['emulator_us_per_super_step']:.2f} µs per super step, "
                f"{100 * x['fraction_of_peak']:.0f} % of the fp32 peak",
            ]
        )
    parts.append(
        _table(
            [
                "batch",
                "teacher (s per simulated s)",
                "emulator (s per simulated s)",
                "speedup",
                "emulator",
            ],
            rows,
        )
    )
    parts.append(
        f'<p class="note">Teacher: {e(spd["teacher_config"])}. Wall time per simulated second '
        f"of one trajectory over {spd['steps']} super steps, medians of {spd['repeats']} "
        f"alternating repeats in one process. "
        f"One Python call per super step (batch 1): emulator "
        f"{spd['call_latency_us']:.1f} µs, teacher {spd['teacher_call_latency_us']:.1f} "
        f"µs. The machine's fp32 matmul peak, measured in the same run: "
        f"{spd['peak_gflops']:.0f} GFLOP/s ({e(spd['cpu']['model'])}, "
        f"{e(', '.join(spd['cpu']['isa']))}).</p>"
    )
    parts.append("<h3>Accuracy</h3>")
    rows = [
        [f"{h:g} s", _pct(m), _pct(p), _pct(sm), _pct(sp)]
        for h, m, p, sm, sp in zip(
            acc["horizons_s"],
            acc["median"],
            acc["p90"],
            acc["teacher_sensitivity_median"],
            acc["teacher_sensitivity_p90"],
            strict=True,
        )
    ]
    parts.append(
        _table(
            ["horizon", "median", "90th percentile", "teacher sens. median", "teacher sens. p90"],
            rows,
        )
    )
    parts.append(
        f'<p class="note">Point error: mean distance between the key points of emulator and '
        f"teacher, in % of the model's length, on {acc['n_trajectories']} held-out rollouts "
        f"(seed {acc['seed']}, never used in training). Teacher sensitivity: the teacher from "
        f"an initial state moved by {acc['perturbation']:g} — what no emulator can beat.</p>"
    )
    if "uncertainty" in acc:
        parts.append(_uncertainty_part(acc["uncertainty"]))
    figs = [r["error_plot"], r["plot"]] + ([r["training_plot"]] if r.get("training_plot") else [])
    parts.append(
        '<div class="figs">'
        + "".join(f'<a href="{_rel(p, base)}"><img src="{_rel(p, base)}" alt=""></a>' for p in figs)
        + "</div>"
    )
    net = (
        f"MLP {'×'.join(str(h) for h in emu['hidden'])} {emu['activation']}, "
        f"{emu['n_params']} parameters, inputs {emu['structure']}, super step "
        f"{emu['super_step_s'] * 1e3:g} ms"
    )
    if emu.get("train_seconds"):
        net += f", last training stage {emu['train_seconds']:.0f} s"
    parts.append(f'<p class="note">Emulator: {e(net)}.</p>')
    if emu.get("command"):
        parts.append(f'<p class="note">Trained by <code>{e(emu["command"])}</code></p>')
    return "\n".join(parts)


def write_index(out_dir: str | os.PathLike, results: dict, shots: dict | None = None) -> Path:
    """Write ``out_dir/index.html`` (self-contained, relative links but the one to the local
    viewer) for ``run_demo``'s results and viewer screenshots, atomically."""
    out_dir = Path(out_dir)
    v = library_versions()
    when = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    head = (
        f"neuroanimator {v['neuroanimator']}, MuJoCo {v['mujoco']}, JAX {v['jax']}, "
        f"Python {v['python']}; {platform.machine()} with {os.cpu_count()} cores; {when}"
    )
    toc = " · ".join(f'<a href="#{html.escape(n)}">{html.escape(n)}</a>' for n in results)
    body = "\n".join(_section(n, r, out_dir) for n, r in results.items())
    if any(r.get("control") for r in results.values()):
        body += "\n" + _control_section(results, out_dir)
        toc += ' · <a href="#control">control</a>'
    if shots:
        body += "\n" + _viewer_section(shots, out_dir)
        toc += ' · <a href="#viewer">live viewer</a>'
    if not results:
        body = "<p>No shipped emulator in the zoo.</p>"
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>neuroanimator demo</title><style>{_CSS}</style></head>
<body>
<h1>NeuroAnimator: neural emulators against their physics</h1>
<p class="sub">{html.escape(head)}</p>
<p>Each shipped emulator (a neural network trained to predict its teacher's state one super step
ahead) against its teacher (the simulation it learned): a side-by-side video, speed and
accuracy, and control through it judged on the teacher. Made by <code>neuroanimator demo</code>.
Sections: {toc}</p>
{_summary(results) if results else ""}
{body}
</body></html>
"""
    path = out_dir / "index.html"
    with atomic_output(path, ".html") as tmp:
        tmp.write_text(page, encoding="utf-8")
    return path
