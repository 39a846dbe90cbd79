"""Watch the run's liveliness tokens from the launcher.

The launcher joins the run as a Zenoh **client** connected to the world's
endpoint (or a router): a client sees every token its peer or router knows,
whereas a non-listening peer would see only the world's own token. It declares
nothing and publishes nothing; it only subscribes to ``{ns}/alive/**``.
Open it only after every child has been started (never fork with a session open).
"""

from __future__ import annotations

import threading
from typing import Iterable

import zenoh


def client_config(connect: Iterable[str], tls: dict | None = None) -> zenoh.Config:
    """Loopback-safe client config (``protocol.zconfig``): no scouting, explicit endpoints;
    ``tls``: the launcher's identity in the secure profile."""
    from protocol.zconfig import build_config

    conf = build_config("client", listen=(), connect=list(connect), tls=tls)
    # A handshake that does not complete within 2 s is retried (the port may
    # belong to something that is not a Zenoh peer while the world failed).
    conf.insert_json5("transport/unicast/open_timeout", "2000")
    return conf


class AliveWatch:
    """Tracks which ``{ns}/alive/...`` tokens exist now and which were ever seen.

    Names are the key suffixes: ``"world"``, ``"agent/3"``.
    """

    def __init__(self, session: zenoh.Session, namespace: str) -> None:
        self._prefix = f"{namespace}/alive/"
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self.alive: set[str] = set()
        self.seen: set[str] = set()
        self._sub = session.liveliness().declare_subscriber(
            f"{namespace}/alive/**", self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if not key.startswith(self._prefix):
            return
        name = key[len(self._prefix):]
        with self._changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
                self.seen.add(name)
            else:
                self.alive.discard(name)
            self._changed.notify_all()

    def snapshot(self) -> tuple[set[str], set[str]]:
        with self._lock:
            return set(self.alive), set(self.seen)

    def wait_change(self, timeout: float) -> None:
        with self._changed:
            self._changed.wait(timeout)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # the session may already be closing
            pass


def open_session(connect: Iterable[str], deadline: float, should_stop=lambda: False,
                 tls: dict | None = None) -> zenoh.Session | None:
    """Open the client session, retrying while the world is still starting.

    Returns None when ``deadline`` (a ``time.monotonic()`` value) passes or
    ``should_stop()`` turns true first.
    """
    import time

    endpoints = list(connect)
    while True:
        try:
            return zenoh.open(client_config(endpoints, tls))
        except zenoh.ZError:
            if time.monotonic() >= deadline or should_stop():
                return None
            time.sleep(0.2)
