"""A robot on rmw_zenoh 0.2.0-0.2.3 (string-keyed attachment), with real processes on loopback.

Such a robot's parser throws, uncaught, on the 33-byte attachment of 0.2.4+, so
a command in it could abort the robot's node. ``world.ros2sim --attachment
legacy`` plays that robot, aborting as it would. First the danger is shown
(a 33-byte command aborts it); then a run with one old robot and one current
robot: the old one is refused (the log names it and why), gets only zeros in
its own format and is still alive at the end; the current one is driven.
"""

from __future__ import annotations

import json
import signal
import sys
import time

from protocol import ros2
from protocol.zconfig import free_port
from tests.support import jsonl_rows, kill_group, launch_argv, start, wait_for
from world.ros2sim import ABORTED

SCENARIO = """name = "ros2-legacy"
seed = 5
duration = 8.0
stepping = "realtime"
[robots]
count = 2
initial = [[0.0, 0.0, 0.0, 0.0], [1.0, 0.5, 2.0, 0.0]]
[backend]
kind = "ros2"
router = "{router}"
namespaces = ["old0", "new1"]
pose = "pose"
[controller]
mode = "reference"
"""


def _robot(router, ns, log, attachment, x):
    argv = [sys.executable, "-u", "-m", "world.ros2sim", "--router", router, "--namespace", ns, "--pose", "pose",
            "--x", str(x), "--log", str(log), "--attachment", attachment]
    return start(argv, log.with_suffix(".out"))


def _router(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    r = start(launch_argv("router", "--listen", ep), tmp_path / "router.log")
    assert wait_for(lambda: "listening" in (tmp_path / "router.log").read_text(), 30), \
        (tmp_path / "router.log").read_text()
    return ep, r


def test_the_simulated_old_robot_aborts_on_a_33_byte_attachment(tmp_path):
    ep, router = _router(tmp_path)
    robot = _robot(ep, "old0", tmp_path / "old0.jsonl", "legacy", 0.0)
    try:
        from world.ros2link import RosNode

        with RosNode(ep, 0, "", "probe") as node:
            codec = ros2.Codec()
            pub = node.publisher(codec.topic("old0", "cmd_vel", ros2.TWIST))
            deadline = time.monotonic() + 60
            while robot.poll() is None and time.monotonic() < deadline:
                pub.put(codec.encode_cmd("twist", 0.1, 0.0))
                time.sleep(0.1)
        assert robot.wait(10) == ABORTED, (tmp_path / "old0.out").read_text()
        assert any("aborted" in r for r in jsonl_rows(tmp_path / "old0.jsonl"))
    finally:
        kill_group(robot)
        kill_group(router)


def test_an_old_robot_is_refused_and_stopped_in_its_format_while_a_current_one_is_driven(tmp_path):
    ep, router = _router(tmp_path)
    logs = {ns: tmp_path / f"{ns}.jsonl" for ns in ("old0", "new1")}
    robots = {"old0": _robot(ep, "old0", logs["old0"], "legacy", 0.0),
              "new1": _robot(ep, "new1", logs["new1"], "current", 1.0)}
    scenario = tmp_path / "legacy.toml"
    scenario.write_text(SCENARIO.format(router=ep))
    run = tmp_path / "run"
    try:
        p = start(launch_argv(str(scenario), "--out", str(run), "--quiet"), tmp_path / "launch.log")
        code = p.wait(240)
        out = (tmp_path / "launch.log").read_text()
        assert code == 0, out
        world = (run / "logs" / "world.log").read_text()
        assert "robot 0 (old0) refused" in world and "rmw_zenoh 0.2.0-0.2.3" in world, world
        assert robots["old0"].poll() is None, (tmp_path / "old0.out").read_text()   # not aborted
        old = [r for r in jsonl_rows(logs["old0"]) if "v" in r]
        new = [r for r in jsonl_rows(logs["new1"]) if "v" in r]
        assert old and all((r["v"], r["omega"]) == (0.0, 0.0) for r in old)
        assert not any("aborted" in r for r in jsonl_rows(logs["old0"]))
        assert any(r["v"] or r["omega"] for r in new) and (new[-1]["v"], new[-1]["omega"]) == (0.0, 0.0)
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["ros2_refused"] == ["old0"], metrics
        robots["old0"].send_signal(signal.SIGTERM)
        assert robots["old0"].wait(30) == 0
    finally:
        for r in robots.values():
            kill_group(r)
        kill_group(router)
