"""One ROS 2 node on Zenoh as rmw_zenoh makes it: a client session of the robots' router.

Thin transport only (the format is ``protocol.ros2``): ``RosNode`` opens its
own Zenoh session in client mode (``rmw_zenohd`` disables peer brokering, so a
plain Zenoh program must be a client of it, with an explicit endpoint,
multicast scouting off), declares the node's liveliness token, and for every
publisher / subscription its ``MP`` / ``MS`` token. Publishers put CDR with the
33-byte attachment (sequence number, source time, GID); subscriptions are Zenoh
callbacks that only stamp the arrival time and queue the bytes (no Zenoh call,
no blocking inside a callback); ``drain()`` takes what has arrived.

To be ported onto ``protocol.node.Node`` (issue 8) when it lands: the shape is
already one ``with`` block per process.
"""

from __future__ import annotations

import collections
import time
from typing import Any, Callable

from protocol import ros2
from protocol.zconfig import build_config

INBOX = 8192  # samples queued between two drains at most (the oldest are dropped first)


class RosPublisher:
    """A ROS publisher: ``put(cdr)`` adds the attachment with the next sequence number."""

    def __init__(self, publisher: Any, gid: bytes, clock_ns: Callable[[], int] = time.time_ns) -> None:
        self._pub, self.gid, self._clock_ns = publisher, gid, clock_ns
        self.sequence = 0

    def put(self, payload: bytes) -> None:
        self.sequence += 1
        self._pub.put(payload, attachment=ros2.Attachment(self.sequence, self._clock_ns(), self.gid).encode())


class RosNode:
    """``with RosNode(router, domain, namespace, name) as node:`` declare, loop, leave.

    router     the robots' router endpoint (``tcp/HOST:7447``).
    namespace  the node's ROS namespace without the leading slash ("" for none).
    """

    def __init__(self, router: str, domain: int, namespace: str, name: str, lease_ms: int | None = None):
        self.router, self.domain, self.namespace, self.name = router, int(domain), namespace, name
        self.lease_ms = lease_ms
        self._session: Any = None
        self._declared: list[Any] = []
        # append/popleft are thread-safe; bounded: only the newest samples matter
        self._inbox: collections.deque = collections.deque(maxlen=INBOX)
        self._eid = 0
        self.zid = ""

    def __enter__(self) -> "RosNode":
        import zenoh

        conf = build_config("client", connect=[self.router], lease_ms=self.lease_ms)
        self._session = zenoh.open(conf)
        self.zid = str(self._session.zid())
        self._token(ros2.node_token(self.domain, self.zid, 0, self.namespace, self.name))
        return self

    def __exit__(self, *exc: Any) -> None:
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:  # the session may be closing already
                pass
        self._declared.clear()
        if self._session is not None:
            self._session.close()
            self._session = None

    def _token(self, key: str) -> None:
        self._declared.append(self._session.liveliness().declare_token(key))

    def _endpoint(self, kind: str, topic: ros2.Topic, qos: str) -> str:
        self._eid += 1
        key = ros2.endpoint_token(self.domain, self.zid, 0, self._eid, kind, self.namespace, self.name, topic, qos)
        self._token(key)
        return key

    def publisher(self, topic: ros2.Topic, qos: str = ros2.QOS_DEFAULT) -> RosPublisher:
        """A publisher on ``topic`` (reliable: congestion control BLOCK, express)."""
        import zenoh

        token = self._endpoint("MP", topic, qos)
        pub = self._session.declare_publisher(topic.key(self.domain), express=True,
                                              congestion_control=zenoh.CongestionControl.BLOCK)
        self._declared.append(pub)
        return RosPublisher(pub, ros2.gid_of(token))

    def subscribe(self, topic: ros2.Topic, tag: Any, qos: str = ros2.QOS_DEFAULT,
                  clock: Callable[[], float] = time.monotonic) -> None:
        """Queue every sample on ``topic`` as ``(tag, payload, attachment | None, arrival)``."""
        self._endpoint("MS", topic, qos)
        inbox = self._inbox

        def on_sample(sample: Any) -> None:
            att = sample.attachment
            inbox.append((tag, sample.payload.to_bytes(), None if att is None else att.to_bytes(), clock()))

        self._declared.append(self._session.declare_subscriber(topic.key(self.domain), on_sample))

    def drain(self) -> list[tuple[Any, bytes, bytes | None, float]]:
        """Everything that arrived since the last call, oldest first."""
        out = []
        while True:
            try:
                out.append(self._inbox.popleft())
            except IndexError:
                return out

    def wait(self, timeout: float) -> bool:
        """Sleep up to ``timeout`` s or until a sample is queued; True if one is."""
        deadline = time.monotonic() + timeout
        while not self._inbox and time.monotonic() < deadline:
            time.sleep(0.002)
        return bool(self._inbox)
