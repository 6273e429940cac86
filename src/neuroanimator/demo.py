"""The main job: every shipped emulator against its teacher — speed, error, and a picture."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .bench import bench
from .emulator.interpolate import interpolate
from .emulator.io import load, zoo_path
from .evaluate import HELD_OUT_SEED, evaluate, held_out
from .models import names
from .render.plots import plot_point_paths


def shipped() -> list[str]:
    """Models with a pretrained emulator in the zoo."""
    return [n for n in names() if (zoo_path(n) / "emulator.json").is_file()]


def run_demo(
    out_dir: str | Path = "demo-output",
    console=None,
    seconds: float = 2.0,
    n_trajectories: int = 128,
    repeats: int = 3,
) -> dict:
    """For each shipped emulator: one held-out rollout by teacher and emulator, plotted; the
    accuracy protocol on ``n_trajectories`` held-out rollouts; the speed protocol."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in shipped():
        emu = load(name)
        t = emu.teacher
        T = round(seconds / t.spec.dt_super)
        s0, u, f = held_out(t, 1, T, HELD_OUT_SEED + 17)
        ref = t.simulate(s0, u, f)
        out = emu.rollout(s0, u, f)
        # paths drawn at 60 frames/s from the super steps (cubic Hermite on the velocities)
        frames = [
            interpolate(x[0], t.spec.dt_super, 60.0, "cubic", t.velocity_pairs())[1]
            for x in (ref, out)
        ]
        png = plot_point_paths(
            np.asarray(t.points(frames[0])),
            np.asarray(t.points(frames[1])),
            out_dir / f"{name}_paths.png",
            title=f"{name}: {seconds:g} s held-out rollout, 60 fps",
            labels=getattr(t, "point_names", None),
            dt=1 / 60,
        )
        acc = evaluate(emu, n_trajectories=n_trajectories)
        spd = bench(emu, repeats=repeats)
        results[name] = {"plot": str(png), "accuracy": acc, "speed": spd}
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
            console.print(f"plot: {png}")
    return results
