"""One run: start the world and the agents, wait until alive, run, stop, report.

Order matters for Zenoh (``docs/zenoh.md``): every child is started before
the launcher opens its own (client) session. After that the launcher starts
processes only for a respawn: through the zygote (``launch.zygote``, which never
opens a session), or with ``--no-zygote`` by ``subprocess``'s fork + exec, where
no Python runs in the child before ``exec``. Agents are forked from the zygote
by default (start-up and memory at 100 agents); anything else is exec'd. Children live in their own process groups; the launcher forwards
SIGINT/SIGTERM to them in order (world first, so it finishes the step in
flight and writes its metrics, then the agents) and SIGKILLs whoever outlives
the grace period, so no process is left behind. A launcher killed with SIGKILL
cannot do that: its children die with it (``launch.processes``, PR_SET_PDEATHSIG):
the world on SIGTERM (it finishes the step in flight and closes its record), the
agents on SIGKILL (nothing of theirs needs closing, and a hundred interpreters
tearing down numba would not fit in the 2 s budget of two cores).

Respawn (``respawn`` > 0, like ROS 2 launch's ``respawn``): an agent that exits
while the run goes on is started again, up to ``respawn`` times per agent, with
the same command line; the world sees its token leave and come back (join/leave
in ``events.jsonl``) and applies its fallback command meanwhile. Each restart is
a line in ``RUN_DIR/launch_events.jsonl`` (``{"wall", "kind": "respawn" |
"gave_up", "agent", "exit", "restart"}``) and the totals go into ``metrics.json``
as ``restarts`` and ``restarts_by_agent`` once the world has written it.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Sequence

from protocol.node import exit_process
from protocol.zconfig import free_port, tls_identity

from . import catalog, processes
from .report import EXIT_INCOMPLETE, EXIT_NOT_UP, EXIT_OK, read_metrics, summary_table
from .watch import AliveWatch, open_watch
from .processes import Child
from .zygote import Zygote

POLL = 0.05          # s between checks of children and signals
RUN_POLL = 0.02      # the same while the run goes: the world's exit is seen within it (teardown)
WORLD_GRACE = 15.0   # s the world gets after SIGINT to finish its step and write its metrics
AGENT_GRACE = 5.0    # s an agent gets after SIGTERM before SIGKILL
WORLD_REJOIN_GRACE = 5.0  # --only agents through a router: s the world's token may be away once the router is back
WORLD_DEATH_SIGNAL = signal.SIGTERM   # what the world gets when the launcher dies (finishes its step)
AGENT_DEATH_SIGNAL = signal.SIGKILL   # ... and an agent
VIEWER_READY = "view: subscribed to"  # the line viewing.live prints once its subscriptions are declared
VIEWER_READY_S = 30.0  # s the agents wait for it (--view)


def _say(msg: str) -> None:
    print(f"launch: {msg}", file=sys.stderr, flush=True)


def router_argv(plan: catalog.Plan, listen: str, secure: Path) -> list[str]:
    return processes.python_module("launch", "router", "--listen", listen, "--secure", str(secure),
                                   "--namespace", plan.namespace, "--robots", str(plan.robots))


def ros2_sim_argvs(plan: catalog.Plan, router: str, run_dir: Path) -> list[list[str]]:
    """``python -m world.ros2sim`` for every robot of a ros2 scenario (``--ros2-sim``).

    Start poses: with ``pose = "odom"`` the robots' odom origins (``backend.offsets``,
    required: an odom robot's origin is where it starts); with ``pose = "pose"``
    the scenario's initial states (``robots.initial`` or the seeded draw).
    Each robot logs the commands it receives to ``RUN_DIR/robots/<ns>.jsonl``.
    """
    from world.dynamics import initial_states

    sc, b = plan.scenario, plan.scenario.backend
    starts = b.offsets if b.pose == "odom" else [row[:3] for row in initial_states(sc)]
    w = sc.world
    (run_dir / "robots").mkdir(parents=True, exist_ok=True)
    return [processes.python_module(
        "world.ros2sim", "--router", router, "--namespace", ns, "--pose", b.pose, "--cmd", b.cmd,
        "--domain", str(b.domain), "--seed", str(sc.seed * 1000 + i), "--x", repr(float(x)), "--y", repr(float(y)),
        "--theta", repr(float(th)), "--sigma-theta", repr(w.sigma_theta), "--sigma-v", repr(w.sigma_v),
        "--log", str(run_dir / "robots" / f"{ns.replace('/', '_')}.jsonl"))
        for i, (ns, (x, y, th)) in enumerate(zip(b.namespaces, starts))]


def world_argv(plan: catalog.Plan, run_dir: Path, listen: str, connect: Sequence[str],
               wait_agents: float, secure: Path | None = None, client: bool = False,
               router: str | None = None, pace: float | None = None, mcap: bool = True,
               params: Sequence[str] = ()) -> list[str]:
    argv = processes.python_module(
        "world", "--scenario", str(plan.path), "--seed", str(plan.seed), "--out", str(run_dir),
        "--duration", repr(plan.duration), "--stepping", plan.stepping, "--listen", listen,
        "--namespace", plan.namespace, "--wait-agents", repr(wait_agents),
        "--controller", plan.controller)
    for text in params:   # the record's scenario.toml and the world's cost see what the agents run
        argv += ["--param", text]
    if router is not None:
        argv += ["--router", router]
    argv += (["--pace", repr(pace)] if pace is not None else []) + ([] if mcap else ["--no-mcap"])
    return argv + _transport_args(connect, secure, client)


def viewer_argv(plan: catalog.Plan, connect: Sequence[str], port: int, secure: Path | None = None) -> list[str]:
    """``python -m launch view``: a Zenoh client of the world (or, secure, of the router)."""
    argv = processes.python_module("launch", "view", "--port", str(port), "--namespace", plan.namespace,
                                   "--client")
    return argv + _transport_args(connect, secure, False)


def _transport_args(connect: Sequence[str], secure: Path | None, client: bool) -> list[str]:
    """The ``--connect``/``--secure``/``--client`` options world and agents share."""
    out: list[str] = []
    for ep in connect:
        out += ["--connect", ep]
    if secure is not None:
        out += ["--secure", str(secure)]
    if client:
        out.append("--client")
    return out


def agent_argv(plan: catalog.Plan, agent_id: int, connect: Sequence[str],
               params: Sequence[str] = (), secure: Path | None = None, client: bool = False) -> list[str]:
    argv = processes.python_module(
        "agents", "--id", str(agent_id), "--scenario", str(plan.path), "--controller", plan.controller,
        "--namespace", plan.namespace, "--stepping", plan.stepping)
    for text in params:
        argv += ["--param", text]
    return argv + _transport_args(connect, secure, client)


class _NotUp(Exception):
    """A child the others depend on did not come up (``failure`` says which)."""


def _describe_exit(child: Child) -> str:
    code = child.poll()
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exited with status {code}"


def _tail_block(child: Child) -> str:
    text = child.tail_text(12)
    return ("\n    " + text.replace("\n", "\n    ")) if text else " (no output)"


def _wait_listening(child: Child, interrupt, within: float = 15.0, marker: str = "listening") -> str | None:
    """Wait until a child prints a line with ``marker`` (a router: that it is listening);
    None, or the failure to report."""
    up_by = time.monotonic() + within
    while not any(marker in line for line in child.lines) and child.running() \
            and time.monotonic() < up_by and interrupt.signum is None:
        time.sleep(POLL)
    if any(marker in line for line in child.lines):
        return None
    return f"{child.name} {_describe_exit(child)} before {marker}:{_tail_block(child)}"


def execute(*, plan: catalog.Plan, ids: Sequence[int], run_dir: Path, listen: str,
            connect: Sequence[str], start_world: bool, world_connect: Sequence[str],
            alive_timeout: float, quiet: bool, interrupt, params: Sequence[str] = (),
            verbose: bool = False, secure: Path | None = None, client: bool = False,
            respawn: int = 0, zygote: bool = True, ros2_sim: bool = False,
            pace: float | None = None, mcap: bool = True, view_port: int | None = None) -> int:
    """Run and return the launcher's exit status (see ``launch.cli``).

    ``view_port``: also start a live viewer (``viewing.live``) serving that port. The
    agents start once it has subscribed (at most ``VIEWER_READY_S``, overlapping the
    zygote's warm-up), so that it sees the run from its first step; its death, or a
    viewer that does not come up, changes nothing in the run.

    ``secure``: a certificate directory (``launch.secure``): a router child listens on
    ``listen`` with mutual TLS and access control; everyone else is its client.
    ``respawn``: how many times an agent that exits during the run is started again.
    ``zygote``: fork the agents from a template process (``launch.zygote``) instead of
    starting each with its own ``exec`` (falls back to ``exec`` if the zygote fails).
    ``ros2_sim``: a router on a free loopback port stands in for ``rmw_zenohd`` and one
    ``world.ros2sim`` per robot is its client; the world drives them (stopped after it).
    """

    world: Child | None = None
    agents: list[Child] = []       # the current process of each of ``ids``
    retired: list[Child] = []      # agents' earlier lives (respawn)
    restarts: dict[int, int] = {}  # agent id -> restarts so far
    node = watch = None
    status = EXIT_INCOMPLETE
    failure: str | None = None
    started = time.monotonic()
    phases: dict[str, float] = {}   # s since start: the launcher's own timeline (RUN_DIR/launch_phases.json)
    router: Child | None = None
    viewer: Child | None = None
    zyg: Zygote | None = None
    ros_router: Child | None = None
    robots: list[Child] = []
    ros_ep: str | None = None
    try:
        if ros2_sim:
            ros_ep = f"tcp/127.0.0.1:{free_port()}"
            ros_router = processes.spawn("ros2 router", processes.python_module("launch", "router", "--listen", ros_ep),
                                         echo=verbose, keep_all=True)
            failure = _wait_listening(ros_router, interrupt)
            if failure is not None:
                raise _NotUp
            for ns, argv in zip(plan.scenario.backend.namespaces, ros2_sim_argvs(plan, ros_ep, run_dir)):
                robots.append(processes.spawn(f"robot {ns}", argv, echo=verbose, keep_all=True))
            _say(f"ros2 sim: router on {ros_ep}, robots {', '.join(plan.scenario.backend.namespaces)}")
        if secure is not None:
            router = processes.spawn("router", router_argv(plan, listen, secure), echo=verbose, keep_all=True)
            failure = _wait_listening(router, interrupt)
            if failure is not None:
                raise _NotUp
        if start_world:
            world = processes.spawn("world", world_argv(plan, run_dir, listen, world_connect,
                                                        alive_timeout, secure, client, ros_ep,
                                                        pace=pace, mcap=mcap, params=params),
                                    echo=not quiet, keep_all=True, death_signal=WORLD_DEATH_SIGNAL)
        if view_port is not None:
            viewer = processes.spawn("viewer", viewer_argv(plan, connect, view_port, secure),
                                     echo=not quiet, keep_all=True, death_signal=AGENT_DEATH_SIGNAL)

        if ids and zygote:
            zyg = Zygote(plan.controller, str(plan.path), params, echo=verbose)
            if not zyg.wait_ready(alive_timeout, lambda: interrupt.signum is not None):
                if zyg.error is not None:
                    failure = f"the controller warm-up failed in the zygote: {zyg.error}"
                    raise _NotUp
                if interrupt.signum is None:
                    _say(f"warning: the zygote did not come up ({_describe_exit(zyg.child)}):"
                         f"{_tail_block(zyg.child)}\n  starting each agent with its own exec")
                zyg.close(1.0)
                zyg = None
            else:
                phases["zygote_ready_s"] = time.monotonic() - started
                _say(f"zygote ready after {time.monotonic() - started:.1f} s "
                     f"(imports and warm-up {zyg.ready:.1f} s); forking {len(ids)} agents")

        if viewer is not None:
            # the run starts when its agents are up: a viewer still importing (on a loaded
            # machine, at nice 10) would miss its beginning, or all of a short run
            late = _wait_listening(viewer, interrupt, VIEWER_READY_S, marker=VIEWER_READY)
            if late is not None and interrupt.signum is None:
                _say(f"warning: the live view is not up ({late.strip()}); the run goes on without waiting for it")

        def start_agent(i: int) -> Child:
            argv = agent_argv(plan, i, connect, params, secure, client)
            if zyg is not None and zyg.can_fork(argv):
                return zyg.spawn(f"agent {i}", argv, echo=verbose, keep_all=True)
            return processes.spawn(f"agent {i}", argv, echo=verbose, keep_all=True,
                                   death_signal=AGENT_DEATH_SIGNAL)

        for i in ids:
            if interrupt.signum is not None:
                break
            agents.append(start_agent(i))
        ids = list(ids)[:len(agents)]
        children = ([world] if world else []) + agents
        by_token = {("world" if c is world else f"agent/{c.name.split()[-1]}"): c for c in children}
        _say(f"started {', '.join(f'{c.name} (pid {c.pid})' for c in children)}"
             + (f"; world listening on {listen}" if start_world else "")
             + (f"; connecting to {', '.join(connect)}" if ids or not start_world else ""))

        # ------------------------------------------------ wait until alive
        deadline = time.monotonic() + alive_timeout
        world_gone = lambda: world is not None and world.poll() is not None  # noqa: E731
        node = open_watch(connect, deadline, lambda: interrupt.signum is not None or world_gone(),
                          tls=None if secure is None else tls_identity(secure, "launcher"))
        if node is not None:
            watch = AliveWatch(node, plan.namespace)
        expected = set(by_token)
        up = False
        while interrupt.signum is None and node is not None:
            _alive, seen = watch.snapshot()
            if expected <= seen:
                up = True
                break
            dead = [c for t, c in by_token.items() if t not in seen and c.poll() is not None
                    and not (c is world and c.poll() == 0)]
            if dead:
                failure = "; ".join(f"{c.name} {_describe_exit(c)} before coming up:{_tail_block(c)}"
                                    for c in dead)
                break
            if world_gone():
                break  # the world finished before the watcher saw everyone: judged below
            if time.monotonic() >= deadline:
                missing = sorted(expected - seen)
                failure = (f"not alive after {alive_timeout:g} s: "
                           + ", ".join(by_token[t].name for t in missing)
                           + "".join(f"\n  {by_token[t].name} ({_describe_exit(by_token[t])}):"
                                     f"{_tail_block(by_token[t])}" for t in missing))
                break
            watch.wait_change(0.1)
        if (not up and failure is None and interrupt.signum is None and world is not None
                and world.poll() not in (None, 0)):
            failure = f"world {_describe_exit(world)} before the run started:{_tail_block(world)}"
        if node is None and failure is None and interrupt.signum is None and not world_gone():
            failure = f"could not connect to {', '.join(connect)} within {alive_timeout:g} s"
        if up:
            phases["all_alive_s"] = time.monotonic() - started
            _say(f"all {len(expected)} processes alive after {time.monotonic() - started:.1f} s; running")

        # ------------------------------------------------ run
        reported_dead: set[str] = set()
        world_seen = up and "world" in expected
        via_router = False
        gone_since: float | None = None
        while failure is None and interrupt.signum is None:
            if world is not None:
                if world.poll() is not None:
                    break
            else:
                alive, seen = watch.snapshot()
                world_seen = world_seen or "world" in seen
                connected = node.routers_connected()
                via_router = via_router or connected
                if world_seen and "world" not in alive:
                    # Through a router, a lost token may be the router restarting, not the
                    # world finishing: wait while the router is away, then a short grace.
                    if via_router and not connected:
                        gone_since = None
                    elif not via_router:
                        break  # the remote world finished: our agents are done
                    elif gone_since is None:
                        gone_since = time.monotonic()
                    elif time.monotonic() - gone_since >= WORLD_REJOIN_GRACE:
                        break
                else:
                    gone_since = None
            for n, c in enumerate(agents):
                if c.poll() is None or c.name in reported_dead:
                    continue
                i = ids[n]
                if restarts.get(i, 0) < respawn and interrupt.signum is None \
                        and not (world is not None and world.poll() is not None):
                    restarts[i] = restarts.get(i, 0) + 1
                    _say(f"warning: {c.name} {_describe_exit(c)} during the run; "
                         f"restarting it ({restarts[i]} of {respawn})")
                    _launch_event(run_dir, "respawn", agent=i, exit=c.poll(), restart=restarts[i])
                    retired.append(c)
                    agents[n] = start_agent(i)
                    continue
                reported_dead.add(c.name)
                if respawn:
                    _launch_event(run_dir, "gave_up", agent=i, exit=c.poll(), restart=restarts.get(i, 0))
                _say(f"warning: {c.name} {_describe_exit(c)} during the run; "
                     "the world applies the fallback command for it")
            time.sleep(RUN_POLL)

        if failure is not None:
            _say(f"error: {failure}")
            status = EXIT_NOT_UP
    except _NotUp:
        _say(f"error: {failure}")
        status = EXIT_NOT_UP
    finally:
        # ------------------------------------------------ stop, world first
        phases["run_ended_s"] = time.monotonic() - started
        if world is not None and world.running():
            world.signal(signal.SIGINT)
            deadline = time.monotonic() + WORLD_GRACE
            while world.running() and time.monotonic() < deadline and interrupt.count < 2:
                time.sleep(POLL)
        if node is not None:
            node.close()
        statuses = processes.stop(([world] if world else []) + retired + agents
                                  + ([viewer] if viewer else []), signum=signal.SIGTERM,
                                  grace=AGENT_GRACE)
        phases["stopped_s"] = time.monotonic() - started
        if zyg is not None:
            zyg.close()
        if robots:  # after the world: its final zero command reaches them
            processes.stop(robots, signum=signal.SIGTERM, grace=AGENT_GRACE)
        if ros_router is not None:
            processes.stop([ros_router], signum=signal.SIGTERM, grace=AGENT_GRACE)
        if router is not None:  # last: the others close their sessions through it
            processes.stop([router], signum=signal.SIGTERM, grace=AGENT_GRACE)

    if run_dir.is_dir():
        for c in ([router] if router else []) + ([ros_router] if ros_router else []) + robots \
                + ([world] if world else []) + agents + ([viewer] if viewer else []):
            processes.write_log(c, run_dir / "logs" / (c.name.replace(" ", "-") + ".log"))
        lives: dict[str, int] = {}
        for c in retired:
            lives[c.name] = lives.get(c.name, 0) + 1
            processes.write_log(c, run_dir / "logs" / f"{c.name.replace(' ', '-')}.life{lives[c.name]}.log")
        if respawn and world is not None:
            _add_restarts(run_dir, restarts)

    if interrupt.signum is not None:
        status = 128 + interrupt.signum
        _say(f"interrupted by {signal.Signals(interrupt.signum).name}; every process stopped")
    elif failure is None and world is not None:
        code = statuses.get("world")
        metrics = read_metrics(run_dir) or {}
        if code == 0 and metrics.get("completed", True):
            status = EXIT_OK
        else:
            status = EXIT_INCOMPLETE
            _say(f"world {_describe_exit(world)}"
                 + ("" if metrics else f"; no metrics.json:{_tail_block(world)}"))
    elif failure is None:
        status = EXIT_OK
        _say("the world finished; agents stopped")

    metrics = read_metrics(run_dir) if run_dir.is_dir() else None
    if metrics is None and world is not None:
        metrics = _summary_line(world)
    if metrics:
        print(summary_table(metrics, plan))
    if run_dir.is_dir():
        print(f"run directory: {run_dir}")
        print(f"next: python -m launch plot {run_dir}")
        phases["end_s"] = time.monotonic() - started
        (run_dir / "launch_phases.json").write_text(json.dumps(
            {"started_unix": time.time() - phases["end_s"], **{k: round(v, 4) for k, v in phases.items()}},
            indent=2), encoding="utf-8")
    # the watch's zenoh threads are not daemon threads: one left by a hung close would hang the exit
    return exit_process(status, [node] if node is not None else [])


def _launch_event(run_dir: Path, kind: str, **data) -> None:
    """One line of ``RUN_DIR/launch_events.jsonl`` (the launcher's own events)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "launch_events.jsonl", "a", encoding="utf-8") as fh:
        fh.write(json.dumps({"wall": time.time(), "kind": kind, **data}) + "\n")


def _add_restarts(run_dir: Path, restarts: dict[int, int]) -> None:
    """Merge the restart counts into the world's ``metrics.json`` (atomically), if it exists."""
    metrics = read_metrics(run_dir)
    if metrics is None:
        return
    metrics["restarts"] = sum(restarts.values())
    metrics["restarts_by_agent"] = {str(i): n for i, n in sorted(restarts.items())}
    tmp = run_dir / "metrics.json.launch-tmp"
    tmp.write_text(json.dumps(metrics, indent=2), encoding="utf-8")
    os.replace(tmp, run_dir / "metrics.json")


def _summary_line(world: Child) -> dict | None:
    """The world's one-line JSON summary, if it printed one."""
    for line in reversed(world.lines):
        line = line.strip()
        if line.startswith("{"):
            try:
                return json.loads(line)
            except ValueError:
                continue
    return None
