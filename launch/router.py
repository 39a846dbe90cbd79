"""``python -m launch router``: a router-mode Zenoh session for multi-machine runs.

A Python session opened in ``mode: "router"`` routes between the sessions
connected to it (no ``zenohd`` binary needed). Multicast scouting stays off;
every machine names the router's endpoint explicitly.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Sequence

import zenoh


def router_config(listen: Sequence[str], connect: Sequence[str] = (), secure: str | None = None,
                  namespace: str = "formation", robots: int = 0) -> zenoh.Config:
    """Router-mode config (``protocol.zconfig``): multicast scouting off, explicit endpoints;
    with ``secure`` (a certificate directory) mutual TLS as ``router`` and the access-control
    rules of ``launch.secure`` for ``robots`` agents in ``namespace``."""
    from protocol.zconfig import build_config, tls_identity

    if secure is None:
        return build_config("router", listen=list(listen), connect=list(connect))
    from .secure import access_control

    return build_config("router", listen=list(listen), connect=list(connect),
                        tls=tls_identity(secure, "router"), access_control=access_control(namespace, robots))


def serve(listen: Sequence[str], connect: Sequence[str] = (), secure: str | None = None,
          namespace: str = "formation", robots: int = 0) -> int:
    """Route until SIGINT/SIGTERM; returns the exit status (0 on a signal)."""
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        session = zenoh.open(router_config(listen, connect, secure, namespace, robots))
    except (zenoh.ZError, ValueError, OSError) as exc:
        print(f"error: router: cannot open on {', '.join(listen)}: {exc}", file=sys.stderr)
        return 1
    try:
        print(f"router {session.zid()} listening on {', '.join(listen)}"
              + (f", connected to {', '.join(connect)}" if connect else "")
              + "; Ctrl-C to stop", flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
    print("router stopped", flush=True)
    return 0
