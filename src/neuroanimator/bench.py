"""The speed protocol (DESIGN §6): teacher vs emulator, in one process, alternating.

For each batch size both roll out the same held-out inputs for ``steps`` super steps — the
teacher on its fastest path (``simulate``: ``mujoco.rollout`` on a persistent thread pool, in
its converged configuration), the emulator as one jitted call — alternately, ``repeats`` times;
the medians give seconds of wall time per simulated second of one trajectory. A slow teacher
on a large batch rolls out fewer super steps (at least one) so that one call lasts at most
about 4 s; both sides always run the same inputs. Also measured:
the latency of one Python call per super step (the interactive case), and the machine's
floor: its fp32 matmul peak and the network's arithmetic, as GFLOP/s achieved.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from .emulator.emulator import Emulator
from .emulator.rollout import host_inputs
from .evaluate import HELD_OUT_SEED, held_out
from .machine import cpu, flops, peak_gflops
from .models.base import AbstractTeacher

#: seconds of untimed calls before each timing: the other side's run in between leaves caches
#: and worker threads busy or cold for a while (measured on 2 cores, the dolphin's batch-1
#: emulator step took 6.6 us just after its XLA teacher's call, 4.3 us 10-30 ms after, 3.8 us
#: from 30 ms on; three warm-up calls, 0.5 ms, left bench's figure at 5.3 us)
WARMUP_S = 0.05


def _time(fn, min_seconds: float = 0.05, warmup: int = 3, warmup_s: float = WARMUP_S) -> float:
    """Seconds per call of ``fn``, calling it enough times to last ``min_seconds``, after
    untimed calls (at least ``warmup`` of them, lasting at least ``warmup_s``). A call that
    lasts longer than a second is its own measurement: cold caches are noise at that scale."""
    t0 = time.perf_counter()
    fn()
    once = time.perf_counter() - t0
    if once > 1.0:
        return once
    n = 1
    while n < warmup or time.perf_counter() - t0 < warmup_s:
        fn()
        n += 1
    t0 = time.perf_counter()
    fn()
    once = time.perf_counter() - t0
    k = max(1, int(min_seconds / max(once, 1e-7)))
    t0 = time.perf_counter()
    for _ in range(k):
        fn()
    return (time.perf_counter() - t0) / k


def teacher_config(teacher: AbstractTeacher) -> str:
    sp = teacher.spec
    return (
        f"{sp.integrator} dt={sp.dt * 1e3:g} ms, {sp.n} steps per {sp.dt_super * 1e3:g} ms "
        f"super step, {teacher.simulator()}"
    )


def bench(
    emulator: Emulator,
    teacher: AbstractTeacher | None = None,
    *,
    batches: tuple[int, ...] = (1, 1024),
    steps: int | None = 40,
    repeats: int = 7,
    seed: int = HELD_OUT_SEED,
    backend: str = "auto",
    progress_fn: Callable[[int, int, str], None] | None = None,
) -> dict:
    """Speedups of ``emulator`` over ``teacher`` (JSON-ready dict), and the emulator against
    the machine's floor.

    The emulator runs through its compiled handle (``emulator.compile(backend)``): the host
    kernel at small batches, XLA at large ones (``backend`` per batch in ``by_batch``).

    Keys: ``speedup_batch1``, ``speedup_batch1024`` (where those batches are measured),
    ``by_batch`` (per batch: teacher and emulator seconds per simulated second, speedup, µs
    per super step, achieved GFLOP/s and fraction of the peak, backend; the emulator is timed
    over ``steps`` super steps, the teacher over ``teacher_steps``, fewer where one step of
    the batch costs over a second), ``call_latency_us``
    (one ``compiled.step`` call per super step, batch 1, from Python),
    ``teacher_call_latency_us`` (one ``simulate`` call per super step), ``peak_gflops`` (an
    fp32 2048² matmul in the same run), ``flops_per_step`` (the network's multiply-adds ×2),
    ``cpu``, ``teacher_config``. ``progress_fn(done, total, stage)`` counts the measurements
    (the peak, each batch's compilation and repeats, the per-call latency).
    """
    teacher = emulator.teacher if teacher is None else teacher
    steps = 40 if steps is None else int(steps)
    total = 2 + len(batches) * (1 + repeats)
    done = 0

    def say(now: str, step: int = 1) -> None:  # ``step`` more done; ``now`` running
        nonlocal done
        done += step
        if progress_fn is not None:
            progress_fn(done, total, now)

    say("matmul peak", 0)
    compiled = emulator.compile(backend)
    sp = teacher.spec
    zeros = [jnp.zeros(n, jnp.float32) for n in (sp.nstate, sp.ncontrol, sp.nforce)]
    flops_per_step = flops(lambda s, u, f: compiled.folded.step(s, u, f), *zeros)
    peak = peak_gflops()
    by_batch = {}
    for B in batches:
        say(f"batch {B}: compiling")
        s0, u, f = held_out(teacher, B, steps, seed)
        teacher.simulate(s0, u[:, :1], f[:, :1])  # compiles (JAX teachers), warms threads
        t0 = time.perf_counter()
        teacher.simulate(s0, u[:, :1], f[:, :1])
        k = int(min(steps, max(1, 4.0 // max(time.perf_counter() - t0, 1e-9))))
        # the emulator runs all ``steps`` (a one-step rollout of a large batch would time the
        # kernel's start-up more than its steps); an expensive teacher runs fewer, ``k``
        es0, eu, ef = (np.ascontiguousarray(a) for a in host_inputs(teacher, s0, u, f))
        u, f = u[:, :k], f[:, :k]
        compiled.rollout_raw(es0, eu, ef)  # compile
        tt, te = [], []
        t0 = time.perf_counter()
        teacher.simulate(s0, u, f)
        first = time.perf_counter() - t0
        # an expensive teacher gets fewer repeats (each call is a long measurement already)
        reps = repeats if first < 2.0 else min(repeats, 3)
        total -= repeats - reps
        for r in range(reps):
            say(f"batch {B}: repeat {r + 1} of {reps}")
            if r == 0 and first > 1.0:  # a call over a second is its own measurement (_time)
                tt.append(first)
            else:
                tt.append(_time(lambda: teacher.simulate(s0, u, f)))  # noqa: B023
            te.append(_time(lambda: compiled.rollout_raw(es0, eu, ef)))  # noqa: B023
        t_teacher = float(np.median(tt)) / (k * sp.dt_super) / B
        t_emu = float(np.median(te)) / (steps * sp.dt_super) / B
        us_step = t_emu * sp.dt_super * 1e6
        by_batch[str(B)] = {
            "steps": steps,
            "teacher_steps": k,
            "backend": compiled.backend_for(B),
            "teacher_s_per_sim_s": t_teacher,
            "emulator_s_per_sim_s": t_emu,
            "speedup": t_teacher / t_emu,
            "teacher_us_per_super_step": t_teacher * sp.dt_super * 1e6,
            "emulator_us_per_super_step": us_step,
            "gflops": flops_per_step / us_step / 1e3,
            "fraction_of_peak": flops_per_step / us_step / 1e3 / peak,
        }
    # interactive case: one Python call per super step, batch 1
    say("one call per super step")
    s0, u, f = held_out(teacher, 1, 1, seed)
    cs, cu, cf = (np.asarray(a[0].reshape(-1), np.float32) for a in (s0, u, f))
    compiled.step(cs, cu, cf)
    lat = float(np.median([_time(lambda: compiled.step(cs, cu, cf)) for _ in range(repeats)]))
    tlat = float(np.median([_time(lambda: teacher.simulate(s0, u, f)) for _ in range(repeats)]))
    say("done")
    res = {
        "model": sp.name,
        "teacher_config": teacher_config(teacher),
        "cpu": cpu(),
        "steps": steps,
        "repeats": repeats,
        "batches": list(batches),
        "by_batch": by_batch,
        "call_latency_us": lat * 1e6,
        "call_backend": compiled.backend_for(1),
        "teacher_call_latency_us": tlat * 1e6,
        "peak_gflops": peak,
        "flops_per_step": flops_per_step,
        "n_params": emulator.net.n_params,
        "hidden": list(emulator.net.hidden),
        "activation": emulator.net.activation,
    }
    for B in batches:
        res[f"speedup_batch{B}"] = by_batch[str(B)]["speedup"]
    return res
