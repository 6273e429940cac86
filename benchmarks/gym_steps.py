"""Gymnasium env steps per second: the emulator's envs against the same envs on the teacher,
single (one ``step`` call per super step from Python) and vector (``--batch`` envs stepped in
one call), measured alternately in one process, and the emulator's envs again with
``envelope=True`` (the training-envelope score of every step, for emulators with an
uncertainty model); prints JSON.

    python benchmarks/gym_steps.py                           # every shipped model, batch 1024
    python benchmarks/gym_steps.py pendulum --task swing-up  # with a task's reward and success
    python benchmarks/gym_steps.py runs/reacher --task pose --goal joint0=1,joint1=-1

Random actions from the action space (seeded); episodes reset when they end. The figures are
env steps (one super step of one environment) per wall second, median of ``--repeats``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import neuroanimator as na


def _single_rate(env, steps: int, seed: int) -> float:
    env.reset(seed=seed)
    env.action_space.seed(seed)
    acts = [env.action_space.sample() for _ in range(steps)]
    t0 = time.perf_counter()
    for a in acts:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def _vector_rate(venv, steps: int, seed: int) -> float:
    venv.reset(seed=seed)
    venv.action_space.seed(seed)
    acts = [venv.action_space.sample() for _ in range(steps)]
    t0 = time.perf_counter()
    for a in acts:
        venv.step(a)
    return steps * venv.num_envs / (time.perf_counter() - t0)


def measure(model: str, task: str | None, goal: str | None, batch: int, repeats: int) -> dict:
    emu = na.load(model)
    kw = {"goal": goal} if goal else {}
    envs = {
        "emulator": na.gym.make(emu, task, **kw),
        "teacher": na.gym.make(emu, task, teacher=True, **kw),
    }
    venvs = {
        "emulator": na.gym.make_vec(emu, batch, task, **kw),
        "teacher": na.gym.make_vec(emu, batch, task, teacher=True, **kw),
    }
    if emu.uncertainty is not None:  # what reporting the envelope at every step costs
        envs["emulator+envelope"] = na.gym.make(emu, task, envelope=True, **kw)
        venvs["emulator+envelope"] = na.gym.make_vec(emu, batch, task, envelope=True, **kw)
    for e in envs.values():  # compile, warm threads
        _single_rate(e, 50, 0)
    for v in venvs.values():
        _vector_rate(v, 2, 0)
    single = {k: [] for k in envs}
    vector = {k: [] for k in venvs}
    for r in range(repeats):
        for k in envs:  # alternating, so that drift hits both sides alike
            emulated = k != "teacher"
            single[k].append(_single_rate(envs[k], 2000 if emulated else 300, r))
            vector[k].append(_vector_rate(venvs[k], 20 if emulated else 3, r))
    med = lambda xs: float(np.median(xs))  # noqa: E731
    res = {
        "model": emu.spec.name,
        "task": task,
        "batch": batch,
        "single_steps_per_s": {k: med(v) for k, v in single.items()},
        "vector_steps_per_s": {k: med(v) for k, v in vector.items()},
    }
    res["single_speedup"] = (
        res["single_steps_per_s"]["emulator"] / res["single_steps_per_s"]["teacher"]
    )
    res["vector_speedup"] = (
        res["vector_steps_per_s"]["emulator"] / res["vector_steps_per_s"]["teacher"]
    )
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="*", help="shipped model names or emulator/fit directories")
    ap.add_argument("--task", default=None)
    ap.add_argument("--goal", default=None)
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    models = args.models or ["pendulum", "truck", "lander", "dolphin"]
    out = [measure(m, args.task, args.goal, args.batch, args.repeats) for m in models]
    print(json.dumps(out if len(out) > 1 else out[0], indent=1))


if __name__ == "__main__":
    main()
