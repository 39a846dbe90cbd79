"""``python -m experiments.bench.ros2_delay``: the ROS 2 backend's delay from a pose arriving to the velocity
command leaving, measured in one run.

1. **The backend in the loop**: ``python -m launch pentagon-ros2 --ros2-sim`` (a router,
   five simulated robots publishing PoseStamped at 30 Hz, the world, five agents with the
   cheap ``reference`` controller so that their compute is small and is subtracted),
   real time at Δt = 0.1 s, ``--duration`` s without stopping at the formation. From the
   world's metrics (``world.ros2plant``), per robot-step, medians:
     pose age         the pose's arrival -> the step's measure (the step clock samples the
                      30 Hz poses: between 0 and one pose period, plus the queueing)
     step -> cmd      the measure -> the Twist put: parse, observations out, the agent's
                      round trip (transport both ways + its compute), clip, CDR, put
     agent compute    the agents' own compute (``compute_ms`` of the record)
     backend added    step -> cmd minus agent compute: what the backend and the two Zenoh
                      hops to the agent add (the figure docs/benchmarks.md §6 quotes)
     pose -> cmd      pose age + step -> cmd, end to end
2. **Baseline in the same run**: the floor of "a pose arrives, a Twist leaves" on this
   machine with the same stack: one process, two ROS nodes through a router child, one
   publishing PoseStamped at 30 Hz, the other parsing each and putting a Twist at once.

Prints medians and the ratio of the backend's added delay to the baseline; ``--json``
prints the figures as one JSON object instead.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from launch import processes
from protocol.scenario import dump_scenario
from protocol.zconfig import free_port


def in_loop(duration: float, out: Path) -> dict:
    """Run the backend with simulated robots and reference agents; the world's metrics."""
    from launch.catalog import plan

    sc = plan("pentagon-ros2").scenario.with_overrides(stop_when_formed=False, controller="reference",
                                                       duration=duration)
    scenario = out / "bench-ros2.toml"
    scenario.write_text(dump_scenario(sc), encoding="utf-8")
    run = out / "run"
    code = subprocess.call(processes.python_module("launch", str(scenario), "--ros2-sim", "--out", str(run),
                                                   "--quiet", "--no-warmup"),
                           stdout=subprocess.DEVNULL, stderr=open(out / "launch.log", "w"))
    if code != 0:
        raise SystemExit(f"ros2_delay: the run failed (exit {code}); see {out / 'launch.log'}")
    return json.loads((run / "metrics.json").read_text())


def echo_baseline(seconds: float = 5.0) -> np.ndarray:
    """(N,) ms from a pose's arrival to the Twist put, parsing each pose, no step clock."""
    from protocol import ros2
    from world.ros2link import RosNode

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = processes.spawn("router", processes.python_module("launch", "router", "--listen", ep), echo=False,
                             keep_all=True)
    try:
        deadline = time.monotonic() + 15
        while not any("listening" in line for line in router.lines) and time.monotonic() < deadline:
            time.sleep(0.05)
        codec = ros2.Codec()
        pose_t = codec.topic("bench", "pose", ros2.POSE_STAMPED)
        cmd_t = codec.topic("bench", "cmd_vel", ros2.TWIST)
        out: list[float] = []
        with RosNode(ep, 0, "bench", "robot") as robot, RosNode(ep, 0, "", "echo") as echo:
            echo.subscribe(pose_t, 0)
            twist = echo.publisher(cmd_t)
            pose = robot.publisher(pose_t)
            time.sleep(0.5)  # declarations reach the router
            next_t, end = time.monotonic(), time.monotonic() + seconds
            while time.monotonic() < end:
                pose.put(codec.encode_pose("pose", 1.0, 2.0, 0.3, 0.0, 0.0, time.time_ns(), "map"))
                next_t += 1 / 30
                while time.monotonic() < next_t:
                    for _, payload, attachment, arrival in echo.drain():
                        ros2.Attachment.decode(attachment)
                        codec.decode_pose("pose", payload)
                        twist.put(codec.encode_cmd("twist", 0.1, 0.2))
                        out.append((time.monotonic() - arrival) * 1e3)
                    time.sleep(0.0005)
        return np.array(out)
    finally:
        processes.stop([router], grace=5)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench.ros2_delay", description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=20.0, help="seconds of the run in the loop (default 20)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-ros2-") as tmp:
        print("ros2_delay: running pentagon-ros2 with simulated robots ...", file=sys.stderr, flush=True)
        m = in_loop(args.duration, Path(tmp))
    print("ros2_delay: baseline (parse a pose, put a Twist at once) ...", file=sys.stderr, flush=True)
    base = echo_baseline()
    compute = m.get("compute_ms_median") or 0.0
    fig = {
        "pose_age_ms": m["ros2_pose_age_ms_median"],
        "step_to_cmd_ms": m["ros2_step_to_cmd_ms_median"], "step_to_cmd_ms_p99": m["ros2_step_to_cmd_ms_p99"],
        "agent_compute_ms": compute,
        "backend_added_ms": m["ros2_step_to_cmd_ms_median"] - compute,
        "pose_to_cmd_ms": m["ros2_pose_to_cmd_ms_median"], "pose_to_cmd_ms_p99": m["ros2_pose_to_cmd_ms_p99"],
        "measure_ms": m["ros2_measure_ms_median"], "send_ms": m["ros2_send_ms_median"],
        "baseline_ms": float(np.median(base)), "baseline_samples": int(base.size),
        "robot_steps": len(m.get("formation_error", [])) * 5, "deadline_misses": m.get("deadline_misses"),
    }
    fig["ratio"] = fig["backend_added_ms"] / fig["baseline_ms"] if fig["baseline_ms"] > 0 else None
    if args.json:
        print(json.dumps(fig))
        return 0
    rows = [("pose age at the step's measure", fig["pose_age_ms"]),
            ("step's measure -> Twist out", fig["step_to_cmd_ms"]),
            ("  of which agent compute", fig["agent_compute_ms"]),
            ("backend added (excluding agent compute)", fig["backend_added_ms"]),
            ("pose arrival -> Twist out, end to end", fig["pose_to_cmd_ms"]),
            ("  measure (parse every pose)", fig["measure_ms"]), ("  one command (clip, CDR, put)", fig["send_ms"]),
            ("baseline: parse a pose, put a Twist", fig["baseline_ms"])]
    for name, value in rows:
        print(f"  {name:<42} {value:8.2f} ms (median)")
    print(f"  p99: step -> Twist {fig['step_to_cmd_ms_p99']:.2f} ms, pose -> Twist {fig['pose_to_cmd_ms_p99']:.2f} ms")
    print(f"  backend added / baseline: {fig['ratio']:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
