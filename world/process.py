"""The world process (``python -m world``): the world server (integrates, senses, records) over Zenoh.

    python -m world --scenario FILE [--seed N] [--out RUN_DIR] [--duration S]
                    [--stepping lockstep|realtime] [--controller reference|cuf|infinite|mpc]
                    [--wait-agents S] [--listen EP] [--connect EP ...] [--namespace NS]
                    [--lease-ms MS] [--client] [--secure CERT_DIR] [--pace F] [--no-mcap]

With ``[backend] kind = "ros2"`` it drives ROS 2 robots over rmw_zenoh instead of
integrating (``world.ros2plant``: its own Zenoh client session of the robots'
router ``backend.router`` / ``--router``); every robot is sent a zero velocity
on every way out (end, signal, error).

Listens on ``--listen`` (default: the scenario's network.endpoint,
tcp/127.0.0.1:7447); agents connect there. With ``--client`` or ``--secure`` it is
instead a Zenoh client of the router at ``--connect`` (``--secure``: mutual TLS
as ``world``, see ``launch.secure``) and listens nowhere. Options override the scenario; the
record's scenario.toml holds the scenario as run; RUN_DIR/run.mcap holds the run as
Foxglove channels (``world.foxglove_channels``; ``--no-mcap`` leaves it out), and
every record line is also put on {ns}/viewer/record while a viewer subscribes
(``python -m launch view``; dropped under congestion, never waited for). ``--controller`` only names
the agents' mode in the record (cost discounting); the world never imports the
controller.

Output: log lines on stderr; at the end, on stdout, one line of JSON summary
(time_to_formation, min_distance, collisions, obstacle_collisions,
min_obstacle_clearance, completed_steps,
formation_error_final, completed, missed_steps, fallbacks, rejected_total,
compute_ms_median, compute_ms_p99, run_dir) and then the run directory on its
own line.

Exit status: 0 the run completed (duration reached, or formed with
stop_when_formed); 1 an error (invalid scenario, cannot listen...);
2 bad command line; 3 interrupted by SIGINT/SIGTERM (the step in flight is
finished, metrics.json is written with completed = false, the session closed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from protocol.keys import Keys
from protocol.node import Node, NodeError, StopSignal, Transport, add_transport_arguments, exit_process
from protocol import extras
from protocol.scenario import (CONTROLLERS, STEPPINGS, Scenario, ScenarioError, dump_scenario, load_scenario,
                               parse_param)
from protocol.zconfig import ZConfigError, check_endpoint

from .dynamics import initial_states
from .plant import open_plant
from .record import RunWriter
from .ros2plant import PlantError
from .server import WorldLink
from .stepping import Stepper, log

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 3
SUMMARY_KEYS = ("time_to_formation", "min_distance", "collisions", "obstacle_collisions", "min_obstacle_clearance",
                "completed_steps",
                "formation_error_final", "completed", "missed_steps", "fallbacks", "rejected_total",
                "compute_ms_median", "compute_ms_p99", "wall_per_step_ms_median")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m world", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Exit status: 0 completed, 1 error, 2 usage, 3 interrupted.")
    p.add_argument("--scenario", required=True, help="scenario TOML file")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--out", help="run directory (default runs/<name>-s<seed>-<time>)")
    p.add_argument("--duration", type=float, help="override the simulated duration, s")
    p.add_argument("--stepping", choices=STEPPINGS, help="lockstep or realtime (override)")
    p.add_argument("--controller", choices=CONTROLLERS,
                   help="the agents' controller mode, for the record (override)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a [controller] entry as the agents run it (TOML value), for the record and the "
                        "cost (13)/(17); repeatable (python -m launch passes its --param here)")
    p.add_argument("--wait-agents", type=float, default=60.0, metavar="SECONDS",
                   help="max wall time to wait for all agents before step 0 (default 60)")
    p.add_argument("--router", metavar="EP", help="the robots' router (override backend.router; ros2 backend)")
    p.add_argument("--pace", type=float, metavar="F",
                   help="lockstep: keep F x real time (sleep after each step; e.g. 1.0 for a demo); "
                        "default as fast as the agents answer")
    p.add_argument("--no-mcap", action="store_true", help="do not write RUN_DIR/run.mcap")
    add_transport_arguments(p, listen_help="endpoint to listen on (default: the scenario's "
                                           "network.endpoint); repeatable")
    args = p.parse_args(argv)
    if args.pace is not None and not (args.pace > 0 and args.pace < float("inf")):
        p.error(f"--pace: expected a factor > 0, got {args.pace}")
    return args


def _viewer_tap(link, origin_ns: int, radius: float, obstacles=()):
    """Record lines to {ns}/viewer/record while a viewer subscribes (never raises);
    ``obstacles``: the scenario's (x, y, radius) discs, on every line for late joiners."""
    from protocol.codec import encode
    from protocol.messages import ProtocolError, RecordLine

    def tap(stream: str, line: dict) -> None:
        if not link.viewers:
            return
        try:
            link.publish_record(encode(RecordLine(stream, origin_ns, radius, line, obstacles)))
        except ProtocolError as exc:  # e.g. a line over the payload limit: viewers miss it
            print(f"world: record line not sent to viewers: {exc}", file=sys.stderr, flush=True)
        except Exception as exc:  # the session closing: viewers are never worth a crash
            print(f"world: record line not sent to viewers: {exc}", file=sys.stderr, flush=True)

    return tap


def configure(args: argparse.Namespace) -> tuple[Scenario, Transport]:
    """The scenario as run (options applied) and the world's transport; raises the
    scenario's or the transport's error naming the field."""
    sc = load_scenario(args.scenario)
    changes = {k: v for k, v in (("seed", args.seed), ("duration", args.duration),
                                 ("stepping", args.stepping), ("controller", args.controller)) if v is not None}
    if args.param:
        changes["controller_params"] = {**sc.controller_params, **dict(parse_param(p) for p in args.param)}
    if args.router is not None:
        changes["backend"] = replace(sc.backend, router=check_endpoint("--router", args.router))
    transport = Transport.from_args(args, identity="world", default_listen=[sc.network.endpoint],
                                    lease_ms=sc.network.lease_ms, namespace=sc.network.namespace)
    network = replace(sc.network, namespace=transport.namespace, lease_ms=transport.lease_ms,
                      endpoint=transport.listen[0] if transport.listen else sc.network.endpoint)
    sc = sc.with_overrides(network=network, **changes)
    if sc.obstacles and sc.robots.initial is None and sc.backend.kind == "sim":
        initial_states(sc)   # a drawn start inside an obstacle: the ScenarioError naming both
    extras.require_scenario(sc, controller=False)   # a ros2 backend needs the ros2 extra (exit 2)
    return sc, transport


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    stop = StopSignal()
    try:
        sc, transport = configure(args)
    except (ScenarioError, ZConfigError, ValueError) as exc:
        print(f"world: error: {exc}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, extras.MissingExtra) else EXIT_ERROR
    run_dir = Path(args.out) if args.out else Path("runs") / f"{sc.name}-s{sc.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    writer = RunWriter(run_dir, dump_scenario(sc), {"seed": sc.seed, "scenario_file": str(args.scenario),
                                                   "endpoint": sc.network.endpoint,
                                                   "namespace": sc.network.namespace},
                       mcap=not args.no_mcap, collision_radius=sc.world.collision_radius)
    node = Node(transport, "world")
    try:
        try:
            node.open()
        except NodeError as exc:
            log(f"error: {exc}")
            writer.event("error", detail=str(exc))
            return EXIT_ERROR
        with node, open_plant(sc, args.wait_agents, stop.is_set) as plant:
            link = WorldLink(node, Keys(sc.network.namespace), sc.robots.count)
            writer.add_tap(_viewer_tap(link, writer.meta["log_time_origin_ns"], sc.world.collision_radius,
                                          tuple((o.x, o.y, o.radius) for o in sc.obstacles)))
            stepper = Stepper(sc, link, writer, wait_agents=args.wait_agents, should_stop=stop.is_set,
                              plant=plant, pace=args.pace)
            log(f"{transport.describe()}, namespace {sc.network.namespace!r}, {sc.robots.count} robots, "
                f"{sc.stepping}, record {run_dir}")
            completed = stepper.run() and stop.signum is None
            metrics = stepper.metrics(completed)
            writer.metrics(metrics)
    except PlantError as exc:
        log(f"error: {exc}")
        writer.event("error", detail=str(exc))
        return exit_process(EXIT_ERROR, node)
    finally:
        writer.close()
    summary = {k: metrics.get(k) for k in SUMMARY_KEYS}
    summary["run_dir"] = str(run_dir)
    print(json.dumps(summary), flush=True)
    print(str(run_dir), flush=True)
    return exit_process(EXIT_OK if completed else EXIT_INTERRUPTED, node)

