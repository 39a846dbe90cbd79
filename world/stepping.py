"""The world's step loop: lockstep and real-time, agent tracking, fallbacks, record.

The loop talks to the network only through a *link* (``world.server.WorldLink``
or a test double) with ``publish_observation(i, bytes)``, ``publish_state``,
``publish_formation``, ``announce()`` and ``poll(timeout) -> (kind, key,
payload) | None`` (kinds "cmd", "join", "leave", "query").

Lockstep (default, reproducible): at step k publish every robot's Observation
of step k, then wait until every agent that is alive has answered step k, or
``world.command_timeout`` wall seconds have passed; then integrate with the
commands in robot-id order. Real-time: step on the wall clock every Δt with each
agent's newest command whose age is at most ``world.max_command_age``; an alive
agent whose newest command is not for the current step is a deadline miss;
a robot driven by a command older than the current step counts as a stale
command (metrics: stale_commands, command_age_steps_mean / _max).

**Fallback command** (a robot with no usable command: agent not alive, timed
out, observation dropped by a fault, command too old, or no measurement of the
robot): the plant's (``world.plant``): a simulated robot coasts (ω = 0, a = 0,
straight on at constant speed plus the world's noise), a ROS 2 robot stops. It is logged
as a ``fallback`` event with the reason and counted; an agent that (re)joins is
waited for again from the next step.

Rejected input (never fatal, one log line each, rate-limited after
``LOG_FIRST`` per reason; every one counted in metrics.rejected by reason):
the codec's reasons (oversized, malformed, schema, kind, field, non_finite)
and bad_key (not {ns}/agent/{i}/cmd), unknown_agent (id not in 0..R−1),
id_mismatch (payload agent_id ≠ key id), stale_step (lockstep: not the
current step; real-time: not newer than the one held), future_step,
duplicate (a second command for the same step).

The plant (``world.plant``: the simulated unicycles by default, or ROS 2 robots)
is measured after each actuation; a robot it reports ``unseen`` gets no
observation, is no one's neighbour, and is sent the plant's fallback (reason
"unseen"); events ``unseen`` / ``seen_again`` mark the changes.

Actuation limits (``Scenario.limits()``, docs/actuation.md): the plant applies every
command within them. A robot whose command the limits changed is counted per robot
(metrics ``clipped``), its received totals go into the record row (``received``) and
the first time for each robot an ``actuation_clipped`` event is written and logged;
likewise ``speed_limited`` (its speed held at a bound) with a ``speed_limited``
event. Neighbours an agent reported clamping into the envelope (its command's
``clamped_neighbors``) are counted per agent (``clamped_neighbors``) and recorded
(row ``clamped``).

Obstacles (``Scenario.obstacles``, static discs): every Observation carries the obstacles its
robot senses in the observed state (``world.sensing.sense_obstacles``: within
``sensing.obstacle_range`` of the disc's surface, the ``sensing.max_obstacles`` nearest, body
frame; noisy with ``faults.obs_noise_pos`` from a stream of their own); meta.json lists them
(``obstacles``); contacts are counted by the metrics (``obstacle_collisions``), not prevented:
a robot drives through an obstacle as through a neighbour.

Determinism: the noise streams draw fixed-size blocks every step whatever
arrives (``world.dynamics``), commands are applied by robot id, and the
formation/observations depend only on the state; so in lockstep, with every
agent answering, the trajectory is a function of scenario + seed only.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from protocol.codec import decode, encode
from protocol.keys import Keys
from protocol.messages import (MAX_MATRIX_ROBOTS, Command, Formation, ObservedNeighbor, ObservedObstacle, Observation,
                               ProtocolError, WorldState)
from protocol.scenario import FormationSpec, Scenario

from . import dynamics, formation as formation_mod, metrics as metrics_mod, sensing
from .plant import COAST, SimPlant
from .record import RunWriter

FALLBACK = COAST      # (ω, a) of a simulated robot without a usable command
LOG_FIRST = 20         # log lines per rejection reason before rate-limiting
EVENTS_FIRST = 200     # rejected events written per reason (all are counted)


def log(msg: str) -> None:
    print(f"world: {msg}", file=sys.stderr, flush=True)


@dataclass
class StepStats:
    rejected: dict[str, int] = field(default_factory=dict)
    fallbacks: int = 0
    stepping_wall_s: float | None = None
    missed_steps: int = 0
    timeouts: int = 0
    deadline_misses: int = 0
    overruns: int = 0
    stale_commands: int = 0  # realtime: robot-steps driven by a command older than the step
    command_ages: list[int] = field(default_factory=list)  # realtime: age in steps of each applied command
    clipped: list[int] = field(default_factory=list)        # per robot: steps its command was clipped
    speed_limited: list[int] = field(default_factory=list)  # per robot: steps its speed was held at a bound
    clamped_neighbors: list[int] = field(default_factory=list)  # per agent: neighbours it clamped, summed
    wall_per_step_ms: list[float] = field(default_factory=list)
    # Per step, ms: the observations out, the previous step's record written, the commands
    # awaited, the integration (the step's serial parts and its wait; docs/runtime.md).
    phase_ms: dict[str, list[float]] = field(
        default_factory=lambda: {name: [] for name in STEP_PHASES})


STEP_PHASES = ("observations", "record", "commands", "integration")


class Stepper:
    """One run of the world (construct, then ``run()``; ``stop()`` from a signal handler)."""

    def __init__(self, scenario: Scenario, link: Any, writer: RunWriter, *, wait_agents: float = 60.0,
                 clock: Callable[[], float] = time.monotonic, should_stop: Callable[[], bool] = lambda: False,
                 plant: Any = None, pace: float | None = None,
                 on_step: Callable[[int, float, np.ndarray, np.ndarray, np.ndarray], None] | None = None):
        self.sc = scenario
        # A study's per-step hook: on_step(k, t, states (R, 4) before the step, commanded (R, 2)
        # totals (ω, a), applied (R, 2) as the plant applied them); costs come from here or the record.
        self.on_step = on_step
        self.link = link
        self.writer = writer
        self.wait_agents = wait_agents
        self.clock = clock
        self._should_stop = should_stop   # polled: e.g. a StopSignal's is_set
        self.pace = pace  # lockstep: keep pace x real time (sleep after each step); None: flat out
        self.keys = Keys(scenario.network.namespace)
        self.n = scenario.robots.count
        self.dt = scenario.world.dt
        self.stats = StepStats(clipped=[0] * self.n, speed_limited=[0] * self.n, clamped_neighbors=[0] * self.n)
        self.alive: set[int] = set()
        self._stop_at: float | None = None
        self._step: int | None = None
        self._t: float | None = None
        self.faults = dynamics.fault_rng(scenario.seed)
        self.obstacles = sensing.obstacle_array(scenario.obstacles)   # (K, 3) [x, y, radius], world frame
        self._obstacle_faults = dynamics.obstacle_fault_rng(scenario.seed)
        writer.add_meta(obstacles=self.obstacles.tolist())
        self.plant = plant if plant is not None else SimPlant(scenario)
        self.states, self.unseen = self.plant.measure()
        self.formation: Formation | None = None
        self.deltas = np.zeros((self.n, self.n))
        self.step_metrics = metrics_mod.StepMetrics()
        self.time_to_formation: float | None = None
        # realtime: newest usable command per robot
        self._newest: dict[int, Command] = {}
        self._got: dict[int, Command] = {}
        self._pending: Callable[[], None] | None = None   # the last step's record line, not yet written

    # control -----------------------------------------------------------
    def stop(self) -> None:
        """Ask the loop to finish the step in flight and end (signal-safe)."""
        if self._stop_at is None:
            self._stop_at = self.clock()

    @property
    def stopping(self) -> bool:
        if self._stop_at is None and self._should_stop():
            self.stop()
        return self._stop_at is not None

    # events ------------------------------------------------------------
    def _event(self, kind: str, **data: Any) -> None:
        self.writer.event(kind, step=self._step, t=self._t, **data)

    def _reject(self, reason: str, key: str, detail: str) -> None:
        n = self.stats.rejected.get(reason, 0) + 1
        self.stats.rejected[reason] = n
        if n <= LOG_FIRST or n % 100 == 0:
            log(f"rejected ({reason}) on {key}: {detail}" + (f" [{n} so far]" if n > LOG_FIRST else ""))
        if n <= EVENTS_FIRST:
            self._event("rejected", reason=reason, key=key, detail=detail[:300])

    def _set_formation(self, spec: FormationSpec, version: int) -> None:
        target = formation_mod.formation_target(spec, self.states[:, :2])
        perm, d = target.perm, target.deltas
        self.deltas = d
        self.step_metrics.set_target(target)
        self.formation = formation_mod.formation_message(version, spec, target)
        self.link.publish_formation(encode(self.formation))
        shape = {"deltas": d.tolist()} if self.n <= MAX_MATRIX_ROBOTS else {}  # else read back from points
        if target.points is not None:
            shape.update(points=target.points.tolist(), pairs=target.pairs.tolist())
        self._event("formation", version=version, name=spec.shape, use_reference=spec.use_reference,
                    slots=spec.slots, assignment=perm.tolist(), **shape)
        log(f"formation v{version}: {spec.shape}, slots {spec.slots} -> vertices "
            f"{perm.tolist() if self.n <= 16 else '(' + str(self.n) + ' slots)'}")

    def _handle(self, ev: tuple[str, str, Any], step: int | None, realtime: bool = False) -> int | None:
        """Process one link event; returns the agent id whose command was accepted."""
        kind, key, payload = ev
        if kind in ("join", "leave"):
            i = self.keys.agent_of_token(key)
            if i is None or i >= self.n:
                if kind == "join":
                    log(f"ignoring liveliness token {key} (not an agent of this run)")
                    self._event("unknown_token", key=key)
                return None
            if kind == "join" and i not in self.alive:
                self.alive.add(i)
                self._event("join", agent=i)
                log(f"agent {i} joined")
            elif kind == "leave" and i in self.alive:
                self.alive.discard(i)
                self._event("leave", agent=i)
                log(f"agent {i} left")
            return None
        if kind != "cmd":
            return None
        i = self.keys.agent_of_cmd(key)
        if i is None:
            self._reject("bad_key", key, "not a {ns}/agent/{i}/cmd key")
            return None
        try:
            cmd = decode(payload, expect=Command)
        except ProtocolError as exc:
            self._reject(exc.reason, key, str(exc))
            return None
        if i >= self.n:
            self._reject("unknown_agent", key, f"agent id {i} is not in 0..{self.n - 1}")
            return None
        if cmd.agent_id != i:
            self._reject("id_mismatch", key, f"payload agent_id {cmd.agent_id} on the key of agent {i}")
            return None
        if step is None:
            self._reject("stale_step", key, f"command for step {cmd.step} before the run started")
            return None
        if cmd.step > step:
            self._reject("future_step", key, f"command for step {cmd.step}, current step is {step}")
            return None
        if realtime:
            held = self._newest.get(i)
            if held is not None and cmd.step <= held.step:
                reason = "duplicate" if cmd.step == held.step else "stale_step"
                self._reject(reason, key, f"command for step {cmd.step}, holding step {held.step}")
                return None
            self._newest[i] = cmd
            return i
        if cmd.step != step:
            self._reject("stale_step", key, f"command for step {cmd.step}, current step is {step}")
            return None
        if i in self._got:
            self._reject("duplicate", key, f"second command for step {step}")
            return None
        self._got[i] = cmd
        return i

    def _graph(self, states: np.ndarray) -> list[list[int]]:
        g = self.sc.sensing
        return sensing.neighbor_sets(states, g.graph, g.k, g.radius, g.max_neighbors)

    # phases ------------------------------------------------------------
    def wait_for_agents(self) -> None:
        """Bounded wait (``wait_agents`` s) until every robot's agent is alive."""
        deadline = self.clock() + self.wait_agents
        log(f"waiting up to {self.wait_agents:g} s for {self.n} agents")
        while len(self.alive) < self.n and not self.stopping:
            left = deadline - self.clock()
            if left <= 0:
                missing = sorted(set(range(self.n)) - self.alive)
                log(f"starting without agents {missing} (fallback command for them)")
                self._event("start_incomplete", missing=missing)
                return
            ev = self.link.poll(min(left, 0.2))
            if ev is not None:
                self._handle(ev, None)

    def _observations(self, k: int, t: float, history: deque, graph: list[list[int]]) -> list[int]:
        """Publish step k's observations; returns the robots whose observation was dropped.

        graph: the sensing graph of the current state (reused when observations are not delayed).
        """
        f = self.sc.faults
        seen = history[0]  # the state delay_steps ago (or the oldest available)
        noise = sensing.observation_noise(self.faults, self.n, f.obs_noise_pos, f.obs_noise_heading)
        drop = (self.faults.random(self.n) < f.drop_prob) if f.drop_prob > 0 else np.zeros(self.n, bool)
        if f.delay_steps > 0:
            graph = self._graph(seen)
        if self.unseen:
            graph = [[m for m in g if m not in self.unseen] for g in graph]
        version = self.formation.version
        sensed = self._sensed_obstacles(seen)
        dropped = []
        for i, (own, rows) in enumerate(sensing.observe_all(seen, graph, noise)):
            if drop[i] or i in self.unseen:
                dropped.append(i)
                continue
            obs = Observation(i, k, t, own, tuple(ObservedNeighbor(m, (x, y), h, v) for m, x, y, h, v in rows),
                              version, sensed[i])
            self.link.publish_observation(i, encode(obs))
        ws = WorldState(k, t, tuple(range(self.n)), tuple(tuple(float(x) for x in s) for s in self.states))
        self.link.publish_state(encode(ws))
        return dropped

    def _sensed_obstacles(self, seen: np.ndarray) -> list[tuple[ObservedObstacle, ...]]:
        """Every robot's sensed obstacles in the observed state ``seen`` (``world.sensing.sense_obstacles``),
        with this step's obstacle noise block; no draw and no work without obstacles."""
        if not len(self.obstacles):
            return [()] * self.n
        g = self.sc.sensing
        noise = sensing.obstacle_noise(self._obstacle_faults, self.n, len(self.obstacles), self.sc.faults.obs_noise_pos)
        return [tuple(ObservedObstacle((x, y), r) for x, y, r in rows)
                for rows in sensing.sense_obstacles(seen, self.obstacles, g.obstacle_range, g.max_obstacles, noise)]

    def _collect_lockstep(self, k: int, dropped: list[int]) -> dict[int, str]:
        """Wait for step k's commands; returns {robot: fallback reason} for the rest."""
        self._got = {}
        pending = self.alive - set(dropped)
        deadline = self.clock() + self.sc.world.command_timeout
        while pending:
            now = self.clock()
            if self.stopping:
                deadline = min(deadline, self._stop_at + 1.0)
            if now >= deadline:
                break
            ev = self.link.poll(deadline - now)
            if ev is None:
                continue
            accepted = self._handle(ev, k)
            if accepted is not None:
                pending.discard(accepted)
            elif ev[0] == "leave":
                pending &= self.alive
        reasons = {}
        for i in range(self.n):
            if i in self._got:
                continue
            if i in dropped:
                reasons[i] = "dropped"
            elif i not in self.alive:
                reasons[i] = "not_alive"
            else:
                reasons[i] = "timeout"
        timed_out = sorted(i for i, r in reasons.items() if r == "timeout")
        if timed_out:
            self.stats.timeouts += len(timed_out)
            self._event("timeout", agents=timed_out, after_s=self.sc.world.command_timeout)
            log(f"step {k}: no command from agents {timed_out} within {self.sc.world.command_timeout:g} s")
        return reasons

    def _collect_realtime(self, k: int, deadline: float, dropped: list[int]) -> dict[int, str]:
        """Gather commands until the wall deadline; newest usable command per robot."""
        while True:
            now = self.clock()
            if now >= deadline:
                break
            ev = self.link.poll(deadline - now)
            if ev is not None:
                i = self._handle(ev, k, realtime=True)
                if i is not None and self._newest[i].step == k and i not in self.unseen:
                    self.plant.ready(i, self._newest[i].omega, self._newest[i].accel)  # ROS 2: sent now
        max_age = int(math.floor(self.sc.world.max_command_age / self.dt + 1e-9))
        self._got, reasons, missed = {}, {}, []
        for i in range(self.n):
            cmd = self._newest.get(i)
            if i in self.alive and (cmd is None or cmd.step != k):
                missed.append(i)
            if cmd is not None and k - cmd.step <= max_age:
                self._got[i] = cmd
                self.stats.command_ages.append(k - cmd.step)
                self.stats.stale_commands += cmd.step != k
            else:
                reasons[i] = ("dropped" if i in dropped else "not_alive" if i not in self.alive
                              else "too_old" if cmd is not None else "no_command")
        if missed:
            self.stats.deadline_misses += len(missed)
            self._event("deadline_miss", agents=missed)
        return reasons

    # the run -----------------------------------------------------------
    def run(self) -> bool:
        """Run to the end (duration, formation, or stop()); returns completed."""
        sc = self.sc
        realtime = sc.stepping == "realtime"
        self._step, self._t = 0, 0.0
        self._event("start", robots=self.n, stepping=sc.stepping, controller=sc.controller,
                    seed=sc.seed, initial=self.states.tolist())
        self._set_formation(sc.formation, 0)
        self.link.announce()
        self._step = None
        self.wait_for_agents()
        self.states, self.unseen = self.plant.measure()  # a real plant has moved during the wait
        events = sorted(sc.events, key=lambda e: e.t)
        history: deque = deque(maxlen=sc.faults.delay_steps + 1)
        eps = sc.eps()
        steps = sc.steps
        k = 0
        reason = "duration"
        t0_wall = started = self.clock()
        while k < steps:
            if self.stopping:
                reason = "signal"
                break
            t = k * self.dt
            self._step, self._t = k, t
            if events and events[0].t <= t + 1e-9:
                self._flush()   # the last step's metrics row is of the formation it ran under
            while events and events[0].t <= t + 1e-9:
                ev = events.pop(0)
                self._set_formation(ev.formation, self.formation.version + 1)
            graph = self._graph(self.states)  # once per step: the F test and the observations
            if metrics_mod.team_in_formation(self.states, self.deltas, graph, eps):
                if self.time_to_formation is None:
                    self.time_to_formation = t
                    self._event("formed")
                    log(f"formation reached at t = {t:.2f} s")
                if sc.stop_when_formed:
                    reason = "formed"
                    break
            step_start = self.clock()
            history.append(self.states.copy())
            dropped = self._observations(k, t, history, graph)
            observed = self.clock()
            self._flush()
            flushed = self.clock()
            if realtime:
                deadline = t0_wall + (k + 1) * self.dt
                if step_start > deadline:
                    self.stats.overruns += 1
                    t0_wall = step_start - k * self.dt  # re-anchor instead of bursting
                    deadline = t0_wall + (k + 1) * self.dt
                reasons = self._collect_realtime(k, deadline, dropped)
            else:
                reasons = self._collect_lockstep(k, dropped)
            reasons.update({i: "unseen" for i in self.unseen})
            collected = self.clock()
            self._integrate(k, t, reasons)
            done = self.clock()
            self.stats.wall_per_step_ms.append((done - step_start) * 1e3)
            for name, a, b in zip(STEP_PHASES, (step_start, observed, flushed, collected),
                                  (observed, flushed, collected, done)):
                self.stats.phase_ms[name].append((b - a) * 1e3)
            if self.pace and not realtime:
                self._sleep_until(t0_wall + (k + 1) * self.dt / self.pace)
            k += 1
        self._flush()
        self._step, self._t = k, k * self.dt
        self.writer.final(k, k * self.dt, self.states, self.formation.version)
        self.stats.stepping_wall_s = self.clock() - started   # the steps alone: no wait for agents, no metrics
        completed = reason != "signal"
        self._event("stop", reason=reason, completed=completed)
        log(f"stopped at step {k} (t = {k * self.dt:.2f} s): {reason}")
        return completed

    def _flush(self) -> None:
        """Write the previous step's record line, if one is waiting."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending()

    def _sleep_until(self, wall: float) -> None:
        """--pace: sleep until ``wall`` (this clock), waking early on stop()."""
        while not self.stopping and (left := wall - self.clock()) > 0:
            time.sleep(min(left, 0.05))

    def _integrate(self, k: int, t: float, reasons: dict[int, str]) -> None:
        cmds = np.zeros((self.n, 4))
        total = np.zeros((self.n, 2))
        compute: list[float | None] = [None] * self.n
        solver: list[list | None] = [None] * self.n
        inside: list[bool | None] = [None] * self.n     # each agent's own view in F (63), as it reported
        clamped: list[list[int] | None] = [None] * self.n
        for i in range(self.n):  # robot-id order
            c = self._got.get(i) if i not in reasons else None
            if c is None:
                continue
            cmds[i] = (c.omega_ref, c.accel_ref, c.omega_corr, c.accel_corr)
            total[i] = (c.omega, c.accel)
            compute[i] = c.compute_ms
            inside[i] = c.in_formation
            if c.solver_status:
                solver[i] = [c.solver_status, c.solver_iters]
            if c.clamped_neighbors:
                clamped[i] = list(c.clamped_neighbors)
                self.stats.clamped_neighbors[i] += len(c.clamped_neighbors)
        fallback = sorted(reasons)
        if fallback:
            self.stats.fallbacks += len(fallback)
            self.stats.missed_steps += len(fallback)
            self._event("fallback", agents=fallback, reasons={str(i): reasons[i] for i in fallback},
                        command=self.plant.fallback)
        applied = self.plant.actuate(total[:, 0], total[:, 1], fallback)
        clipped = self._count_limits(total, applied, set(fallback))
        if self.on_step is not None:
            self.on_step(k, t, self.states, total, applied)
        # Written after the next step's observations are out (``_flush``): the record line, its
        # metrics row and its MCAP messages (≈ 2 ms of the step) then overlap the agents' compute.
        # The arrays are this step's own (the plant's measure returns new ones), so the line is
        # the same whenever it is written.
        states, version, solver_ = self.states, self.formation.version, solver if any(solver) else None
        received, clamped_ = (total if clipped else None), (clamped if any(clamped) else None)
        self._pending = lambda: self.writer.step(k, t, states, cmds, applied, compute, fallback, version,
                                                 metrics=self.step_metrics.row(states), solver=solver_,
                                                 in_formation=inside, received=received, clamped=clamped_)
        unseen = self.unseen
        self.states, self.unseen = self.plant.measure()
        for kind, ids in (("unseen", sorted(self.unseen - unseen)), ("seen_again", sorted(unseen - self.unseen))):
            if ids:
                self._event(kind, robots=ids)
                log(f"step {k}: robots {ids} " + ("have no fresh measurement" if kind == "unseen" else "measured again"))

    def _count_limits(self, total: np.ndarray, applied: np.ndarray, idle: set[int]) -> bool:
        """Count (and on each robot's first time, log) the plant's actuation limiting; True when
        some robot's command was clipped this step."""
        s, any_clipped = self.stats, False
        for name, kind, counts in (("clipped", "actuation_clipped", s.clipped),
                                   ("speed_limited", "speed_limited", s.speed_limited)):
            mask = getattr(self.plant, name, None)
            if mask is None:
                continue
            for i in np.flatnonzero(mask):
                i = int(i)
                if i in idle:
                    continue
                any_clipped |= name == "clipped"
                counts[i] += 1
                if counts[i] == 1:
                    lim = getattr(self.plant, "limits", None) or self.sc.limits()
                    detail = dict(received=total[i].tolist(), applied=applied[i].tolist()) if name == "clipped" \
                        else {}
                    self._event(kind, robot=i, limits={"max_speed": lim.max_speed, "max_omega": lim.max_omega,
                                                       "max_accel": lim.max_accel, "min_speed": lim.min_speed},
                                **detail)
                    log(f"step {self._step}: robot {i}: " + (
                        f"command (ω, a) = ({total[i, 0]:.4g}, {total[i, 1]:.4g}) clipped to "
                        f"({applied[i, 0]:.4g}, {applied[i, 1]:.4g})" if name == "clipped" else
                        f"speed held at the limit [{lim.min_speed:g}, {lim.max_speed:g}] m/s")
                        + " (first time; counted in metrics)")
        return any_clipped

    def metrics(self, completed: bool) -> dict[str, Any]:
        """metrics.json content, computed from the record as written."""
        rec = self.writer.record()
        s = self.stats
        wall = np.array(s.wall_per_step_ms) if s.wall_per_step_ms else np.zeros(0)
        extra = {
            "timeouts": s.timeouts, "deadline_misses": s.deadline_misses, "overruns": s.overruns,
            "stepping": self.sc.stepping, "controller": self.sc.controller, "seed": self.sc.seed,
            "wall_per_step_ms_median": float(np.median(wall)) if wall.size else None,
            "stepping_wall_s": s.stepping_wall_s,
            "wall_per_step_ms_p99": float(np.percentile(wall, 99)) if wall.size else None,
            "step_phases_ms_median": ({name: float(np.median(v)) for name, v in s.phase_ms.items()}
                                      if wall.size else None),
            "time_to_formation_live": self.time_to_formation,
            "stale_commands": s.stale_commands,
            "command_age_steps_mean": float(np.mean(s.command_ages)) if s.command_ages else None,
            "command_age_steps_max": int(max(s.command_ages)) if s.command_ages else None,
            "clipped": list(s.clipped), "clipped_total": int(sum(s.clipped)),
            "speed_limited": list(s.speed_limited), "speed_limited_total": int(sum(s.speed_limited)),
            "clamped_neighbors": list(s.clamped_neighbors),
            "clamped_neighbors_total": int(sum(s.clamped_neighbors)),
        }
        extra.update(self.plant.summary())
        return metrics_mod.run_metrics(rec, self.sc, completed=completed, rejected={**s.rejected, **self.plant.rejected},
                                       missed_steps=s.missed_steps if self.sc.stepping == "lockstep"
                                       else s.deadline_misses,
                                       fallbacks=s.fallbacks, extra=extra)
