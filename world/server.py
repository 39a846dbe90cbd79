"""The world's zenoh side: one thin object between the session and the stepper.

``WorldLink`` declares (key expressions from ``protocol.keys``):
    publishers     {ns}/agent/{i}/obs (express), {ns}/world/state, {ns}/formation,
                   {ns}/viewer/record (DROP, low priority: the world never waits for a viewer;
                   encoded only while a subscriber matches, see ``viewers``)
    subscribers    {ns}/agent/*/cmd (FIFO), liveliness {ns}/alive/agent/* (FIFO, history)
    queryable      {ns}/formation, answered with the formation in force
    token          {ns}/alive/world (declared by ``announce``)
Channel receivers are drained by daemon pump threads (blocking ``recv`` releases
the GIL; no zenoh call and no blocking inside a zenoh callback) into one queue
that ``poll`` reads. Queries are answered inside ``poll`` so the stepper never
sees them. Nothing here knows the physics.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

import zenoh

from protocol.keys import Keys


def _pump(tag: str, receiver: Any, out: "queue.Queue[tuple[str, Any]]") -> None:
    try:
        while True:
            out.put((tag, receiver.recv()))
    except Exception:  # the channel closes with the session
        return


class WorldLink:
    """Publish observations/state/formation, and poll commands and liveliness events."""

    def __init__(self, session: "zenoh.Session", keys: Keys, n_robots: int):
        self.session, self.keys = session, keys
        self._inbox: "queue.Queue[tuple[str, Any]]" = queue.Queue()
        self._formation: bytes | None = None
        # BLOCK, not zenoh's default DROP: a DROP put waits only ~1 ms for room in the
        # send queue, and on a loaded machine (or through a router) observations were
        # lost and lockstep steps timed out. Viewers' world state may be dropped.
        block = zenoh.CongestionControl.BLOCK
        self._obs = [session.declare_publisher(keys.obs(i), express=True, congestion_control=block)
                     for i in range(n_robots)]
        self._state = session.declare_publisher(keys.world_state, express=True)
        self._form = session.declare_publisher(keys.formation, congestion_control=block)
        self._record = session.declare_publisher(keys.viewer_record, congestion_control=zenoh.CongestionControl.DROP,
                                                 priority=zenoh.Priority.DATA_LOW)
        self._cmds = session.declare_subscriber(keys.all_cmds, zenoh.handlers.FifoChannel(4096))
        self._live = session.liveliness().declare_subscriber(
            keys.all_alive_agents, zenoh.handlers.FifoChannel(1024), history=True)
        self._queries = session.declare_queryable(keys.formation, zenoh.handlers.FifoChannel(256))
        self._token = None
        self.threads = [threading.Thread(target=_pump, args=(tag, rx, self._inbox), daemon=True,
                                         name=f"world-{tag}")
                        for tag, rx in (("cmd", self._cmds), ("live", self._live), ("query", self._queries))]
        for t in self.threads:
            t.start()

    def join(self, timeout: float = 3.0) -> bool:
        """After the session is closed: wait for the pump threads; True if all ended."""
        import time

        deadline = time.monotonic() + timeout
        for t in self.threads:
            t.join(max(0.0, deadline - time.monotonic()))
        return not any(t.is_alive() for t in self.threads)

    def announce(self) -> None:
        """Declare the world's liveliness token."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.alive_world)

    def publish_formation(self, payload: bytes) -> None:
        """Put a new formation and answer later queries with it."""
        self._formation = payload
        self._form.put(payload)

    def publish_observation(self, agent_id: int, payload: bytes) -> None:
        self._obs[agent_id].put(payload)

    def publish_state(self, payload: bytes) -> None:
        self._state.put(payload)

    @property
    def viewers(self) -> bool:
        """A subscriber matches {ns}/viewer/record (0.5 µs: checked before encoding a line)."""
        return bool(self._record.matching_status.matching)

    def publish_record(self, payload: bytes) -> None:
        """A record line for viewers (dropped, never waited for, under congestion)."""
        self._record.put(payload)

    def poll(self, timeout: float) -> tuple[str, Any, Any] | None:
        """Next event, or None after ``timeout`` s.

        ("cmd", key, payload bytes) | ("join", key, None) | ("leave", key, None).
        """
        try:
            tag, item = self._inbox.get(timeout=max(0.0, timeout)) if timeout > 0 else self._inbox.get_nowait()
        except queue.Empty:
            return None
        if tag == "query":
            key = str(item.key_expr)
            self._answer(item)
            return ("query", key, None)
        if tag == "live":
            kind = "join" if item.kind == zenoh.SampleKind.PUT else "leave"
            return (kind, str(item.key_expr), None)
        return ("cmd", str(item.key_expr), item.payload.to_bytes())

    def _answer(self, query: Any) -> None:
        # A querier that has gone (or a reply the session refuses) must not end the run.
        try:
            if self._formation is not None:
                query.reply(self.keys.formation, self._formation)
        except Exception as exc:
            import sys
            print(f"world: formation query not answered: {exc}", file=sys.stderr, flush=True)
        finally:
            query.drop()
