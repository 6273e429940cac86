"""The command line: thin — parses, calls the library, prints."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="NeuroAnimator: train neural emulators of physics-based models, animate and control them.",
    pretty_exceptions_enable=False,
)
err = Console(stderr=True)
out = Console()

JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON.")]


def _progress(quiet: bool = False) -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        disable=quiet,
        transient=False,
    )


def _lazy_bar(prog: Progress, description: str):
    """A ``progress_fn(done, total[, info])`` whose bar appears at its first call, that is once
    the library has accepted the inputs (a refused run prints its error and no empty bar)."""
    tasks: list = []

    def update(done: int, total: int, info: str = "") -> None:
        if not tasks:
            tasks.append(prog.add_task(description, total=total, info=info))
        prog.update(tasks[0], completed=done, total=total, info=info)

    return update


def _widths(hidden: str) -> tuple[int, ...]:
    """``--hidden`` ("128,128") as layer widths; anything else is a one-line error."""
    from neuroanimator.errors import ConfigError

    try:
        return tuple(int(h) for h in hidden.split(",") if h.strip())
    except ValueError:
        raise ConfigError(f"--hidden must be comma-separated integers, got {hidden!r}") from None


def _command_line() -> str:
    """This invocation as a shell command (recorded in what it writes, to reproduce it)."""
    return "neuroanimator " + " ".join(shlex.quote(a) for a in sys.argv[1:])


def _emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, indent=1) + "\n")


@app.command()
def models(as_json: JsonOpt = False) -> None:
    """List the registered teacher models."""
    import neuroanimator as na

    rows = []
    for name in na.models.names():
        t = na.models.make(name)
        sp = t.spec
        rows.append(
            {
                "name": name,
                "nstate": sp.nstate,
                "ncontrol": sp.ncontrol,
                "nforce": sp.nforce,
                "dt": sp.dt,
                "n": sp.n,
                "integrator": sp.integrator,
                "length": sp.length,
                "description": t.describe(),
            }
        )
    if as_json:
        _emit({"models": rows})
        return
    table = Table("model", "state", "controls", "forces", "simulator", "super step")
    for r in rows:
        table.add_row(
            r["name"],
            str(r["nstate"]),
            str(r["ncontrol"]),
            str(r["nforce"]),
            f"{r['integrator']} {r['dt'] * 1e3:g} ms",
            f"{r['n']} × = {r['n'] * r['dt'] * 1e3:g} ms",
        )
    out.print(table)


@app.command()
def generate(
    model: Annotated[str, typer.Argument(help="Model name (see `neuroanimator models`).")],
    out_path: Annotated[Path, typer.Option("--out", help="Dataset file (.h5) to write.")],
    trajectories: Annotated[int, typer.Option(help="Number of trajectories.")] = 4096,
    steps: Annotated[int, typer.Option(help="Super steps per trajectory.")] = 40,
    seed: Annotated[int, typer.Option(help="Seed of the sampled states, controls, forces.")] = 0,
    chunk: Annotated[int, typer.Option(help="Trajectories simulated and written at a time.")] = 512,
    force: Annotated[
        bool, typer.Option("--force", help="Replace a different existing dataset.")
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Simulate the teacher on its typical-use distribution and store the trajectories (HDF5).

    Resumes an interrupted run with the same settings; never overwrites a different dataset
    unless --force is given.
    """
    import neuroanimator as na
    from neuroanimator.data import generate as gen

    teacher = na.models.make(model)
    with _progress(as_json) as prog:
        on_chunk = _lazy_bar(prog, f"simulating {model}")
        path = gen(
            teacher,
            out_path,
            trajectories=trajectories,
            steps=steps,
            seed=seed,
            chunk=chunk,
            force=force,
            progress_fn=on_chunk,
        )
    res = {
        "path": str(path),
        "model": model,
        "trajectories": trajectories,
        "steps": steps,
        "seed": seed,
    }
    if as_json:
        _emit(res)
    else:
        out.print(f"wrote {trajectories} trajectories × {steps} super steps to {path}")


@app.command()
def train(
    model: Annotated[str, typer.Argument(help="Model name.")],
    data: Annotated[Path, typer.Option("--data", help="Dataset from `generate`.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Emulator directory to write.")],
    hidden: Annotated[
        str, typer.Option(help="Hidden widths, comma separated (e.g. 64 or 128,128).")
    ] = "64",
    activation: Annotated[
        str, typer.Option(help="sigmoid, tanh, relu, gelu, silu or softsign.")
    ] = "sigmoid",
    skip: Annotated[
        bool, typer.Option("--skip/--no-skip", help="Linear input-to-output path.")
    ] = True,
    structure: Annotated[str, typer.Option(help="Network inputs: suf, sf, su or s.")] = "suf",
    delta: Annotated[str, typer.Option(help="Δ operator: plain (paper) or kinematic.")] = "plain",
    optimizer: Annotated[str, typer.Option(help="adam, sgd (momentum) or lbfgs.")] = "adam",
    lr: Annotated[float, typer.Option(help="Initial learning rate.")] = 3e-3,
    batch_size: Annotated[int, typer.Option(help="Windows per mini-batch.")] = 256,
    unroll: Annotated[
        int, typer.Option(help="Super steps per training window (1 = one-step loss).")
    ] = 1,
    steps_per_epoch: Annotated[int, typer.Option(help="Mini-batches between validations.")] = 500,
    max_epochs: Annotated[int, typer.Option(help="Upper limit on epochs.")] = 400,
    max_seconds: Annotated[float, typer.Option(help="Upper limit on training time (s).")] = 600.0,
    patience: Annotated[int, typer.Option(help="Epochs without improvement before stopping.")] = 12,
    decay_patience: Annotated[
        int, typer.Option(help="Epochs without improvement before the learning rate is halved.")
    ] = 4,
    seed: Annotated[int, typer.Option(help="Initialization and sampling seed.")] = 0,
    network: Annotated[
        str,
        typer.Option(help="mlp, or hierarchy (a tree of sub-networks; models that define one)."),
    ] = "mlp",
    latent: Annotated[
        int, typer.Option(help="Hierarchy: features the root passes to its children.")
    ] = 16,
    init: Annotated[
        str | None,
        typer.Option(help="Continue from this emulator (fine-tune; its network is kept)."),
    ] = None,
    mirror: Annotated[
        bool,
        typer.Option(
            "--mirror",
            help="Also train on the mirror image of every trajectory (models that declare "
            "a mirror symmetry: the pendulum, the dolphin).",
        ),
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Train an emulator; stops by itself when the validation loss stops improving."""
    import neuroanimator as na
    from neuroanimator.data import load_dataset
    from neuroanimator.emulator import TrainConfig, save
    from neuroanimator.emulator import train as fit

    teacher = na.models.make(model)
    widths = _widths(hidden)
    config = TrainConfig(
        hidden=widths,
        activation=activation,
        skip=skip,
        structure=structure,
        delta=delta,
        optimizer=optimizer,
        learning_rate=lr,
        batch_size=batch_size,
        unroll=unroll,
        steps_per_epoch=steps_per_epoch,
        max_epochs=max_epochs,
        max_seconds=max_seconds,
        patience=patience,
        decay_patience=decay_patience,
        seed=seed,
        network=network,
        latent=latent,
        mirror=mirror,
    )
    config.validate()
    ds = load_dataset(data, teacher)
    start = na.load(init, teacher) if init else None
    command = _command_line()
    recorded = dataclasses.asdict(config.continuing(start))  # the network really trained

    def metadata(info: dict) -> dict:
        return {
            "command": command,
            "data": str(data),
            "data_seed": ds.settings.get("seed"),
            "data_settings": ds.settings,
            "config": recorded,
            "init": init,
            "previous_training": start.metadata if start is not None else None,
            "best_val_loss": info.get("best_val"),
            "epochs": info.get("epoch"),
            "train_seconds": info.get("seconds"),
        }

    with _progress(as_json) as prog:
        task = prog.add_task(f"training {model}", total=config.max_epochs, info="")

        def on_epoch(rec: dict) -> None:
            prog.update(
                task,
                completed=rec["epoch"],
                info=f"val {rec['val_loss']:.2e} best {rec['best_val']:.2e} lr {rec['lr']:.1e}",
            )

        def checkpoint(emu, info: dict) -> None:
            save(emu.with_metadata(**metadata(info)), out_dir)

        res = fit(teacher, ds, config, progress_fn=on_epoch, checkpoint_fn=checkpoint, init=start)
    final = {
        **metadata(res.history[-1] if res.history else {}),
        "best_val_loss": res.best_val,
        "epochs": res.epochs,
        "train_seconds": res.seconds,
        "stopped_because": res.stopped_because,
        "history": [
            {k: (round(v, 7) if isinstance(v, float) else v) for k, v in r.items()}
            for r in res.history
        ],
    }
    save(res.emulator.with_metadata(**final), out_dir)
    summary = {
        "out": str(out_dir),
        "best_val_loss": res.best_val,
        "epochs": res.epochs,
        "seconds": res.seconds,
        "stopped_because": res.stopped_because,
        "n_params": res.emulator.net.n_params,
    }
    if as_json:
        _emit(summary)
    else:
        out.print(
            f"saved {out_dir}: best validation loss {res.best_val:.3e} after {res.epochs} "
            f"epochs, {res.seconds:.0f} s ({res.stopped_because})"
        )


@app.command()
def uncertainty(
    emulator: Annotated[str, typer.Argument(help="Emulator directory or shipped model name.")],
    data: Annotated[
        Path,
        typer.Option("--data", help="Dataset from `generate` with a seed not used in training."),
    ],
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Emulator directory to write (default: EMULATOR itself)."),
    ] = None,
    max_steps: Annotated[int, typer.Option(help="Upper limit on the error model's steps.")] = 6000,
    patience: Annotated[
        int, typer.Option(help="Validations (every 200 steps) without improvement to stop.")
    ] = 5,
    members: Annotated[int, typer.Option(help="Noisy copies per rollout.")] = 8,
    seed: Annotated[int, typer.Option(help="Initialization and sampling seed.")] = 0,
    as_json: JsonOpt = False,
) -> None:
    """Fit the emulator's error model and training envelope on held-out teacher data, so that
    rollouts can predict their own error and warn when they leave what the data covered."""
    import neuroanimator as na
    from neuroanimator.data import load_dataset
    from neuroanimator.emulator import save
    from neuroanimator.emulator.io import resolve
    from neuroanimator.emulator.uncertainty import UncertaintyConfig, fit_uncertainty
    from neuroanimator.evaluate import check_held_out_seed

    path = resolve(emulator)
    emu = na.load(path)
    config = UncertaintyConfig(max_steps=max_steps, patience=patience, members=members, seed=seed)
    config.validate()
    ds = load_dataset(data, emu.teacher)
    if ds.settings.get("seed") is not None:  # data of the training seed would flatter it
        check_held_out_seed(emu, ds.settings["seed"], uses=("training",))
    with _progress(as_json) as prog:
        bar = _lazy_bar(prog, f"{emu.spec.name}: error model")
        fitted = fit_uncertainty(
            emu,
            ds,
            config,
            progress_fn=lambda r: bar(
                min(r["step"], config.max_steps), config.max_steps, f"{r['stage']}"
            ),
        )
    info = {
        **fitted.metadata["uncertainty"],
        "command": _command_line(),
        "data": str(data),
        "data_settings": ds.settings,
    }
    target = path if out_dir is None else out_dir
    save(fitted.with_metadata(uncertainty=info), target)
    summary = {"out": str(target), **info}
    if as_json:
        _emit(summary)
    else:
        out.print(
            f"saved {target}: error model fitted in {info['seconds']:.0f} s on "
            f"{info['trajectories']} trajectories (calibration scale {info['scale']:.3g})"
        )


def _fmt_pct(xs: list[float]) -> list[str]:
    return [f"{100 * x:.2f} %" for x in xs]


@app.command()
def evaluate(
    emulator: Annotated[str, typer.Argument(help="Emulator directory or shipped model name.")],
    trajectories: Annotated[int, typer.Option(help="Held-out trajectories.")] = 256,
    seed: Annotated[int | None, typer.Option(help="Held-out seed (never a training seed).")] = None,
    long: Annotated[
        bool,
        typer.Option(
            "--long",
            help="Also 5 s and 10 s, blow-ups, and passive motion coming to rest.",
        ),
    ] = False,
    long_trajectories: Annotated[
        int, typer.Option(help="Held-out trajectories of --long (and of its passive runs).")
    ] = 32,
    with_uncertainty: Annotated[
        bool,
        typer.Option(
            "--uncertainty",
            help="Also how well the predicted error ranks the real one (ROC AUC), on typical "
            "starts and on starts outside typical use.",
        ),
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Accuracy on fresh held-out rollouts: point error against the teacher at 0.25-2 s."""
    import neuroanimator as na
    from neuroanimator.evaluate import HELD_OUT_SEED

    emu = na.load(emulator)
    with _progress(as_json) as prog:
        res = na.evaluate(
            emu,
            n_trajectories=trajectories,
            seed=HELD_OUT_SEED if seed is None else seed,
            long_horizons_s=(5.0, 10.0) if long else (),
            n_long=long_trajectories,
            uncertainty=with_uncertainty,
            progress_fn=_lazy_bar(prog, f"{emu.spec.name}: rollouts"),
        )
    if as_json:
        _emit(res)
        return
    table = Table(
        "horizon",
        "median",
        "p90",
        "teacher sensitivity (median)",
        title=f"{res['model']}: point error / length, {trajectories} held-out rollouts",
    )
    for h, m, p, s in zip(
        res["horizons_s"],
        _fmt_pct(res["median"]),
        _fmt_pct(res["p90"]),
        _fmt_pct(res["teacher_sensitivity_median"]),
        strict=True,
    ):
        table.add_row(f"{h:g} s", m, p, s)
    if "long" in res:
        lg = res["long"]
        for h, m, p in zip(
            lg["horizons_s"], _fmt_pct(lg["median"]), _fmt_pct(lg["p90"]), strict=True
        ):
            table.add_row(f"{h:g} s ({lg['n_trajectories']} rollouts)", m, p, "")
    out.print(table)
    blown = [f"{res['blowup_fraction']:.1%} of {trajectories}"]
    if "long" in res:
        blown.append(f"{res['long']['blowup_fraction']:.1%} of the long ones")
    out.print(f"blown up (non-finite or > 10 lengths off): {', '.join(blown)}")
    if "uncertainty" in res:
        from neuroanimator.evaluate import uncertainty_table

        un = res["uncertainty"]
        head, rows = uncertainty_table(un)
        ut = Table(
            *head,
            title=f"predicted error against real error above {un['threshold']:.0%} of the length",
        )
        for row in rows:
            ut.add_row(*row)
        out.print(ut)
        out.print(f"outside typical use: {un['outside_starts']}")
    if "passive" in res:
        pv = res["passive"]
        speed, speed_t = pv["final_speed_emulator_median"], pv["final_speed_teacher_median"]
        out.print(
            f"passive {pv['seconds']:g} s: final key-point speed {speed:.3g} m/s (teacher "
            f"{speed_t:.3g}), final error {pv['final_error_median']:.1%} of the length (medians); "
            f"{pv['rest_fraction']:.1%} within {pv['rest_tolerance_mps']:g} m/s of the teacher's "
            f"speed (gap p90 {pv['final_speed_gap_p90']:.3g} m/s, largest "
            f"{pv['final_speed_gap_max']:.3g})"
        )


@app.command()
def bench(
    emulator: Annotated[
        str | None,
        typer.Argument(help="Emulator directory or shipped model name (omit with --all)."),
    ] = None,
    all_models: Annotated[
        bool, typer.Option("--all", help="Every shipped emulator, one table.")
    ] = False,
    repeats: Annotated[int, typer.Option(help="Timed repeats per configuration.")] = 7,
    steps: Annotated[
        int,
        typer.Option(help="Super steps per rollout (fewer on large batches of slow teachers)."),
    ] = 40,
    backend: Annotated[
        str,
        typer.Option(help="auto (host kernel at small batches, XLA at large), kernel or xla."),
    ] = "auto",
    as_json: JsonOpt = False,
) -> None:
    """Speed: teacher vs emulator seconds per simulated second at batch 1 and 1024, one call
    per super step, and the emulator against the machine's matmul peak."""
    import neuroanimator as na
    from neuroanimator.bench import bench as run_bench
    from neuroanimator.errors import ConfigError

    if all_models == (emulator is not None):
        raise ConfigError("give one emulator or --all")
    names = na.models.names() if all_models else [emulator]
    results = []
    with _progress(as_json) as prog:
        for name in names:
            emu = na.load(name)
            bar = _lazy_bar(prog, f"{emu.spec.name}: timing")
            results.append(
                run_bench(emu, repeats=repeats, steps=steps, backend=backend, progress_fn=bar)
            )
    if as_json:
        _emit(results[0] if not all_models else {"models": results})
        return
    if all_models:
        table = Table(
            "model",
            "teacher µs/step",
            "emulator µs/step, batch 1",
            "µs/sample-step, 1024",
            "speedup 1 / 1024",
            "µs per call",
            "% of peak, 1024",
            title=f"the zoo on {results[0]['cpu']['model']} "
            f"(fp32 peak {results[0]['peak_gflops']:.0f} GFLOP/s)",
        )
        for r in results:
            b1, bk = r["by_batch"].get("1"), r["by_batch"].get("1024")
            table.add_row(
                r["model"],
                f"{b1['teacher_us_per_super_step']:.1f}",
                f"{b1['emulator_us_per_super_step']:.2f} ({b1['backend']})",
                f"{bk['emulator_us_per_super_step']:.2f} ({bk['backend']})",
                f"{r['speedup_batch1']:.0f}× / {r['speedup_batch1024']:.0f}×",
                f"{r['call_latency_us']:.1f}",
                f"{100 * bk['fraction_of_peak']:.0f} %",
            )
        out.print(table)
        return
    res = results[0]
    table = Table(
        "batch",
        "backend",
        "teacher s/sim-s",
        "emulator s/sim-s",
        "speedup",
        "GFLOP/s",
        title=f"{res['model']}: teacher {res['teacher_config']}",
    )
    for b in res["batches"]:
        r = res["by_batch"][str(b)]
        table.add_row(
            str(b),
            r["backend"],
            f"{r['teacher_s_per_sim_s']:.3e}",
            f"{r['emulator_s_per_sim_s']:.3e}",
            f"{r['speedup']:.1f}×",
            f"{r['gflops']:.1f} ({100 * r['fraction_of_peak']:.0f} % of peak)",
        )
    out.print(table)
    out.print(
        f"one Python call per super step: {res['call_latency_us']:.1f} µs "
        f"(teacher {res['teacher_call_latency_us']:.1f} µs); fp32 matmul peak "
        f"{res['peak_gflops']:.0f} GFLOP/s on {res['cpu']['model']}"
    )


@app.command()
def emulate(
    emulator: Annotated[str, typer.Argument(help="Emulator directory or shipped model name.")],
    out_path: Annotated[Path, typer.Option("--out", help="Trajectories file (.npz) to write.")],
    seconds: Annotated[float, typer.Option(help="Simulated seconds.")] = 2.0,
    batch: Annotated[int, typer.Option(help="Number of trajectories.")] = 1,
    fps: Annotated[float, typer.Option(help="Animation frame rate.")] = 30.0,
    method: Annotated[str, typer.Option(help="Interpolation: linear or cubic.")] = "cubic",
    seed: Annotated[int, typer.Option(help="Seed of the sampled start states and inputs.")] = 1,
    starts: Annotated[
        str, typer.Option(help="typical (typical use), or outside (starts beyond it).")
    ] = "typical",
    with_uncertainty: Annotated[
        bool,
        typer.Option(
            "--uncertainty/--no-uncertainty",
            help="Predict each rollout's error and warn when it leaves the training envelope "
            "(emulators with an uncertainty model).",
        ),
    ] = True,
    as_json: JsonOpt = False,
) -> None:
    """Roll the emulator out from sampled starts and write states, frames and points."""
    import numpy as np

    import neuroanimator as na
    from neuroanimator.atomic import write_npz_atomic
    from neuroanimator.errors import ConfigError

    if method not in ("linear", "cubic"):
        raise ConfigError(f"unknown interpolation {method!r}; choose linear or cubic")
    if fps <= 0 or seconds <= 0 or batch < 1:
        raise ConfigError("--fps and --seconds must be positive, --batch at least 1")
    if starts not in ("typical", "outside"):
        raise ConfigError(f"unknown --starts {starts!r}; choose typical or outside")
    emu = na.load(emulator)
    t = emu.teacher
    T = max(1, round(seconds / t.spec.dt_super))
    rng = np.random.default_rng(seed)
    s0, u, f = t.sample_typical(rng, batch, T, outside=starts == "outside")
    extra, report = {}, {}
    if with_uncertainty and emu.uncertainty is not None:
        r = emu.rollout(s0, u, f, uncertainty=True)
        states, left = r.states, r.left_envelope()
        extra = {"predicted_error": r.predicted_error, "envelope": r.envelope}
        report = {
            "predicted_error_final_median": float(np.median(r.predicted_error[:, -1])),
            "left_envelope": int((left >= 0).sum()),
        }
        if (left >= 0).any():
            first = int(left[left >= 0].min())
            err.print(
                f"warning: {report['left_envelope']} of {batch} rollouts leave the emulator's "
                f"training envelope (the first at super step {first}, "
                f"{first * t.spec.dt_super:.3g} s): expect larger errors than measured, and "
                f"than predicted (up to {r.predicted_error[:, -1].max():.1%} of the length at "
                "the end), from there on"
            )
    else:
        states = emu.rollout(s0, u, f)
    times, frames = na.interpolate(
        states, t.spec.dt_super, fps, method, t.velocity_pairs(), t.quaternion_index()
    )
    write_npz_atomic(
        out_path,
        states=states,
        controls=u,
        forces=f,
        frame_times=times,
        frames=frames,
        points=np.asarray(t.points(frames)),
        **extra,
    )
    res = {
        "out": str(out_path),
        "super_steps": T,
        "frames": len(times),
        "batch": batch,
        "starts": starts,
        **report,
    }
    if as_json:
        _emit(res)
    else:
        out.print(
            f"wrote {batch} × {T} super steps ({len(times)} frames at {fps:g} fps) to {out_path}"
        )


@app.command()
def export(
    emulator: Annotated[str, typer.Argument(help="Emulator directory or shipped model name.")],
    out_path: Annotated[Path, typer.Option("--out", help="ONNX file to write.")],
    seconds: Annotated[float, typer.Option(help="Length of the check rollouts (s).")] = 2.0,
    batch: Annotated[
        int | None,
        typer.Option(
            help="Export for this batch size only (a smaller, faster graph: 1 for a game loop "
            "or the viewer); default: any batch size."
        ),
    ] = None,
    float64: Annotated[
        bool,
        typer.Option(
            "--float64",
            help="Export in double precision (inputs, weights, every operation), checked "
            "against JAX's float64 rollout; default: float32, what browsers and game engines run.",
        ),
    ] = False,
    optimize: Annotated[
        bool,
        typer.Option(
            "--optimize",
            help="Apply onnxruntime's basic graph rewrites at export (constants folded, "
            "redundant nodes removed; standard ONNX operators only): a smaller graph whose "
            "session starts faster.",
        ),
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Export the emulator's super step (operator chain included) to ONNX and check it with
    onnxruntime against the JAX rollout on held-out starts and inputs."""
    import neuroanimator as na
    from neuroanimator.errors import ConfigError
    from neuroanimator.export import check_export, export_onnx

    if out_path.suffix != ".onnx":
        raise ConfigError(f"--out {out_path}: give a file name ending in .onnx")
    if seconds <= 0:
        raise ConfigError("--seconds must be positive")
    if batch is not None and batch < 1:
        raise ConfigError(f"--batch must be at least 1, got {batch}")
    emu = na.load(emulator)
    with _progress(as_json) as prog:
        bar = _lazy_bar(prog, f"{emu.spec.name}: export")
        bar(0, 2, "converting (jax2onnx)")
        path = export_onnx(
            emu, out_path, source=emulator, batch=batch, float64=float64, optimize=optimize
        )
        bar(1, 2, "checking in onnxruntime against JAX")
        res = {
            "out": str(path),
            "bytes": path.stat().st_size,
            "batch": batch,
            **check_export(emu, path, seconds),
        }
        bar(2, 2, "")
    if as_json:
        _emit(res)
    else:
        beside = (
            f"JAX's float32 rollout strays {res['float32_rounding']:.1e} from its float64 one"
            if float64
            else f"JAX's own float32 rounding grows to {res['float32_floor']:.1e}"
        )
        out.print(
            f"wrote {path} ({res['bytes'] / 1e3:.0f} kB, {res['dtype']}); onnxruntime vs JAX "
            f"over {seconds:g} s: key points within {res['max_point_error']:.1e} of the "
            f"model's length ({beside})"
        )


@app.command()
def render(
    emulator: Annotated[str, typer.Argument(help="Emulator directory or shipped model name.")],
    out_path: Annotated[
        Path, typer.Option("--out", help="Video file to write: .mp4 (H.264) or .gif.")
    ],
    teacher: Annotated[
        bool,
        typer.Option(
            "--teacher/--no-teacher",
            help="With --teacher (default): teacher and emulator side by side, from the same "
            "held-out initial state, controls and forces, the teacher's pose overlaid in grey on "
            "the emulator's panel and the current point error in the caption. With --no-teacher: "
            "the emulator alone (the teacher is not simulated; no error shown).",
        ),
    ] = True,
    seconds: Annotated[float, typer.Option(help="Simulated seconds.")] = 2.0,
    fps: Annotated[
        float, typer.Option(help="Frames per second (interpolated super steps).")
    ] = 30.0,
    width: Annotated[int, typer.Option(help="Width of one panel in pixels.")] = 400,
    height: Annotated[int, typer.Option(help="Height of one panel in pixels.")] = 400,
    method: Annotated[str, typer.Option(help="Interpolation: linear or cubic.")] = "cubic",
    seed: Annotated[
        int | None,
        typer.Option(help="Seed of the held-out start and inputs (never a training seed)."),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Render a video of the emulator beside its teacher (MuJoCo offscreen, MUJOCO_GL=egl)."""
    from neuroanimator.render.video import check_video_path

    check_video_path(out_path)  # before the slow part
    import neuroanimator as na
    from neuroanimator.errors import ConfigError
    from neuroanimator.evaluate import HELD_OUT_SEED
    from neuroanimator.render.video import render_comparison

    if method not in ("linear", "cubic"):
        raise ConfigError(f"unknown interpolation {method!r}; choose linear or cubic")
    if fps <= 0 or seconds <= 0:
        raise ConfigError("--fps and --seconds must be positive")
    emu = na.load(emulator)
    with _progress(as_json) as prog:
        on_frame = _lazy_bar(prog, f"rendering {emu.spec.name}")

        res = render_comparison(
            emu,
            out_path,
            seconds=seconds,
            fps=fps,
            with_teacher=teacher,
            seed=HELD_OUT_SEED if seed is None else seed,
            width=width,
            height=height,
            method=method,
            progress_fn=on_frame,
        )
    if as_json:
        _emit(res)
    else:
        out.print(
            f"wrote {res['frames']} frames ({res['width']}×{res['height']}, {fps:g} fps, "
            f"{res['seconds']:.2f} s) to {res['path']}; rendered at "
            f"{res['frames_per_second']:.1f} frames/s"
        )


@app.command()
def control(
    model: Annotated[
        str,
        typer.Argument(
            help="Model name (its shipped emulator is used), or the directory of an emulator "
            "or of a fit (a model made from an MJCF file)."
        ),
    ],
    task_name: Annotated[
        str | None,
        typer.Option(
            "--task",
            help="Task name (default: the model's first; models from an MJCF file: pose or point).",
        ),
    ] = None,
    goal: Annotated[
        str | None,
        typer.Option(
            help="The task's goal: pendulum reach Q1,Q2,Q3 (degrees); truck park "
            "X,Y,HEADING_DEG; lander land X,Y (the pad); dolphin swim X,Y,Z (metres); models "
            "from an MJCF file: pose (a keyframe, nq qpos values or joint=value pairs) or point "
            "(BODY_OR_SITE=x,y,z)."
        ),
    ] = None,
    seconds: Annotated[
        float | None, typer.Option(help="Horizon of a pose or point task (default 2 s).")
    ] = None,
    start: Annotated[
        str | None,
        typer.Option(
            help="Start pose of a pose or point task, written as a pose goal (default: the "
            "model's reference pose), at rest."
        ),
    ] = None,
    emulator: Annotated[
        str | None, typer.Option(help="Emulator directory (default: the shipped one).")
    ] = None,
    goal_schedule: Annotated[
        Path | None,
        typer.Option(
            "--goal-schedule",
            help='Goals that change while it runs: a JSON list of {"t": seconds, "goal": '
            "[values]}, the first at t = 0, followed by MPC (--seconds: the horizon, default "
            "long enough for each goal from when it is set).",
        ),
    ] = None,
    policy: Annotated[
        Path | None,
        typer.Option(
            "--policy",
            help="A goal-conditioned policy (a directory written by train-policy): play it on "
            "the teacher toward --goal, no optimization at run time; with --closed-loop, MPC "
            "through its emulator with its plans seeded by the policy's.",
        ),
    ] = None,
    closed_loop: Annotated[
        bool | None,
        typer.Option(
            "--closed-loop/--open-loop",
            help="Re-plan on the emulator from the teacher's state every --replan-every super "
            "steps (MPC), instead of playing one open-loop plan (default: the task's own "
            "method, MPC for swing-up, park and land).",
        ),
    ] = None,
    method: Annotated[
        str | None,
        typer.Option(
            help="gradient: shooting by gradient descent (MPC or one open-loop plan); ilqr: "
            "an iLQR feedback law through the emulator, each control from the teacher's "
            "state, re-planned every --replan-every super steps (default: the task's own: "
            "ilqr for swing-up, park, land and the pendulum's --goal poses, else gradient; "
            "swing-up by gradient wants --replan-every 2).",
        ),
    ] = None,
    teacher_checks: Annotated[
        bool,
        typer.Option(
            "--teacher-checks/--no-teacher-checks",
            help="Open loop: play the best restarts on the teacher every 50 iterations and stop "
            "at the first that succeeds; off: one plan, judged once at the end.",
        ),
    ] = True,
    iterations: Annotated[
        int | None,
        typer.Option(help="Optimizer steps of the (first) plan (default 400; iLQR 50)."),
    ] = None,
    restarts: Annotated[
        int,
        typer.Option(help="Random restarts optimized together (iLQR: of its seeding plan)."),
    ] = 8,
    replan_every: Annotated[
        int | None,
        typer.Option(
            help="Closed loop: super steps per re-plan (default: the task's own: 1 for "
            "land, else 5)."
        ),
    ] = None,
    replan_iterations: Annotated[
        int | None,
        typer.Option(help="Closed loop: optimizer steps per re-plan (default 100; iLQR 2)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the random restarts.")] = 0,
    envelope_weight: Annotated[
        float,
        typer.Option(
            help="Penalize plans whose emulated steps leave the emulator's training envelope "
            "(weight of Σ max(0, score − 1)²; emulators with an uncertainty model).",
        ),
    ] = 0.0,
    refine: Annotated[
        int,
        typer.Option(
            help="Where a plan fails on the teacher, fine-tune the emulator on the teacher's "
            "trajectories near it and plan again, up to this many rounds (0: never). With "
            "--out the refined emulator is written to OUT/emulator.",
        ),
    ] = 0,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Write controls.npz (and the teacher trajectory), task.json."),
    ] = None,
    video: Annotated[
        bool, typer.Option("--video", help="Also render OUT/control.mp4 (teacher | emulator).")
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """Synthesize controls for a task by gradient descent through the emulator; judge them on
    the teacher (the real physics)."""
    import jax
    import numpy as np

    import neuroanimator as na
    from neuroanimator.atomic import write_npz_atomic, write_text_atomic
    from neuroanimator.errors import ConfigError
    from neuroanimator.models.generic import GenericMjcf

    counts = [restarts, iterations, replan_iterations, replan_every]
    if min(n for n in counts if n is not None) < 1:
        raise ConfigError("--iterations, --restarts, --replan-every, --replan-iterations >= 1")
    if refine < 0:
        raise ConfigError("--refine must be 0 or more rounds")
    if video and out_dir is None:
        raise ConfigError("--video needs --out")
    seed_mpc = policy is not None and closed_loop is True  # MPC seeded by the policy
    if policy is not None:
        if emulator or refine or closed_loop is False:
            raise ConfigError(
                "--policy brings its own emulator: no --emulator, --refine, --open-loop"
            )
        pol, emu = na.control.load_policy(policy)
        if emu.spec.name != model:
            raise ConfigError(f"{policy} is a policy for {emu.spec.name!r}, not {model!r}")
        task_name = task_name or pol.task
        if task_name != pol.task:
            raise ConfigError(f"{policy} is a policy for {pol.task!r}, not {task_name!r}")
    else:
        emu = na.load(emulator if emulator else model)
    teacher = emu.teacher
    schedule = None
    if goal_schedule is not None:
        if goal is not None or policy is not None or refine or closed_loop is False:
            raise ConfigError(
                "--goal-schedule replaces --goal; not with --policy, --refine or --open-loop"
            )
        if isinstance(teacher, GenericMjcf):
            raise ConfigError("--goal-schedule is for the shipped models' goal families")
        from neuroanimator.control.tasks import read_goal_schedule

        entries = read_goal_schedule(goal_schedule)
        schedule = na.control.goal_schedule(teacher.spec.name, task_name, entries, seconds)
        task = schedule.task
    elif isinstance(teacher, GenericMjcf):
        task = na.control.generic_task(
            teacher, task_name or "pose", goal or "", seconds=seconds, start=start
        )
    elif goal is not None:
        if start is not None:
            raise ConfigError(f"--start is for the pose and point tasks, not {model!r}")
        task = na.control.goal_task(teacher.spec.name, task_name, goal, seconds)
    else:
        if seconds is not None or start is not None:
            raise ConfigError(f"--seconds and --start need --goal for {model!r}")
        task = na.control.get_task(teacher.spec.name, task_name)
    if method is not None and (refine or (policy is not None and not seed_mpc)):
        raise ConfigError("--method is for planning: not with --refine or a policy's play")
    method = na.control.method_for(
        task,
        method,
        closed_loop=closed_loop,
        schedule=schedule,
        policy=pol if seed_mpc else None,
    )
    if method == "ilqr":  # a feedback law, played closed loop whatever the task's default
        closed_loop = True
    closed_loop = task.closed_loop if closed_loop is None else closed_loop
    key = jax.random.key(seed)
    plan = na.control.plan_for(
        closed_loop,
        iterations=iterations or 400,
        restarts=restarts,
        replan_iterations=replan_iterations or 100,
        teacher_checks=teacher_checks,
        envelope_weight=envelope_weight,
    )
    plan.validate()
    if method == "ilqr" and envelope_weight:
        raise ConfigError("--envelope-weight weighs gradient plans: add --method gradient")
    with _progress(as_json) as prog:
        if policy is not None and not seed_mpc:
            bar = _lazy_bar(prog, f"{model} {task.name}: policy on the teacher (super steps)")
            res = na.control.run_policy(pol, task, progress_fn=bar)
            verdict, controls, method = res.verdict, res.verdict.controls, "policy"
            trained = pol.metadata
            extra = {
                "policy": str(policy),
                "policy_us_per_step": res.act_us,
                "policy_backend": res.backend,
                "policy_training_s": trained.get("seconds"),
                "policy_command": trained.get("command"),
            }
        elif refine:
            cfg = na.control.RefineConfig(
                rounds=refine,
                plan=plan,
                closed_loop=closed_loop,
                replan_every=replan_every,
                seed=seed,
            )
            log = (lambda line: None) if as_json else (lambda line: prog.console.print(line))
            res = na.control.refine(emu, task, cfg, log_fn=log)
            verdict, controls, emu = res.verdict, res.controls, res.emulator
            method = ("gradient-mpc" if closed_loop else "gradient-open-loop") + "+refine"
            extra = {
                "rounds": res.rounds,
                "history": list(res.history),
                "teacher_evaluations": res.teacher_evaluations,
            }
        else:
            if method == "ilqr":
                what = "iLQR feedback (super steps)"
            else:
                what = "MPC (super steps)" if closed_loop else "gradient descent (iterations)"
            bar = _lazy_bar(prog, f"{model} {task.name}: {what}")
            res = na.control.solve(
                emu,
                task,
                plan,
                key=key,
                closed_loop=closed_loop,
                replan_every=replan_every,
                progress_fn=bar,
                schedule=schedule,
                policy=pol if seed_mpc else None,
                method=method,
                ilqr=na.control.ILQRConfig(
                    **({"iterations": iterations} if iterations else {}),
                    **({"replan_iterations": replan_iterations} if replan_iterations else {}),
                    seed_restarts=restarts,
                ),
            )
            verdict, controls, method, extra = res.verdict, res.controls, res.method, res.figures
            if seed_mpc:
                method, extra = method + "+policy", {**extra, "policy": str(policy)}
            if schedule is not None:
                extra = {**extra, "goal_schedule": schedule.to_dict()}
    result = {
        "model": model,
        "task": task.name,
        **({"goal": goal} if goal is not None else {}),
        **({"start": start} if start is not None else {}),
        "method": method,
        **verdict.to_dict(),
        "wall_s": res.wall_s,
        "seed": seed,
        **extra,
    }
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        emu_states = emu.rollout(task.start_state()[None], controls[None])[0]
        write_npz_atomic(
            out_dir / "controls.npz",
            controls=controls,
            teacher_states=verdict.states,
            emulator_states=emu_states,
        )
        write_text_atomic(
            out_dir / "task.json", json.dumps({**task.to_dict(), "result": result}, indent=1) + "\n"
        )
        result["out"] = str(out_dir)
        if refine and res.rounds:
            from neuroanimator.emulator.io import save

            save(emu.with_metadata(refine_command=_command_line()), out_dir / "emulator")
            result["emulator"] = str(out_dir / "emulator")
        if video:
            from neuroanimator.render.video import render_trajectories

            goal = None if task.target is None else np.asarray(task.target, dtype=np.float64)
            shown = "" if goal is None else "; green: the goal"
            with _progress(as_json) as prog:
                render_trajectories(
                    teacher,
                    [verdict.states, emu_states],
                    ["teacher", "emulator (open-loop replay)"],
                    out_dir / "control.mp4",
                    title=f"{model} {task.name} ({method}{shown})",
                    goal=goal,
                    progress_fn=_lazy_bar(prog, "rendering"),
                )
            result["video"] = str(out_dir / "control.mp4")
    if as_json:
        _emit(result)
        return
    word = "[bold green]success[/]" if verdict.success else "[bold red]failure[/]"
    errs = ", ".join(f"{k} {v:.3g}" for k, v in verdict.errors.items())
    out.print(
        f"{model} {task.name} ({method}): {word} on the teacher; objective "
        f"{verdict.objective:.4g}; {errs}; {res.wall_s:.2f} s"
    )
    out.print(f"  task: {task.description}")
    if out_dir is not None:
        out.print(f"  wrote {out_dir}/controls.npz and task.json")


@app.command("train-policy")
def train_policy(
    model: Annotated[
        str, typer.Argument(help="Model name (its shipped emulator), or an emulator directory.")
    ],
    out_dir: Annotated[Path, typer.Option("--out", help="Output directory of the policy.")],
    task_name: Annotated[
        str | None, typer.Option("--task", help="Task family (default: the model's first).")
    ] = None,
    iterations: Annotated[
        int | None,
        typer.Option(
            help="Most optimizer steps through the emulator; default 3000, or 0 where the "
            "family's policies start from plans (the dolphin's)."
        ),
    ] = None,
    minutes: Annotated[
        float | None, typer.Option(help="Most wall-clock minutes of training.")
    ] = None,
    batch: Annotated[int, typer.Option(help="Random goals per optimizer step.")] = 128,
    hidden: Annotated[
        str | None,
        typer.Option(
            help="Hidden widths, comma separated; default: the task family's own "
            "(recorded in the policy's metadata)."
        ),
    ] = None,
    patience: Annotated[
        int, typer.Option(help="Stop after this many checks (every 100 steps) without gain.")
    ] = 8,
    learning_rate: Annotated[
        float, typer.Option(help="Adam's initial learning rate (decayed to a tenth).")
    ] = 1e-3,
    clock: Annotated[
        str | None,
        typer.Option(
            help="Periods (s) of a clock the policy sees, comma separated (a gait's rhythm); "
            "'' for none; default: the task family's."
        ),
    ] = None,
    plans: Annotated[
        int | None,
        typer.Option(
            help="Random goals planned open loop on the emulator that the policy is first "
            "fitted to play (0: none); default: the task family's (256 for the dolphin)."
        ),
    ] = None,
    step_noise: Annotated[
        float | None,
        typer.Option(
            help="One-step error added to each training rollout's super steps, in deviations "
            "of the emulator's error model (0: none); default: the task family's."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the training goals and weights.")] = 0,
    check: Annotated[
        int, typer.Option(help="Random held-out goals the policy is then played on the teacher.")
    ] = 8,
    as_json: JsonOpt = False,
) -> None:
    """Train a goal-conditioned policy by backpropagation through emulator rollouts over
    random goals of a task family; save it; play it on the teacher on held-out goals."""
    import neuroanimator as na
    from neuroanimator.errors import ConfigError
    from neuroanimator.evaluate import HELD_OUT_SEED

    widths = None if hidden is None else _widths(hidden)
    if minutes is not None and not minutes > 0:
        raise ConfigError("--minutes must be positive")
    try:
        periods = None if clock is None else tuple(float(c) for c in clock.split(",") if c.strip())
    except ValueError:
        raise ConfigError(f"--clock must be comma-separated seconds, got {clock!r}") from None
    if check < 0:
        raise ConfigError("--check must be 0 or more goals")
    if out_dir.exists() and not (out_dir / "policy.json").is_file():
        raise ConfigError(f"--out {out_dir} exists and is not a policy directory")
    emu = na.load(model)
    config = na.control.PolicyConfig(
        hidden=widths,
        batch=batch,
        iterations=iterations,
        seconds=None if minutes is None else 60.0 * minutes,
        patience=patience,
        learning_rate=learning_rate,
        clock=periods,
        plans=plans,
        step_noise=step_noise,
        seed=seed,
    )
    with _progress(as_json) as prog:
        res = na.control.train_policy(
            emu,
            task_name,
            config,
            progress_fn=_lazy_bar(prog, f"{emu.spec.name}: policy training"),
            command=_command_line(),
        )
    na.control.save_policy(res.policy, emu, out_dir)
    runs = []
    goals = na.control.random_goals(emu.spec.name, res.policy.task, check, HELD_OUT_SEED)
    compiled = res.policy.compile()
    for g in goals:
        task = na.control.goal_task(emu.spec.name, res.policy.task, g)
        run = na.control.run_policy(compiled, task)
        runs.append(
            {"goal": g, **run.verdict.to_dict(), "wall_s": run.wall_s, "act_us": run.act_us}
        )
    result = {
        "model": emu.spec.name,
        "task": res.policy.task,
        "out": str(out_dir),
        "iterations": res.iterations,
        "seconds": res.seconds,
        "stopped_because": res.stopped_because,
        "validation_objective": min(h["validation_objective"] for h in res.history),
        "check_goal_seed": HELD_OUT_SEED,
        "check_success_rate": (sum(r["success"] for r in runs) / len(runs)) if runs else None,
        "checks": runs,
    }
    if as_json:
        _emit(result)
        return
    out.print(
        f"{emu.spec.name} {res.policy.task} policy: {res.iterations} iterations in "
        f"{res.seconds:.0f} s ({res.stopped_because}); validation objective on the emulator "
        f"{result['validation_objective']:.4g}; wrote {out_dir}"
    )
    if runs:
        ok = sum(r["success"] for r in runs)
        out.print(f"  on the teacher: {ok} of {len(runs)} held-out random goals reached")


@app.command()
def fit(
    model: Annotated[str, typer.Argument(help="MJCF file (.xml) of the model.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Output directory of the fit.")],
    minutes: Annotated[
        float,
        typer.Option(
            help="Time budget of data generation and training (minutes); the report adds one "
            "or two."
        ),
    ] = 12.0,
    fps: Annotated[float, typer.Option(help="Target frame rate; sets the super step.")] = 30.0,
    push_bodies: Annotated[
        str, typer.Option(help="Bodies that take external pushes, comma separated.")
    ] = "",
    keep_simulator: Annotated[
        bool,
        typer.Option(
            "--keep-simulator", help="Keep the file's timestep and integrator (no check)."
        ),
    ] = False,
    hidden: Annotated[str, typer.Option(help="Hidden widths, comma separated.")] = "128,128",
    activation: Annotated[
        str, typer.Option(help="silu, tanh, sigmoid, relu, gelu or softsign.")
    ] = "silu",
    seed: Annotated[int, typer.Option(help="Data and initialization seed.")] = 0,
    video: Annotated[bool, typer.Option("--video/--no-video", help="Render the clip.")] = True,
    force: Annotated[
        bool, typer.Option("--force", help="Replace a different fit in --out.")
    ] = False,
    as_json: JsonOpt = False,
) -> None:
    """MJCF file -> converged teacher -> data -> emulator -> report, in one command.

    Resumes an interrupted run with the same settings; OUT/report.md and OUT/report.json hold
    the accuracy, speed, simulator check and the clip; OUT/emulator is the emulator (any
    command taking a model takes OUT).
    """
    from neuroanimator.errors import ConfigError
    from neuroanimator.fit import FitConfig
    from neuroanimator.fit import fit as run_fit

    if not model.lower().endswith((".xml", ".mjb")):
        raise ConfigError(f"fit takes an MJCF file (.xml), got {model!r}")
    widths = _widths(hidden)
    config = FitConfig(
        minutes=minutes,
        fps=fps,
        push_bodies=tuple(b.strip() for b in push_bodies.split(",") if b.strip()),
        keep_simulator=keep_simulator,
        hidden=widths,
        activation=activation,
        seed=seed,
        video=video,
    )
    with _progress(as_json) as prog:
        tasks: dict[str, int] = {}

        def on_progress(stage: str, done: int, total: int) -> None:
            # "timing: batch 1" and "timing: batch 1024" share one bar, the detail beside it
            key, _, info = stage.partition(": ")
            if key not in tasks:
                for t in tasks.values():
                    prog.update(t, completed=prog.tasks[t].total)
                tasks[key] = prog.add_task(key, total=max(total, 1), info="")
            prog.update(tasks[key], completed=done, total=max(total, 1), info=info)

        report = run_fit(
            model, out_dir, config, force=force, progress_fn=on_progress, command=_command_line()
        )
    if as_json:
        _emit(report)
        return
    acc, sp = report["accuracy"], report["speed"]
    errs = ", ".join(
        f"{100 * m:.2f} % at {h:g} s" for h, m in zip(acc["horizons_s"], acc["median"], strict=True)
    )
    out.print(
        f"fitted {report['model']} in {out_dir}: median key-point error {errs}; "
        f"{sp['speedup_batch1']:.0f}× / {sp['speedup_batch1024']:.0f}× faster than the teacher "
        f"at batch 1 / 1024; report in {out_dir / 'report.md'}"
    )


@app.command()
def view(
    models: Annotated[
        list[str] | None,
        typer.Argument(help="Shipped model names or emulator directories (default: the zoo)."),
    ] = None,
    port: Annotated[int, typer.Option(help="Port on 127.0.0.1 (0: any free port).")] = 8765,
    no_open: Annotated[bool, typer.Option("--no-open", help="Do not open a browser.")] = False,
) -> None:
    """Serve the live viewer on 127.0.0.1: the emulators run in the page (ONNX, onnxruntime-web)
    and are drawn with three.js; drive them with the keys, compare them with their teachers."""
    import tempfile
    import time
    import webbrowser

    from neuroanimator.errors import ConfigError
    from neuroanimator.export.viewer import ZOO, build_site, running

    if not 0 <= port <= 65535:
        raise ConfigError(f"--port {port}: give a port from 0 (any free one) to 65535")
    names = list(models) if models else list(ZOO)
    with tempfile.TemporaryDirectory(prefix="neuroanimator-view-") as root:
        with _progress() as prog:
            task = prog.add_task("exporting", total=len(names), info="")
            seen: list[str] = []

            def progress(name: str) -> None:
                prog.update(task, completed=len(seen), info=name)
                seen.append(name)

            build_site(root, names, progress=progress)
            prog.update(task, completed=len(names), info="")
        with running(root, port) as server:
            out.print(f"viewer at {server.url} (Ctrl-C to stop)")
            if not no_open:
                with contextlib.suppress(webbrowser.Error):
                    webbrowser.open(server.url)
            try:
                while True:
                    time.sleep(3600)
            except KeyboardInterrupt:
                out.print("stopped")


@app.command()
def demo(
    out_dir: Annotated[Path, typer.Option("--out", help="Output directory.")] = Path("demo-output"),
    as_json: JsonOpt = False,
) -> None:
    """The main job: every shipped emulator vs its teacher — side-by-side video, plots, speed
    and accuracy tables — gathered in OUT/index.html."""
    from neuroanimator.demo import run_demo

    res = run_demo(out_dir, console=None if as_json else out)
    if as_json:
        _emit(res)


def main() -> None:
    """Entry point: user errors become one line on stderr and exit code 1."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from neuroanimator.cache import enable_xla_cache
    from neuroanimator.errors import USER_ERRORS

    enable_xla_cache()  # a command run again loads what it compiled before

    try:
        app()
    except USER_ERRORS as e:
        err.print(f"[bold red]error:[/] {e}", highlight=False, soft_wrap=True)
        sys.exit(1)
    except KeyboardInterrupt:
        err.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
