"""ROS 2 over Zenoh as ``rmw_zenoh_cpp`` (Jazzy, 0.2.4 and later) puts it on the wire.

The one module where ROS 2 bytes become typed values. Sources: ros2/rmw_zenoh
``docs/design.md`` (key expressions, liveliness tokens, attachment) and its
source (``liveliness_utils.cpp``, ``attachment_helpers.cpp``); CDR and type
hashes come from ``rosbags`` (Jazzy store), the GID's hash from ``xxhash``, so
only what no library does is written here: key expressions, the attachment,
liveliness token keys, the QoS field. The suite checks all of it against the
real ROS 2 Jazzy packages (``rclpy.serialization``, docs/ros2-compat.md).
Both libraries come with the ``ros2`` extra and are imported when first used,
so ``import protocol.ros2`` works in the core install; ``Codec()`` and
``gid_of`` raise ``protocol.extras.MissingExtra`` (with the pip command) there.

Data key expression of a topic (no leading slash on the topic)::

    <domain>/<namespace>/<topic>/<DDS type name>/<RIHS01 type hash>
    0/tb3_0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16...8d2a

The DDS type name of ``pkg/msg/Name`` is ``pkg::msg::dds_::Name_``; the type
hash is REP-2016's RIHS01 (``rosbags``: ``typestore.hash_rihs01``).

Payload: CDR with its 4-byte encapsulation header (``00 01 00 00``:
little-endian), serialised and parsed by ``rosbags`` (a Twist is 52 bytes).

Attachment on every sample: 33 bytes, little-endian::

    int64 sequence number | int64 source timestamp, ns since the Unix epoch |
    uint8 GID length (16) | 16-byte publisher GID           struct "<qqB16s"

rmw_zenoh 0.2.0 to 0.2.3 wrote another attachment: each value after its name,
``"sequence_number" int64 "source_timestamp" int64 "source_gid" bytes`` in
zenoh-ext's serialisation (77 bytes), and their parser throws, uncaught, on
the 33-byte one. ``Attachment.decode`` recognises that layout (``Ros2Error``
reason "attachment_legacy", with the decoded ``legacy`` values), and
``Attachment.encode_legacy`` writes it, so the world can stop such a robot
without sending it bytes that abort its node (``world.ros2plant``).

Liveliness tokens (graph only: ``ros2 node list`` / ``ros2 topic list``; data
flows whenever keys match, tokens or not). A mangled name has every ``/``
written as ``%``; an empty enclave or namespace is ``%``::

    node      @ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>
    endpoint  @ros2_lv/<domain>/<zid>/<nid>/<eid>/MP|MS/<enclave>/<namespace>/<node>/
              <mangled fully qualified topic>/<DDS type>/<type hash>/<qos>

QoS field (``qos_to_keyexpr`` in rmw_zenoh): ``R:D:H,depth:Ds,Dns:Ls,Lns:L,Ls,Lns``
(reliability, durability, history and depth, deadline, lifespan, liveliness);
an empty component is rmw_zenoh's default, e.g. ``::,10:,:,:,,`` is reliable,
volatile, keep-last 10. Reliability 1 = reliable, 2 = best effort; durability
1 = transient local, 2 = volatile; history 1 = keep last, 2 = keep all.

GID: as rmw_zenoh derives it (``Entity`` constructor, ``liveliness_utils.cpp``):
the XXH3-128 hash of the entity's liveliness key, its low 64 bits then its high
64 bits, each little-endian (``memcpy`` of the two ``uint64_t`` halves).

Rejections raise ``Ros2Error`` with a ``reason`` for the caller's counters:
"attachment" (missing, wrong size or GID length), "attachment_legacy" (the
string-keyed attachment of rmw_zenoh 0.2.0-0.2.3), "cdr" (rosbags cannot parse
it, or bytes are left over), "non_finite", "quaternion" (zero norm).
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass
from typing import Any

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_TYPES = {"odom": (ODOMETRY, "odom"), "pose": (POSE_STAMPED, "pose")}        # kind: (type, topic)
CMD_TYPES = {"twist": (TWIST, "cmd_vel"), "twist_stamped": (TWIST_STAMPED, "cmd_vel")}

ADMIN_SPACE = "@ros2_lv"
ATTACHMENT = struct.Struct("<qqB16s")
GID_LEN = 16
QOS_DEFAULT = "::,10:,:,:,,"          # reliable, volatile, keep last 10 (rmw_zenoh's example)
MAX_CDR_PADDING = 3                   # trailing alignment bytes a CDR writer may leave
LEGACY_KEYS = ("sequence_number", "source_timestamp", "source_gid")   # rmw_zenoh 0.2.0-0.2.3
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class Ros2Error(ValueError):
    """Bytes from the ROS side are unusable; ``reason`` classifies them for counters."""

    def __init__(self, message: str, reason: str) -> None:
        super().__init__(message)
        self.reason = reason


# Names and key expressions -------------------------------------------------

def check_namespace(where: str, ns: str) -> str:
    """A ROS namespace without its leading slash (``tb3_0``, ``fleet/tb3_0``); ValueError names ``where``."""
    if not isinstance(ns, str):
        raise ValueError(f"{where}: expected a string, got {ns!r}")
    body = ns[1:] if ns.startswith("/") else ns
    if not body or not all(_NAME.match(part) for part in body.split("/")):
        raise ValueError(f"{where}: {ns!r} is not a ROS namespace (names of letters, digits and '_', "
                         "not starting with a digit, separated by '/')")
    return body


def dds_type_name(msgtype: str) -> str:
    """``geometry_msgs/msg/Twist`` -> ``geometry_msgs::msg::dds_::Twist_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def mangle(name: str) -> str:
    """Every ``/`` as ``%``; an empty name is ``%``."""
    return name.replace("/", "%") if name else "%"


def qos_string(reliable: bool = True, transient_local: bool = False, depth: int = 10) -> str:
    """The QoS field of a token (keep-last ``depth``; other policies rmw_zenoh's defaults)."""
    return f"{'' if reliable else 2}:{1 if transient_local else ''}:,{depth}:,:,:,,"


@dataclass(frozen=True)
class Topic:
    """One ROS topic: ``namespace`` (no leading slash), ``name`` (``cmd_vel``), ``msgtype``, ``type_hash``."""

    namespace: str
    name: str
    msgtype: str
    type_hash: str

    @property
    def fqn(self) -> str:
        """Fully qualified name, ``/tb3_0/cmd_vel``."""
        return f"/{self.namespace}/{self.name}" if self.namespace else f"/{self.name}"

    def key(self, domain: int) -> str:
        """The data key expression."""
        return f"{int(domain)}/{self.fqn[1:]}/{dds_type_name(self.msgtype)}/{self.type_hash}"


def node_token(domain: int, zid: str, nid: int, namespace: str, node: str, enclave: str = "") -> str:
    """Liveliness key of a node (``namespace`` without its leading slash)."""
    ns = mangle("/" + namespace if namespace else "")
    return f"{ADMIN_SPACE}/{int(domain)}/{zid}/{nid}/{nid}/NN/{mangle(enclave)}/{ns}/{node}"


def endpoint_token(domain: int, zid: str, nid: int, eid: int, kind: str, namespace: str, node: str,
                   topic: Topic, qos: str = QOS_DEFAULT, enclave: str = "") -> str:
    """Liveliness key of a publisher (``kind`` "MP") or subscription ("MS")."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"kind: expected MP or MS, got {kind!r}")
    ns = mangle("/" + namespace if namespace else "")
    return (f"{ADMIN_SPACE}/{int(domain)}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/{ns}/{node}/"
            f"{mangle(topic.fqn)}/{dds_type_name(topic.msgtype)}/{topic.type_hash}/{qos}")


def gid_of(token_key: str) -> bytes:
    """16-byte GID of an entity from its liveliness key, as rmw_zenoh derives it: XXH3-128 of the
    key, low 64 bits then high 64 bits, little-endian (``ros2`` extra: ``xxhash``)."""
    try:
        import xxhash
    except ImportError:
        from .extras import require
        require("ros2", "the ROS 2 publisher GID (protocol.ros2.gid_of)")
        raise
    return xxhash.xxh3_128_intdigest(token_key.encode()).to_bytes(GID_LEN, "little")


# Attachment ------------------------------------------------------------------

@dataclass(frozen=True)
class Attachment:
    """sequence (int64), time_ns (source timestamp, ns since the epoch), gid (16 bytes)."""

    sequence: int
    time_ns: int
    gid: bytes

    def encode(self) -> bytes:
        return ATTACHMENT.pack(self.sequence, self.time_ns, GID_LEN, self.gid)

    def encode_legacy(self) -> bytes:
        """The string-keyed attachment of rmw_zenoh 0.2.0-0.2.3 (zenoh-ext serialisation)."""
        from zenoh.ext import Int64, z_serialize

        return z_serialize(("sequence_number", Int64(self.sequence), "source_timestamp", Int64(self.time_ns),
                            "source_gid", bytes(self.gid))).to_bytes()

    @staticmethod
    def decode_legacy(data: bytes) -> "Attachment | None":
        """The values of a string-keyed (rmw_zenoh 0.2.0-0.2.3) attachment, or None if it is not one."""
        if not data or data[0] != len(LEGACY_KEYS[0]) or not data[1:].startswith(LEGACY_KEYS[0].encode()):
            return None
        from zenoh import ZBytes
        from zenoh.ext import Int64, ZDeserializeError, z_deserialize

        try:
            k1, seq, k2, time_ns, k3, gid = z_deserialize(tuple[str, Int64, str, Int64, str, bytes], ZBytes(data))
        except (ZDeserializeError, ValueError, TypeError):
            return None
        if (k1, k2, k3) != LEGACY_KEYS or len(gid) != GID_LEN:
            return None
        return Attachment(int(seq), int(time_ns), bytes(gid))

    @staticmethod
    def decode(data: bytes | None) -> "Attachment":
        if data is None:
            raise Ros2Error("attachment: missing (rmw_zenoh before 0.2.4 sends another layout)", "attachment")
        if len(data) != ATTACHMENT.size:
            legacy = Attachment.decode_legacy(data)
            if legacy is not None:
                raise LegacyAttachment(legacy)
            raise Ros2Error(f"attachment: expected {ATTACHMENT.size} bytes, got {len(data)}", "attachment")
        seq, time_ns, n, gid = ATTACHMENT.unpack(data)
        if n != GID_LEN:
            raise Ros2Error(f"attachment: GID length byte is {n}, expected {GID_LEN}", "attachment")
        return Attachment(seq, time_ns, gid)


class LegacyAttachment(Ros2Error):
    """The sender runs rmw_zenoh 0.2.0-0.2.3 (string-keyed attachment); ``legacy`` holds its values."""

    def __init__(self, legacy: Attachment) -> None:
        super().__init__("attachment: string-keyed, as rmw_zenoh 0.2.0-0.2.3 writes it (this backend needs "
                         "rmw_zenoh >= 0.2.4, whose 33-byte attachment those versions cannot parse)",
                         "attachment_legacy")
        self.legacy = legacy


# Messages --------------------------------------------------------------------

@dataclass(frozen=True)
class Pose2D:
    """A planar pose from Odometry or PoseStamped.

    x, y      position, m, in the message's frame.
    yaw       heading, rad, in (−π, π] (from the quaternion).
    speed     Odometry's twist.linear.x, m/s; None for PoseStamped.
    stamp_ns  header.stamp, ns (the robot's clock).
    """

    x: float
    y: float
    yaw: float
    speed: float | None
    stamp_ns: int


def _finite(where: str, *values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise Ros2Error(f"{where}: must be finite, got {values}", "non_finite")


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Heading (rotation about z) of a quaternion, rad; Ros2Error on a zero quaternion."""
    if qx * qx + qy * qy + qz * qz + qw * qw < 1e-12:
        raise Ros2Error("pose.orientation: zero quaternion", "quaternion")
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


class Codec:
    """CDR of the five message types, through one ``rosbags`` Jazzy typestore (build once per process)."""

    def __init__(self) -> None:
        from .extras import require

        require("ros2", "the ROS 2 codec (protocol.ros2.Codec)")
        from rosbags.typesys import Stores, get_typestore

        self.store = get_typestore(Stores.ROS2_JAZZY)
        self._t = self.store.types

    def type_hash(self, msgtype: str) -> str:
        """``RIHS01_<64 hex>`` of a message type."""
        return self.store.hash_rihs01(msgtype)

    def topic(self, namespace: str, name: str, msgtype: str) -> Topic:
        return Topic(namespace, name, msgtype, self.type_hash(msgtype))

    def _ser(self, msg: Any, msgtype: str) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msgtype))

    def _de(self, payload: bytes, msgtype: str) -> Any:
        try:
            msg = self.store.deserialize_cdr(payload, msgtype)
        except Exception as exc:  # rosbags raises SerdeError, struct.error, UnicodeDecodeError...
            raise Ros2Error(f"{msgtype}: not valid CDR ({exc})", "cdr") from None
        # rosbags ignores trailing bytes; more than alignment padding means a different type
        extra = len(payload) - len(self._ser(msg, msgtype))
        if not 0 <= extra <= MAX_CDR_PADDING:
            raise Ros2Error(f"{msgtype}: {extra} bytes after the message", "cdr")
        return msg

    def _stamp(self, stamp_ns: int):
        return self._t["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000),
                                                      nanosec=int(stamp_ns % 1_000_000_000))

    def _header(self, stamp_ns: int, frame_id: str):
        return self._t["std_msgs/msg/Header"](stamp=self._stamp(stamp_ns), frame_id=frame_id)

    def _twist_msg(self, v: float, omega: float):
        V = self._t["geometry_msgs/msg/Vector3"]
        return self._t[TWIST](linear=V(x=float(v), y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=float(omega)))

    # velocity commands
    def encode_cmd(self, kind: str, v: float, omega: float, stamp_ns: int = 0, frame_id: str = "") -> bytes:
        """CDR of a planar velocity command (``kind`` "twist" | "twist_stamped")."""
        twist = self._twist_msg(v, omega)
        if kind == "twist":
            return self._ser(twist, TWIST)
        msg = self._t[TWIST_STAMPED](header=self._header(stamp_ns, frame_id), twist=twist)
        return self._ser(msg, TWIST_STAMPED)

    def decode_cmd(self, kind: str, payload: bytes) -> tuple[float, float]:
        """(v = linear.x, ω = angular.z) of a Twist / TwistStamped."""
        msgtype = CMD_TYPES[kind][0]
        msg = self._de(payload, msgtype)
        twist = msg if kind == "twist" else msg.twist
        v, w = float(twist.linear.x), float(twist.angular.z)
        _finite(msgtype, v, w)
        return v, w

    # poses
    def encode_pose(self, kind: str, x: float, y: float, yaw: float, speed: float, omega: float,
                    stamp_ns: int, frame_id: str = "odom", child_frame_id: str = "base_footprint") -> bytes:
        """CDR of an Odometry (``kind`` "odom") or PoseStamped ("pose") of a planar pose."""
        P = self._t["geometry_msgs/msg/Pose"]
        pose = P(position=self._t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
                 orientation=self._t["geometry_msgs/msg/Quaternion"](
                     x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))
        header = self._header(stamp_ns, frame_id)
        if kind == "pose":
            return self._ser(self._t[POSE_STAMPED](header=header, pose=pose), POSE_STAMPED)
        import numpy as np

        cov = np.zeros(36)
        msg = self._t[ODOMETRY](
            header=header, child_frame_id=child_frame_id,
            pose=self._t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
            twist=self._t["geometry_msgs/msg/TwistWithCovariance"](twist=self._twist_msg(speed, omega),
                                                                   covariance=cov.copy()))
        return self._ser(msg, ODOMETRY)

    def decode_pose(self, kind: str, payload: bytes) -> Pose2D:
        """The planar pose of an Odometry ("odom") or PoseStamped ("pose") payload."""
        msgtype = POSE_TYPES[kind][0]
        msg = self._de(payload, msgtype)
        pose = msg.pose.pose if kind == "odom" else msg.pose
        p, q = pose.position, pose.orientation
        values = (float(p.x), float(p.y), float(q.x), float(q.y), float(q.z), float(q.w))
        _finite(f"{msgtype}.pose", *values)
        speed = None
        if kind == "odom":
            speed = float(msg.twist.twist.linear.x)
            _finite(f"{msgtype}.twist.linear.x", speed)
        stamp = msg.header.stamp
        return Pose2D(values[0], values[1], yaw_of(*values[2:]), speed,
                      int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec))
