"""The speed protocol (DESIGN §6): teacher vs emulator, in one process, alternating.

For each batch size both roll out the same held-out inputs for ``steps`` super steps — the
teacher on its fastest path (``simulate``: ``mujoco.rollout`` on a persistent thread pool, in
its converged configuration), the emulator as one jitted call — alternately, ``repeats`` times;
the medians give seconds of wall time per simulated second of one trajectory. A slow teacher
on a large batch rolls out fewer super steps (at least one) so that one call lasts at most
about 4 s; both sides always run the same inputs. Also measured:
the latency of one Python call per super step (the interactive case, dominated by dispatch).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from .emulator.emulator import Emulator
from .evaluate import HELD_OUT_SEED, held_out
from .models.base import AbstractTeacher


def _time(fn, min_seconds: float = 0.05, warmup: int = 3) -> float:
    """Seconds per call of ``fn``, calling it enough times to last ``min_seconds``, after
    ``warmup`` untimed calls (the other side's run in between leaves caches and idle worker
    threads cold; measured here, that alone can triple a batch-1 timing). A call that lasts
    longer than a second is its own measurement: cold caches are noise at that scale."""
    t0 = time.perf_counter()
    fn()
    once = time.perf_counter() - t0
    if once > 1.0:
        return once
    for _ in range(warmup - 1):
        fn()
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
    threads = getattr(teacher, "nthread", 1)
    return (
        f"{sp.integrator} dt={sp.dt * 1e3:g} ms, {sp.n} steps per {sp.dt_super * 1e3:g} ms "
        f"super step, mujoco.rollout on {threads} threads"
    )


def bench(
    emulator: Emulator,
    teacher: AbstractTeacher | None = None,
    *,
    batches: tuple[int, ...] = (1, 1024),
    steps: int | None = 40,
    repeats: int = 7,
    seed: int = HELD_OUT_SEED,
) -> dict:
    """Speedups of ``emulator`` over ``teacher`` (JSON-ready dict).

    Keys: ``speedup_batch1``, ``speedup_batch1024`` (where those batches are measured),
    ``by_batch`` (per batch: teacher and emulator seconds per simulated second, speedup),
    ``python_call_latency_us`` (one jitted emulator call per super step, batch 1),
    ``teacher_call_latency_us`` (one ``simulate`` call per super step), ``teacher_config``.
    """
    teacher = emulator.teacher if teacher is None else teacher
    steps = 40 if steps is None else int(steps)
    fn = emulator.compile().rollout_arrays
    by_batch = {}
    for B in batches:
        s0, u, f = held_out(teacher, B, steps, seed)
        teacher.simulate(s0, u[:, :1], f[:, :1])  # compiles (JAX teachers), warms threads
        t0 = time.perf_counter()
        teacher.simulate(s0, u[:, :1], f[:, :1])
        k = int(min(steps, max(1, 4.0 // max(time.perf_counter() - t0, 1e-9))))
        u, f = u[:, :k], f[:, :k]
        sim_s = k * teacher.spec.dt_super
        js0, ju, jf = (jnp.asarray(a, jnp.float32) for a in (s0, u, f))
        fn(js0, ju, jf).block_until_ready()  # compile
        tt, te = [], []
        t0 = time.perf_counter()
        teacher.simulate(s0, u, f)
        # an expensive teacher gets fewer repeats (each call is a long measurement already)
        reps = repeats if time.perf_counter() - t0 < 2.0 else min(repeats, 3)
        for _ in range(reps):
            tt.append(_time(lambda: teacher.simulate(s0, u, f)))  # noqa: B023
            te.append(_time(lambda: fn(js0, ju, jf).block_until_ready()))  # noqa: B023
        t_teacher = float(np.median(tt)) / sim_s / B
        t_emu = float(np.median(te)) / sim_s / B
        by_batch[str(B)] = {
            "steps": k,
            "teacher_s_per_sim_s": t_teacher,
            "emulator_s_per_sim_s": t_emu,
            "speedup": t_teacher / t_emu,
            "teacher_us_per_super_step": t_teacher * teacher.spec.dt_super * 1e6,
            "emulator_us_per_super_step": t_emu * teacher.spec.dt_super * 1e6,
        }
    # interactive case: one Python call per super step, batch 1
    step = jax.jit(lambda s, u, f: emulator.step(s, u, f))
    s0, u, f = held_out(teacher, 1, 1, seed)
    js, ju, jf = (
        jnp.asarray(s0[0], jnp.float32),
        jnp.asarray(u[0, 0], jnp.float32),
        jnp.asarray(f[0, 0], jnp.float32),
    )
    step(js, ju, jf).block_until_ready()
    lat = float(
        np.median([_time(lambda: step(js, ju, jf).block_until_ready()) for _ in range(repeats)])
    )
    tlat = float(np.median([_time(lambda: teacher.simulate(s0, u, f)) for _ in range(repeats)]))
    res = {
        "model": teacher.spec.name,
        "teacher_config": teacher_config(teacher),
        "steps": steps,
        "repeats": repeats,
        "batches": list(batches),
        "by_batch": by_batch,
        "python_call_latency_us": lat * 1e6,
        "teacher_call_latency_us": tlat * 1e6,
        "n_params": emulator.net.n_params,
        "hidden": list(emulator.net.hidden),
        "activation": emulator.net.activation,
    }
    for B in batches:
        res[f"speedup_batch{B}"] = by_batch[str(B)]["speedup"]
    return res
