"""Control benchmark: gradient descent through the emulator (open loop and MPC) and iLQR's
feedback law through it against simulated annealing and CMA-ES on the teacher, per task, in
one process; prints JSON.

Every method is judged by the task's success test on the teacher. Wall time to success:
- gradient, open loop: synthesis with the best restarts played on the teacher every ``chunk``
  iterations (one batched teacher call), stopping at the first success; the jit compilation
  is done by an untimed warm-up run and reported separately (``compile_s``);
- gradient, closed loop (MPC), and iLQR (``ilqr-mpc``): the whole receding-horizon run
  (planning and teacher steps), after an untimed warm-up run;
- baselines: from the start of the search to the first teacher trajectory that succeeds, or
  the budget.

With ``--seeds N`` every gradient method runs with seeds 0..N-1 (``--baseline-seeds`` for the
baselines) and reports its successes and the median time to success, a failed seed counting
as never succeeding; the speed-up is the ratio of the best medians.

Per-model gradient settings (``GRADIENT``) are the ones the task was tuned with; the
baselines get the same budget on every task.

    .venv/bin/python benchmarks/control.py --budget-s 60          # ~6 min on two cores
    .venv/bin/python benchmarks/control.py --models lander --seeds 5 --baselines
    .venv/bin/python benchmarks/control.py --tasks reach --budget-s 20
    .venv/bin/python benchmarks/control.py --models truck lander --budget-s 60
    .venv/bin/python benchmarks/control.py --models lander --emulator lander=runs/lander-a
    .venv/bin/python benchmarks/control.py --random-goals 10      # goal families, seeded
    .venv/bin/python benchmarks/control.py --random-schedules 8   # goals that change
    .venv/bin/python benchmarks/control.py --random-goals 8 --models pendulum \
        --policy pendulum=runs/policies/pendulum-reach              # + a trained policy

With ``--random-goals N`` each model's goal family (``control.tasks.GoalFamily``: truck
``park``, lander ``land``, dolphin ``swim``, pendulum ``reach``) is run on N goals drawn from
its documented random range (``--goal-seed``), each by the task's own method (MPC where the task
is closed loop) with the settings ``neuroanimator control MODEL --goal ...`` runs
(``na.control.solve``'s defaults, not ``GRADIENT``'s: what a user gets), judged on the teacher,
the time excluding the compilation: an untimed warm-up run of the first goal of each horizon
(the family's planner and its verdict's objective are compiled once per horizon, the goal
values traced); the report gives
the success rate and the median time to success. ``--policy MODEL=DIR`` also plays a
goal-conditioned policy (``neuroanimator train-policy``) on the same goals, with its training
time beside, and per goal served; ``--policy-mpc`` also runs MPC through the policy's
emulator with its plans seeded by the policy (``control --policy DIR --closed-loop``). With
``--random-schedules N`` MPC follows N schedules per family: a random goal, replaced by
another at a random time in the first third of the first one's horizon, judged at the end (the
wall time includes the compilation: one per schedule horizon).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402

import neuroanimator as na  # noqa: E402
from neuroanimator.control import (  # noqa: E402
    BASELINES,
    BaselineConfig,
    MPCConfig,
    SynthConfig,
    mpc,
    synthesize,
    tasks_for,
)
from neuroanimator.emulator.io import zoo_path  # noqa: E402

#: gradient settings per model: MPC iterations of the first plan, iterations per re-plan
#: (chunk) and super steps between re-plans; restarts of both
GRADIENT: dict[str, dict[str, int]] = {
    "pendulum": {"mpc_iterations": 800, "mpc_chunk": 100, "replan_every": 5, "restarts": 8},
    "truck": {"mpc_iterations": 300, "mpc_chunk": 50, "replan_every": 4, "restarts": 8},
    "lander": {"mpc_iterations": 400, "mpc_chunk": 50, "replan_every": 2, "restarts": 8},
    "dolphin": {"mpc_iterations": 200, "mpc_chunk": 50, "replan_every": 4, "restarts": 8},
}


def _r(x: float, nd: int = 4) -> float:
    return float(f"{x:.{nd}g}")


def _settings(model: str) -> dict[str, int]:
    return GRADIENT.get(model, GRADIENT["pendulum"])


def _outcome(res) -> dict:
    """The verdict on the teacher and the wall time of a gradient, MPC or baseline run."""
    v = res.verdict
    return {
        "success": v.success,
        "objective": _r(v.objective),
        "errors": {k: _r(x) for k, x in v.errors.items()},
        "wall_s": _r(res.wall_s),
        "time_to_success_s": _r(res.wall_s) if v.success else None,
    }


def gradient_open(emu, task, seed: int, iterations: int) -> dict:
    restarts = _settings(task.model)["restarts"]
    cfg = SynthConfig(iterations=iterations, chunk=50, restarts=restarts, check_on_teacher=True)
    t0 = time.perf_counter()
    synthesize(emu, task, cfg, key=jax.random.key(seed + 1000), iterations=cfg.chunk)
    compile_s = time.perf_counter() - t0
    res = synthesize(emu, task, cfg, key=jax.random.key(seed))
    return {
        **_outcome(res),
        "compile_s": _r(compile_s),
        "iterations": res.iterations,
        "emulator_evaluations": res.emulator_evaluations,
        "teacher_evaluations": res.teacher_evaluations,
    }


def gradient_mpc(emu, task, seed: int, iterations: int) -> dict:
    """MPC of one seed; seed 0 (each task's first) runs an untimed warm-up that compiles the
    planner, which the later seeds reuse (JAX's compilations)."""
    g = _settings(task.model)
    n = min(iterations, g["mpc_iterations"])
    plan = SynthConfig(iterations=n, chunk=g["mpc_chunk"], restarts=g["restarts"])
    cfg = MPCConfig(plan=plan, replan_every=g["replan_every"])
    warm_s = None
    if seed == 0:
        t0 = time.perf_counter()
        mpc(emu, task, cfg, key=jax.random.key(seed + 1000))
        warm_s = _r(time.perf_counter() - t0)
    res = mpc(emu, task, cfg, key=jax.random.key(seed))
    return {
        **_outcome(res),
        "warmup_run_s": warm_s,
        "replans": res.replans,
        "emulator_evaluations": res.emulator_evaluations,
        "teacher_evaluations": res.teacher_evaluations,
    }


def ilqr_mpc_run(emu, task, seed: int, iterations: int) -> dict:
    """iLQR's feedback law, re-planned every ``task.replan_every`` super steps with
    ``ILQRConfig``'s defaults (``na.control.solve(..., method="ilqr")``, what ``control
    --method ilqr`` runs), after an untimed warm-up run on seed 0 that compiles it; the seed
    draws the restarts of the gradient plan its first plan starts from."""
    warm_s = None
    if seed == 0:
        t0 = time.perf_counter()
        na.control.solve(emu, task, key=jax.random.key(0), method="ilqr")
        warm_s = _r(time.perf_counter() - t0)
    res = na.control.solve(emu, task, key=jax.random.key(seed), method="ilqr")
    figures = {k: v for k, v in res.figures.items() if k not in ("history", "history_s")}
    return {**_outcome(res), "warmup_run_s": warm_s, **figures}


#: the methods through the emulator, by name (``--methods``)
METHODS = {
    "gradient-open-loop": gradient_open,
    "gradient-mpc": gradient_mpc,
    "ilqr-mpc": ilqr_mpc_run,
}


def baseline(name: str, teacher, task, seed: int, budget_s: float) -> dict:
    res = BASELINES[name](teacher, task, BaselineConfig(budget_s=budget_s, seed=seed))
    return {
        **_outcome(res),
        "teacher_evaluations": res.teacher_evaluations,
        "stopped_because": res.stopped_because,
    }


def _summary(runs: list[dict]) -> dict:
    """Success count and median time to success of one method over seeds; a failed seed
    counts as never succeeding, so the median is None unless most seeds succeed."""
    inf = float("inf")
    times = sorted(r["time_to_success_s"] if r["success"] else inf for r in runs)
    median = times[(len(times) - 1) // 2]
    return {
        "successes": sum(r["success"] for r in runs),
        "seeds": len(runs),
        "median_time_to_success_s": None if median == inf else median,
        "runs": runs,
    }


#: the goal family each model is benchmarked on
GOAL_TASKS = {"pendulum": "reach", "truck": "park", "lander": "land", "dolphin": "swim"}


def policy_run(policy, task) -> dict:
    """A goal-conditioned policy played on the teacher (no optimization at run time), after
    an untimed warm-up run of the same task (compiling the policy and the verdict's objective
    for this horizon), as MPC's time excludes its compilation."""
    t0 = time.perf_counter()
    na.control.run_policy(policy, task)
    warm_s = _r(time.perf_counter() - t0)
    res = na.control.run_policy(policy, task)
    return {
        **_outcome(res),
        "warmup_run_s": warm_s,
        "policy_us_per_step": _r(res.act_us),
        "policy_backend": res.backend,
    }


def solve_run(
    emu, task, seed: int, envelope_weight: float = 0.0, policy=None, warmed: set | None = None
) -> dict:
    """The task's own method as ``neuroanimator control`` runs it (``na.control.solve``, with
    ``--envelope-weight``; with ``policy``, MPC seeded by it as ``control --policy DIR
    --closed-loop`` runs), after an untimed warm-up run of the same task that compiles its
    planner. With ``warmed`` (goals of one family: the planner and the verdict's objective
    are compiled once per horizon, the goal values traced) the warm-up runs only for a
    horizon not in it."""
    closed = task.closed_loop or policy is not None
    plan = na.control.plan_for(closed, envelope_weight=envelope_weight)
    t0 = time.perf_counter()
    kw = {"closed_loop": closed, "policy": policy}
    if warmed is None or task.horizon not in warmed:
        na.control.solve(emu, task, plan, key=jax.random.key(seed + 1000), **kw)
        if warmed is not None:
            warmed.add(task.horizon)
    warm_s = _r(time.perf_counter() - t0)
    res = na.control.solve(emu, task, plan, key=jax.random.key(seed), **kw)
    figures = {k: v for k, v in res.figures.items() if k not in ("history", "history_s")}
    return {**_outcome(res), "warmup_run_s": warm_s, "method": res.method, **figures}


def random_goal_report(args) -> dict:
    from neuroanimator.control.tasks import goal_task, random_goals

    paths = dict(e.split("=", 1) for e in args.emulator)
    policies = dict(e.split("=", 1) for e in args.policy)
    report: dict = {
        "goals_per_family": args.random_goals,
        "goal_seed": args.goal_seed,
        "envelope_weight": args.envelope_weight,
    }
    for model in args.models or list(GOAL_TASKS):
        name = GOAL_TASKS[model]
        goals = random_goals(model, name, args.random_goals, args.goal_seed)
        methods = {}
        if not args.policy_only:
            emu = na.load(paths.get(model, model))
            methods["task"] = lambda task, k, emu=emu, w=set(): solve_run(
                emu, task, k, args.envelope_weight, warmed=w
            )
        for b in args.goal_baselines:
            teacher = na.models.make(model)
            methods[b] = lambda task, k, b=b, teacher=teacher: baseline(
                b, teacher, task, k, args.budget_s
            )
        if model in policies:
            pol, pemu = na.control.load_policy(policies[model])
            if pol.task != name:
                raise SystemExit(f"{policies[model]} is a policy for {pol.task!r}, not {name!r}")
            cpol = pol.compile()  # one host kernel for every goal
            methods["policy"] = lambda task, k, cpol=cpol: policy_run(cpol, task)
            if args.policy_mpc:
                methods["mpc+policy"] = lambda task, k, pol=pol, pemu=pemu, w=set(): solve_run(
                    pemu, task, k, args.envelope_weight, pol, warmed=w
                )
        for method, fn in methods.items():
            runs, labels = [], set()
            for k, goal in enumerate(goals):
                task = goal_task(model, name, goal)
                out = {"goal": [_r(g) for g in goal], **fn(task, k)}
                print(f"{model}/{name} {method} goal {k}: {out}", file=sys.stderr)
                runs.append(out)
                labels.add(out.get("method", method))
            ok = [r for r in runs if r["success"]]
            times = [r["time_to_success_s"] for r in ok]
            label = " and ".join(sorted(labels))
            row = {
                "method": label,
                "success_rate": len(ok) / len(runs),
                "median_time_to_success_s": _r(float(np.median(times))) if times else None,
                "runs": runs,
            }
            if method in ("policy", "mpc+policy"):
                trained = pol.metadata
                row["policy"] = policies[model]
                row["training_s"] = _r(trained["seconds"])
                row["training_s_per_goal"] = _r(trained["seconds"] / len(runs))
                row["training_command"] = trained.get("command")
            report[f"{model}/{name}" + ("" if method == "task" else f" ({method})")] = row
    print(json.dumps(report, indent=1))
    return report


def random_schedule_report(args) -> dict:
    """MPC after goals that change: per family, N schedules of two random goals, the second
    set at a random time in the first third of the first goal's horizon; judged on the teacher
    toward the second goal at the end."""
    from neuroanimator.control.tasks import goal_schedule, goal_task, random_goals

    paths = dict(e.split("=", 1) for e in args.emulator)
    n = args.random_schedules
    report: dict = {"schedules_per_family": n, "goal_seed": args.goal_seed}
    for model in args.models or list(GOAL_TASKS):
        emu = na.load(paths.get(model, model))
        name = GOAL_TASKS[model]
        goals = random_goals(model, name, 2 * n, args.goal_seed)
        rng = np.random.default_rng(args.goal_seed)
        runs = []
        for k in range(n):
            first = goal_task(model, name, goals[2 * k])
            dt = emu.spec.dt_super
            switch = dt * round(rng.uniform(0.1, 1 / 3) * first.horizon)
            sch = goal_schedule(model, name, [(0.0, goals[2 * k]), (switch, goals[2 * k + 1])])
            sol = na.control.solve(emu, sch.task, key=jax.random.key(k), schedule=sch)
            out = {**sch.to_dict(), **_outcome(sol), "replans": sol.figures["replans"]}
            print(f"{model}/{name} schedule {k}: {out}", file=sys.stderr)
            runs.append(out)
        ok = [r for r in runs if r["success"]]
        times = [r["time_to_success_s"] for r in ok]
        report[f"{model}/{name}"] = {
            "method": "gradient-mpc",
            "success_rate": len(ok) / len(runs),
            "median_time_to_success_s": _r(float(np.median(times))) if times else None,
            "runs": runs,
        }
    print(json.dumps(report, indent=1))
    return report


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    ap.add_argument("--models", nargs="*", default=None, help="default: every shipped emulator")
    ap.add_argument("--tasks", nargs="*", default=None, help="task names (default: all)")
    ap.add_argument("--budget-s", type=float, default=60.0, help="seconds per baseline run")
    ap.add_argument("--iterations", type=int, default=1000, help="gradient iterations cap")
    ap.add_argument("--seeds", type=int, default=1, help="seeds 0..N-1 per gradient method")
    ap.add_argument("--baseline-seeds", type=int, default=1, help="seeds per baseline")
    ap.add_argument("--baselines", nargs="*", default=list(BASELINES))
    ap.add_argument(
        "--methods",
        nargs="*",
        default=list(METHODS),
        choices=list(METHODS),
        help="the methods through the emulator to run on each task",
    )
    ap.add_argument(
        "--emulator",
        nargs="*",
        default=[],
        metavar="MODEL=DIR",
        help="use the emulator in DIR for MODEL instead of the shipped one",
    )
    ap.add_argument("--random-goals", type=int, default=0, metavar="N")
    ap.add_argument("--goal-seed", type=int, default=0)
    ap.add_argument(
        "--envelope-weight",
        type=float,
        default=0.0,
        help="with --random-goals: the planner's penalty on leaving the training envelope",
    )
    ap.add_argument(
        "--policy",
        nargs="*",
        default=[],
        metavar="MODEL=DIR",
        help="with --random-goals: also play the goal-conditioned policy in DIR on the goals",
    )
    ap.add_argument(
        "--policy-mpc",
        action="store_true",
        help="with --policy: also MPC through the policy's emulator, its plans seeded by the "
        "policy's",
    )
    ap.add_argument(
        "--policy-only",
        action="store_true",
        help="with --policy or --goal-baselines: skip the task's own method",
    )
    ap.add_argument(
        "--goal-baselines",
        nargs="*",
        default=[],
        choices=list(BASELINES),
        help="with --random-goals: also these searches on the teacher, --budget-s each goal",
    )
    ap.add_argument("--random-schedules", type=int, default=0, metavar="N")
    args = ap.parse_args(argv)
    if args.random_goals:
        return random_goal_report(args)
    if args.random_schedules:
        return random_schedule_report(args)
    if args.seeds < 1 or args.baseline_seeds < 1:
        ap.error("--seeds and --baseline-seeds must be at least 1")
    paths = dict(e.split("=", 1) for e in args.emulator)
    models = args.models or [m for m in na.models.names() if zoo_path(m).is_dir()]
    report: dict = {
        "budget_s": args.budget_s,
        "seeds": args.seeds,
        "baseline_seeds": args.baseline_seeds,
        "cpu_count": os.cpu_count(),
        "jax_backend": jax.default_backend(),
        "tasks": {},
    }
    gradient = {k: METHODS[k] for k in args.methods}
    for model in models:
        emu = na.load(paths.get(model, model))
        for task in tasks_for(model):
            if args.tasks and task.name not in args.tasks:
                continue
            row = {"horizon": task.horizon, "description": task.description, "methods": {}}
            m = row["methods"]
            for name, fn in gradient.items():
                runs = []
                for seed in range(args.seeds):
                    runs.append(fn(emu, task, seed, args.iterations))
                    print(f"{model}/{task.name} {name} seed {seed}: {runs[-1]}", file=sys.stderr)
                m[name] = _summary(runs)
            for b in args.baselines:
                runs = []
                for seed in range(args.baseline_seeds):
                    runs.append(baseline(b, emu.teacher, task, seed, args.budget_s))
                    print(f"{model}/{task.name} {b} seed {seed}: {runs[-1]}", file=sys.stderr)
                m[b] = _summary(runs)
            grad = [m[k]["median_time_to_success_s"] for k in gradient]
            base = [m[b]["median_time_to_success_s"] for b in args.baselines]
            g = min((x for x in grad if x is not None), default=None)
            b = min((x for x in base if x is not None), default=None)
            row["best_gradient_s"], row["best_baseline_s"] = g, b
            row["speedup_vs_best_baseline"] = _r(b / g, 3) if g and b else None
            if g and b is None and args.baselines:
                # no baseline succeeded within its budget: the speed-up is at least budget / g
                row["speedup_vs_best_baseline_at_least"] = _r(args.budget_s / g, 3)
            report["tasks"][f"{model}/{task.name}"] = row
    print(json.dumps(report, indent=1))
    return report


if __name__ == "__main__":
    main()
