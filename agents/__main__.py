"""``python -m agents --id I``: one robot's agent, a thin zenoh loop around the controller.

    python -m agents --id I [--scenario FILE] [--controller reference|cuf|infinite|mpc]
                     [--param name=value ...] [--connect EP ...] [--namespace NS]
                     [--stepping lockstep|realtime] [--listen EP ...] [--lease-ms MS]
                     [--client] [--secure CERT_DIR]

Configuration, in order: ``agents.config`` defaults; Δt from the scenario's
``world.dt``; the scenario's ``[controller]`` table; ``--param`` overrides
(values in TOML syntax: ``lam=50``, ``use_reference=false``, ``taus=[1,2]``).
Errors name the field (exit 1). Mode: ``--controller``, else the scenario's, else
reference. Endpoints: ``--connect`` (repeatable), else the scenario's
network.endpoint, else tcp/127.0.0.1:7447. The agent listens nowhere unless
``--listen`` is given (a peer that only connects is reached only through the
peers it connects to; the world, a peer, does not route between others).
``--client``: a Zenoh client of the router at ``--connect``; ``--secure``: the same
over mutual TLS as ``agent-I`` (``launch.secure``).

Loop: warm the controller up (numba compilation) on a dummy view; open the
session; subscribe to {ns}/agent/I/obs (FIFO in lockstep, newest-only ring in
real-time; in both, a backlog is skipped to the newest observation), to
{ns}/formation and to the world's liveliness; query the formation; declare the
liveliness token {ns}/alive/agent/I; then for each observation build the
LocalView (δ_im from the formation in force; if the observation names another
formation version, or the world (re)appeared, query again first), compute, and
put a Command for that step on {ns}/agent/I/cmd.

Bad input (undecodable payloads, an observation for another agent, a
formation that does not cover the observed robots) is rejected with one log
line on stderr and counted; the process never crashes on it. **If the
controller raises** on a view (ViewError, a non-finite smoother result), the
agent publishes the reference part only (correction zero) and logs it; if even
the reference law cannot use the view (e.g. a neighbour at distance 0), the
step is skipped and logged: the world then applies its fallback command after
its timeout. When the world disappears the agent keeps waiting (blocking, no
spin) and resumes when it returns; after ``max(3 s, 3 × lease)`` without a world
it reopens its session (zenoh does not reconnect a peer whose transport the
other side closed on lease expiry, e.g. after this process was SIGSTOPped).

Exit status: 0 on SIGINT/SIGTERM (session closed), 1 configuration error,
2 bad command line. On exit one line of JSON stats goes to stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import sys
import threading
import time
from typing import Any

from protocol.scenario import CONTROLLERS, STEPPINGS

EXIT_OK, EXIT_CONFIG, EXIT_USAGE = 0, 1, 2
LOG_FIRST = 20


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m agents", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Exit status: 0 stopped by SIGINT/SIGTERM, 1 config error, 2 usage.")
    p.add_argument("--id", type=int, required=True, help="robot id (0-based)")
    p.add_argument("--scenario", help="scenario TOML file ([controller], world.dt, network)")
    p.add_argument("--controller", choices=CONTROLLERS, help="controller mode (default: the scenario's)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="controller config field override (TOML value); repeatable")
    p.add_argument("--connect", action="append", default=[], metavar="EP",
                   help="endpoint to connect to (default: scenario network.endpoint); repeatable")
    p.add_argument("--listen", action="append", default=[], metavar="EP",
                   help="endpoint to also listen on (none by default; lets other peers, e.g. a test "
                        "or a viewer, reach this agent directly); repeatable")
    p.add_argument("--namespace", help="key-expression namespace")
    p.add_argument("--stepping", choices=STEPPINGS,
                   help="observation handling (default: the scenario's stepping)")
    p.add_argument("--lease-ms", type=int, help="zenoh link lease, ms")
    p.add_argument("--client", action="store_true",
                   help="a Zenoh client of the router(s) at --connect (hosts that reach each other "
                        "only through a router)")
    p.add_argument("--secure", metavar="CERT_DIR",
                   help="secure profile: a client of the router at --connect over mutual TLS with "
                        "CERT_DIR/agent-I.pem (launch.secure)")
    args = p.parse_args(argv)
    if args.id < 0:
        p.error("--id: must be >= 0")
    return args


def log(agent_id: int, msg: str) -> None:
    print(f"agent {agent_id}: {msg}", file=sys.stderr, flush=True)


class Settings:
    """Everything the loop needs, validated at the edge."""

    def __init__(self, args: argparse.Namespace):
        from agents.config import ConfigError, ControllerConfig, from_mapping, parse_override
        from protocol.keys import DEFAULT_NAMESPACE, Keys, check_namespace
        from protocol.scenario import load_scenario
        from protocol.zconfig import DEFAULT_ENDPOINT, DEFAULT_LEASE_MS, check_endpoint, tls_identity

        self.id = args.id
        sc = load_scenario(args.scenario) if args.scenario else None
        base = ControllerConfig()
        params: dict[str, Any] = {}
        if sc is not None:
            params["dt"] = sc.world.dt
            params.update(sc.controller_params)
        try:
            for text in args.param:
                name, value = parse_override(text)
                params[name] = value
            self.config = from_mapping(params, base=base)
        except ConfigError as exc:
            raise ValueError(f"controller.{exc}") from None
        self.mode = args.controller or (sc.controller if sc else "reference")
        self.stepping = args.stepping or (sc.stepping if sc else "lockstep")
        self.namespace = check_namespace(args.namespace or (sc.network.namespace if sc else DEFAULT_NAMESPACE))
        self.keys = Keys(self.namespace)
        self.connect = [check_endpoint("--connect", e) for e in args.connect] or \
            [sc.network.endpoint if sc else DEFAULT_ENDPOINT]
        self.listen = [check_endpoint("--listen", e) for e in args.listen]
        self.lease_ms = args.lease_ms or (sc.network.lease_ms if sc else DEFAULT_LEASE_MS)
        self.tls = tls_identity(args.secure, f"agent-{args.id}") if args.secure else None
        self.client = bool(args.client or args.secure)
        if args.client and not args.connect:
            raise ValueError("--client: needs --connect (the router)")
        if self.tls is not None and not args.connect:
            raise ValueError("--secure: needs --connect (the router)")
        self.robots = sc.robots.count if sc else None   # warm-up size of the MPC NLP
        if sc is not None and args.id >= sc.robots.count:
            raise ValueError(f"--id: {args.id} is not a robot of the scenario (0..{sc.robots.count - 1})")


def _pump(tag: str, receiver: Any, out: "queue.Queue") -> None:
    try:
        while True:
            out.put((tag, receiver.recv()))
    except Exception:  # the channel closes with the session
        return


class Agent:
    """The loop state of one agent (formation held, counters)."""

    def __init__(self, s: Settings, session: Any, previous: "Agent | None" = None):
        import zenoh

        self.s, self.session = s, session
        self.formation = None
        self.rejected: dict[str, int] = dict(previous.rejected) if previous else {}
        self.commands = previous.commands if previous else 0
        self.skipped = previous.skipped if previous else 0
        self.stale = previous.stale if previous else 0
        self.reopened = previous.reopened + 1 if previous else 0
        # mode "mpc": the warm start (previous solution, shifted) lives here, one per agent
        self.mpc_state = previous.mpc_state if previous else None
        if self.mpc_state is None and s.mode == "mpc":
            from agents.mpc import MPCController
            self.mpc_state = MPCController(s.config)
        self.inbox: "queue.Queue" = queue.Queue()
        handler = zenoh.handlers.RingChannel(1) if s.stepping == "realtime" else zenoh.handlers.FifoChannel(256)
        self._subs = [
            ("obs", session.declare_subscriber(s.keys.obs(s.id), handler)),
            ("formation", session.declare_subscriber(s.keys.formation, zenoh.handlers.FifoChannel(16))),
            ("world", session.liveliness().declare_subscriber(s.keys.alive_world,
                                                              zenoh.handlers.FifoChannel(16), history=True)),
        ]
        self.threads = [threading.Thread(target=_pump, args=(tag, rx, self.inbox), daemon=True,
                                         name=f"agent-{tag}") for tag, rx in self._subs]
        for t in self.threads:
            t.start()
        # BLOCK: a command dropped under load (zenoh's default DROP) costs a lockstep timeout
        self.pub = session.declare_publisher(s.keys.cmd(s.id), express=True,
                                             congestion_control=zenoh.CongestionControl.BLOCK)
        self.token = None

    def reject(self, reason: str, detail: str) -> None:
        n = self.rejected.get(reason, 0) + 1
        self.rejected[reason] = n
        if n <= LOG_FIRST or n % 100 == 0:
            log(self.s.id, f"rejected ({reason}): {detail}" + (f" [{n} so far]" if n > LOG_FIRST else ""))

    def take_formation(self, payload: bytes, where: str) -> None:
        from protocol.codec import decode
        from protocol.messages import Formation, ProtocolError

        try:
            f = decode(payload, expect=Formation)
        except ProtocolError as exc:
            self.reject(exc.reason, f"{where}: {exc}")
            return
        if self.s.id >= f.size:
            self.reject("formation", f"{where}: formation v{f.version} has {f.size} robots, not robot {self.s.id}")
            return
        if self.formation is None or f != self.formation:
            log(self.s.id, f"formation v{f.version} ({f.name}, use_reference={f.use_reference})")
        self.formation = f

    def query_formation(self, timeout: float = 1.0) -> None:
        try:
            for reply in self.session.get(self.s.keys.formation, timeout=timeout):
                if reply.ok is not None:
                    self.take_formation(reply.ok.payload.to_bytes(), "query")
        except Exception as exc:  # a network hiccup must not kill the agent
            log(self.s.id, f"formation query failed: {exc}")

    def parse_observation(self, payload: bytes):
        """The Observation in ``payload``, or None (rejected, counted, logged)."""
        from protocol.codec import decode
        from protocol.messages import Observation, ProtocolError

        try:
            obs = decode(payload, expect=Observation)
        except ProtocolError as exc:
            self.reject(exc.reason, f"observation: {exc}")
            return None
        if obs.agent_id != self.s.id:
            self.reject("id_mismatch", f"observation for agent {obs.agent_id} on agent {self.s.id}'s key")
            return None
        return obs

    def handle_observation(self, obs) -> None:
        from agents.controller import compute_control
        from agents.view import LocalView, Neighbor, ViewError
        from protocol.codec import encode
        from protocol.messages import Command, NeighborCorrection, ProtocolError

        if self.formation is None or self.formation.version != obs.formation_version:
            self.query_formation()
        f = self.formation
        if f is None:
            self.skipped += 1
            log(self.s.id, f"step {obs.step}: no formation yet, skipped")
            return
        if any(nb.id >= f.size for nb in obs.neighbors):
            self.reject("formation", f"step {obs.step}: formation v{f.version} does not cover "
                                     f"neighbours {[nb.id for nb in obs.neighbors]}")
            return
        config = self.s.config if f.use_reference == self.s.config.use_reference else \
            self.s.config.replace(use_reference=f.use_reference)
        try:
            view = LocalView(obs.own_speed, tuple(Neighbor(nb.id, nb.rel_pos, nb.rel_heading, nb.speed,
                                                           f.delta(self.s.id, nb.id)) for nb in obs.neighbors))
        except ViewError as exc:
            self.skipped += 1
            log(self.s.id, f"step {obs.step}: unusable view, step skipped: {exc}")
            return
        try:
            cmd = compute_control(view, self.s.mode, config, self.mpc_state)
        except (ViewError, FloatingPointError, ValueError, ArithmeticError) as exc:
            if self.s.mode == "reference":
                self.skipped += 1
                log(self.s.id, f"step {obs.step}: controller failed, step skipped: {exc}")
                return
            log(self.s.id, f"step {obs.step}: {self.s.mode} failed ({exc}); publishing the reference part")
            try:
                cmd = compute_control(view, "reference", config)
            except (ViewError, FloatingPointError, ValueError, ArithmeticError) as exc2:
                self.skipped += 1
                log(self.s.id, f"step {obs.step}: reference failed too, step skipped: {exc2}")
                return
        try:
            msg = Command(self.s.id, obs.step, cmd.omega, cmd.accel, cmd.omega_ref, cmd.accel_ref,
                          cmd.omega_corr, cmd.accel_corr,
                          tuple(NeighborCorrection(n.id, n.omega_corr, n.accel_corr) for n in cmd.neighbors),
                          max(0.0, cmd.compute_ms), bool(cmd.in_formation), cmd.solver_status,
                          cmd.solver_iters)
        except ProtocolError as exc:
            self.skipped += 1
            log(self.s.id, f"step {obs.step}: command not sendable, step skipped: {exc}")
            return
        self.pub.put(encode(msg))
        self.commands += 1

    def run(self, stop: threading.Event, reopen_after: float | None = None) -> str:
        """Serve observations until ``stop`` ("stop"), or until the world has been gone for
        ``reopen_after`` s ("reopen": the caller opens a fresh session)."""
        self.query_formation()
        self.token = self.session.liveliness().declare_token(self.s.keys.alive_agent(self.s.id))
        log(self.s.id, f"alive ({self.s.mode}, {self.s.stepping}, connect {self.s.connect})")
        import zenoh

        world_left_at = None
        while not stop.is_set():
            try:
                tag, sample = self.inbox.get(timeout=0.25)
            except queue.Empty:
                if (reopen_after is not None and world_left_at is not None
                        and time.monotonic() - world_left_at > reopen_after):
                    return "reopen"
                continue
            if tag == "world":
                if sample.kind == zenoh.SampleKind.PUT:
                    log(self.s.id, "world is up")
                    world_left_at = None
                    self.query_formation()
                else:
                    log(self.s.id, "world left; waiting for it")
                    world_left_at = time.monotonic()
                continue
            if tag == "formation":
                self.take_formation(sample.payload.to_bytes(), "put")
                continue
            # obs: skip a backlog to the newest valid observation (every payload is
            # still decoded, so bad ones are counted), handling anything else on the way
            newest = self.parse_observation(sample.payload.to_bytes())
            deferred = []
            while True:
                try:
                    tag2, s2 = self.inbox.get_nowait()
                except queue.Empty:
                    break
                if tag2 == "obs":
                    obs = self.parse_observation(s2.payload.to_bytes())
                    if obs is not None:
                        if newest is not None:
                            self.stale += 1
                        newest = obs
                else:
                    deferred.append((tag2, s2))
            for item in deferred:
                if item[0] == "formation":
                    self.take_formation(item[1].payload.to_bytes(), "put")
                elif item[0] == "world" and item[1].kind == zenoh.SampleKind.PUT:
                    self.query_formation()
            if newest is not None:
                self.handle_observation(newest)
        return "stop"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        s = Settings(args)
    except Exception as exc:  # ScenarioError, ConfigError, ValueError...
        print(f"agent {args.id}: error: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    log(s.id, f"warming up the {s.mode} controller (numba kernels compile on first use)")
    from agents.controller import warm_up
    ms = 1e3 * warm_up(s.mode, s.config, s.robots - 1 if s.mode == "mpc" and s.robots else 1)
    log(s.id, f"controller warmed up in {ms:.0f} ms")
    if stop.is_set():
        return EXIT_OK
    import zenoh
    from protocol.zconfig import build_config

    # A peer whose transport was closed by the other side's lease (e.g. this process was
    # SIGSTOPped longer than the lease) is not reconnected by zenoh 1.10.2, whereas a
    # closed socket is: a world gone for longer than this gets a fresh session.
    reopen_after = max(3.0, 3 * s.lease_ms / 1000)
    agent, threads = None, []
    while True:
        conf = (build_config("client", connect=s.connect, lease_ms=s.lease_ms, tls=s.tls) if s.client else
                build_config("peer", listen=s.listen, connect=s.connect, lease_ms=s.lease_ms))
        with zenoh.open(conf) as session:
            agent = Agent(s, session, agent)
            threads += agent.threads
            outcome = agent.run(stop, reopen_after)
        if outcome == "stop" or stop.is_set():
            break
        log(s.id, f"world gone for {reopen_after:g} s: opening a fresh session")
    stats = {"agent": s.id, "commands": agent.commands, "skipped": agent.skipped, "stale": agent.stale,
             "rejected": agent.rejected, "sessions": agent.reopened + 1}
    print(json.dumps(stats), flush=True)
    # The closed session ends the pump threads' recv(); a thread still inside it at
    # interpreter shutdown would abort the process ("exception not rethrown").
    if not join_all(threads, 3.0):
        sys.stderr.flush()
        os._exit(EXIT_OK)
    return EXIT_OK


def join_all(threads: list[threading.Thread], timeout: float) -> bool:
    """Join threads within ``timeout`` s in total; True if all ended."""
    deadline = time.monotonic() + timeout
    for t in threads:
        t.join(max(0.0, deadline - time.monotonic()))
    return not any(t.is_alive() for t in threads)


if __name__ == "__main__":
    sys.exit(main())
