"""``fit`` over MJCF files it was not tuned on: one row per file, printed as JSON.

    python benchmarks/fit_files.py                       # every gymnasium MuJoCo asset, 2 min each
    python benchmarks/fit_files.py --minutes 12 hopper   # a name (gymnasium's asset) or a path
    python benchmarks/fit_files.py --markdown            # also the table in benchmarks/RESULTS.md

Each file is fitted into ``--out/NAME`` (``neuroanimator fit FILE --out DIR --minutes M
--no-video``; a rerun resumes or reuses a finished fit with the same settings) and reported by
the fit's own held-out evaluation: the simulator the check chose and whether it converged, the
trajectories of data the budget allowed, the median key-point error over the length at 0.5, 1
and 2 s (256 held-out rollouts, seed 2718281), the blown-up fraction, the speedups over the
teacher and the wall time. A file the generic teacher refuses is a row with its one-line error.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import neuroanimator as na
from neuroanimator.errors import USER_ERRORS
from neuroanimator.fit import FitConfig, fit


def _assets() -> Path:
    import gymnasium

    return Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets"


def _resolve(name: str) -> Path:
    p = Path(name)
    if p.suffix == ".xml" and p.exists():
        return p
    q = _assets() / f"{name}.xml"
    if not q.exists():
        raise SystemExit(f"error: no MJCF file {name!r} (not a path, not a gymnasium asset)")
    return q


def _row(path: Path, out: Path, minutes: float, seed: int) -> dict:
    t0 = time.perf_counter()
    try:
        rep = fit(path, out, FitConfig(minutes=minutes, video=False, seed=seed))
    except USER_ERRORS as e:
        return {"model": path.stem, "error": str(e).splitlines()[0]}
    sim, acc, speed = rep["simulator"], rep["accuracy"], rep["speed"]
    chosen = sim["chosen"]
    return {
        "model": path.stem,
        "teacher": rep["teacher"],
        "simulator": f"{chosen['integrator']} {chosen['dt'] * 1e3:g} ms",
        "converged": sim["converged"],
        "trajectories": rep["data"]["trajectories"],
        "training_s": rep["training"]["seconds"],
        "horizons_s": acc["horizons_s"],
        "median": acc["median"],
        "p90": acc["p90"],
        "blowup_fraction": acc["blowup_fraction"],
        "speedup_batch1": speed["speedup_batch1"],
        "speedup_batch1024": speed["speedup_batch1024"],
        "wall_s": time.perf_counter() - t0,
        "out": str(out),
    }


def _markdown(rows: list[dict]) -> str:
    lines = [
        "| file | simulator chosen | data | error at 0.5 / 1 / 2 s | speedup batch 1 / 1024 |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        if "error" in r:
            lines.append(f"| `{r['model']}` | refused: {r['error']} | | | |")
            continue
        sim = r["simulator"] + ("" if r["converged"] else " (none passed: the most accurate)")
        err = " / ".join(f"{m * 100:.1f}" for m in r["median"]) + " %"
        spd = f"{r['speedup_batch1']:.0f}× / {r['speedup_batch1024']:.0f}×"
        lines.append(f"| `{r['model']}` | {sim} | {r['trajectories']:,} | {err} | {spd} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", help="gymnasium asset names or MJCF paths (default: all)")
    ap.add_argument("--minutes", type=float, default=2.0, help="each fit's budget")
    ap.add_argument("--out", type=Path, default=Path("runs/fit-files"), help="fit directories")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--markdown", action="store_true", help="also print a markdown table")
    a = ap.parse_args(argv)
    paths = [_resolve(f) for f in a.files] or sorted(_assets().glob("*.xml"))
    rows = []
    for p in paths:
        print(f"fitting {p.name} ({a.minutes:g} min) ...", file=sys.stderr, flush=True)
        rows.append(_row(p, a.out / p.stem, a.minutes, a.seed))
    print(json.dumps({"minutes": a.minutes, "version": na.__version__, "rows": rows}, indent=1))
    if a.markdown:
        print(_markdown(rows))


if __name__ == "__main__":
    main()
