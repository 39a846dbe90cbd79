"""The command line of the reproduction: ``python -m experiments.reproduce`` (also ``formation
reproduce``), its flags, and the exit status (1 when a step failed)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from protocol import extras

from .pipeline import run_reproduce


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments.reproduce",
                                description="Regenerate every figure and table of the paper's section 5 "
                                            "into a results folder (RESULTS.md, figures/, tables/).")
    p.add_argument("--quick", action="store_true",
                   help="CI: 1 seed, 5 s episodes, coarse grids (checks the pipeline, not the numbers)")
    p.add_argument("--out", type=Path, default=Path("results"), help="results folder (default results/)")
    p.add_argument("--seeds", type=int, metavar="N", help="seeds per controller (default 10; quick 1)")
    p.add_argument("--jobs", type=int, default=1, metavar="J", help="episodes at once (default 1)")
    p.add_argument("--quick-analyses", action="store_true",
                   help="full runtime experiments, but the path-integral check and analysis.mpc_compare "
                        "at their quick settings (each takes 10+ min in full); said so in RESULTS.md")
    p.add_argument("--reuse", action="store_true",
                   help="where a batch's run directories are not on this machine, take its table from "
                        "tables/ and its figures from figures/ of the previous full run (listed in RESULTS.md)")
    p.add_argument("--report-only", action="store_true",
                   help="start no new work: write RESULTS.md from what is finished (implies --reuse; "
                        "unfinished steps are listed)")
    p.add_argument("--sweep-budget", type=float, metavar="S",
                   help="start no new sweep episode after S seconds (the sweep resumes at the next run); "
                        "default: run it to the end (hours on 2 cores)")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if not args.report_only:   # Fig. 8's MPC steps: checked before any step starts
        try:
            extras.require("mpc", "reproduce (the MPC steps of Fig. 8)")
        except extras.MissingExtra as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    path, errors = run_reproduce(args.out, args.quick, args.seeds, args.jobs,
                                 quick_analyses=args.quick_analyses, sweep_budget_s=args.sweep_budget,
                                 reuse=args.reuse, report_only=args.report_only)
    print(path)
    for e in errors:
        print(f"failed: {e}", file=sys.stderr)
    return 1 if errors else 0
