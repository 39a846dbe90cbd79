"""``formation``: the project's one console command, a subcommand for each thing people run.

    formation run SCENARIO [options]   run a scenario: world + one agent process per robot (python -m launch)
    formation plot RUN_DIR             PNG figures of a recorded run
    formation view                     live Foxglove view of the runs on this machine
    formation export RUN_DIR           (re)write RUN_DIR/run.mcap from the record
    formation animate RUN_DIR          GIF/MP4 of a recorded run
    formation router                   a Zenoh router for multi-machine runs
    formation inprocess SCENARIO       one lockstep episode in one process (no Zenoh)
    formation batch SCENARIO           seeded episodes per controller through the runtime, and a table
    formation reproduce                every figure and table of the paper into results/
    formation bench                    the benchmarks, each against a baseline measured in the same run
    formation probe                    controller queries as JSON Lines on stdin/stdout
    formation world --scenario FILE    the world server alone
    formation agent --id I             one agent process alone

Each subcommand takes the options of the module it runs (``formation SUB --help``).
The modules stay runnable as before (``python -m launch SCENARIO``, ``python -m
experiments.inprocess``, ``python -m agents.probe``, ...). This is the top of the
layers: it imports what it dispatches to, nothing imports it.
"""

from __future__ import annotations

import importlib
import sys
from typing import Sequence

# subcommand -> (module, function taking argv, one line of help)
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("launch.cli", "", "run a scenario as separate world and agent processes (python -m launch)"),
    "plot": ("launch.cli", "plot", "PNG figures (trajectories, distances, errors) of a run directory"),
    "view": ("launch.cli", "view", "live Foxglove view of a run (WebSocket, default port 8765)"),
    "export": ("launch.cli", "export", "(re)write RUN_DIR/run.mcap from the record"),
    "animate": ("launch.cli", "animate", "GIF/MP4 of a recorded run"),
    "router": ("launch.cli", "router", "a router-mode Zenoh session for multi-machine runs"),
    "inprocess": ("experiments.inprocess", "main", "one lockstep episode in one process, no Zenoh"),
    "batch": ("experiments.batch", "main", "N seeded episodes per controller through the runtime, and a table"),
    "reproduce": ("experiments.reproduce", "main", "every figure and table of the paper's section 5 into results/"),
    "bench": ("experiments.bench", "main", "benchmarks: medians and ratios against a baseline of the same run"),
    "probe": ("agents.probe", "main", "the controller on JSON Lines queries (stdin -> stdout)"),
    "world": ("world.process", "main", "the world server alone (python -m world)"),
    "agent": ("agents.process", "main", "one robot's agent process alone (python -m agents)"),
}


def usage() -> str:
    width = max(map(len, SUBCOMMANDS))
    lines = ["usage: formation SUBCOMMAND [options]   (formation SUBCOMMAND --help for its options)", "",
             "Stochastic optimal formation control of nonholonomic robots over Eclipse Zenoh.", "",
             "subcommands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, _, help_) in SUBCOMMANDS.items()]
    lines += ["", "Start with: formation run pentagon-cuf   (then: formation plot <the run directory it printed>)"]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"formation: error: no subcommand {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module, function, _ = SUBCOMMANDS[name]
    if module == "launch.cli":     # the launcher's own dispatch: python -m launch [plot|view|...]
        from launch.cli import main as launch_main
        return launch_main(([function] if function else []) + rest)
    return int(getattr(importlib.import_module(module), function)(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
