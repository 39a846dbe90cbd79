"""``python -m experiments.inprocess SCENARIO``: one lockstep episode in one process, no Zenoh.

The command line of ``analysis.closedloop.run_episode``: the world's own
``Stepper`` against an in-process link whose agents are the agent process's
pipeline without the transport (decode, ``view_of``, the ``Decider`` with its
reference fallback, ``command_of``, encode), with the run's config from the one
recipe (``launch.catalog`` -> ``agents.recipe.run_config``). In lockstep the record
is the one ``python -m launch`` writes for the same scenario, seed and
``--param`` values, at any valid ``world.dt``, except the measured ``compute_ms``.

For runs too large for one machine's process count, for checks of the scaling
code, and as the baseline of the runtime's overhead. Writes an ordinary run
directory (``python -m launch plot RUN_DIR`` works on it); ``wall_s`` in its
metrics is the stepping wall.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from analysis.closedloop import run_episode as _run
from launch import catalog


def run_episode(plan: catalog.Plan, out: Path, quiet: bool = True, progress: bool = False) -> dict:
    """Run one episode of the plan into ``out``; returns its metrics."""
    if plan.scenario.stepping != "lockstep":
        raise catalog.ScenarioError("stepping: the in-process runner is lockstep only")
    return _run(plan.scenario, plan.config, out, quiet=quiet, progress=progress)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.inprocess", description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", help="a TOML file or a shipped scenario's name (e.g. swarm-100)")
    p.add_argument("--controller", choices=catalog.CONTROLLERS, help="override the scenario's controller")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--duration", type=float, help="override the duration, s")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override a [controller] value (agents.config field), e.g. lam=1; repeatable")
    p.add_argument("--out", help="run directory (default runs/<scenario>-<controller>-seed<N>-inprocess)")
    p.add_argument("--progress", action="store_true", help="a progress bar on stderr")
    args = p.parse_args(argv)
    try:
        plan = catalog.with_params(catalog.plan(args.scenario, seed=args.seed, duration=args.duration,
                                                controller=args.controller), args.param)
        plan = dataclasses.replace(plan, scenario=dataclasses.replace(
            plan.scenario, controller_params=dict(plan.controller_table)))  # recorded as run
    except catalog.ScenarioError as exc:
        print(f"inprocess: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or f"runs/{plan.name}-{plan.controller}-seed{plan.seed}-inprocess")
    m = run_episode(plan, out, quiet=not args.progress, progress=args.progress)
    keys = ("completed", "completed_steps", "time_to_formation", "time_to_neighbors", "time_to_shape",
            "formation_error_final", "neighbor_error_final", "shape_error_final", "min_distance", "collisions",
            "obstacle_collisions", "min_obstacle_clearance", "fallbacks", "controller_failures", "controller_skipped", "compute_ms_median", "wall_s")
    print(json.dumps({k: m.get(k) for k in keys}))
    print(f"run directory: {out}\nnext: python -m launch plot {out}")
    return 0 if m.get("completed") else 1


if __name__ == "__main__":
    raise SystemExit(main())
