"""The rmw_zenoh wire format (protocol.ros2) against real ROS 2 Jazzy software; malformed input is rejected, never a crash.

The oracle is ROS 2 itself, installed from the registry's Jazzy wheels (the test
extra; no ROS installation): the message classes of geometry_msgs, nav_msgs,
std_msgs and builtin_interfaces, ``rclpy.serialization`` (CDR through the
rmw_fastrtps type support, i.e. Fast-CDR) and the RIHS01 hashes the packages ship
(``share/<pkg>/msg/<Name>.json``). For every message type the backend uses,
the project's bytes equal rclpy's apart from alignment padding, each side
decodes the other's, and the key expressions carry the shipped hashes.

Padding: Fast-CDR leaves the bytes it skips to align a field uninitialised
(rosbags writes zeros), so the comparison masks them. They are found from the
message definition as rclpy introspects it (``__slots__`` and ``SLOT_TYPES``):
walking the fields in order, a primitive of size n starts at an offset
(counted after the 4-byte encapsulation header) that is a multiple of n, and
the bytes skipped to get there are padding; a string is a uint32 length, its
bytes and a NUL. Nothing else is masked.

What ROS 2's Python packages cannot answer keeps its vector: the key and token
examples of ros2/rmw_zenoh's docs/design.md, the attachment (written out from
its layout, and checked against zenoh-ext's serialiser, which rmw_zenoh uses),
and the GID (xxHash's published XXH3-128 vectors, in the layout of rmw_zenoh's
``liveliness_utils.cpp``).
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import struct

import numpy as np
import pytest
import rosidl_parser.definition as idl
import xxhash
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from hypothesis import given, settings, strategies as st
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String
from zenoh.ext import Int64, z_serialize

from protocol import ros2
from protocol.ros2 import Attachment, Codec, Ros2Error

CLASSES = {ros2.TWIST: Twist, ros2.TWIST_STAMPED: TwistStamped, ros2.ODOMETRY: Odometry,
           ros2.POSE_STAMPED: PoseStamped, "std_msgs/msg/String": String}
PRIMITIVE_SIZE = {"boolean": 1, "octet": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2,
                  "int32": 4, "uint32": 4, "float": 4, "int64": 8, "uint64": 8, "double": 8}


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


def shipped_hash(msgtype: str) -> str:
    """The RIHS01 hash the installed ROS 2 package ships for ``msgtype`` (its type-description JSON)."""
    pkg, _, name = msgtype.split("/")
    dist = "ros-" + pkg.replace("_", "-")
    path = next(f for f in importlib.metadata.files(dist) if f.as_posix().endswith(f"share/{pkg}/msg/{name}.json"))
    described = json.loads(path.locate().read_text())
    return next(h["hash_string"] for h in described["type_hashes"] if h["type_name"] == msgtype)


def padding(msg) -> set[int]:
    """Offsets (in the serialised bytes, header included) of the alignment padding of ``msg``."""
    pad, pos = set(), 4

    def align(n: int) -> None:
        nonlocal pos
        while (pos - 4) % n:
            pad.add(pos)
            pos += 1

    def walk(value, kind) -> None:
        nonlocal pos
        if isinstance(kind, idl.BasicType):
            align(PRIMITIVE_SIZE[kind.typename])
            pos += PRIMITIVE_SIZE[kind.typename]
        elif isinstance(kind, idl.UnboundedString):
            align(4)
            pos += 4 + len(value.encode()) + 1
        elif isinstance(kind, idl.Array) and isinstance(kind.value_type, idl.BasicType):
            align(PRIMITIVE_SIZE[kind.value_type.typename])
            pos += PRIMITIVE_SIZE[kind.value_type.typename] * kind.size
        elif isinstance(kind, idl.NamespacedType):
            for slot, sub in zip(type(value).__slots__, type(value).SLOT_TYPES):
                walk(getattr(value, slot.lstrip("_")), sub)
        else:
            raise AssertionError(f"no padding rule for {kind!r}")

    walk(msg, idl.NamespacedType(["x"], "x"))
    return pad


def same_but_padding(ours: bytes, theirs: bytes, msg) -> None:
    assert len(ours) == len(theirs)
    pad = padding(msg)
    assert max(pad, default=0) < len(ours)
    keep = lambda b: bytes(0 if i in pad else x for i, x in enumerate(b))  # noqa: E731
    assert keep(ours) == keep(theirs), (ours.hex(), theirs.hex(), sorted(pad))


def stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def ros_twist(v: float, w: float) -> Twist:
    t = Twist()
    t.linear.x, t.angular.z = v, w
    return t


def ros_pose(kind: str, x, y, yaw, speed, omega, stamp_ns, frame, child):
    msg = Odometry() if kind == "odom" else PoseStamped()
    msg.header.stamp, msg.header.frame_id = stamp(stamp_ns), frame
    pose = msg.pose.pose if kind == "odom" else msg.pose
    pose.position.x, pose.position.y = x, y
    pose.orientation.z, pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    if kind == "odom":
        msg.child_frame_id = child
        msg.twist.twist = ros_twist(speed, omega)
    return msg


finite = st.floats(-1e6, 1e6, allow_nan=False)
frames = st.text(st.characters(min_codepoint=48, max_codepoint=122), max_size=13)   # every padding length
stamps = st.integers(0, 2 ** 31 * 1_000_000_000 - 1)


@pytest.mark.parametrize("msgtype", sorted(CLASSES))
def test_the_type_hash_is_the_one_the_jazzy_package_ships(codec, msgtype):
    assert codec.type_hash(msgtype) == shipped_hash(msgtype)
    assert shipped_hash(msgtype).startswith("RIHS01_") and len(shipped_hash(msgtype)) == 7 + 64


def test_the_full_key_expression_of_a_cmd_vel_topic(codec):
    topic = codec.topic("tb3_0", "cmd_vel", ros2.TWIST)
    assert topic.key(0) == f"0/tb3_0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{shipped_hash(ros2.TWIST)}"


@settings(max_examples=60, deadline=None)
@given(v=finite, w=finite, stamp_ns=stamps, frame=frames)
def test_velocity_commands_are_rclpys_bytes_and_each_side_reads_the_other(codec, v, w, stamp_ns, frame):
    for kind, msg in (("twist", ros_twist(v, w)), ("twist_stamped", TwistStamped(twist=ros_twist(v, w)))):
        if kind == "twist_stamped":
            msg.header.stamp, msg.header.frame_id = stamp(stamp_ns), frame
        ours, theirs = codec.encode_cmd(kind, v, w, stamp_ns, frame), serialize_message(msg)
        same_but_padding(ours, theirs, msg)
        assert codec.decode_cmd(kind, theirs) == (v, w)
        assert deserialize_message(ours, type(msg)) == msg


@settings(max_examples=60, deadline=None)
@given(x=finite, y=finite, yaw=st.floats(-3.1, 3.1), speed=finite, omega=finite, stamp_ns=stamps,
       frame=frames, child=frames)
def test_poses_are_rclpys_bytes_and_each_side_reads_the_other(codec, x, y, yaw, speed, omega, stamp_ns, frame, child):
    for kind in ("odom", "pose"):
        msg = ros_pose(kind, x, y, yaw, speed, omega, stamp_ns, frame, child)
        ours = codec.encode_pose(kind, x, y, yaw, speed, omega, stamp_ns, frame, child)
        theirs = serialize_message(msg)
        same_but_padding(ours, theirs, msg)
        back = deserialize_message(ours, type(msg))
        assert back == msg and (kind != "odom" or np.array_equal(back.pose.covariance, np.zeros(36)))
        p = codec.decode_pose(kind, theirs)
        assert (p.x, p.y, p.stamp_ns) == (x, y, stamp_ns) and math.isclose(p.yaw, yaw, abs_tol=1e-12)
        assert p.speed == (speed if kind == "odom" else None)


def test_the_padding_rclpy_leaves_is_where_the_mask_says(codec):
    """The mask is not vacuous: a header string of 9 bytes + NUL puts 2 padding bytes before the twist."""
    msg = TwistStamped(twist=ros_twist(0.1, 0.2))
    msg.header.frame_id = "base_link"
    assert padding(msg) == {26, 27} and padding(ros_twist(0.1, 0.2)) == set()
    assert len(serialize_message(msg)) == len(codec.encode_cmd("twist_stamped", 0.1, 0.2, 0, "base_link")) == 76


STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"  # design.md's example


def test_the_design_documents_key_and_token_examples_are_reproduced(codec):
    assert shipped_hash("std_msgs/msg/String") == STRING_HASH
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
    # rmw_zenoh >= 0.2.4 writes it with zenoh-ext's serialiser: int64, int64, then the GID as a sized buffer
    assert z_serialize((Int64(7), Int64(1_700_000_000_123_456_789), gid)).to_bytes() == want


def test_the_string_keyed_attachment_of_rmw_zenoh_before_0_2_4_is_recognised_and_written():
    """0.2.0-0.2.3 (attachment_helpers.cpp): each value after its name, zenoh-ext serialised."""
    gid = bytes(range(16))
    old = Attachment(7, 5, gid).encode_legacy()
    assert old == (b"\x0fsequence_number" + (7).to_bytes(8, "little") + b"\x10source_timestamp"
                   + (5).to_bytes(8, "little") + b"\x0asource_gid\x10" + gid) and len(old) == 77
    with pytest.raises(ros2.LegacyAttachment) as info:
        Attachment.decode(old)
    assert info.value.reason == "attachment_legacy" and info.value.legacy == Attachment(7, 5, gid)
    assert "0.2.4" in str(info.value)
    for not_old in (b"", Attachment(7, 5, gid).encode(), old[:-1], old.replace(b"source_gid", b"source_gip")):
        assert Attachment.decode_legacy(not_old) is None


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


# xxHash's published XXH3-128 vectors (seed 0): (input, low 64 bits, high 64 bits)
XXH3_128 = [(b"", 0x6001C324468D497F, 0x99AA06D3014798D8), (b"abc", 0x78AF5F94892F3950, 0x06B05AB6733A6185)]


@pytest.mark.parametrize("data, low, high", XXH3_128)
def test_the_gid_is_rmw_zenohs_xxh3_128_low_half_first_little_endian(data, low, high):
    """liveliness_utils.cpp, Entity: memcpy(gid, &hash.low64, 8); memcpy(gid + 8, &hash.high64, 8)."""
    assert xxhash.xxh3_128_intdigest(data) == high << 64 | low     # the library is XXH3-128 itself
    assert ros2.gid_of(data.decode()) == struct.pack("<QQ", low, high)


def test_the_gid_of_an_endpoint_hashes_its_whole_liveliness_key(codec):
    topic = codec.topic("tb3_0", "cmd_vel", ros2.TWIST)
    key = ros2.endpoint_token(0, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 1, "MP", "", "formation_world", topic)
    h = xxhash.xxh3_128(key.encode())
    assert len(key) > 128      # past the short-input paths of the published vectors above
    assert ros2.gid_of(key) == h.intdigest().to_bytes(16, "little") == h.digest()[::-1]
