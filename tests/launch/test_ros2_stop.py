"""The zero command on the stop paths not covered by tests/launch/test_ros2_launch.py: SIGTERM to the
world itself (real processes), and a crash of the world's loop (the plant's exit, in memory)."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest

from protocol import ros2
from protocol.scenario import parse_scenario
from tests.support import jsonl_rows, kill_group, launch_argv, pids_with, start, wait_for

TWO = """name = "ros2-two"
seed = 4
duration = 120.0
stepping = "realtime"
[robots]
count = 2
initial = [[0.0, 0.0, 0.0, 0.0], [1.0, 0.5, 2.0, 0.0]]
[backend]
kind = "ros2"
namespaces = ["a0", "a1"]
pose = "pose"
[controller]
mode = "reference"
"""


def _commands(path):
    return [row for row in jsonl_rows(path) if "v" in row]


def test_sigterm_to_the_world_leaves_every_robot_with_a_zero_command_last(tmp_path):
    scenario = tmp_path / "two.toml"
    scenario.write_text(TWO)
    run = tmp_path / "run"
    p = start(launch_argv(str(scenario), "--ros2-sim", "--out", str(run), "--quiet"), tmp_path / "launch.log")
    logs = [run / "robots" / f"{ns}.jsonl" for ns in ("a0", "a1")]
    try:
        driven = lambda: all(any(c["v"] or c["omega"] for c in _commands(f)) for f in logs)  # noqa: E731
        assert wait_for(driven, 120), (tmp_path / "launch.log").read_text()
        world = [pid for pid in pids_with("-m world --scenario") if str(run) in open(f"/proc/{pid}/cmdline").read()]
        assert len(world) == 1
        sent = time.monotonic()
        os.kill(world[0], signal.SIGTERM)
        p.wait(60)
    finally:
        kill_group(p)
    for f in logs:
        last = _commands(f)[-1]
        assert (last["v"], last["omega"]) == (0.0, 0.0) and last["t"] > sent, f.name
    assert json.loads((run / "metrics.json").read_text())["completed"] is False


class _Node:
    """RosNode's shape in memory: records every command put."""

    def __init__(self, *_a, **_k):
        self.sent: list[tuple[str, bytes]] = []
        self.queue: list = []

    def open(self):
        return self

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        pass

    def publisher(self, topic):
        node = self

        class Pub:
            def put(self, payload):
                node.sent.append((topic.namespace, payload))
        return Pub()

    def subscribe(self, topic, tag, qos=ros2.QOS_DEFAULT):
        codec = ros2.Codec()
        for seq in range(1, 3):
            self.queue.append((tag, codec.encode_pose("pose", float(tag), 0.0, 0.0, 0.0, 0.0, seq),
                               ros2.Attachment(seq, 0, bytes(16)).encode(), time.monotonic()))

    def drain(self):
        out, self.queue = self.queue, []
        return out

    def wait(self, timeout):
        return False


def test_a_crash_of_the_worlds_loop_sends_zero_to_every_robot_last(tmp_path, monkeypatch):
    import world.ros2link as link_mod
    from world.record import RunWriter
    from world.ros2plant import ros2_plant
    from world.stepping import Stepper

    nodes = []
    monkeypatch.setattr(link_mod, "RosNode", lambda *a, **k: nodes.append(_Node()) or nodes[-1])
    sc = parse_scenario(TWO)

    class CrashingLink:
        """Agents that answer every observation, and a network that fails at step 3."""

        def __init__(self):
            self.events = [("join", f"formation/alive/agent/{i}", None) for i in range(2)]
            self.step = 0

        def announce(self):
            pass

        def publish_formation(self, payload):
            pass

        def publish_state(self, payload):
            pass

        def publish_observation(self, i, payload):
            from protocol.codec import decode, encode
            from protocol.messages import Command, Observation

            obs = decode(payload, expect=Observation)
            self.step = obs.step
            self.events.append(("cmd", f"formation/agent/{i}/cmd", encode(Command(i, obs.step, 0.5, 1.0))))

        def poll(self, timeout):
            if self.step >= 3:
                raise RuntimeError("the network failed")
            return self.events.pop(0) if self.events else None

    writer = RunWriter(tmp_path / "run", "x = 1\n")
    with pytest.raises(RuntimeError, match="network failed"):
        with ros2_plant(sc, 1.0, lambda: False) as plant:
            Stepper(sc, CrashingLink(), writer, wait_agents=1.0, plant=plant).run()
    writer.close()
    codec = ros2.Codec()
    sent = [(ns, codec.decode_cmd("twist", p)) for ns, p in nodes[0].sent]
    assert any(cmd != (0.0, 0.0) for _, cmd in sent)           # the robots were driven
    for ns in ("a0", "a1"):
        assert [cmd for n, cmd in sent if n == ns][-1] == (0.0, 0.0), ns
