"""Closed loop with the iterated smoother: ``python -m experiments.far_closed_loop``.

Runs each case (a shipped scenario with optional ``[controller]`` overrides;
default ``pentagon-infinite-lam1`` and ``pentagon-cuf`` at λ = 1) in process
(``experiments.inprocess``) for each seed with the default and the iterated
smoother, and writes ``results/analysis/far_states/closed_loop.json``: time to F,
final formation error, closest approach, compute per correction (median, p90,
p99 over every robot's commands) and, for the iterated smoother, how often each
status was reported (the metrics' solver_status_counts), the count of
non-converged commands and the histogram of passes per command. Resumable: a finished run directory is not rerun, and
the JSON is rewritten after each run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CASES = ("pentagon-infinite-lam1", "pentagon-cuf:lam=1")
SMOOTHERS = ("unscented", "iterated")


def parse_case(case: str) -> tuple[str, list[str]]:
    """``"NAME:a=1,b=2"`` -> (NAME, ["a=1", "b=2"])."""
    name, _, params = case.partition(":")
    return name, [p for p in params.split(",") if p]


def case_tag(case: str) -> str:
    name, params = parse_case(case)
    return "-".join([name] + [p.replace("=", "") for p in params])


def row_of(case: str, smoother: str, seed: int, duration: float, rd: Path) -> dict:
    """One run's row, from its metrics.json and record."""
    from world.record import read_record
    name, params = parse_case(case)
    m = json.loads((rd / "metrics.json").read_text())
    rec = read_record(rd)
    ms = rec.compute_ms[np.isfinite(rec.compute_ms)]
    iters = rec.solver_iters[rec.solver_iters >= 0] if rec.solver_iters is not None else np.zeros(0, int)
    pct = (lambda q: float(np.percentile(ms, q)) if ms.size else None)
    ttf = m.get("time_to_formation")
    return {"case": case, "scenario": name, "params": params, "smoother": smoother, "seed": seed,
            "duration": duration, "time_to_formation": ttf, "formed": ttf is not None and ttf <= duration,
            "formation_error_final": m.get("formation_error_final"), "min_distance": m.get("min_distance"),
            "collisions": m.get("collisions"), "duration_simulated": m.get("duration_simulated"),
            "commands": int(ms.size), "compute_ms_median": pct(50), "compute_ms_p90": pct(90),
            "compute_ms_p99": pct(99), "compute_ms_mean": float(ms.mean()) if ms.size else None,
            "status_counts": m.get("solver_status_counts", {}),
            "solver_not_converged": m.get("solver_not_converged"),
            "passes_histogram": {int(k): int(c) for k, c in enumerate(np.bincount(iters)) if c},
            "wall_s": m.get("wall_s"), "run_dir": str(rd)}


def run(cases: list[str], seeds: list[int], duration: float, runs_dir: Path, out: Path,
        smoothers=SMOOTHERS) -> list[dict]:
    rows = []
    for case in cases:
        name, params = parse_case(case)
        for seed in seeds:
            for smoother in smoothers:
                rd = runs_dir / f"{case_tag(case)}-{smoother}-seed{seed}"
                metrics = rd / "metrics.json"
                if not (metrics.is_file() and json.loads(metrics.read_text()).get("completed")):
                    env = dict(os.environ, PYTHONPATH=str(ROOT))
                    cmd = [sys.executable, "-m", "experiments.inprocess", name, "--seed", str(seed),
                           "--duration", repr(duration), "--param", f"smoother={smoother}", "--out", str(rd)]
                    for p in params:
                        cmd += ["--param", p]
                    subprocess.run(cmd, cwd=ROOT, env=env, check=True)
                rows.append(row_of(case, smoother, seed, duration, rd))
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_text(json.dumps(rows, indent=1))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.far_closed_loop", description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", default=";".join(CASES),
                   help="';'-separated NAME[:param=value,...] (default %(default)s)")
    p.add_argument("--seeds", default="1,2,3,4,5,6,7,8,9,10")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--runs", type=Path, default=Path("runs/far_closed_loop"))
    p.add_argument("--out", type=Path, default=Path("results/analysis/far_states/closed_loop.json"))
    args = p.parse_args(argv)
    rows = run([c for c in args.cases.split(";") if c], [int(s) for s in args.seeds.split(",")], args.duration,
               args.runs, args.out)
    print(json.dumps([{k: r[k] for k in ("case", "smoother", "seed", "time_to_formation", "compute_ms_median",
                                         "status_counts")} for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
