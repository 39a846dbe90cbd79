"""The closed loop in one process: the world's own ``Stepper`` with the agents answered in process.

The one owner of an in-process episode. ``experiments.inprocess``, the sweep, the
MPC comparison, the benchmarks and the tests' helpers run their episodes here, so
clipping, noise, collisions, costs and records are the runtime's own:

    Stepper (world.stepping)  --Observation bytes-->  InProcessAgents.publish_observation
        decode  ->  agents.wire.view_of (Formation in force)  ->  agents.controller.Decider
        ->  agents.wire.command_of  ->  encode  -->  Command bytes  -->  Stepper.poll

Each agent still computes from its own observation only; they run one after
another, so the wall time is the sum of the agents' compute. In lockstep the
record equals the one the distributed runtime writes for the same scenario, seed
and config (the commands are the same function of the same observations),
except the measured ``compute_ms``.

``local_view`` is the one "world state -> a robot's LocalView" of the analyses:
the world's sensing (``world.sensing.observe``, ``sense_obstacles``), the wire's
Observation, and the agent's ``view_of``, the path an observation takes in a run.
"""

from __future__ import annotations

import contextlib
import io
import signal
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from agents.config import ControllerConfig
from agents.controller import Decider, warm_up
from agents.view import LocalView
from agents.wire import command_of, view_of
from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import Formation, ObservedNeighbor, ObservedObstacle, Observation
from protocol.scenario import DEFAULT_MAX_OBSTACLES, DEFAULT_OBSTACLE_RANGE, Scenario, dump_scenario
from world.record import MemoryWriter, Record, RunWriter
from world.sensing import observe, sense_obstacles
from world.stepping import Stepper

StepHook = Callable[[int, float, np.ndarray, np.ndarray, np.ndarray], None]


def formation_of(deltas: np.ndarray, version: int = 0, name: str = "deltas",
                 use_reference: bool = True) -> Formation:
    """A Formation message of a (R, R) matrix of desired distances δ_mn."""
    d = np.asarray(deltas, dtype=float)
    return Formation(version, name, tuple(tuple(float(x) for x in row) for row in d), use_reference)


def local_view(states: np.ndarray, i: int, neighbors: Sequence[int] | None, formation: Formation | np.ndarray,
               noise: np.ndarray | None = None, obstacles: np.ndarray | None = None, *,
               obstacle_range: float = DEFAULT_OBSTACLE_RANGE,
               max_obstacles: int = DEFAULT_MAX_OBSTACLES) -> LocalView:
    """Robot i's LocalView of world ``states`` (R, 4) rows (x, y, θ, v), observing ``neighbors``
    (None: every other robot, the complete graph), with δ_im from ``formation`` (a Formation
    message, or an (R, R) matrix of δ: ``formation_of``): the world's sensing, the wire's
    Observation, the agent's view. ``obstacles``: optional (K, 3) [x, y, radius] static discs in
    the world frame, sensed as the world senses them (``world.sensing.sense_obstacles`` with the
    scenario's ``sensing.obstacle_range`` and ``sensing.max_obstacles``; noise-free).

    About 40 µs a view (Observation validation included): 25,600 views (the Fig. 3
    grid) cost about a second, against the smoother's milliseconds per view.
    """
    if neighbors is None:
        neighbors = [m for m in range(len(states)) if m != i]
    if not isinstance(formation, Formation):
        formation = formation_of(formation)
    own_speed, rows = observe(states, i, list(neighbors), noise)
    sensed = () if obstacles is None else tuple(
        ObservedObstacle((x, y), r) for x, y, r in
        sense_obstacles(states, obstacles, obstacle_range, max_obstacles, robots=[i])[0])
    obs = Observation(i, 0, 0.0, own_speed,
                      tuple(ObservedNeighbor(m, (rx, ry), rh, vm) for m, rx, ry, rh, vm in rows),
                      formation.version, sensed)
    return view_of(obs, formation)


class InProcessAgents:
    """A link for the ``Stepper``: every observation is answered by that robot's controller, in process."""

    def __init__(self, scenario: Scenario, mode: str, config: ControllerConfig, progress=None,
                 mpc=None) -> None:
        self.keys = Keys(scenario.network.namespace)
        self.n = scenario.robots.count
        self.decide = [Decider(mode, config, mpc) for _ in range(self.n)]   # one agent's state each
        self.queue: list = [("join", self.keys.alive_agent(i), None) for i in range(self.n)]
        self.head = 0
        self.formation: Formation | None = None
        self.failures = 0     # observations answered with the reference part only (the mode failed)
        self.skipped = 0      # observations not answered at all (the world applies its fallback)
        self.progress = progress

    def announce(self) -> None:
        pass

    def publish_formation(self, payload: bytes) -> None:
        self.formation = decode(payload, expect=Formation)

    def publish_state(self, payload: bytes) -> None:
        if self.progress is not None:
            self.progress()

    def publish_observation(self, i: int, payload: bytes) -> None:
        obs = decode(payload, expect=Observation)
        f = self.formation
        decision = self.decide[i](view_of(obs, f), f.use_reference, obs.t)
        self.failures += decision.fell_back
        if decision.result is None:
            self.skipped += 1
            return
        self.queue.append(("cmd", self.keys.cmd(i), encode(command_of(i, obs.step, decision.result,
                                                                       decision.clamped))))

    def poll(self, timeout: float):
        if self.head < len(self.queue):
            self.head += 1
            return self.queue[self.head - 1]
        return None


def run_episode(scenario: Scenario, config: ControllerConfig, out: Path | None = None, *, quiet: bool = True,
                progress: bool = False, on_step: StepHook | None = None, meta: dict | None = None,
                mpc=None) -> dict:
    """One lockstep episode of ``scenario`` (its controller mode) with the agents' ``config``
    (``agents.recipe.run_config``) into the run directory ``out``; returns its metrics.

    Metrics are the world's (``Stepper.metrics``) plus ``wall_s`` (the stepping wall,
    s), ``controller_failures`` and ``controller_skipped``. A SIGINT/SIGTERM ends the
    episode after the step in flight (``completed`` false). ``on_step`` is the
    ``Stepper``'s per-step hook. ``out`` None: the record is kept in memory
    (``world.record.MemoryWriter``), for studies of many episodes; ``run_recorded``
    returns it. ``mpc``: the ``agents.mpc.MPCConfig`` of mode "mpc" (default the
    baseline's ``DEFAULT_MPC``).
    """
    return run_recorded(scenario, config, out, quiet=quiet, progress=progress, on_step=on_step, meta=meta,
                        mpc=mpc)[0]


def run_recorded(scenario: Scenario, config: ControllerConfig, out: Path | None = None, *, quiet: bool = True,
                 progress: bool = False, on_step: StepHook | None = None, meta: dict | None = None,
                 mpc=None) -> tuple[dict, Record]:
    """``run_episode`` that also returns the episode's ``world.record.Record`` (metrics, record)."""
    sc = scenario
    if sc.stepping != "lockstep":
        raise ValueError("stepping: the in-process runner is lockstep only")
    if sc.controller != "reference":
        warm_up(sc.controller, config, mpc=mpc)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=sc.steps + 1, desc=f"{sc.name} {sc.controller} seed {sc.seed}", unit="step",
                   file=sys.stderr)
    link = InProcessAgents(sc, sc.controller, config, progress=bar.update if bar is not None else None, mpc=mpc)
    info = {"seed": sc.seed, "runner": "experiments.inprocess", **(meta or {})}
    writer = MemoryWriter(dump_scenario(sc), info) if out is None else RunWriter(out, dump_scenario(sc), info)
    start = time.perf_counter()
    try:
        stepper = Stepper(sc, link, writer, wait_agents=1.0, on_step=on_step)
        previous = {sig: signal.signal(sig, lambda *_: stepper.stop()) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            with contextlib.redirect_stderr(io.StringIO()) if quiet else contextlib.nullcontext():
                completed = stepper.run()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        wall = time.perf_counter() - start
        m = stepper.metrics(completed)
        m["wall_s"] = wall
        m["controller_failures"] = link.failures
        m["controller_skipped"] = link.skipped
        writer.metrics(m)
        rec = writer.record()
    finally:
        writer.close()
        if bar is not None:
            bar.close()
    return m, rec
