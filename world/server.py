"""The world's side of the wire: one thin object between its ``Node`` and the stepper.

``WorldLink`` declares on the world's node (``protocol.node``; key expressions
from ``protocol.keys``):
    publishers     {ns}/agent/{i}/obs (express, BLOCK), {ns}/world/state (DROP: for viewers),
                   {ns}/formation (BLOCK), {ns}/viewer/record (DROP: the world never waits for a
                   viewer; a line is encoded only while a subscriber matches, see ``viewers``)
    subscribers    {ns}/agent/*/cmd (FIFO), liveliness {ns}/alive/agent/* (FIFO, history)
    queryable      {ns}/formation, answered with the formation in force
    token          {ns}/alive/world (declared by ``announce``)
Queries are answered inside ``poll`` so the stepper never sees them. Nothing
here knows the physics, and the stepper never sees zenoh.
"""

from __future__ import annotations

from typing import Any

from protocol.keys import Keys
from protocol.node import Node, appeared, key, payload


class WorldLink:
    """Publish observations/state/formation, and poll commands and liveliness events."""

    def __init__(self, node: Node, keys: Keys, n_robots: int):
        self.node, self.keys = node, keys
        self._formation: bytes | None = None
        self._announced = False
        # BLOCK, not zenoh's default DROP: a DROP put waits only ~1 ms for room in the
        # send queue, and on a loaded machine (or through a router) observations were
        # lost and lockstep steps timed out. Viewers' world state may be dropped.
        self._obs = [node.publisher(keys.obs(i)) for i in range(n_robots)]
        self._state = node.publisher(keys.world_state, block=False)
        self._form = node.publisher(keys.formation, express=False)
        self._record = node.publisher(keys.viewer_record, block=False)
        node.subscribe("cmd", keys.all_cmds)
        node.watch_liveliness("live", keys.all_alive_agents)
        node.queryable("query", keys.formation)

    def announce(self) -> None:
        """Declare the world's liveliness token (once)."""
        if not self._announced:
            self.node.token(self.keys.alive_world)
            self._announced = True

    def publish_formation(self, data: bytes) -> None:
        """Put a new formation and answer later queries with it."""
        self._formation = data
        self._form.put(data)

    def publish_observation(self, agent_id: int, data: bytes) -> None:
        self._obs[agent_id].put(data)

    def publish_state(self, data: bytes) -> None:
        self._state.put(data)

    @property
    def viewers(self) -> bool:
        """A subscriber matches {ns}/viewer/record (0.5 µs: checked before encoding a line)."""
        return bool(self._record.matching_status.matching)

    def publish_record(self, data: bytes) -> None:
        """A record line for viewers (dropped, never waited for, under congestion)."""
        self._record.put(data)

    def poll(self, timeout: float) -> tuple[str, str, Any] | None:
        """Next event, or None after ``timeout`` s.

        ("cmd", key, payload bytes) | ("join", key, None) | ("leave", key, None) | ("query", key, None).
        """
        event = self.node.next(timeout)
        if event is None:
            return None
        tag, item = event
        if tag == "query":
            asked = key(item)   # before the answer: a finished query has no key any more
            self.node.answer(item, self.keys.formation, self._formation)
            return ("query", asked, None)
        if tag == "live":
            return ("join" if appeared(item) else "leave", key(item), None)
        return ("cmd", key(item), payload(item))
