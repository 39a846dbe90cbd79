"""The launcher (``python -m launch``, ``formation run``): run a scenario as separate world and agent processes.

    python -m launch SCENARIO [options]     run (SCENARIO: a path or a shipped name)
    python -m launch pentagon-ros2 --ros2-sim   drive simulated ROS 2 robots over rmw_zenoh
    python -m launch plot RUN_DIR           PNG figures of a recorded run
    python -m launch router [--listen EP]   a router-mode Zenoh session (multi-machine)
    python -m launch view [--port 8765]     live Foxglove view of a run (viewing.live)
    python -m launch export RUN_DIR         (re)write RUN_DIR/run.mcap from the record
    python -m launch animate RUN_DIR        GIF/MP4 of a recorded run

Exit status of a run: 0 when the world completed its run, 1 when it ran but
did not complete, 2 on a usage or scenario error (nothing was started), 3 when
a process did not come up, 128 + signal number when interrupted.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path
from typing import Sequence

from protocol.node import StopSignal
from protocol.zconfig import free_port

from . import catalog, processes
from .catalog import ScenarioError
from .report import EXIT_INCOMPLETE, EXIT_NOT_UP, EXIT_OK, EXIT_USAGE, read_metrics, summary_table  # noqa: F401

ALIVE_TIMEOUT = 60.0     # s a process may take to declare its liveliness token
# Studies live in the experiments package, above the launcher (which never imports them).
MOVED = {"batch": "experiments.batch", "reproduce": "experiments.reproduce"}



# ----------------------------------------------------------------- arguments
def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m launch",
        description="Run a formation scenario: the world and one agent process per robot over "
                    "Zenoh on loopback (or across machines with --only/--connect).",
        epilog="Subcommands: 'python -m launch plot RUN_DIR' writes PNG figures of a record; "
               "'view' serves a live Foxglove view, 'export RUN_DIR' (re)writes run.mcap, "
               "'animate RUN_DIR' a GIF/MP4; "
               "'python -m launch router [--listen EP]' runs a Zenoh router for multi-machine runs. "
               f"Shipped scenarios: {', '.join(catalog.shipped())}. "
               "Exit status: 0 the run completed, 1 it did not, 2 usage or scenario error "
               "(nothing started), 3 a process did not come up, 128+N interrupted by signal N.",
    )
    p.add_argument("scenario", metavar="SCENARIO",
                   help="scenario TOML file, or the name of a shipped scenario")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="run directory (default runs/<scenario>-<controller>-seed<N>-<timestamp>)")
    p.add_argument("--duration", type=float, metavar="S", help="override the simulated duration, s")
    p.add_argument("--stepping", choices=catalog.STEPPINGS, help="lockstep or realtime (default: the scenario's)")
    p.add_argument("--controller", choices=catalog.CONTROLLERS, help="controller mode of every agent")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="controller parameter for every agent (an agents.config field, TOML value: "
                        "--param lam=50 --param taus=[1,2,3]); repeatable")
    p.add_argument("--port", type=int, metavar="P",
                   help="the world's TCP port on 127.0.0.1 (default: a free port; with --only "
                        "agents/world and no --port: the scenario's [network].endpoint)")
    p.add_argument("--listen", metavar="EP", help="the world's listen endpoint (overrides --port), "
                   "e.g. tcp/0.0.0.0:7447 to accept agents from other machines")
    p.add_argument("--only", choices=("world", "agents"),
                   help="start only the world, or only agents (the rest runs elsewhere)")
    p.add_argument("--agents", metavar="IDS", help="comma-separated robot ids to start (default all)")
    p.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="endpoint to connect to (a router or a remote world); repeatable")
    p.add_argument("--alive-timeout", type=float, default=ALIVE_TIMEOUT, metavar="S",
                   help=f"how long processes may take to come up, s (default {ALIVE_TIMEOUT:g})")
    p.add_argument("--client", action="store_true",
                   help="with --connect ROUTER: the world and agents are Zenoh clients of the router "
                        "(needed when hosts reach each other only through it)")
    p.add_argument("--secure", action="store_true",
                   help="secure profile (launch.secure): a router on tls/127.0.0.1 with mutual TLS, "
                        "one certificate per process, access-control rules; certificates are made "
                        "for the run into RUN_DIR/secure/ unless --certs is given")
    p.add_argument("--certs", type=Path, metavar="DIR",
                   help="with --secure: take ca.pem, <name>.pem, <name>-key.pem from DIR")
    p.add_argument("--namespace", metavar="NS",
                   help="key-expression namespace of the run (default: the scenario's "
                        "network.namespace); e.g. one per episode of a sweep")
    p.add_argument("--respawn", type=int, default=0, metavar="N",
                   help="restart an agent that exits during the run up to N times (default 0); "
                        "restarts go to RUN_DIR/launch_events.jsonl and metrics.json")
    p.add_argument("--ros2-sim", action="store_true",
                   help="with a [backend] kind = \"ros2\" scenario: start a router standing in for rmw_zenohd "
                        "and one simulated ROS 2 robot (python -m world.ros2sim) per namespace; the world "
                        "drives them (the hardware path without hardware)")
    p.add_argument("--view", action="store_true",
                   help="also start a live Foxglove viewer (python -m launch view) on ws://127.0.0.1:PORT")
    p.add_argument("--view-port", type=int, default=8765, metavar="P",
                   help="with --view: the WebSocket port (default 8765)")
    p.add_argument("--pace", type=float, metavar="F",
                   help="lockstep: keep F x real time (1.0 for a demo to watch); default as fast as "
                        "the agents answer")
    p.add_argument("--no-mcap", action="store_true", help="do not write RUN_DIR/run.mcap")
    p.add_argument("--no-warmup", action="store_true",
                   help="with --no-zygote: do not compile the controller kernels in the launcher first")
    p.add_argument("--no-zygote", action="store_true",
                   help="start each agent with its own exec (default: fork them from one template "
                        "process that imports and warms the controller once, launch.zygote)")
    p.add_argument("--quiet", action="store_true", help="do not echo the world's output")
    p.add_argument("--verbose", action="store_true",
                   help="echo the agents' output too (it is always copied to RUN_DIR/logs/)")
    return p


def _router_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m launch router",
        description="Run a router-mode Zenoh session until SIGINT/SIGTERM, so that a world and "
                    "agents on several machines can reach each other through it.")
    p.add_argument("--listen", action="append", default=[], metavar="EP",
                   help="endpoint to listen on (default tcp/0.0.0.0:7447); repeatable")
    p.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="another router to connect to; repeatable")
    p.add_argument("--secure", metavar="CERT_DIR",
                   help="mutual TLS with CERT_DIR/router.pem and the access-control rules of "
                        "launch.secure (needs --robots and --namespace)")
    p.add_argument("--namespace", default="formation", help="namespace of the ACL rules")
    p.add_argument("--robots", type=int, default=0, help="number of agents of the ACL rules")
    return p


def _plot_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m launch plot",
        description="Write PNG figures (trajectories, distances, headings, speeds, formation "
                    "error: the paper's Figs. 4-7) from a run directory.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    p.add_argument("--out", type=Path, metavar="DIR", help="where to write (default RUN_DIR/plots)")
    p.add_argument("--times", metavar="T1,T2,...",
                   help="times (s) at which to draw the robots (default: 5 evenly spaced)")
    return p


def _parse_ids(text: str | None, count: int) -> list[int]:
    if text is None:
        return list(range(count))
    try:
        ids = [int(part) for part in text.split(",") if part.strip() != ""]
    except ValueError:
        raise ScenarioError(f"--agents: expected comma-separated integers, got {text!r}") from None
    bad = [i for i in ids if not 0 <= i < count]
    if bad:
        raise ScenarioError(f"--agents: ids {bad} outside 0..{count - 1} (robots.count = {count})")
    if len(set(ids)) != len(ids):
        raise ScenarioError(f"--agents: duplicate ids in {text!r}")
    return ids


def default_run_dir(plan: catalog.Plan) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{plan.name}-{plan.controller}-seed{plan.seed}-{stamp}"


def _check_view_port(port: int) -> None:
    """--view-port must be free on 127.0.0.1 (checked before anything starts)."""
    import socket

    if not 0 < port < 65536:
        raise ScenarioError(f"--view-port: expected 1..65535, got {port}")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as exc:
            raise ScenarioError(f"--view-port: 127.0.0.1:{port} is in use ({exc.strerror}); "
                                "pick another with --view-port") from None


# ----------------------------------------------------------------- run
def _say(msg: str) -> None:
    print(f"launch: {msg}", file=sys.stderr, flush=True)


def run(argv: Sequence[str]) -> int:
    args = _run_parser().parse_args(argv)
    try:
        plan = catalog.plan(args.scenario, seed=args.seed, duration=args.duration,
                            controller=args.controller, stepping=args.stepping)
        ids = _parse_ids(args.agents, plan.robots) if args.only != "world" else []
        plan = catalog.with_params(plan, args.param)
        if args.port is not None and not 0 < args.port < 65536:
            raise ScenarioError(f"--port: expected 1..65535, got {args.port}")
        if args.alive_timeout <= 0:
            raise ScenarioError(f"--alive-timeout: expected > 0, got {args.alive_timeout}")
        if args.respawn < 0:
            raise ScenarioError(f"--respawn: expected >= 0, got {args.respawn}")
        if args.namespace is not None:
            from dataclasses import replace

            from protocol.keys import KeyExprError, check_namespace
            try:
                plan = replace(plan, namespace=check_namespace(args.namespace))
            except KeyExprError as exc:
                raise ScenarioError(f"--namespace: {exc}") from None
        if args.pace is not None and not 0 < args.pace < float("inf"):
            raise ScenarioError(f"--pace: expected a factor > 0, got {args.pace}")
        if args.pace is not None and plan.stepping != "lockstep":
            raise ScenarioError("--pace: only for lockstep stepping (real time keeps the wall clock)")
        if args.view:
            _check_view_port(args.view_port)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE

    if args.ros2_sim:
        backend = plan.scenario.backend
        problem = ("needs a scenario with [backend] kind = \"ros2\"" if backend.kind != "ros2"
                   else "not with --only or --secure" if args.only or args.secure
                   else "with pose = \"odom\" needs backend.offsets (the robots' start poses)"
                   if backend.pose == "odom" and backend.offsets is None else None)
        if problem:
            print(f"error: --ros2-sim: {problem}", file=sys.stderr)
            return EXIT_USAGE
    run_dir = args.out or default_run_dir(plan)
    if args.client and not args.connect:
        print("error: --client: needs --connect (the router)", file=sys.stderr)
        return EXIT_USAGE
    if args.certs is not None and not args.secure:
        print("error: --certs: only with --secure", file=sys.stderr)
        return EXIT_USAGE
    if args.secure:
        if args.only or args.connect or args.listen:
            print("error: --secure: starts its own router; not with --only, --connect or --listen",
                  file=sys.stderr)
            return EXIT_USAGE
        from .secure import identities, make_pki
        from protocol.zconfig import ZConfigError, tls_identity

        certs = args.certs or make_pki(run_dir / "secure", identities(plan.robots, viewer=True))
        try:
            for name in identities(plan.robots, viewer=args.view):
                tls_identity(certs, name)
        except ZConfigError as exc:
            print(f"error: --certs: {exc}".replace("--secure: ", ""), file=sys.stderr)
            return EXIT_USAGE
        # the router listens here; the world, the agents and the watcher connect to it
        listen = f"tls/127.0.0.1:{args.port or free_port()}"
        connect = [listen]
    elif args.listen:
        listen = args.listen
    elif args.port is not None:
        listen = f"tcp/127.0.0.1:{args.port}"
    elif args.only is not None:
        listen = plan.endpoint
    else:
        listen = f"tcp/127.0.0.1:{free_port()}"
    if not args.secure:
        # Where the agents (and the launcher's watcher) connect.
        connect = list(args.connect) if args.connect else [listen.replace("0.0.0.0", "127.0.0.1")]

    if args.no_zygote and not args.no_warmup and ids and plan.controller != "reference":
        from agents.controller import warm_up
        _say(f"warming the {plan.controller} controller kernels ...")
        try:
            took = warm_up(plan.controller, plan.config)
        except KeyboardInterrupt:  # nothing is started yet: just leave
            _say("interrupted during the warm-up; nothing was started")
            return 128 + signal.SIGINT
        except Exception as exc:  # the agents would fail the same way: start nothing
            print(f"error: controller: warm-up failed: {exc}", file=sys.stderr)
            return EXIT_USAGE
        _say(f"controller ready in {took:.1f} s")
    # From here on children exist (or are about to): a signal is remembered and
    # the runner stops them in order.
    interrupt = StopSignal()
    from . import runner
    return runner.execute(plan=plan, ids=ids, run_dir=run_dir, listen=listen, connect=connect,
                          start_world=args.only != "agents",
                          world_connect=connect if args.secure else list(args.connect),
                          secure=Path(certs) if args.secure else None, client=args.client,
                          params=list(args.param), respawn=args.respawn, zygote=not args.no_zygote,
                          pace=args.pace, mcap=not args.no_mcap, view_port=args.view_port if args.view else None,
                          alive_timeout=args.alive_timeout, quiet=args.quiet, interrupt=interrupt,
                          verbose=args.verbose and not args.quiet, ros2_sim=args.ros2_sim)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "plot":
        args = _plot_parser().parse_args(argv[1:])
        from viewing import plots
        try:
            times = None if args.times is None else [float(t) for t in args.times.split(",") if t]
        except ValueError:
            print(f"error: --times: expected comma-separated seconds, got {args.times!r}", file=sys.stderr)
            return EXIT_USAGE
        try:
            written = plots.plot_run(args.run_dir, out_dir=args.out, times=times)
        except plots.RecordError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        for path in written:
            print(path)
        return EXIT_OK
    if argv and argv[0] in MOVED:
        print(f"error: '{argv[0]}' is a study, not a launch: run 'formation {argv[0]} ...' "
              f"or 'python -m {MOVED[argv[0]]} ...' (same options)", file=sys.stderr)
        return EXIT_USAGE
    if argv and argv[0] == "view":
        from viewing import live
        return live.main(argv[1:])
    if argv and argv[0] == "export":
        from viewing import export
        return export.main(argv[1:])
    if argv and argv[0] == "animate":
        from viewing import animate
        return animate.main(argv[1:])
    if argv and argv[0] == "router":
        args = _router_parser().parse_args(argv[1:])
        from . import router
        return router.serve(args.listen or ["tcp/0.0.0.0:7447"], args.connect, args.secure,
                            args.namespace, args.robots)
    return run(argv)

