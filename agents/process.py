"""The agent process (``python -m agents --id I``): one robot's agent, a thin zenoh loop around the controller.

``main(argv)`` is the entry point of ``python -m agents`` and of the zygote's forked agents.

    python -m agents --id I [--scenario FILE] [--controller reference|cuf|infinite|mpc]
                     [--param name=value ...] [--stepping lockstep|realtime]
                     [--connect EP ...] [--listen EP ...] [--namespace NS] [--lease-ms MS]
                     [--client] [--secure CERT_DIR]

Configuration: ``agents.recipe.run_config`` (the one recipe: ``agents.config``
defaults; Δt = the scenario's ``world.dt``; the scenario's ``[controller]`` table;
``--param`` overrides, values in TOML syntax: ``lam=50``, ``use_reference=false``,
``taus=[1,2]``), the same config the launcher validated before starting anything.
Errors name the field (exit 1). Controller: ``--controller``, else the scenario's, else
reference. Endpoints: ``--connect`` (repeatable), else the scenario's
network.endpoint, else tcp/127.0.0.1:7447. The agent listens nowhere unless
``--listen`` is given (a peer that only connects is reached only through the
peers it connects to; the world, a peer, does not route between others).
``--client``: a Zenoh client of the router at ``--connect``; ``--secure``: the same
over mutual TLS as ``agent-I`` (``launch.secure``).

Loop (``protocol.node``): warm the controller up (numba kernels); open the
session; subscribe to {ns}/agent/I/obs, to {ns}/formation and to the world's liveliness; query the
formation; declare the liveliness token {ns}/alive/agent/I; then take every
event that has arrived, in order (a backlog of observations is skipped to the
newest, every payload still decoded so bad ones are counted), and answer the
newest observation: its LocalView (``agents.wire``: δ_im from the formation of
the observation's version), the control, and a Command for that step on
{ns}/agent/I/cmd. The formation is queried again, without blocking, when the
world (re)appears; an observation of a version not yet held waits for it (one
blocking query).

Bad input (undecodable payloads, an observation for another agent, a
formation that does not cover the observed robots) is rejected with one log
line on stderr and counted; the process never crashes on it. **If the
controller raises** on a view (ViewError, a non-finite smoother result), the
agent publishes the reference part only (correction zero) and logs it; if even
the reference law cannot use the view (e.g. a neighbour at distance 0), the
step is skipped and logged: the world then applies its fallback command after
its timeout. When the world disappears the agent keeps waiting and resumes when
it returns; after ``max(3 s, 3 × lease)`` without a world it reopens its session
(zenoh does not reconnect a peer whose transport the other side closed on lease
expiry, e.g. after this process was SIGSTOPped).

Exit status: 0 on SIGINT/SIGTERM (session closed), 1 configuration error,
2 bad command line. On exit one line of JSON stats goes to stdout (commands sent, steps
skipped, stale observations, rejections by reason, sessions, reference fallbacks, clipped
commands, clamped neighbours, and the controller's mean thread CPU per call,
``compute_cpu_ms_mean``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import Formation, Observation, ProtocolError
from protocol.node import (Node, NodeError, StopSignal, Transport, add_transport_arguments, appeared,
                           exit_process, payload, reply_payload)
from protocol import extras
from protocol.scenario import CONTROLLERS, STEPPINGS, load_scenario
from protocol.zconfig import DEFAULT_ENDPOINT

from .config import ConfigError, ControllerConfig
from .controller import Decider, warm_up
from .recipe import run_config
from .view import ViewError
from .wire import command_of, covers, view_of

EXIT_OK, EXIT_CONFIG, EXIT_USAGE = 0, 1, 2
LOG_FIRST = 20             # log lines per rejection reason before rate-limiting
FORMATIONS_KEPT = 4        # formation versions held (an observation names the one it goes with)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m agents", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Exit status: 0 stopped by SIGINT/SIGTERM, 1 config error, 2 usage.")
    p.add_argument("--id", type=int, required=True, help="robot id (0-based)")
    p.add_argument("--scenario", help="scenario TOML file ([controller], world.dt, network)")
    p.add_argument("--controller", choices=CONTROLLERS, help="controller mode (default: the scenario's)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="controller config field override (TOML value); repeatable")
    p.add_argument("--stepping", choices=STEPPINGS,
                   help="observation handling (default: the scenario's stepping)")
    add_transport_arguments(
        p, listen_help="endpoint to also listen on (none by default; lets other peers, e.g. a test "
                       "or a viewer, reach this agent directly); repeatable",
        connect_help="endpoint to connect to (default: scenario network.endpoint); repeatable")
    args = p.parse_args(argv)
    if args.id < 0:
        p.error("--id: must be >= 0")
    return args


def log(agent_id: int, msg: str) -> None:
    print(f"agent {agent_id}: {msg}", file=sys.stderr, flush=True)


@dataclass(frozen=True)
class Settings:
    """Everything the loop needs, validated at the edge."""

    id: int
    controller: str
    stepping: str
    config: ControllerConfig
    transport: Transport
    robots: int | None          # the scenario's team size (the MPC warm-up builds that NLP)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "Settings":
        sc = load_scenario(args.scenario) if args.scenario else None
        try:
            config = run_config(sc, args.param)
        except ConfigError as exc:
            raise ValueError(str(exc) if sc is not None else f"controller.{exc}") from None
        if sc is not None and args.id >= sc.robots.count:
            raise ValueError(f"--id: {args.id} is not a robot of the scenario (0..{sc.robots.count - 1})")
        transport = Transport.from_args(
            args, identity=f"agent-{args.id}", default_connect=[sc.network.endpoint if sc else DEFAULT_ENDPOINT],
            lease_ms=sc.network.lease_ms if sc else None, namespace=sc.network.namespace if sc else None)
        extras.require_controller(args.controller or (sc.controller if sc else "reference"))
        return cls(args.id, args.controller or (sc.controller if sc else "reference"),
                   args.stepping or (sc.stepping if sc else "lockstep"), config, transport,
                   sc.robots.count if sc else None)


@dataclass
class Agent:
    """One agent's loop state, kept across sessions: formations held, counters. No zenoh."""

    settings: Settings
    formations: dict[int, Formation] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    commands: int = 0
    skipped: int = 0
    stale: int = 0
    sessions: int = 0
    compute_cpu_ms: float = 0.0   # thread CPU of the controller calls (not wall: time slices of others excluded)
    computed: int = 0
    fallbacks: int = 0            # commands of the reference part only (the mode raised or was non-finite)
    clipped: int = 0              # commands whose totals the actuation limits clipped
    clamped: int = 0              # neighbours observed outside the physical envelope (summed over steps)
    decide: Decider | None = None  # the controller with its fallback and warm start (made on first use)

    def reject(self, reason: str, detail: str) -> None:
        n = self.rejected.get(reason, 0) + 1
        self.rejected[reason] = n
        if n <= LOG_FIRST or n % 100 == 0:
            log(self.settings.id, f"rejected ({reason}): {detail}" + (f" [{n} so far]" if n > LOG_FIRST else ""))

    def skip(self, step: int, why: str) -> None:
        self.skipped += 1
        log(self.settings.id, f"step {step}: {why}, step skipped")

    def take_formation(self, data: bytes, where: str) -> None:
        try:
            f = decode(data, expect=Formation)
        except ProtocolError as exc:
            self.reject(exc.reason, f"{where}: {exc}")
            return
        if self.settings.id >= f.size:
            self.reject("formation", f"{where}: formation v{f.version} has {f.size} robots, not robot {self.settings.id}")
            return
        if self.formations.get(f.version) != f:
            log(self.settings.id, f"formation v{f.version} ({f.name}, use_reference={f.use_reference})")
        self.formations[f.version] = f
        for old in sorted(self.formations)[:-FORMATIONS_KEPT]:
            del self.formations[old]

    def parse_observation(self, data: bytes) -> Observation | None:
        """The Observation in ``data``, or None (rejected, counted, logged)."""
        try:
            obs = decode(data, expect=Observation)
        except ProtocolError as exc:
            self.reject(exc.reason, f"observation: {exc}")
            return None
        if obs.agent_id != self.settings.id:
            self.reject("id_mismatch", f"observation for agent {obs.agent_id} on agent {self.settings.id}'s key")
            return None
        return obs

    def formation_for(self, obs: Observation) -> Formation | None:
        """The formation of the observation's version, else the newest held."""
        f = self.formations.get(obs.formation_version)
        return f if f is not None or not self.formations else self.formations[max(self.formations)]

    def answer(self, obs: Observation) -> bytes | None:
        """The encoded Command answering ``obs``, or None (skipped or rejected, logged)."""
        f = self.formation_for(obs)
        if f is None:
            self.skip(obs.step, "no formation yet")
            return None
        if not covers(f, self.settings.id, obs):
            self.reject("formation", f"step {obs.step}: formation v{f.version} does not cover "
                                     f"neighbours {[nb.id for nb in obs.neighbors]}")
            return None
        try:
            view = view_of(obs, f)
        except ViewError as exc:
            self.skip(obs.step, f"unusable view: {exc}")
            return None
        if self.decide is None:
            self.decide = Decider(self.settings.controller, self.settings.config)
        cpu = time.thread_time()
        decision = self.decide(view, f.use_reference, obs.t)
        self.compute_cpu_ms += (time.thread_time() - cpu) * 1e3
        self.computed += 1
        if decision.result is None:
            self.skip(obs.step, f"controller failed: {decision.fault}")
            return None
        self.clamped += len(decision.clamped)
        self.clipped += decision.clipped
        if decision.clamped and self.clamped == len(decision.clamped):
            log(self.settings.id, f"step {obs.step}: neighbours {list(decision.clamped)} observed outside the "
                                  "physical envelope, clamped for the model (first time; counted)")
        if decision.fell_back:
            self.fallbacks += 1
            log(self.settings.id, f"step {obs.step}: {self.settings.controller} failed ({decision.fault}); "
                                  "publishing the reference part")
        result = decision.result
        try:
            data = encode(command_of(self.settings.id, obs.step, result, decision.clamped))
        except ProtocolError as exc:
            self.skip(obs.step, f"command not sendable: {exc}")
            return None
        self.commands += 1
        return data

    def stats(self) -> dict:
        return {"agent": self.settings.id, "commands": self.commands, "skipped": self.skipped, "stale": self.stale,
                "rejected": self.rejected, "sessions": self.sessions, "fallbacks": self.fallbacks,
                "clipped": self.clipped, "clamped_neighbors": self.clamped,
                "compute_cpu_ms_mean": self.compute_cpu_ms / self.computed if self.computed else None}


def serve(node: Node, agent: Agent, stop: StopSignal, reopen_after: float) -> str:
    """Answer observations on ``node`` until ``stop`` ("stop"), or until the world has been
    gone for ``reopen_after`` s ("reopen": the caller opens a fresh session)."""
    s, keys = agent.settings, Keys(agent.settings.transport.namespace)
    agent.sessions += 1
    stop.on_set(node.wake)   # SIGTERM ends the wait for the next event at once
    node.subscribe("obs", keys.obs(s.id))   # the loop answers the newest observation it drained
    node.subscribe("formation", keys.formation)
    node.watch_liveliness("world", keys.alive_world)
    commands = node.publisher(keys.cmd(s.id))
    for data in node.query(keys.formation):
        agent.take_formation(data, "query")
    node.token(keys.alive_agent(s.id))
    log(s.id, f"alive ({s.controller}, {s.stepping}, {s.transport.describe()})")
    world_left_at: float | None = None
    while not stop.is_set():
        event = node.next(0.25)
        if event is None:
            if world_left_at is not None and time.monotonic() - world_left_at > reopen_after:
                return "reopen"
            continue
        newest: Observation | None = None
        while event is not None:    # everything that has arrived, in order, through one dispatch
            tag, item = event
            if tag == "obs":
                obs = agent.parse_observation(payload(item))
                if obs is not None:
                    agent.stale += newest is not None
                    newest = obs
            elif tag == "formation":
                agent.take_formation(payload(item), "put")
            elif tag == "formation_reply":
                data = reply_payload(item)
                if data is not None:
                    agent.take_formation(data, "query")
            elif tag == "world":
                if appeared(item):
                    log(s.id, "world is up")
                    world_left_at = None
                    node.query_async("formation_reply", keys.formation)
                else:
                    log(s.id, "world left; waiting for it")
                    world_left_at = time.monotonic()
            event = node.next_nowait()
        if newest is None:
            continue
        if newest.formation_version not in agent.formations:
            for data in node.query(keys.formation):
                agent.take_formation(data, "query")
        data = agent.answer(newest)
        if data is not None:
            commands.put(data)
    return "stop"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    stop = StopSignal()
    try:
        s = Settings.from_args(args)
    except Exception as exc:  # ScenarioError, ConfigError, ZConfigError, ValueError...
        print(f"agent {args.id}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, extras.MissingExtra) else EXIT_CONFIG
    log(s.id, f"warming up the {s.controller} controller (numba kernels compile on first use)")
    took = warm_up(s.controller, s.config, s.robots - 1 if s.controller == "mpc" and s.robots else 1)
    log(s.id, f"controller warmed up in {took * 1e3:.0f} ms")
    if stop.is_set():
        return EXIT_OK
    # A peer whose transport was closed by the other side's lease (e.g. this process was
    # SIGSTOPped longer than the lease) is not reconnected by zenoh 1.10.2, whereas a
    # closed socket is: a world gone for longer than this gets a fresh session.
    reopen_after = max(3.0, 3 * s.transport.lease_ms / 1000)
    agent, nodes = Agent(s), []
    while not stop.is_set():
        try:
            with Node(s.transport, f"agent {s.id}") as node:
                nodes.append(node)
                outcome = serve(node, agent, stop, reopen_after)
        except NodeError as exc:
            log(s.id, f"error: {exc}")
            return exit_process(EXIT_CONFIG, nodes)
        if outcome == "stop":
            break
        log(s.id, f"world gone for {reopen_after:g} s: opening a fresh session")
    print(json.dumps(agent.stats()), flush=True)
    return exit_process(EXIT_OK, nodes)

