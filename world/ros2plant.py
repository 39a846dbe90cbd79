"""The ROS 2 plant: real (or simulated) robots over rmw_zenoh instead of the integrator.

Per robot i with namespace ``ns`` (``[backend]`` of the scenario):
    subscribes  ``<ns>/odom`` (nav_msgs/msg/Odometry) or ``<ns>/pose`` (geometry_msgs/msg/PoseStamped)
    publishes   ``<ns>/cmd_vel`` (geometry_msgs/msg/Twist or TwistStamped)
through its own Zenoh client session of the robots' router (``world.ros2link``),
apart from the project's session, with the liveliness tokens of one ROS node
(``formation_world``) and its endpoints, so ``ros2 node list`` shows it.

measure(): every sample that arrived is checked (attachment, sequence number
per publisher GID, CDR, finiteness; a bad one is rejected, counted by reason
and logged, never fatal) and the newest pose of each robot kept, in the common
frame: odom poses are moved by the robot's measured odom origin
``offsets[i] = (x0, y0, θ0)``: p = Rot(θ0) p_odom + (x0, y0), θ = θ_odom + θ0.
The heading is unwrapped (continuous, as in the simulator).
A robot whose poses carry the string-keyed attachment of rmw_zenoh 0.2.0-0.2.3
is *refused* (logged once, naming the robot and why): those versions throw,
uncaught, on the 33-byte attachment, so a command in it could abort the robot's
node. Its poses still count (it is there, and stopped), but it is driven no
more: only zeros, each with the attachment in its own old format. Speed: Odometry's
twist.linear.x, or for PoseStamped the finite difference of positions over at
least ``SPEED_WINDOW`` s, projected on the heading. A robot whose newest pose
arrived more than ``pose_timeout`` s ago (backend clock) is *unseen*.

ready(i, ω, a): robot i's command for the current step has arrived: its
velocity command is sent at once (the model's zero-order hold starts at t_k,
so the earlier the closer; the simulator applies it at the step's end).
actuate() at the step's end sends the rest: idle robots' zeros, and the
commands that were not sent early. A unicycle command (ω, a) becomes
    v = clip(v_measured + a Δt, 0, max_speed),   ω = clip(ω, −max_omega, max_omega)
with the run's actuation limits (``Scenario.limits()``: ``backend.max_speed`` /
``max_omega``, bounded by the world's, and a clipped first to ``max_accel``);
``clipped`` / ``speed_limited`` say where they acted (as ``world.plant`` documents)
(the paper's model (1)-(3) integrates a over Δt; the robots take velocities).
Idle robots (no usable command, agent gone or late, or unseen) get v = 0,
ω = 0: they stop (the simulator's fallback, coasting, would be unsafe here).
The record's ``applied`` holds (ω sent, (v sent − v measured)/Δt).

halt(): zero to every robot, ``HALT_REPEATS`` times, and nothing after it; the
world calls it on every way out (end of run, SIGINT/SIGTERM, a crash of the
loop: it is the context manager's exit). A SIGKILLed world can send nothing:
real robots need their own command watchdog (docs/ros2.md, Stopping).
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from protocol import ros2
from protocol.scenario import Limits, Scenario

from .dynamics import clip_commands

NODE_NAME = "formation_world"
SPEED_WINDOW = 0.1   # s of poses a PoseStamped speed is differenced over
KEEP_NEWEST = 8      # samples per robot parsed at each measure (older ones are superseded)
HALT_REPEATS = 3
LOG_FIRST = 20


def log(msg: str) -> None:
    print(f"world: ros2: {msg}", file=sys.stderr, flush=True)


class PlantError(RuntimeError):
    """The robots cannot be driven (e.g. no pose from some of them); the message says what to check."""


@dataclass
class _Track:
    """What is known of one robot."""

    arrival: float | None = None               # backend clock of the newest pose
    state: np.ndarray = field(default_factory=lambda: np.zeros(4))
    window: deque = field(default_factory=lambda: deque(maxlen=64))  # (t, x, y) for PoseStamped speed
    sequences: dict = field(default_factory=dict)                    # GID -> newest sequence number


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class Ros2Plant:
    """See the module docstring. ``node``: a ``world.ros2link.RosNode`` (or a test double)."""

    fallback = "stop (v = 0, ω = 0)"

    def __init__(self, backend, dt: float, node: Any, codec: ros2.Codec,
                 clock: Callable[[], float] = time.monotonic, limits: Limits | None = None) -> None:
        self.spec, self.dt, self.codec, self.clock = backend, dt, codec, clock
        self.n = len(backend.namespaces)
        # the run's envelope (the one owner); without a scenario, the backend's under default world limits
        self.limits = limits or Scenario(backend=backend).limits()
        self.clipped, self.speed_limited = np.zeros(self.n, bool), np.zeros(self.n, bool)
        pose_type, pose_topic = ros2.POSE_TYPES[backend.pose]
        cmd_type, cmd_topic = ros2.CMD_TYPES[backend.cmd]
        self.pose_topics = [codec.topic(ns, pose_topic, pose_type) for ns in backend.namespaces]
        self.cmd_topics = [codec.topic(ns, cmd_topic, cmd_type) for ns in backend.namespaces]
        self._pubs = [node.publisher(t) for t in self.cmd_topics]
        for i, t in enumerate(self.pose_topics):
            node.subscribe(t, i, ros2.qos_string(depth=5))
        self._node = node
        self._offsets = np.array(backend.offsets if backend.offsets else np.zeros((self.n, 3)), dtype=float)
        self._tracks = [_Track() for _ in range(self.n)]
        self._used_arrival: list[float | None] = [None] * self.n
        self._early: dict[int, tuple[float, float, float]] = {}   # robot -> (v, ω, v measured) sent this step
        self._unseen: frozenset[int] = frozenset(range(self.n))
        self.rejected: dict[str, int] = {}
        self.refused: set[int] = set()         # robots on rmw_zenoh 0.2.0-0.2.3: zeros only, old attachment
        self.superseded = 0
        self.halted = False
        self.latency_ms: list[float] = []      # pose arrival -> velocity command out, per robot-step
        self.age_ms: list[float] = []          # pose arrival -> the measure that used it, per robot-step
        self.measure_ms: list[float] = []      # drain + parse + state, per step
        self.send_ms: list[float] = []         # clip + encode + put of one robot's command
        self.step_ms: list[float] = []         # the step's measure -> velocity command out, per robot-step
        self._measured_at = 0.0
        self.sent = 0

    # input -------------------------------------------------------------------
    def _reject(self, reason: str, i: int, detail: str) -> None:
        key = f"ros2_{reason}"
        n = self.rejected.get(key, 0) + 1
        self.rejected[key] = n
        if n <= LOG_FIRST or n % 100 == 0:
            log(f"rejected ({reason}) on {self.pose_topics[i].key(self.spec.domain)}: {detail}"
                + (f" [{n} so far]" if n > LOG_FIRST else ""))

    def _refuse(self, i: int, exc: ros2.LegacyAttachment) -> ros2.Attachment:
        """Robot i speaks rmw_zenoh 0.2.0-0.2.3: from now on zeros only, in its attachment format."""
        if i not in self.refused:
            self.refused.add(i)
            log(f"robot {i} ({self.spec.namespaces[i]}) refused: the poses on {self.pose_topics[i].key(self.spec.domain)} "
                "carry the string-keyed attachment of rmw_zenoh 0.2.0-0.2.3, whose parser throws, uncaught, on "
                "the 33-byte attachment this backend writes (it would abort the robot's node); it gets zero "
                "velocity, in its own attachment format, until it runs rmw_zenoh >= 0.2.4")
        return exc.legacy

    def _take(self, i: int, payload: bytes, attachment: bytes | None, arrival: float) -> None:
        try:
            try:
                att = ros2.Attachment.decode(attachment)
            except ros2.LegacyAttachment as exc:
                att = self._refuse(i, exc)
            last = self._tracks[i].sequences.get(att.gid)
            if last is not None and att.sequence <= last:
                raise ros2.Ros2Error(f"sequence number {att.sequence} after {last}", "out_of_order")
            pose = self.codec.decode_pose(self.spec.pose, payload)
        except ros2.Ros2Error as exc:
            self._reject(exc.reason, i, str(exc))
            return
        tr = self._tracks[i]
        tr.sequences[att.gid] = att.sequence
        x0, y0, th0 = self._offsets[i]
        c, s = math.cos(th0), math.sin(th0)
        x, y = x0 + c * pose.x - s * pose.y, y0 + s * pose.x + c * pose.y
        yaw = pose.yaw + th0
        theta = yaw if tr.arrival is None else tr.state[2] + _wrap(yaw - tr.state[2])
        if pose.speed is not None:
            v = pose.speed
        else:
            t = pose.stamp_ns * 1e-9 if pose.stamp_ns > 0 else arrival
            if tr.window and t <= tr.window[-1][0]:
                tr.window.clear()  # a clock that went back: start the difference again
            tr.window.append((t, x, y))
            v = tr.state[3] if tr.arrival is not None else 0.0
            old = [w for w in tr.window if t - w[0] >= SPEED_WINDOW]
            if old:
                t1, x1, y1 = old[-1]
                v = ((x - x1) * math.cos(theta) + (y - y1) * math.sin(theta)) / (t - t1)
                while tr.window and t - tr.window[0][0] > 4 * SPEED_WINDOW:
                    tr.window.popleft()
        tr.state = np.array([x, y, theta, v])
        tr.arrival = arrival

    def measure(self) -> tuple[np.ndarray, frozenset[int]]:
        """The newest state of every robot (held when stale) and who is unseen."""
        start = self.clock()
        by_robot: dict[int, list] = {}
        for tag, payload, attachment, arrival in self._node.drain():
            by_robot.setdefault(tag, []).append((payload, attachment, arrival))
        for i, samples in by_robot.items():
            self.superseded += max(0, len(samples) - KEEP_NEWEST)
            for payload, attachment, arrival in samples[-KEEP_NEWEST:]:
                self._take(i, payload, attachment, arrival)
        now = self.clock()
        unseen = frozenset(i for i, tr in enumerate(self._tracks)
                           if tr.arrival is None or now - tr.arrival > self.spec.pose_timeout)
        self._unseen = unseen
        self._used_arrival = [tr.arrival for tr in self._tracks]
        self._early = {}
        self._measured_at = now
        self.age_ms += [(now - tr.arrival) * 1e3 for i, tr in enumerate(self._tracks) if i not in unseen]
        self.measure_ms.append((self.clock() - start) * 1e3)
        return np.array([tr.state for tr in self._tracks]), unseen

    def wait_for_poses(self, timeout: float, should_stop: Callable[[], bool] = lambda: False) -> list[int]:
        """Wait up to ``timeout`` s for a pose of every robot; returns the robots still without one."""
        deadline = self.clock() + timeout
        while True:
            _, unseen = self.measure()
            if not unseen or should_stop() or self.clock() >= deadline:
                return sorted(unseen)
            self._node.wait(0.05)

    # output ------------------------------------------------------------------
    def _send(self, i: int, v: float, omega: float) -> None:
        if i in self.refused:
            v, omega = 0.0, 0.0   # never driven; the old format is the only one it parses
        payload = self.codec.encode_cmd(self.spec.cmd, v, omega, time.time_ns(), "base_link")
        if i in self.refused:
            self._pubs[i].put(payload, legacy=True)
        else:
            self._pubs[i].put(payload)
        self.sent += 1

    def _drive(self, i: int, omega: float, accel: float) -> tuple[float, float, float]:
        """Send robot i its clipped velocity command; returns (v, ω, v measured)."""
        start = self.clock()
        v_meas, lim = float(self._tracks[i].state[3]), self.limits
        w, a = (float(x[0]) for x in clip_commands(np.array([omega], float), np.array([accel], float),
                                                    lim.max_omega, lim.max_accel))
        want = v_meas + a * self.dt
        v = min(max(want, lim.min_speed), lim.max_speed)
        self.clipped[i] = w != omega or a != accel
        self.speed_limited[i] = v != want
        self._send(i, v, w)
        end = self.clock()
        self.send_ms.append((end - start) * 1e3)
        if self._used_arrival[i] is not None:
            self.latency_ms.append((end - self._used_arrival[i]) * 1e3)
            self.step_ms.append((end - self._measured_at) * 1e3)
        return v, w, v_meas

    def ready(self, i: int, omega: float, accel: float) -> None:
        """Robot i's command for this step arrived: send it now (once per step)."""
        if not self.halted and i not in self._early and i not in self._unseen and i not in self.refused:
            self._early[i] = self._drive(i, omega, accel)

    def actuate(self, omega: np.ndarray, accel: np.ndarray, idle: list[int]) -> np.ndarray:
        """Velocity commands from the agents' (ω, a); idle and unseen robots stop. Returns (R, 2) applied."""
        applied = np.zeros((self.n, 2))
        if self.halted:
            return applied
        stop = set(idle) | self._unseen | self.refused
        early = set(self._early)
        self.clipped[[i for i in range(self.n) if i not in early]] = False
        self.speed_limited[[i for i in range(self.n) if i not in early]] = False
        for i in range(self.n):
            if i in stop:
                v_meas = float(self._tracks[i].state[3])
                self._send(i, 0.0, 0.0)
                v, w = 0.0, 0.0
            else:
                v, w, v_meas = self._early.get(i) or self._drive(i, omega[i], accel[i])
            applied[i] = (w, (v - v_meas) / self.dt)
        return applied

    def halt(self) -> None:
        """Zero to every robot, the last command each receives from this plant."""
        for _ in range(HALT_REPEATS):
            for i in range(self.n):
                try:
                    self._send(i, 0.0, 0.0)
                except Exception as exc:  # a closing session must not hide the others' zeros
                    log(f"zero command to robot {i} not sent: {exc}")
        self.halted = True
        log(f"zero velocity sent to every robot ({', '.join(self.spec.namespaces)})")

    def summary(self) -> dict[str, Any]:
        def med(xs: list[float]) -> float | None:
            return float(np.median(xs)) if xs else None

        def p99(xs: list[float]) -> float | None:
            return float(np.percentile(xs, 99)) if xs else None

        return {"backend": "ros2", "ros2_refused": [self.spec.namespaces[i] for i in sorted(self.refused)],
                "ros2_commands_sent": self.sent, "ros2_superseded": self.superseded,
                "ros2_pose_to_cmd_ms_median": med(self.latency_ms), "ros2_pose_to_cmd_ms_p99": p99(self.latency_ms),
                "ros2_pose_age_ms_median": med(self.age_ms), "ros2_step_to_cmd_ms_median": med(self.step_ms),
                "ros2_step_to_cmd_ms_p99": p99(self.step_ms), "ros2_measure_ms_median": med(self.measure_ms),
                "ros2_send_ms_median": med(self.send_ms)}


@contextlib.contextmanager
def ros2_plant(scenario, wait: float, should_stop: Callable[[], bool]) -> Iterator[Ros2Plant]:
    """Open the robots' session, wait for every pose, yield the plant; zero to every robot on the way out."""
    from .ros2link import RosNode

    from protocol.node import NodeError

    spec = scenario.backend
    codec = ros2.Codec()
    try:
        node = RosNode(spec.router, spec.domain, "", NODE_NAME, lease_ms=scenario.network.lease_ms).open()
    except NodeError as exc:
        raise PlantError(f"cannot reach the robots' router at {spec.router} (backend.router): {exc}; start "
                         "rmw_zenohd there (ros2 run rmw_zenoh_cpp rmw_zenohd), or simulate the robots with "
                         "python -m launch SCENARIO --ros2-sim") from None
    with node:
        plant = Ros2Plant(spec, scenario.world.dt, node, codec, limits=scenario.limits())
        try:
            log(f"client of {spec.router}, domain {spec.domain}, {len(spec.namespaces)} robots "
                f"({spec.pose} in, {spec.cmd} out); waiting up to {wait:g} s for their poses")
            missing = plant.wait_for_poses(wait, should_stop)
            if missing and not should_stop():
                raise PlantError("no pose within {:g} s from robots {} on {}: check that they run, that the "
                                 "router is {} and the domain {}, and backend.pose = {!r}".format(
                                     wait, missing, ", ".join(plant.pose_topics[i].key(spec.domain) for i in missing),
                                     spec.router, spec.domain, spec.pose))
            yield plant
        finally:
            plant.halt()
            time.sleep(0.05)  # let the zeros leave before the session closes
