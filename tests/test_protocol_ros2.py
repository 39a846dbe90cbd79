"""Golden vectors of the rmw_zenoh wire format (protocol.ros2); malformed input is rejected, never a crash.

Sources of the vectors: the type hashes and the key/token examples are those of
docs/ros2.md (Wire format) and ros2/rmw_zenoh docs/design.md (the design document's
std_msgs/String hash is also what rosbags computes: the two agree); the
attachment and CDR bytes are written out from their layouts, independently of
the code under test.
"""

from __future__ import annotations

import math
import struct

import pytest

from protocol import ros2
from protocol.ros2 import Attachment, Codec, Ros2Error

HASHES = {
    "geometry_msgs/msg/Twist": "9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistStamped": "5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "nav_msgs/msg/Odometry": "3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "geometry_msgs/msg/PoseStamped": "10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
}
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"  # design.md's example


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


@pytest.mark.parametrize("msgtype", sorted(HASHES))
def test_the_type_hash_is_the_jazzy_rihs01(codec, msgtype):
    assert codec.type_hash(msgtype) == "RIHS01_" + HASHES[msgtype]


def test_the_full_key_expression_of_a_cmd_vel_topic(codec):
    topic = codec.topic("tb3_0", "cmd_vel", ros2.TWIST)
    assert topic.key(0) == ("0/tb3_0/cmd_vel/geometry_msgs::msg::dds_::Twist_/"
                            "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a")


def test_the_design_documents_key_and_token_examples_are_reproduced(codec):
    chatter = ros2.Topic("robot1", "chatter", "std_msgs/msg/String", codec.type_hash("std_msgs/msg/String"))
    assert chatter.key(0) == f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    plain = ros2.Topic("", "chatter", "std_msgs/msg/String", STRING_HASH)
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    assert ros2.node_token(2, zid, 0, "", "listener") == f"@ros2_lv/2/{zid}/0/0/NN/%/%/listener"
    assert ros2.endpoint_token(2, zid, 0, 10, "MS", "", "listener", plain) == (
        f"@ros2_lv/2/{zid}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,")


def test_a_namespaced_node_mangles_its_namespace_and_topic(codec):
    topic = codec.topic("tb3_0", "odom", ros2.ODOMETRY)
    key = ros2.endpoint_token(0, "z", 0, 2, "MP", "tb3_0", "ros2sim", topic, ros2.qos_string(depth=5))
    assert key.startswith("@ros2_lv/0/z/0/2/MP/%/%tb3_0/ros2sim/%tb3_0%odom/nav_msgs::msg::dds_::Odometry_/RIHS01_")
    assert key.endswith("/::,5:,:,:,,")
    assert ros2.qos_string(reliable=False, depth=1) == "2::,1:,:,:,,"


def test_the_attachment_is_33_little_endian_bytes():
    gid = bytes(range(16))
    want = (7).to_bytes(8, "little") + (1_700_000_000_123_456_789).to_bytes(8, "little") + b"\x10" + gid
    assert want.hex() == "070000000000000015cd853dfe9c971710000102030405060708090a0b0c0d0e0f"
    got = Attachment(7, 1_700_000_000_123_456_789, gid).encode()
    assert got == want and Attachment.decode(want) == Attachment(7, 1_700_000_000_123_456_789, gid)


def test_the_cdr_of_a_known_twist(codec):
    want = b"\x00\x01\x00\x00" + struct.pack("<6d", 0.15, 0.0, 0.0, 0.0, 0.0, -0.5)
    assert want.hex() == ("00010000333333333333c33f" + "00" * 32 + "000000000000e0bf")
    assert codec.encode_cmd("twist", 0.15, -0.5) == want and len(want) == 52
    assert codec.decode_cmd("twist", want) == (0.15, -0.5)


def test_a_twist_stamped_carries_its_header(codec):
    data = codec.encode_cmd("twist_stamped", 0.1, 0.2, stamp_ns=3_000_000_004, frame_id="base_link")
    assert data[4:12] == struct.pack("<Ii", 3, 4)
    assert codec.decode_cmd("twist_stamped", data) == (0.1, 0.2)


@pytest.mark.parametrize("kind", ["odom", "pose"])
def test_a_pose_round_trips_with_its_heading_and_stamp(codec, kind):
    data = codec.encode_pose(kind, 1.5, -2.0, 2.5, 0.2, 0.1, stamp_ns=12_000_000_345)
    p = codec.decode_pose(kind, data)
    assert (p.x, p.y, p.stamp_ns) == (1.5, -2.0, 12_000_000_345) and math.isclose(p.yaw, 2.5)
    assert p.speed == (0.2 if kind == "odom" else None)


def test_the_heading_of_a_quaternion():
    half = math.pi / 8
    assert math.isclose(ros2.yaw_of(0.0, 0.0, math.sin(half), math.cos(half)), math.pi / 4)
    with pytest.raises(Ros2Error) as info:
        ros2.yaw_of(0.0, 0.0, 0.0, 0.0)
    assert info.value.reason == "quaternion"


@pytest.mark.parametrize("data, what", [
    (None, "missing"), (b"\x00" * 32, "33 bytes"), (b"\x00" * 34, "33 bytes"),
    (b"\x00" * 16 + b"\x08" + b"\x00" * 16, "GID length"),
])
def test_a_malformed_attachment_is_rejected_with_a_reason(data, what):
    with pytest.raises(Ros2Error) as info:
        Attachment.decode(data)
    assert info.value.reason == "attachment" and what in str(info.value)


def test_malformed_cdr_is_rejected_with_a_reason(codec):
    good = codec.encode_cmd("twist", 0.1, 0.2)
    pose = codec.encode_pose("pose", 1.0, 2.0, 0.0, 0.0, 0.0, stamp_ns=0, frame_id="map")
    huge_string = pose[:12] + (10 ** 9).to_bytes(4, "little") + pose[16:]
    for bad, kind, decode in [(good[:20], "twist", codec.decode_cmd), (b"", "twist", codec.decode_cmd),
                              (b"\x07\x07\x00\x00" + good[4:], "twist", codec.decode_cmd),
                              (good + b"\x00" * 8, "twist", codec.decode_cmd),
                              (huge_string, "pose", codec.decode_pose), (good, "odom", codec.decode_pose)]:
        with pytest.raises(Ros2Error) as info:
            decode(kind, bad)
        assert info.value.reason == "cdr", bad


def test_non_finite_values_and_a_zero_quaternion_are_rejected(codec):
    nan_twist = b"\x00\x01\x00\x00" + struct.pack("<6d", math.nan, 0, 0, 0, 0, 0)
    with pytest.raises(Ros2Error) as info:
        codec.decode_cmd("twist", nan_twist)
    assert info.value.reason == "non_finite"
    pose = bytearray(codec.encode_pose("pose", 1.0, 2.0, 0.0, 0.0, 0.0, stamp_ns=0, frame_id="map"))
    pose[-8:] = struct.pack("<d", 0.0)  # orientation.w of the identity quaternion
    with pytest.raises(Ros2Error) as info:
        codec.decode_pose("pose", bytes(pose))
    assert info.value.reason == "quaternion"


@pytest.mark.parametrize("ns, ok", [("tb3_0", "tb3_0"), ("/tb3_0", "tb3_0"), ("fleet/tb3_1", "fleet/tb3_1"),
                                    ("", None), ("0tb", None), ("a//b", None), ("a-b", None), ("a/", None)])
def test_a_namespace_follows_the_ros_naming_rules(ns, ok):
    if ok is None:
        with pytest.raises(ValueError) as info:
            ros2.check_namespace("backend.namespaces[0]", ns)
        assert "backend.namespaces[0]" in str(info.value)
    else:
        assert ros2.check_namespace("x", ns) == ok


def test_the_gid_is_16_bytes_stable_and_distinct_per_entity():
    a, b = ros2.gid_of("@ros2_lv/0/z/0/1/MP/x"), ros2.gid_of("@ros2_lv/0/z/0/2/MP/x")
    assert len(a) == 16 and a != b and a == ros2.gid_of("@ros2_lv/0/z/0/1/MP/x")
