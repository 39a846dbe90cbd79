"""``python -m world.ros2sim``: a simulated ROS 2 robot speaking rmw_zenoh's wire format.

    python -m world.ros2sim --router EP --namespace tb3_0 [--pose odom|pose] [--cmd twist|twist_stamped]
                            [--seed N] [--x X --y Y --theta TH] [--domain D] [--rate HZ]
                            [--sigma-theta S] [--sigma-v S] [--log FILE] [--attachment current|legacy]

The robot side of the ROS 2 backend, without ROS 2: one node ``ros2sim`` in
namespace ``<ns>`` (liveliness tokens for the node, its subscription and its
publisher), a client of the router at ``--router`` (``python -m launch router``
stands in for ``rmw_zenohd``). It subscribes to ``<ns>/cmd_vel`` (Twist or
TwistStamped), integrates a unicycle that tracks the commanded speed

    dx = v cos θ dt, dy = v sin θ dt, dθ = ω dt + σ_θ dW_θ, dv = (v_cmd − v)/τ dt + σ_v dW_v

(τ = ``SPEED_LAG`` s: a wheeled base reaches its command in a few tenths of a
second; the paper's (1)-(3) noise intensities), and publishes its pose at
``--rate`` Hz (30): ``<ns>/odom`` (nav_msgs/msg/Odometry in the robot's odom
frame, whose origin is where it started, as on a real robot: the scenario's
``backend.offsets`` are then the start poses) or ``<ns>/pose``
(geometry_msgs/msg/PoseStamped in the common frame, like motion capture).
Like a TurtleBot3 it holds the newest command until another arrives (no
watchdog), so a backend's final zero is what stops it.

Test hooks: SIGUSR1 stops publishing poses (the robot keeps moving and
listening), SIGUSR2 resumes. ``--log FILE``: one JSON line per received
command ``{"t": monotonic s, "v": …, "omega": …}`` and per pause/resume.
Bad commands are rejected, counted and logged (never fatal). SIGINT/SIGTERM
stop it; exit status 0, 1 when the router cannot be reached, 2 usage.

``--attachment legacy`` plays a robot on rmw_zenoh 0.2.0-0.2.3: its poses carry
the string-keyed attachment, and it parses commands as those versions do,
which throw, uncaught, on any other attachment: on the 33-byte one it exits
at once with status ``ABORTED`` (as the real node would abort), logging
``{"aborted": ...}``.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time

import numpy as np

SPEED_LAG = 0.1   # s, first-order lag of the speed towards its command
ABORTED = 134     # exit status of --attachment legacy on a 33-byte attachment (as SIGABRT would give)
SUBSTEP = 0.005   # s, integration step


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    from protocol.ros2 import CMD_TYPES, POSE_TYPES

    p = argparse.ArgumentParser(prog="python -m world.ros2sim", description=__doc__.split("\n\n")[2],
                                epilog="Exit status: 0 stopped by a signal, 1 cannot reach the router, 2 usage.")
    p.add_argument("--router", required=True, metavar="EP", help="the robots' router, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--namespace", required=True, metavar="NS", help="ROS namespace of the robot, e.g. tb3_0")
    p.add_argument("--pose", choices=sorted(POSE_TYPES), default="odom", help="what to publish (default odom)")
    p.add_argument("--cmd", choices=sorted(CMD_TYPES), default="twist", help="command type (default twist)")
    p.add_argument("--domain", type=int, default=0, help="ROS_DOMAIN_ID (default 0)")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--x", type=float, default=0.0, help="start x in the common frame, m")
    p.add_argument("--y", type=float, default=0.0, help="start y in the common frame, m")
    p.add_argument("--theta", type=float, default=0.0, help="start heading in the common frame, rad")
    p.add_argument("--rate", type=float, default=30.0, help="pose rate, Hz (default 30)")
    p.add_argument("--sigma-theta", type=float, default=0.1, help="heading noise, rad/√s (default 0.1)")
    p.add_argument("--sigma-v", type=float, default=0.1, help="speed noise, m/s/√s (default 0.1)")
    p.add_argument("--log", metavar="FILE", help="append received commands as JSON lines")
    p.add_argument("--attachment", choices=("current", "legacy"), default="current",
                   help="current: the 33-byte attachment of rmw_zenoh >= 0.2.4 (default); legacy: the "
                        "string-keyed one of 0.2.0-0.2.3, aborting on any other (an old robot)")
    args = p.parse_args(argv)
    from protocol.ros2 import check_namespace

    try:
        args.namespace = check_namespace("--namespace", args.namespace)
    except ValueError as exc:
        p.error(str(exc))
    if not 0 <= args.domain <= 232 or not 0 < args.rate <= 1000:
        p.error("--domain: 0..232; --rate: 0 < Hz <= 1000")
    return args


class Unicycle:
    """The robot's true state (common frame) and its newest command; thread-safe."""

    def __init__(self, x: float, y: float, theta: float, sigma_theta: float, sigma_v: float, seed: int):
        self.state = np.array([x, y, theta, 0.0])
        self.cmd = (0.0, 0.0)
        self._sig = (sigma_theta, sigma_v)
        self._rng = np.random.default_rng([seed, 3])
        self._lock = threading.Lock()

    def command(self, v: float, omega: float) -> None:
        with self._lock:
            self.cmd = (v, omega)

    def advance(self, dt: float) -> np.ndarray:
        """Integrate ``dt`` s (Euler–Maruyama sub-steps); returns [x, y, θ, v, ω]."""
        with self._lock:
            v_cmd, w = self.cmd
        n = max(1, int(round(dt / SUBSTEP)))
        h = dt / n
        x, y, th, v = self.state
        z = self._rng.standard_normal((n, 2)) * math.sqrt(h)
        for k in range(n):
            x, y = x + v * math.cos(th) * h, y + v * math.sin(th) * h
            th = th + w * h + self._sig[0] * z[k, 0]
            v = v + (v_cmd - v) / SPEED_LAG * h + self._sig[1] * z[k, 1]
        self.state = np.array([x, y, th, v])
        return np.array([x, y, th, v, w])


class CommandLog:
    """``--log FILE``: one JSON line per received command and per pause/resume (or nothing)."""

    def __init__(self, path: str | None) -> None:
        self._f = open(path, "a", encoding="utf-8") if path else None

    def __call__(self, **row) -> None:
        if self._f is not None:
            self._f.write(json.dumps(row) + "\n")
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()


class Aborted(Exception):
    """--attachment legacy got an attachment rmw_zenoh 0.2.0-0.2.3 cannot parse: the node would abort."""


class _Paused:
    """Whether SIGUSR1 (pause) or SIGUSR2 (resume) came last: a plain attribute, set in a
    signal handler with no lock taken (see ``protocol.node.StopSignal``)."""

    def __init__(self) -> None:
        self.on = False

    def put(self, on: bool) -> None:
        self.on = on

    def is_set(self) -> bool:
        return self.on


def run(args: argparse.Namespace, node, codec, robot: Unicycle, stop, paused: "_Paused",
        note: CommandLog, tag: str) -> dict[str, int]:
    """Take commands, integrate, publish the pose at ``args.rate`` until ``stop``; returns rejections."""
    from protocol import ros2

    pose_type, pose_topic = ros2.POSE_TYPES[args.pose]
    cmd_type, cmd_topic = ros2.CMD_TYPES[args.cmd]
    node.subscribe(codec.topic(args.namespace, cmd_topic, cmd_type), "cmd")
    pub = node.publisher(codec.topic(args.namespace, pose_topic, pose_type))
    print(f"{tag}: up as node /{args.namespace}/ros2sim (zid {node.zid}), {args.pose} at {args.rate:g} Hz, "
          f"{args.cmd} in; start ({args.x:g}, {args.y:g}, {args.theta:g})", file=sys.stderr, flush=True)
    rejected: dict[str, int] = {}
    period, origin = 1.0 / args.rate, (args.x, args.y, args.theta)
    next_t = last = time.monotonic()
    was_paused = False
    while not stop.is_set():
        for _, payload, attachment, arrival in node.drain():
            try:
                if args.attachment == "legacy":
                    if ros2.Attachment.decode_legacy(attachment or b"") is None:
                        note(t=arrival, aborted=f"{len(attachment or b'')}-byte attachment without string keys")
                        raise Aborted(f"a {len(attachment or b'')}-byte attachment without its string keys: "
                                      "rmw_zenoh 0.2.0-0.2.3 throws here, uncaught")
                else:
                    ros2.Attachment.decode(attachment)
                v, w = codec.decode_cmd(args.cmd, payload)
            except ros2.Ros2Error as exc:
                rejected[exc.reason] = rejected.get(exc.reason, 0) + 1
                print(f"{tag}: rejected ({exc.reason}): {exc}", file=sys.stderr, flush=True)
                continue
            robot.command(v, w)
            note(t=arrival, v=v, omega=w)
        now = time.monotonic()
        x, y, th, v, w = robot.advance(min(now - last, 0.2) if now > last else period)
        last = now
        if paused.is_set() != was_paused:
            was_paused = paused.is_set()
            note(t=time.monotonic(), paused=was_paused)
            print(f"{tag}: {'stopped' if was_paused else 'resumed'} publishing poses", file=sys.stderr, flush=True)
        if not was_paused:
            if args.pose == "odom":  # odom frame: origin at the start pose
                c, s = math.cos(origin[2]), math.sin(origin[2])
                dx, dy = x - origin[0], y - origin[1]
                px, py, yaw, frame = c * dx + s * dy, -s * dx + c * dy, th - origin[2], "odom"
            else:
                px, py, yaw, frame = x, y, th, "map"
            pub.put(codec.encode_pose(args.pose, px, py, yaw, v, w, time.time_ns(), frame),
                    legacy=args.attachment == "legacy")
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))
        if time.monotonic() - next_t > 1.0:
            next_t = time.monotonic()  # fell behind (machine load): do not burst
    return rejected


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from protocol import ros2
    from protocol.node import NodeError, StopSignal, exit_process

    from .ros2link import RosNode

    stop, paused = StopSignal(), _Paused()
    signal.signal(signal.SIGUSR1, lambda *_: paused.put(True))
    signal.signal(signal.SIGUSR2, lambda *_: paused.put(False))
    tag = f"ros2sim {args.namespace}"
    codec = ros2.Codec()
    robot = Unicycle(args.x, args.y, args.theta, args.sigma_theta, args.sigma_v, args.seed)
    try:
        node = RosNode(args.router, args.domain, args.namespace, "ros2sim").open()
    except NodeError as exc:
        print(f"{tag}: error: cannot reach the router at {args.router}: {exc}", file=sys.stderr)
        return 1
    note = CommandLog(args.log)
    try:
        with node:
            rejected = run(args, node, codec, robot, stop, paused, note, tag)
    except Aborted as exc:
        print(f"{tag}: aborted: {exc}", file=sys.stderr, flush=True)
        return exit_process(ABORTED, [node])
    finally:
        note.close()
    print(f"{tag}: stopped; last command v = {robot.cmd[0]:g}, ω = {robot.cmd[1]:g}; rejected {rejected or 0}",
          file=sys.stderr, flush=True)
    return exit_process(0, [node])


if __name__ == "__main__":
    sys.exit(main())
