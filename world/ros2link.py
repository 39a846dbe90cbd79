"""One ROS 2 node on Zenoh as rmw_zenoh makes it: a client session of the robots' router.

Thin transport only (the format is ``protocol.ros2``; zenoh itself is in
``protocol.node``): ``RosNode`` opens its own Zenoh session in client mode (``rmw_zenohd`` disables peer brokering, so a
plain Zenoh program must be a client of it, with an explicit endpoint,
multicast scouting off), declares the node's liveliness token, and for every
publisher / subscription its ``MP`` / ``MS`` token. Publishers put CDR with the
33-byte attachment (sequence number, source time, GID); subscriptions reach
the node's inbox, whose reader thread stamps each sample's arrival (the pose's
age, and staleness, are measured from it); ``drain()`` takes what has arrived.
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Any, Callable

from protocol import ros2
from protocol.node import Node, Transport, payload
from protocol.zconfig import DEFAULT_LEASE_MS

INBOX = 8192  # samples queued between two drains at most (the oldest are dropped first)


class RosPublisher:
    """A ROS publisher: ``put(cdr)`` adds the attachment with the next sequence number
    (``legacy=True``: in the string-keyed layout of rmw_zenoh 0.2.0-0.2.3)."""

    def __init__(self, publisher: Any, gid: bytes, clock_ns: Callable[[], int] = time.time_ns) -> None:
        self._pub, self.gid, self._clock_ns = publisher, gid, clock_ns
        self.sequence = 0

    def put(self, payload: bytes, legacy: bool = False) -> None:
        self.sequence += 1
        att = ros2.Attachment(self.sequence, self._clock_ns(), self.gid)
        self._pub.put(payload, attachment=att.encode_legacy() if legacy else att.encode())


class RosNode:
    """``with RosNode(router, domain, namespace, name) as node:`` declare, loop, leave.

    router     the robots' router endpoint (``tcp/HOST:7447``).
    namespace  the node's ROS namespace without the leading slash ("" for none).
    One ``protocol.node.Node`` (its own session, a client of the router); a reader
    thread takes its inbox as it fills and stamps each sample's arrival.
    """

    def __init__(self, router: str, domain: int, namespace: str, name: str, lease_ms: int = DEFAULT_LEASE_MS,
                 clock: Callable[[], float] = time.monotonic):
        self.router, self.domain, self.namespace, self.name = router, int(domain), namespace, name
        self._node = Node(Transport(mode="client", connect=(router,), lease_ms=lease_ms), f"ros2 {name}")
        self._clock = clock
        # append/popleft are thread-safe; bounded: only the newest samples matter
        self._inbox: collections.deque = collections.deque(maxlen=INBOX)
        self._arrived = threading.Event()
        self._reader: threading.Thread | None = None
        self._closing = threading.Event()
        self._eid = 0
        self.zid = ""

    def __enter__(self) -> "RosNode":
        return self if self._reader is not None else self.open()

    def open(self) -> "RosNode":
        """Open the session and declare the node's token (``with`` does it too); NodeError when it cannot."""
        self._node.open()
        self.zid = str(self._node.session.zid())
        self._node.token(ros2.node_token(self.domain, self.zid, 0, self.namespace, self.name))
        self._reader = threading.Thread(target=self._read, daemon=True, name=f"ros2-{self.name}-reader")
        self._reader.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._closing.set()
        self._node.close()
        if self._reader is not None:
            self._reader.join(2.0)

    @property
    def clean(self) -> bool:
        """False when a callback thread was left inside zenoh (see ``protocol.node.exit_process``)."""
        return self._node.clean

    def _read(self) -> None:
        while not self._closing.is_set():
            event = self._node.next(0.2)
            if event is None:
                continue
            (tag, sample), arrival = event, self._clock()
            att = sample.attachment
            self._inbox.append((tag, payload(sample), None if att is None else att.to_bytes(), arrival))
            self._arrived.set()

    def _endpoint(self, kind: str, topic: ros2.Topic, qos: str) -> str:
        self._eid += 1
        key = ros2.endpoint_token(self.domain, self.zid, 0, self._eid, kind, self.namespace, self.name, topic, qos)
        self._node.token(key)
        return key

    def publisher(self, topic: ros2.Topic, qos: str = ros2.QOS_DEFAULT) -> RosPublisher:
        """A publisher on ``topic`` (reliable: congestion control BLOCK, express)."""
        token = self._endpoint("MP", topic, qos)
        return RosPublisher(self._node.publisher(topic.key(self.domain), express=True, block=True),
                            ros2.gid_of(token))

    def subscribe(self, topic: ros2.Topic, tag: Any, qos: str = ros2.QOS_DEFAULT) -> None:
        """Queue every sample on ``topic`` as ``(tag, payload, attachment | None, arrival)``."""
        self._endpoint("MS", topic, qos)
        self._node.subscribe(tag, topic.key(self.domain))

    def drain(self) -> list[tuple[Any, bytes, bytes | None, float]]:
        """Everything that arrived since the last call, oldest first."""
        self._arrived.clear()
        out = []
        while True:
            try:
                out.append(self._inbox.popleft())
            except IndexError:
                return out

    def wait(self, timeout: float) -> bool:
        """Until a sample is queued or ``timeout`` s have passed; True if one is."""
        return bool(self._inbox) or self._arrived.wait(timeout)
