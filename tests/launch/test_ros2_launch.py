"""The ROS 2 backend with real processes on loopback: a router standing in for rmw_zenohd,
simulated ROS 2 robots (world.ros2sim), the world and the agents (python -m launch --ros2-sim).

Two runs, each shared by the tests that read it:
- the shipped pentagon-ros2 (PoseStamped in, Twist out, CUF): reaches the formation;
- three robots with Odometry in and TwistStamped out (the other variants, reference
  law), driven through a timeline of faults, each step waiting on an event of the
  record or of a robot's command log: robot 1 stops publishing its pose, then resumes;
  agent 2 is SIGKILLed; then the launch gets SIGINT.
Each robot logs every command it receives (RUN_DIR/robots/<ns>.jsonl).
"""

from __future__ import annotations

import json
import os
import signal
import time

import pytest

from protocol.scenario import load_scenario
from tests.support import kill_group, launch_argv, pids_with, start, wait_for

FAULTS = """name = "ros2-faults"
seed = 3
duration = 120.0
stepping = "realtime"
[robots]
count = 3
initial = [[0.0, 0.0, 0.0, 0.0], [1.5, 0.0, 1.0, 0.0], [0.0, 1.5, -1.0, 0.0]]
[formation]
side = 2.0
[world]
max_command_age = 0.3
sigma_theta = 0.05
sigma_v = 0.05
[backend]
kind = "ros2"
namespaces = ["r0", "r1", "r2"]
pose = "odom"
offsets = [[0.0, 0.0, 0.0], [1.5, 0.0, 1.0], [0.0, 1.5, -1.0]]
cmd = "twist_stamped"
max_speed = 0.3
max_omega = 1.0
[controller]
mode = "reference"
"""


def _lines(path):
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            break  # a line being written
    return out


def commands(run_dir, ns):
    return [r for r in _lines(run_dir / "robots" / f"{ns}.jsonl") if "v" in r]


def events(run_dir, kind=None):
    return [e for e in _lines(run_dir / "events.jsonl") if kind is None or e["kind"] == kind]


@pytest.fixture(scope="module")
def pentagon(tmp_path_factory):
    d = tmp_path_factory.mktemp("pentagon")
    p = start(launch_argv("pentagon-ros2", "--ros2-sim", "--out", str(d / "run"), "--quiet"), d / "launch.log")
    try:
        code = p.wait(240)
    finally:
        kill_group(p)
    return code, d / "run", (d / "launch.log").read_text()


def test_five_simulated_robots_reach_the_pentagon_and_the_run_is_recorded(pentagon):
    code, run, log = pentagon
    assert code == 0, log
    m = json.loads((run / "metrics.json").read_text())
    assert m["completed"] and m["time_to_formation"] is not None and m["backend"] == "ros2"
    assert m["collisions"] == 0 and m["rejected_total"] == 0
    assert (run / "trajectory.jsonl").exists() and events(run, "formed")


def test_every_robot_gets_a_zero_command_last_at_the_end_of_the_run(pentagon):
    _, run, log = pentagon
    for ns in load_scenario(run / "scenario.toml").backend.namespaces:
        cmds = commands(run, ns)
        assert len(cmds) > 10, (ns, log)
        assert (cmds[-1]["v"], cmds[-1]["omega"]) == (0.0, 0.0), ns


def test_pentagon_commands_never_exceed_the_limits(pentagon):
    _, run, _ = pentagon
    b = load_scenario(run / "scenario.toml").backend
    cmds = [c for ns in b.namespaces for c in commands(run, ns)]
    assert cmds and all(0.0 <= c["v"] <= b.max_speed and abs(c["omega"]) <= b.max_omega for c in cmds)
    assert max(c["v"] for c in cmds) > 0.05  # they were driven


def graph(launch_log) -> list[str]:
    """The ROS 2 graph's liveliness tokens on the robots' router (what ``ros2 node list`` reads)."""
    import re

    from protocol.node import Node, Transport, key

    router = re.search(r"ros2 sim: router on (\S+),", launch_log.read_text()).group(1)
    keys = []
    with Node(Transport(mode="client", connect=(router,)), "graph") as node:
        node.watch_liveliness("lv", "@ros2_lv/**", history=True)
        while (event := node.next(1.0)) is not None:
            keys.append(key(event[1]))
    return keys


def garbage(launch_log, count: int = 10) -> None:
    """Put malformed Odometry on robot r0's pose key through the robots' router: bad CDR with
    a good attachment, and good CDR without one (a session of this test process, closed here)."""
    import re

    from protocol import ros2
    from world.ros2link import RosNode

    router = re.search(r"ros2 sim: router on (\S+),", launch_log.read_text()).group(1)
    codec = ros2.Codec()
    topic = codec.topic("r0", "odom", ros2.ODOMETRY)
    good = codec.encode_pose("odom", 0.0, 0.0, 0.0, 0.0, 0.0, 1)
    with RosNode(router, 0, "", "intruder") as node:
        pub = node.publisher(topic)
        raw = node._node.publisher(topic.key(0))  # no attachment
        for k in range(count):
            pub.put(b"\x00\x01\x00\x00" + bytes(k % 7))
            raw.put(good)
            time.sleep(0.05)


@pytest.fixture(scope="module")
def faults(tmp_path_factory):
    """Run the timeline; returns (exit code, run dir, {moment: monotonic time, "graph": tokens}, launch log)."""
    d = tmp_path_factory.mktemp("faults")
    scenario = d / "faults.toml"
    scenario.write_text(FAULTS)
    run = d / "run"
    p = start(launch_argv(str(scenario), "--ros2-sim", "--out", str(run), "--quiet"), d / "launch.log")
    at: dict = {}  # moment -> monotonic time; "graph" -> the tokens seen
    code = None
    try:
        def driven(ns, after=0.0):
            return any(c["t"] > after and (c["v"] != 0 or c["omega"] != 0) for c in commands(run, ns))
        assert wait_for(lambda: all(driven(ns) for ns in ("r0", "r1", "r2")), 120), (d / "launch.log").read_text()
        robot1 = [pid for pid in pids_with("world.ros2sim") if "r1.jsonl" in open(f"/proc/{pid}/cmdline").read()]
        assert len(robot1) == 1
        at["pause"] = time.monotonic()
        os.kill(robot1[0], signal.SIGUSR1)
        assert wait_for(lambda: any(1 in e["robots"] for e in events(run, "unseen")), 10)
        # held until the backend has sent it a run of zeros
        assert wait_for(lambda: sum(c["t"] > at["pause"] + 0.7 for c in commands(run, "r1")) >= 5, 10)
        at["resume"] = time.monotonic()
        os.kill(robot1[0], signal.SIGUSR2)
        assert wait_for(lambda: any(1 in e["robots"] for e in events(run, "seen_again")), 10)
        assert wait_for(lambda: driven("r1", at["resume"] + 0.5), 10)
        agent2 = [pid for pid in pids_with("agents --id 2") if str(scenario) in open(f"/proc/{pid}/cmdline").read()]
        assert len(agent2) == 1
        at["kill"] = time.monotonic()
        os.kill(agent2[0], signal.SIGKILL)
        assert wait_for(lambda: sum(c["t"] > at["kill"] + 1.0 for c in commands(run, "r2")) >= 5, 15)
        at["graph"] = graph(d / "launch.log")
        garbage(d / "launch.log")
        at["sigint"] = time.monotonic()
        p.send_signal(signal.SIGINT)
        code = p.wait(60)
    finally:
        kill_group(p)
    return code, run, at, (d / "launch.log").read_text()


def test_a_robot_that_stops_publishing_is_stopped_while_the_others_go_on(faults):
    _, run, at, log = faults
    between = lambda ns: [c for c in commands(run, ns) if at["pause"] + 0.7 < c["t"] < at["resume"]]  # noqa: E731
    assert between("r1") and all((c["v"], c["omega"]) == (0.0, 0.0) for c in between("r1")), log
    assert any(c["omega"] != 0 or c["v"] != 0 for c in between("r0") + between("r2"))
    fallbacks = [e for e in events(run, "fallback") if e["reasons"].get("1") == "unseen"]
    assert fallbacks and not any(e["reasons"].get("0") == "unseen" for e in events(run, "fallback"))


def test_a_robot_that_publishes_again_is_driven_again(faults):
    _, run, at, _ = faults
    after = [c for c in commands(run, "r1") if at["resume"] + 0.5 < c["t"] < at["kill"]]
    assert any(c["omega"] != 0 or c["v"] != 0 for c in after)


def test_the_robot_of_a_sigkilled_agent_gets_zero_commands(faults):
    _, run, at, _ = faults
    after = [c for c in commands(run, "r2") if at["kill"] + 1.0 < c["t"] < at["sigint"]]
    assert len(after) >= 5 and all((c["v"], c["omega"]) == (0.0, 0.0) for c in after)


def test_sigint_to_the_launch_leaves_every_robot_with_a_zero_command_last(faults):
    code, run, at, log = faults
    assert code == 128 + signal.SIGINT, log
    for ns in ("r0", "r1", "r2"):
        last = commands(run, ns)[-1]
        assert (last["v"], last["omega"]) == (0.0, 0.0) and last["t"] > at["sigint"], ns
    assert wait_for(lambda: not pids_with(str(run)), 10)


def test_odometry_in_the_common_frame_and_twist_stamped_commands_within_limits(faults):
    _, run, _, _ = faults
    first = _lines(run / "trajectory.jsonl")[0]["states"]
    for (x, y, th, _), (x0, y0, th0) in zip(first, load_scenario(run / "scenario.toml").backend.offsets):
        assert abs(x - x0) < 0.1 and abs(y - y0) < 0.1 and abs(th - th0) < 0.6  # at rest, up to noise
    cmds = [c for ns in ("r0", "r1", "r2") for c in commands(run, ns)]
    assert all(0.0 <= c["v"] <= 0.3 and abs(c["omega"]) <= 1.0 for c in cmds)
    assert any(abs(c["omega"]) == 1.0 for c in cmds)  # the limit was reached, and held


def test_malformed_robot_messages_are_rejected_and_counted_without_stopping_the_run(faults):
    code, run, _, log = faults
    rejected = json.loads((run / "metrics.json").read_text())["rejected"]
    assert rejected.get("ros2_cdr", 0) >= 5 and rejected.get("ros2_attachment", 0) >= 5, rejected
    assert code == 128 + signal.SIGINT, log


def test_the_world_and_the_robots_show_in_the_ros2_graph(faults):
    _, _, at, _ = faults
    tokens = at["graph"]
    world = [t for t in tokens if t.endswith("/0/0/NN/%/%/formation_world")]
    assert len(world) == 1, tokens
    zid = world[0].split("/")[2]
    mine = [t for t in tokens if t.split("/")[2] == zid]
    assert any("/MP/%/%/formation_world/%r1%cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_5f0fcd4f" in t
               for t in mine), mine
    assert any("/MS/%/%/formation_world/%r1%odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc97dc7" in t for t in mine)
    assert sum(t.endswith("/NN/%/%r0/ros2sim") or t.endswith("/NN/%/%r1/ros2sim") or t.endswith("/NN/%/%r2/ros2sim")
               for t in tokens) == 3
