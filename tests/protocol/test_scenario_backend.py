"""The scenario's [backend] table: sim by default, ros2 validated (errors name the field)."""

from __future__ import annotations

import pytest

from protocol.scenario import ScenarioError, dump_scenario, parse_scenario

ROS2 = """stepping = "realtime"
[robots]
count = 2
[backend]
kind = "ros2"
router = "tcp/10.0.0.5:7447"
domain = 3
namespaces = ["tb3_0", "/tb3_1"]
offsets = [[0.0, 0.0, 0.0], [1.0, -1.0, 1.5]]
cmd = "twist_stamped"
max_speed = 0.5
"""


def test_the_backend_is_the_simulator_by_default_and_is_not_written_back():
    s = parse_scenario("")
    assert s.backend.kind == "sim" and "[backend]" not in dump_scenario(s)


def test_a_ros2_backend_loads_and_writes_back_equal():
    s = parse_scenario(ROS2)
    b = s.backend
    assert (b.kind, b.router, b.domain, b.namespaces, b.cmd, b.max_speed) == (
        "ros2", "tcp/10.0.0.5:7447", 3, ("tb3_0", "tb3_1"), "twist_stamped", 0.5)
    assert b.offsets[1] == (1.0, -1.0, 1.5) and (b.pose, b.max_omega, b.pose_timeout) == ("odom", 2.84, 0.5)
    assert parse_scenario(dump_scenario(s)) == s


@pytest.mark.parametrize("change, field", [
    (("namespaces = [\"tb3_0\", \"/tb3_1\"]", "namespaces = [\"tb3_0\"]"), "backend.namespaces: 1 namespaces for robots.count = 2"),
    (("namespaces = [\"tb3_0\", \"/tb3_1\"]", "namespaces = [\"tb3_0\", \"tb3_0\"]"), "backend.namespaces: must be distinct"),
    (("cmd = \"twist_stamped\"", "cmd = \"twist_unstamped\""), "backend.cmd"),
    (("domain = 3", "pose = \"gps\""), "backend.pose"),
    (("max_speed = 0.5", "max_speed = 0.0"), "backend.max_speed: must be > 0"),
    (("max_speed = 0.5", "max_omega = -2.0"), "backend.max_omega: must be > 0"),
    (("max_speed = 0.5", "pose_timeout = 0"), "backend.pose_timeout: must be > 0"),
    (("domain = 3", "domain = 300"), "backend.domain: must be <= 232"),
    (("stepping = \"realtime\"", "stepping = \"lockstep\""), "stepping: must be \"realtime\" with backend.kind = \"ros2\""),
    (("domain = 3", "pose = \"pose\""), "backend.offsets: only with pose = \"odom\""),
    (("router = \"tcp/10.0.0.5:7447\"", "router = \"10.0.0.5\""), "backend.router"),
])
def test_a_bad_ros2_backend_names_the_field(change, field):
    old, new = change
    assert old in ROS2
    with pytest.raises(ScenarioError) as info:
        parse_scenario(ROS2.replace(old, new))
    assert field in str(info.value)


def test_a_lockstep_override_of_a_ros2_scenario_is_refused():
    with pytest.raises(ScenarioError) as info:
        parse_scenario(ROS2).with_overrides(stepping="lockstep")
    assert "stepping" in str(info.value)


@pytest.mark.parametrize("argv, message", [
    (["pentagon-cuf", "--ros2-sim"], "--ros2-sim: needs a scenario with [backend] kind = \"ros2\""),
    (["pentagon-ros2", "--stepping", "lockstep"], "stepping: must be \"realtime\""),
])
def test_the_launcher_starts_nothing_for_a_bad_ros2_request(tmp_path, monkeypatch, capsys, argv, message):
    from launch import cli as launch_main, processes

    def no_spawn(*_a, **_k):
        raise AssertionError("a process was started")

    monkeypatch.setattr(processes, "spawn", no_spawn)
    assert launch_main.main(argv + ["--out", str(tmp_path / "run"), "--no-warmup"]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "run").exists()


def test_ros2_sim_with_odometry_needs_the_start_poses(tmp_path, monkeypatch, capsys):
    from launch import cli as launch_main, processes

    monkeypatch.setattr(processes, "spawn", lambda *_a, **_k: (_ for _ in ()).throw(AssertionError("started")))
    path = tmp_path / "odom.toml"
    path.write_text(ROS2.replace("offsets = [[0.0, 0.0, 0.0], [1.0, -1.0, 1.5]]\n", ""))
    assert launch_main.main([str(path), "--ros2-sim", "--out", str(tmp_path / "run"), "--no-warmup"]) == 2
    assert "backend.offsets" in capsys.readouterr().err
