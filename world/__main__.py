"""``python -m world``: the world server (integrates, senses, records) over Zenoh.

    python -m world --scenario FILE [--seed N] [--out RUN_DIR] [--duration S]
                    [--stepping lockstep|realtime] [--controller reference|cuf|infinite|mpc]
                    [--listen EP] [--connect EP ...] [--namespace NS]
                    [--wait-agents SECONDS] [--lease-ms MS] [--client] [--secure CERT_DIR]

With ``[backend] kind = "ros2"`` it drives ROS 2 robots over rmw_zenoh instead of
integrating (``world.ros2plant``: its own Zenoh client session of the robots'
router ``backend.router`` / ``--router``); every robot is sent a zero velocity
on every way out (end, signal, error).

Listens on ``--listen`` (default: the scenario's network.endpoint,
tcp/127.0.0.1:7447); agents connect there. With ``--client`` or ``--secure`` it is
instead a Zenoh client of the router at ``--connect`` (``--secure``: mutual TLS
as ``world``, see ``launch.secure``) and listens nowhere. Options override the scenario; the
record's scenario.toml holds the scenario as run. ``--controller`` only names
the agents' mode in the record (cost discounting); the world never imports the
controller.

Output: log lines on stderr; at the end, on stdout, one line of JSON summary
(time_to_formation, min_distance, collisions, completed_steps,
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
import os
import signal
import sys
import time
from pathlib import Path

from protocol.scenario import CONTROLLERS, STEPPINGS

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 3
SUMMARY_KEYS = ("time_to_formation", "min_distance", "collisions", "completed_steps",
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
    p.add_argument("--listen", help="endpoint to listen on (default: scenario network.endpoint)")
    p.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="endpoint to connect to (e.g. a router); repeatable")
    p.add_argument("--namespace", help="key-expression namespace (override)")
    p.add_argument("--router", metavar="EP", help="the robots' router (override backend.router; ros2 backend)")
    p.add_argument("--wait-agents", type=float, default=60.0, metavar="SECONDS",
                   help="max wall time to wait for all agents before step 0 (default 60)")
    p.add_argument("--lease-ms", type=int, help="zenoh link lease, ms (default: scenario network.lease_ms)")
    p.add_argument("--client", action="store_true",
                   help="a Zenoh client of the router(s) at --connect, listening nowhere (hosts that "
                        "reach each other only through a router: peers there exchange nothing)")
    p.add_argument("--secure", metavar="CERT_DIR",
                   help="secure profile: a client of the router at --connect over mutual TLS with "
                        "CERT_DIR/world.pem (launch.secure); listens nowhere")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from dataclasses import replace

    from protocol.scenario import ScenarioError, dump_scenario, load_scenario
    from protocol.zconfig import ZConfigError, build_config, check_endpoint, tls_identity
    from protocol.keys import KeyExprError, check_namespace

    try:
        sc = load_scenario(args.scenario)
        changes = {}
        if args.seed is not None:
            changes["seed"] = args.seed
        if args.duration is not None:
            changes["duration"] = args.duration
        if args.stepping is not None:
            changes["stepping"] = args.stepping
        if args.controller is not None:
            changes["controller"] = args.controller
        net = sc.network
        if args.namespace is not None:
            net = replace(net, namespace=check_namespace(args.namespace))
        if args.listen is not None:
            net = replace(net, endpoint=check_endpoint("--listen", args.listen))
        if args.lease_ms is not None:
            net = replace(net, lease_ms=args.lease_ms)
        changes["network"] = net
        if args.router is not None:
            changes["backend"] = replace(sc.backend, router=check_endpoint("--router", args.router))
        sc = sc.with_overrides(**changes)
        for ep in args.connect:
            check_endpoint("--connect", ep)
        if args.secure:
            if not args.connect:
                raise ZConfigError("--secure: needs --connect (the router)")
            conf = build_config("client", connect=args.connect, lease_ms=sc.network.lease_ms,
                                tls=tls_identity(args.secure, "world"))
        elif args.client:
            if not args.connect:
                raise ZConfigError("--client: needs --connect (the router)")
            conf = build_config("client", connect=args.connect, lease_ms=sc.network.lease_ms)
        else:
            conf = build_config("peer", listen=[sc.network.endpoint], connect=args.connect,
                                lease_ms=sc.network.lease_ms)
    except (ScenarioError, ZConfigError, KeyExprError, ValueError) as exc:
        print(f"world: error: {exc}", file=sys.stderr)
        return EXIT_ERROR

    run_dir = Path(args.out) if args.out else Path("runs") / f"{sc.name}-s{sc.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
    import zenoh

    from protocol.keys import Keys
    from .record import RunWriter
    from .plant import open_plant
    from .ros2plant import PlantError
    from .server import WorldLink
    from .stepping import Stepper, log

    writer = RunWriter(run_dir, dump_scenario(sc), {"seed": sc.seed, "scenario_file": str(args.scenario),
                                                   "endpoint": sc.network.endpoint,
                                                   "namespace": sc.network.namespace})
    stepper: Stepper | None = None
    interrupted = []

    def on_signal(signum, _frame):
        interrupted.append(signum)
        if stepper is not None:
            stepper.stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        try:
            session = zenoh.open(conf)
        except Exception as exc:
            log(f"error: cannot open a zenoh session listening on {sc.network.endpoint}: {exc}")
            writer.event("error", detail=str(exc))
            return EXIT_ERROR
        with session, open_plant(sc, args.wait_agents, lambda: bool(interrupted)) as plant:
            link = WorldLink(session, Keys(sc.network.namespace), sc.robots.count)
            stepper = Stepper(sc, link, writer, wait_agents=args.wait_agents, plant=plant)
            if interrupted:
                stepper.stop()
            log(f"listening on {sc.network.endpoint}, namespace {sc.network.namespace!r}, "
                f"{sc.robots.count} robots, {sc.stepping}, record {run_dir}")
            completed = stepper.run() and not interrupted
            m = stepper.metrics(completed)
            writer.metrics(m)
    except PlantError as exc:
        log(f"error: {exc}")
        writer.event("error", detail=str(exc))
        return EXIT_ERROR
    finally:
        writer.close()
    summary = {k: m.get(k) for k in SUMMARY_KEYS}
    summary["run_dir"] = str(run_dir)
    print(json.dumps(summary), flush=True)
    print(str(run_dir), flush=True)
    code = EXIT_OK if completed else EXIT_INTERRUPTED
    # A pump thread still inside recv() at interpreter shutdown would abort the process.
    if not link.join(3.0):
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
