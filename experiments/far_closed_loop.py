"""Closed loop with the iterated smoother: ``python -m experiments.far_closed_loop``.

Runs ``pentagon-infinite-lam1`` (λ = 1) in process (``experiments.inprocess``) for
each seed with the default and the iterated smoother, and writes
``results/analysis/far_states/closed_loop.json``: time to F, final formation
error, closest approach, median compute per correction and, for the iterated
smoother, how often each status was reported (from the record's solver_status).
Resumable: a finished run directory is not rerun.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(scenario: str, seeds: list[int], duration: float, runs_dir: Path, out: Path) -> list[dict]:
    from world.record import read_record
    rows = []
    for seed in seeds:
        for smoother in ("unscented", "iterated"):
            rd = runs_dir / f"{scenario}-{smoother}-seed{seed}"
            metrics = rd / "metrics.json"
            if not (metrics.is_file() and json.loads(metrics.read_text()).get("completed")):
                env = dict(os.environ, PYTHONPATH=str(ROOT))
                subprocess.run([sys.executable, "-m", "experiments.inprocess", scenario, "--seed", str(seed),
                                "--duration", repr(duration), "--param", f"smoother={smoother}", "--out", str(rd)],
                               cwd=ROOT, env=env, check=True)
            m = json.loads(metrics.read_text())
            rec = read_record(rd)
            counts = collections.Counter(s for row in rec.solver_status for s in row if s)
            rows.append({"smoother": smoother, "seed": seed, "duration": duration,
                         "time_to_formation": m.get("time_to_formation"),
                         "formation_error_final": m.get("formation_error_final"),
                         "min_distance": m.get("min_distance"), "collisions": m.get("collisions"),
                         "compute_ms_median": m.get("compute_ms_median"), "compute_ms_p99": m.get("compute_ms_p99"),
                         "status_counts": dict(counts), "run_dir": str(rd)})
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(rows, indent=1))
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.far_closed_loop", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="pentagon-infinite-lam1")
    p.add_argument("--seeds", default="1,2,3")
    p.add_argument("--duration", type=float, default=40.0)
    p.add_argument("--runs", type=Path, default=Path("runs/far_closed_loop"))
    p.add_argument("--out", type=Path, default=Path("results/analysis/far_states/closed_loop.json"))
    args = p.parse_args(argv)
    rows = run(args.scenario, [int(s) for s in args.seeds.split(",")], args.duration, args.runs, args.out)
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
