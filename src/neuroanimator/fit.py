"""One command from an MJCF file to a checked emulator: ``neuroanimator fit MODEL.xml --out DIR``.

Stages, each recorded in ``DIR/fit.json`` as it finishes so that an interrupted run resumes
where it stopped (the same settings), and nothing is written over a different run's output:

1. teacher: the generic teacher is made from the file and simulated briefly from typical
   starts (a model that diverges in its own simulation is refused);
2. simulator: the file's timestep and integrator are compared with a much finer reference
   (``check_simulator``) and the cheapest converged configuration dividing the super step is
   chosen (``keep_simulator`` keeps the file's own);
3. data: trajectories of typical use (``DIR/data.h5``), as many as the time budget allows;
4. training: a one-step stage, then a fine-tune over unrolled windows, each stopping by
   itself; the better of the two on validation rollouts (a seed used for neither training
   nor the report) is kept as ``DIR/emulator``;
5. uncertainty: the emulator's error model and training envelope (``fit_uncertainty``) on
   fresh teacher data (``DIR/heldout.h5``, an eighth as many trajectories, another seed);
6. report: held-out accuracy (``evaluate``, with how well the predicted error ranks the real
   one), speed (``bench``), a side-by-side clip (``DIR/compare.mp4``), written as
   ``DIR/report.json`` and ``DIR/report.md``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .atomic import write_text_atomic
from .emulator.networks import check_activation
from .errors import ConfigError
from .evaluate import HELD_OUT_SEED, point_error
from .models.base import ModelError
from .models.generic import GenericMjcf, MjcfOptions

FIT_FORMAT = "neuroanimator-fit-1"
VALIDATION_SEED = 1_414_213  # picks the better training stage; never data, never the report
#: the held-out data of the uncertainty stage: seed + this (never the training data's seed)
UNCERTAINTY_SEED_OFFSET = 7919


@dataclasses.dataclass(frozen=True)
class FitConfig:
    """Settings of ``fit`` (the CLI maps its options onto these).

    Attributes:
        minutes: the time budget of data and training together (the report adds a minute or
            two, so the default finishes within 15 minutes on a 2-core machine); data gets
            about a fifth of it, training the rest.
        fps: target frame rate; the super step is the nearest whole number of simulator steps.
        push_bodies: bodies that take external pushes (a force group each).
        keep_simulator: keep the file's timestep and integrator instead of choosing.
        tolerance: the simulator check's bound on the median and 90th-percentile key-point
            error at 1 s against the reference, as a fraction of the length.
        hidden, activation: the network: two layers of 128 (as in the zoo) of SiLU units,
            x·sigmoid(x), by default. Measured on the same data and budget against tanh (the
            zoo's unit): the double pendulum on a cart 3.6 against 6.1 % at 1 s, the reacher
            0.21 against 0.29 %, the half cheetah 1.9 against 2.4 % (benchmarks/RESULTS.md).
        steps: super steps per training trajectory.
        seed: data and initialization seed.
        video: render the side-by-side clip.
    """

    minutes: float = 12.0
    fps: float = 30.0
    push_bodies: tuple[str, ...] = ()
    keep_simulator: bool = False
    tolerance: float = 0.01
    hidden: tuple[int, ...] = (128, 128)
    activation: str = "silu"
    steps: int = 32
    seed: int = 0
    video: bool = True

    def validate(self) -> None:
        if not self.minutes > 0:
            raise ConfigError(f"--minutes must be positive, got {self.minutes}")
        if not self.fps > 0:
            raise ConfigError(f"--fps must be positive, got {self.fps}")
        if self.steps < 2:
            raise ConfigError(f"steps must be at least 2, got {self.steps}")
        if not 0 < self.tolerance < 1:
            raise ConfigError(f"tolerance must be in (0, 1), got {self.tolerance}")
        check_activation(self.activation)


def check_simulator(
    teacher: GenericMjcf,
    *,
    seconds: float = 1.0,
    batch: int = 32,
    tolerance: float = 0.01,
    seed: int = 0,
) -> dict:
    """Compare simulator configurations with a reference at an eighth of the file's step.

    Candidates: the file's integrator at twice, once, half and a quarter of the file's step
    (each dividing the super step), and RK4 at the file's step and half of it where the file
    uses Euler. Each is rolled out for ``seconds`` from the same typical starts, controls and
    pushes as the reference; a candidate passes when the median and the 90th percentile of the
    key-point error stay within ``tolerance`` of the length. Returns the table and the cheapest
    passing candidate by measured time (``chosen``), or, with ``converged`` False, the most
    accurate one (the least 90th percentile), which need not be the finest: for a free body
    tumbling under random thrust RK4 at the file's step beat Euler at a quarter of it.
    """
    sp = teacher.spec
    n0, integ = sp.n, sp.integrator
    ref = teacher.with_options(timestep=sp.dt_super / (8 * n0), n=8 * n0)
    rng = np.random.default_rng(seed)
    T = max(1, round(seconds / sp.dt_super))
    s0, u, f = ref.sample_typical(rng, batch, T)
    truth = ref.simulate(s0, u, f)
    cands = []
    if n0 % 2 == 0:
        cands.append((n0 // 2, integ))
    cands.append((n0, integ))
    if integ == "EULER":
        cands.append((n0, "RK4"))
    cands += [(2 * n0, integ), (4 * n0, integ)]
    if integ == "EULER":
        cands.append((2 * n0, "RK4"))
    rows = []
    for n, integrator in cands:
        t = teacher.with_options(timestep=sp.dt_super / n, n=n, integrator=integrator)
        t0 = time.perf_counter()
        out = t.simulate(s0, u, f)
        secs = time.perf_counter() - t0
        err = point_error(t, out[:, -1], truth[:, -1]) if np.all(np.isfinite(out)) else None
        med = float(np.median(err)) if err is not None else float("inf")
        p90 = float(np.quantile(err, 0.9)) if err is not None else float("inf")
        rows.append(
            {
                "dt": sp.dt_super / n,
                "n": n,
                "integrator": integrator,
                "median": med,
                "p90": p90,
                "seconds": secs,
                "passes": med <= tolerance and p90 <= tolerance,
            }
        )
    passing = [r for r in rows if r["passes"]]
    # cheapest by measured time among the passing ones; the most accurate when none passes
    if passing:
        chosen = min(passing, key=lambda r: r["seconds"])
    else:
        chosen = min(rows, key=lambda r: (r["p90"], r["median"]))
    return {
        "reference": {"dt": ref.spec.dt, "integrator": ref.spec.integrator},
        "seconds": seconds,
        "tolerance": tolerance,
        "candidates": rows,
        "chosen": chosen,
        "converged": bool(passing),
    }


class _State:
    """``DIR/fit.json``: the settings and every finished stage, rewritten atomically."""

    def __init__(self, out: Path, settings: dict, force: bool):
        self.path = out / "fit.json"
        self.data: dict = {"format": FIT_FORMAT, "settings": settings, "stages": {}}
        if self.path.exists():
            try:
                have = json.loads(self.path.read_text())
            except (OSError, ValueError) as e:
                raise ConfigError(f"{self.path} is unreadable ({type(e).__name__})") from None
            if have.get("settings") == settings:
                self.data = have
            elif not force:
                raise ConfigError(
                    f"{out} holds a fit with other settings; use --force to replace it"
                )
        elif out.exists() and any(out.iterdir()) and not force:
            raise ConfigError(f"{out} exists and is not a fit directory; use --force")

    def done(self, stage: str):
        return self.data["stages"].get(stage)

    def finish(self, stage: str, result) -> None:
        self.data["stages"][stage] = result
        write_text_atomic(self.path, json.dumps(self.data, indent=1) + "\n")


def fit(
    path: str | os.PathLike,
    out: str | os.PathLike,
    config: FitConfig = FitConfig(),
    *,
    force: bool = False,
    progress_fn: Callable[[str, int, int], None] | None = None,
    command: str | None = None,
) -> dict:
    """MJCF file -> converged teacher -> data -> emulator -> report (see the module docstring).

    Args:
        progress_fn: called as ``progress_fn(stage, done, total)`` during long stages.
        command: the command line to record (the CLI passes its own).
    Returns:
        The report (also written to ``out/report.json``).
    """
    from .data import generate, load_dataset
    from .emulator import TrainConfig, load, save
    from .emulator import train as train_emulator

    config.validate()
    path, out = Path(path), Path(out)
    say = progress_fn or (lambda stage, done, total: None)
    settings = {"model": str(path.resolve()), **dataclasses.asdict(config)}
    settings = json.loads(json.dumps(settings))
    # 1. teacher (a bad file is refused before anything is written), then a brief simulation
    say("checking the model", 0, 1)
    options = MjcfOptions(push_bodies=tuple(config.push_bodies), fps=config.fps)
    teacher = GenericMjcf(path, options)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file, not a directory")
    state = _State(out, settings, force)
    out.mkdir(parents=True, exist_ok=True)
    budget = 60.0 * config.minutes
    done = state.done("teacher")
    if done is not None and done.get("sha256") != teacher.sha256:
        if not force:
            raise ConfigError(f"{path.name} changed since the fit in {out} began; use --force")
        state.data["stages"] = {}  # a new model: start over
    if state.done("teacher") is None:
        rng = np.random.default_rng(config.seed)
        T = max(1, round(1.0 / teacher.spec.dt_super))
        try:
            s = teacher.simulate(*teacher.sample_typical(rng, 16, T))
        except ModelError as e:
            raise ModelError(f"{path.name}: {e}") from None
        if not np.all(np.isfinite(s)) or np.abs(s).max() > 1e6:
            raise ModelError(f"{path.name} diverges in its own simulation from typical starts")
        state.finish("teacher", {"describe": teacher.describe(), "sha256": teacher.sha256})

    # 2. simulator configuration
    sim = state.done("simulator")
    if sim is None:
        say("checking the simulator's convergence", 0, 1)
        if config.keep_simulator:
            sim = {
                "kept": True,
                "chosen": {
                    "dt": teacher.spec.dt,
                    "n": teacher.spec.n,
                    "integrator": teacher.spec.integrator,
                },
            }
        else:
            sim = check_simulator(teacher, tolerance=config.tolerance, seed=config.seed + 1)
        state.finish("simulator", sim)
    c = sim["chosen"]
    teacher = teacher.with_options(timestep=c["dt"], n=c["n"], integrator=c["integrator"])

    # 3. data, as many trajectories as a fifth of the budget allows
    data_path = out / "data.h5"
    data = state.done("data")
    if data is None:
        t0 = time.perf_counter()
        rng = np.random.default_rng([config.seed, 99])
        probe = 64
        teacher.simulate(*teacher.sample_typical(rng, probe, config.steps))
        per = (time.perf_counter() - t0) / probe
        n = int(np.clip(0.2 * budget / max(per, 1e-9), 1024, 16384)) // 256 * 256
        generate(
            teacher,
            data_path,
            trajectories=n,
            steps=config.steps,
            seed=config.seed,
            chunk=256,
            force=True,
            progress_fn=lambda done, total: say("simulating training data", done, total),
        )
        data = {
            "path": "data.h5",
            "trajectories": n,
            "steps": config.steps,
            "seed": config.seed,
            "seconds_per_trajectory": per,
            "seconds": time.perf_counter() - t0,
        }
        state.finish("data", data)
    ds = load_dataset(data_path, teacher)

    # 4. training: one-step, then unrolled fine-tune; the better on validation rollouts kept
    emu_dir = out / "emulator"
    trained = state.done("train")
    if trained is None:
        left = max(5.0, budget - float(data.get("seconds", 0.0)))
        cfg1 = TrainConfig(
            hidden=tuple(config.hidden),
            activation=config.activation,
            delta="kinematic",
            batch_size=512,
            steps_per_epoch=500,
            max_seconds=0.65 * left,
            # the zoo pendulum's recipe: a patient schedule (halve the step after 20 epochs
            # without improvement) reached a 32 % lower validation loss than 8 epochs did
            patience=40,
            decay_patience=20,
            seed=config.seed,
        )
        cfg2 = dataclasses.replace(
            cfg1,
            unroll=4,
            learning_rate=3e-5,
            batch_size=256,
            steps_per_epoch=250,
            max_seconds=0.35 * left,
            patience=30,
            decay_patience=10,
        )
        meta = {
            "command": command,
            "fit": str(out),
            "data": str(data_path),
            "data_seed": config.seed,
            "data_settings": ds.settings,
        }

        def bar(stage, cfg):
            return lambda rec: say(
                stage, min(int(rec["seconds"]), int(cfg.max_seconds)), int(cfg.max_seconds)
            )

        r1 = train_emulator(teacher, ds, cfg1, progress_fn=bar("training, one-step", cfg1))
        # a one-step stage that stopped by itself leaves its time to the unrolled one
        cfg2 = dataclasses.replace(cfg2, max_seconds=max(cfg2.max_seconds, left - r1.seconds))
        e1 = r1.emulator.with_metadata(
            **meta, config=dataclasses.asdict(cfg1), stage="one-step", best_val_loss=r1.best_val
        )
        r2 = train_emulator(teacher, ds, cfg2, init=e1, progress_fn=bar("training, unrolled", cfg2))
        e2 = r2.emulator.with_metadata(
            **meta,
            config=dataclasses.asdict(cfg2),
            stage="unrolled",
            best_val_loss=r2.best_val,
            previous_training=e1.metadata,
        )
        say("choosing the better stage", 0, 1)
        v1, v2 = _validation_errors((e1, e2), teacher)
        best = e2 if v2 <= v1 else e1
        save(best, emu_dir)
        trained = {
            "path": "emulator",
            "stages": [
                {
                    "stage": "one-step",
                    "seconds": r1.seconds,
                    "epochs": r1.epochs,
                    "stopped_because": r1.stopped_because,
                    "validation_error_1s": v1,
                },
                {
                    "stage": "unrolled",
                    "seconds": r2.seconds,
                    "epochs": r2.epochs,
                    "stopped_because": r2.stopped_because,
                    "validation_error_1s": v2,
                },
            ],
            "kept": "unrolled" if v2 <= v1 else "one-step",
            "seconds": r1.seconds + r2.seconds,
        }
        state.finish("train", trained)
    emu = load(emu_dir)

    # 5. uncertainty: an error model and envelope fitted on data the network never saw
    unc = state.done("uncertainty")
    if unc is None:
        from .emulator.uncertainty import UncertaintyConfig, fit_uncertainty

        t0 = time.perf_counter()
        heldout = out / "heldout.h5"
        n = max(64, int(data["trajectories"]) // 8 // 64 * 64)
        generate(
            teacher,
            heldout,
            trajectories=n,
            steps=config.steps,
            seed=config.seed + UNCERTAINTY_SEED_OFFSET,
            chunk=64,
            force=True,
            progress_fn=lambda done, total: say("simulating held-out data", done, total),
        )
        # about 10 error-model steps per second of the budget, at most the default's 6000
        ucfg = UncertaintyConfig(max_steps=int(np.clip(10 * budget, 400, 6000)))
        emu = fit_uncertainty(
            emu,
            load_dataset(heldout, teacher),
            ucfg,
            progress_fn=lambda r: say("fitting the error model", r["step"], ucfg.max_steps),
        )
        save(emu, emu_dir)
        unc = {
            **emu.metadata["uncertainty"],
            "path": "heldout.h5",
            "seconds": time.perf_counter() - t0,
        }
        state.finish("uncertainty", unc)

    # 6. report
    from .bench import bench
    from .evaluate import evaluate

    acc = state.done("evaluate")
    if acc is None:
        acc = evaluate(
            emu,
            n_trajectories=256,
            horizons_s=(0.5, 1.0, 2.0),
            uncertainty=True,
            progress_fn=lambda done, total, stage: say(f"evaluating: {stage}", done, total),
        )
        state.finish("evaluate", acc)
    speed = state.done("bench")
    if speed is None:
        speed = bench(
            emu,
            repeats=3,
            progress_fn=lambda done, total, stage: say(f"timing: {stage}", done, total),
        )
        state.finish("bench", speed)
    video = state.done("video")
    if video is None and config.video:
        from .render.errors import RenderError
        from .render.video import render_comparison

        try:
            video = render_comparison(
                emu,
                out / "compare.mp4",
                seconds=4.0,
                progress_fn=lambda done, total: say("rendering the clip", done, total),
            )
            video["path"] = "compare.mp4"
        except RenderError as e:
            video = {"error": str(e)}
        state.finish("video", video)
    report = _report(out, teacher, state.data, command)
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    (out / "report.md").write_text(_markdown(report))
    return report


def _validation_errors(emulators, teacher) -> list[float]:
    """Median key-point error at 1 s of each emulator on the same validation rollouts
    (VALIDATION_SEED; the teacher simulated once)."""
    from .evaluate import held_out

    T = max(1, round(1.0 / teacher.spec.dt_super))
    s0, u, f = held_out(teacher, 128, T, VALIDATION_SEED)
    ref = teacher.simulate(s0, u, f)[:, -1]
    out = []
    for emu in emulators:
        err = point_error(teacher, emu.rollout(s0, u, f, check_finite=False)[:, -1], ref)
        out.append(float(np.median(np.where(np.isfinite(err), err, np.inf))))
    return out


def _report(out: Path, teacher: GenericMjcf, data: dict, command: str | None) -> dict:
    st = data["stages"]
    acc, speed = st["evaluate"], st["bench"]
    return {
        "model": teacher.spec.name,
        "file": data["settings"]["model"],
        "command": command,
        "teacher": teacher.describe(),  # as simulated: after the simulator check
        "simulator": st["simulator"],
        "data": st["data"],
        "training": st["train"],
        "accuracy": {
            "horizons_s": acc["horizons_s"],
            "median": acc["median"],
            "p90": acc["p90"],
            "teacher_sensitivity_median": acc["teacher_sensitivity_median"],
            "blowup_fraction": acc["blowup_fraction"],
            "n_trajectories": acc["n_trajectories"],
            "seed": acc["seed"],
        },
        "uncertainty": {"fit": st["uncertainty"], "evaluation": acc.get("uncertainty")},
        "speed": {
            "speedup_batch1": speed["speedup_batch1"],
            "speedup_batch1024": speed["speedup_batch1024"],
            "call_latency_us": speed["call_latency_us"],
            "teacher_config": speed["teacher_config"],
            "cpu": speed["cpu"],
        },
        "video": st.get("video"),
        "emulator": "emulator",
        "held_out_seed": HELD_OUT_SEED,
    }


def _uncertainty_lines(u: dict) -> list[str]:
    from .evaluate import uncertainty_table

    fit, ev = u["fit"], u["evaluation"]
    head, rows = uncertainty_table(ev)
    lines = [
        "## Knowing when it is lost",
        "",
        f"Error model and training envelope fitted on {fit['trajectories']} held-out "
        f"trajectories in {fit['seconds']:.0f} s (calibration scale {fit['scale']:.3g}). How "
        f"well the predicted error ranks rollouts whose real error exceeds "
        f"{100 * ev['threshold']:g} % of the length (ROC AUC; 0.5 is chance):",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines + ["", f"Outside typical use: {ev['outside_starts']}", ""]


def _markdown(r: dict) -> str:
    acc, sp = r["accuracy"], r["speed"]
    lines = [
        f"# {r['model']}: emulator fitted from {Path(r['file']).name}",
        "",
        r["teacher"],
        "",
        "## Accuracy (held-out typical use, key-point error / length)",
        "",
        "| horizon | median | 90th percentile | teacher sensitivity |",
        "|---|---|---|---|",
    ]
    for h, m, p, s in zip(
        acc["horizons_s"], acc["median"], acc["p90"], acc["teacher_sensitivity_median"], strict=True
    ):
        lines.append(f"| {h:g} s | {100 * m:.2f} % | {100 * p:.2f} % | {100 * s:.2g} % |")
    lines += [
        "",
        f"{acc['n_trajectories']} rollouts, seed {acc['seed']}; blow-ups "
        f"{100 * acc['blowup_fraction']:.1f} %.",
        "",
        *_uncertainty_lines(r["uncertainty"]),
        "## Speed",
        "",
        f"- speedup over the teacher: {sp['speedup_batch1']:.1f}× at batch 1, "
        f"{sp['speedup_batch1024']:.1f}× at batch 1024",
        f"- one Python call per super step: {sp['call_latency_us']:.1f} µs",
        f"- teacher: {sp['teacher_config']}",
        f"- CPU: {sp['cpu'].get('model')}, {sp['cpu'].get('cores')} cores "
        f"({', '.join(sp['cpu'].get('isa', []))})",
        "",
        "## Simulator",
        "",
    ]
    sim = r["simulator"]
    if sim.get("kept"):
        lines.append("The file's own timestep and integrator were kept (--keep-simulator).")
    else:
        lines += [
            f"Reference: {sim['reference']['integrator']} at {1e3 * sim['reference']['dt']:g} "
            f"ms; bound {100 * sim['tolerance']:g} % of the length at {sim['seconds']:g} s.",
            "",
            "| integrator | dt | median | p90 | passes |",
            "|---|---|---|---|---|",
        ]
        for c in sim["candidates"]:
            lines.append(
                f"| {c['integrator']} | {1e3 * c['dt']:g} ms | {100 * c['median']:.3f} % | "
                f"{100 * c['p90']:.3f} % | {'yes' if c['passes'] else 'no'} |"
            )
        ch = sim["chosen"]
        lines += [
            "",
            f"Chosen: {ch['integrator']} at {1e3 * ch['dt']:g} ms"
            + ("" if sim["converged"] else " (no candidate passed: the most accurate is used)")
            + ".",
        ]
    tr = r["training"]
    lines += ["", "## Training", ""]
    for s in tr["stages"]:
        lines.append(
            f"- {s['stage']}: {s['epochs']} epochs, {s['seconds']:.0f} s "
            f"({s['stopped_because']}), validation error at 1 s "
            f"{100 * s['validation_error_1s']:.2f} %"
        )
    lines.append(f"- kept: {tr['kept']}; data: {r['data']['trajectories']} trajectories")
    v = r.get("video") or {}
    if v.get("path"):
        lines += ["", f"Clip: [{v['path']}]({v['path']})"]
    if r.get("command"):
        lines += ["", "## Command", "", f"    {r['command']}"]
    return "\n".join(lines) + "\n"
