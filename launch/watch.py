"""Watch the run's liveliness tokens from the launcher.

The launcher joins the run as a Zenoh **client** connected to the world's
endpoint (or a router): a client sees every token its peer or router knows,
whereas a non-listening peer would see only the world's own token. It declares
nothing and publishes nothing; it only watches ``{ns}/alive/**`` (``protocol.node``).
Open it only after every child has been started (never fork with a session open).
"""

from __future__ import annotations

from typing import Callable, Iterable

from protocol.node import Node, NodeError, Transport, appeared, key

HANDSHAKE_MS = 2000   # a handshake that does not complete is retried (the port may belong to
                      # something that is not a Zenoh peer while the world failed)


def launcher_transport(connect: Iterable[str], tls: dict | None = None) -> Transport:
    """Loopback-safe client transport; ``tls``: the launcher's identity in the secure profile."""
    return Transport("client", (), tuple(connect), tls, handshake_ms=HANDSHAKE_MS)


def open_watch(connect: Iterable[str], deadline: float, should_stop: Callable[[], bool] = lambda: False,
               tls: dict | None = None, name: str = "launch") -> Node | None:
    """The launcher's client node, retrying while the world is still starting; None when
    ``deadline`` (a ``time.monotonic()`` value) passes or ``should_stop()`` turns true first."""
    import time

    node = Node(launcher_transport(connect, tls), name, open_timeout=max(0.0, deadline - time.monotonic()),
                should_stop=should_stop)
    try:
        return node.open()
    except NodeError:
        return None


class AliveWatch:
    """Tracks which ``{ns}/alive/...`` tokens exist now and which were ever seen.

    Names are the key suffixes: ``"world"``, ``"agent/3"``.
    """

    def __init__(self, node: Node, namespace: str) -> None:
        self.node = node
        self._prefix = f"{namespace}/alive/"
        self.alive: set[str] = set()
        self.seen: set[str] = set()
        node.watch_liveliness("alive", f"{namespace}/alive/**")

    def _apply(self, event) -> None:
        _tag, sample = event
        name = key(sample)
        if not name.startswith(self._prefix):
            return
        name = name[len(self._prefix):]
        if appeared(sample):
            self.alive.add(name)
            self.seen.add(name)
        else:
            self.alive.discard(name)

    def _drain(self) -> None:
        while (event := self.node.next_nowait()) is not None:
            self._apply(event)

    def snapshot(self) -> tuple[set[str], set[str]]:
        self._drain()
        return set(self.alive), set(self.seen)

    def wait_change(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for a token to appear or leave."""
        event = self.node.next(timeout)
        if event is not None:
            self._apply(event)
            self._drain()
