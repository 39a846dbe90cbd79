"""The ROS 2 plant against an in-memory node: frames, staleness, limits, rejections, the final zero."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocol import ros2
from protocol.scenario import parse_scenario
from world.ros2plant import HALT_REPEATS, Ros2Plant


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class FakeNode:
    """Records what the plant publishes; ``feed`` queues samples as the zenoh callback would."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []
        self.legacy: list[str] = []   # namespaces of the commands put in the old attachment format
        self.queue: list = []
        self.subscribed: list[ros2.Topic] = []

    def publisher(self, topic):
        node = self

        class Pub:
            def put(self, payload, legacy=False):
                node.sent.append((topic.namespace, payload))
                if legacy:
                    node.legacy.append(topic.namespace)
        return Pub()

    def subscribe(self, topic, tag, qos=ros2.QOS_DEFAULT):
        self.subscribed.append(topic)

    def drain(self):
        out, self.queue = self.queue, []
        return out

    def wait(self, timeout):
        return bool(self.queue)


@pytest.fixture(scope="module")
def codec():
    return ros2.Codec()


def make(codec, pose="odom", cmd="twist", offsets=None, count=2):
    names = ", ".join(f'"r{i}"' for i in range(count))
    extra = f"offsets = {offsets}\n" if offsets else ""
    sc = parse_scenario(f'stepping = "realtime"\n[robots]\ncount = {count}\n[backend]\nkind = "ros2"\n'
                        f'namespaces = [{names}]\npose = "{pose}"\ncmd = "{cmd}"\nmax_speed = 0.3\n'
                        f'max_omega = 1.0\n{extra}')
    node, clock = FakeNode(), Clock()
    return Ros2Plant(sc.backend, sc.world.dt, node, codec, clock=clock), node, clock


def sample(codec, i, seq, kind, x, y, yaw, speed=0.0, stamp_ns=1, gid=b"g" * 16, arrival=100.0):
    payload = codec.encode_pose(kind, x, y, yaw, speed, 0.0, stamp_ns)
    return (i, payload, ros2.Attachment(seq, 0, gid).encode(), arrival)


def sent_commands(codec, node, kind="twist"):
    return [(ns, codec.decode_cmd(kind, p)) for ns, p in node.sent]


def test_it_subscribes_to_every_robots_pose_and_publishes_its_cmd_vel(codec):
    plant, node, _ = make(codec, pose="pose", cmd="twist_stamped")
    assert [t.key(0) for t in node.subscribed] == [
        f"0/r{i}/pose/geometry_msgs::msg::dds_::PoseStamped_/{codec.type_hash(ros2.POSE_STAMPED)}" for i in (0, 1)]
    assert [t.key(0).split("/")[1:3] for t in plant.cmd_topics] == [["r0", "cmd_vel"], ["r1", "cmd_vel"]]


def test_odom_poses_are_moved_into_the_common_frame_by_the_offsets(codec):
    plant, node, _ = make(codec, offsets="[[1.0, 2.0, 1.5707963267948966], [0.0, 0.0, 0.0]]")
    node.queue = [sample(codec, 0, 1, "odom", 1.0, 0.0, 0.0, speed=0.2), sample(codec, 1, 1, "odom", 3.0, 4.0, 0.5)]
    states, unseen = plant.measure()
    assert not unseen
    np.testing.assert_allclose(states[0], [1.0, 3.0, math.pi / 2, 0.2], atol=1e-12)
    np.testing.assert_allclose(states[1], [3.0, 4.0, 0.5, 0.0], atol=1e-12)


def test_a_robot_without_a_fresh_pose_is_unseen_and_stopped(codec):
    plant, node, clock = make(codec)
    node.queue = [sample(codec, 0, 1, "odom", 0, 0, 0, speed=0.2), sample(codec, 1, 1, "odom", 1, 0, 0, speed=0.2)]
    plant.measure()
    clock.now += 0.4
    node.queue = [sample(codec, 0, 2, "odom", 0, 0, 0, speed=0.2, arrival=clock.now)]
    clock.now += 0.2  # robot 1's pose is now 0.6 s old > pose_timeout 0.5
    _, unseen = plant.measure()
    assert unseen == {1}
    plant.actuate(np.array([0.5, 0.5]), np.array([0.1, 0.1]), idle=[])
    (ns0, (v0, w0)), (ns1, cmd1) = sent_commands(codec, node)
    assert (ns1, cmd1) == ("r1", (0.0, 0.0)) and v0 == pytest.approx(0.21) and w0 == 0.5


def test_commands_are_clipped_to_the_limits_and_never_reverse(codec):
    plant, node, _ = make(codec)
    node.queue = [sample(codec, 0, 1, "odom", 0, 0, 0, speed=0.29), sample(codec, 1, 1, "odom", 1, 0, 0, speed=0.05)]
    plant.measure()
    applied = plant.actuate(np.array([5.0, -5.0]), np.array([3.0, -3.0]), idle=[])
    assert [c for _, c in sent_commands(codec, node)] == [(0.3, 1.0), (0.0, -1.0)]
    np.testing.assert_allclose(applied, [[1.0, (0.3 - 0.29) / 0.1], [-1.0, -0.05 / 0.1]])


def test_an_idle_robot_gets_a_zero_command(codec):
    plant, node, _ = make(codec)
    node.queue = [sample(codec, 0, 1, "odom", 0, 0, 0, speed=0.2), sample(codec, 1, 1, "odom", 1, 0, 0, speed=0.2)]
    plant.measure()
    plant.actuate(np.array([0.5, 0.5]), np.array([0.0, 0.0]), idle=[0])
    assert [c for _, c in sent_commands(codec, node)] == [(0.0, 0.0), (0.2, 0.5)]


def test_halt_sends_zero_to_every_robot_and_nothing_after(codec):
    plant, node, _ = make(codec)
    node.queue = [sample(codec, 0, 1, "odom", 0, 0, 0, speed=0.2), sample(codec, 1, 1, "odom", 1, 0, 0, speed=0.2)]
    plant.measure()
    plant.halt()
    plant.actuate(np.array([0.5, 0.5]), np.array([0.1, 0.1]), idle=[])
    cmds = sent_commands(codec, node)
    assert len(cmds) == 2 * HALT_REPEATS and all(c == (0.0, 0.0) for _, c in cmds)


def test_malformed_samples_are_rejected_and_counted_and_the_good_one_kept(codec):
    plant, node, _ = make(codec)
    good = sample(codec, 0, 5, "odom", 1.0, 1.0, 0.0)
    node.queue = [(0, good[1], None, 100.0),                      # no attachment
                  (0, good[1], b"\x00" * 20, 100.0),              # short attachment
                  (0, b"\x00\x01\x00\x00garbage", good[2], 100.0),  # bad CDR
                  good,
                  sample(codec, 0, 4, "odom", 9.0, 9.0, 0.0)]   # older sequence number: out of order
    states, unseen = plant.measure()
    assert plant.rejected == {"ros2_attachment": 2, "ros2_cdr": 1, "ros2_out_of_order": 1}
    assert states[0, :2].tolist() == [1.0, 1.0] and 0 not in unseen


def test_pose_stamped_speed_is_the_finite_difference_along_the_heading(codec):
    plant, node, _ = make(codec, pose="pose")
    yaw = 0.3
    node.queue = [sample(codec, 0, k + 1, "pose", 0.2 * (k * 0.05) * math.cos(yaw), 0.2 * (k * 0.05) * math.sin(yaw),
                         yaw, stamp_ns=int(1e9 + k * 5e7)) for k in range(6)]
    states, _ = plant.measure()
    assert states[0, 3] == pytest.approx(0.2, rel=1e-9)


def test_the_heading_is_unwrapped_across_pi(codec):
    plant, node, _ = make(codec)
    node.queue = [sample(codec, 0, 1, "odom", 0, 0, math.pi - 0.1)]
    plant.measure()
    node.queue = [sample(codec, 0, 2, "odom", 0, 0, -math.pi + 0.1)]
    states, _ = plant.measure()
    assert states[0, 2] == pytest.approx(math.pi + 0.1)


def test_a_command_that_arrives_is_sent_at_once_and_not_again_at_the_steps_end(codec):
    plant, node, _ = make(codec)
    node.queue = [sample(codec, 0, 1, "odom", 0, 0, 0, speed=0.1), sample(codec, 1, 1, "odom", 1, 0, 0, speed=0.1)]
    plant.measure()
    plant.ready(0, 0.4, 0.5)
    plant.ready(0, 0.9, 0.9)  # once per step
    assert [c for _, c in sent_commands(codec, node)] == [(pytest.approx(0.15), 0.4)]
    applied = plant.actuate(np.array([0.4, 0.2]), np.array([0.5, 0.0]), idle=[])
    assert [c for _, c in sent_commands(codec, node)][1:] == [(pytest.approx(0.1), 0.2)]
    np.testing.assert_allclose(applied[0], [0.4, 0.5])


def test_a_robot_on_rmw_zenoh_before_0_2_4_is_refused_named_and_sent_only_zeros_in_its_format(codec, capsys):
    plant, node, _ = make(codec)
    old = sample(codec, 0, 1, "odom", 0, 0, 0, speed=0.2)
    old = (0, old[1], ros2.Attachment(1, 0, b"g" * 16).encode_legacy(), old[3])
    node.queue = [old, sample(codec, 1, 1, "odom", 1, 0, 0, speed=0.2)]
    states, unseen = plant.measure()
    assert not unseen and plant.refused == {0} and states[0][3] == pytest.approx(0.2)   # its pose still counts
    err = capsys.readouterr().err
    assert "robot 0 (r0) refused" in err and "rmw_zenoh 0.2.0-0.2.3" in err and ">= 0.2.4" in err
    plant.ready(0, 0.5, 0.1)                      # its agent's command is not sent ...
    plant.actuate(np.array([0.5, 0.5]), np.array([0.1, 0.1]), idle=[])
    plant.halt()
    cmds = sent_commands(codec, node)
    assert all(c == (0.0, 0.0) for ns, c in cmds if ns == "r0") and ("r1", (0.2 + 0.1 * 0.1, 0.5)) in cmds
    assert node.legacy == ["r0"] * (1 + HALT_REPEATS)   # ... only zeros, each in the old attachment
    node.queue = [(0, old[1], ros2.Attachment(2, 0, b"g" * 16).encode_legacy(), old[3])]
    plant.measure()
    assert "refused" not in capsys.readouterr().err  # logged once
    assert plant.summary()["ros2_refused"] == ["r0"]
