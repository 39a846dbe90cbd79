"""``python -m launch router``: a router-mode Zenoh session for multi-machine runs.

A Python session opened in ``mode: "router"`` routes between the sessions
connected to it (no ``zenohd`` binary needed). Multicast scouting stays off;
every machine names the router's endpoint explicitly.
"""

from __future__ import annotations

import sys
from typing import Sequence

from protocol.node import Node, NodeError, StopSignal, Transport, exit_process
from protocol.zconfig import tls_identity


def router_transport(listen: Sequence[str], connect: Sequence[str] = (), secure: str | None = None,
                     namespace: str = "formation", robots: int = 0) -> Transport:
    """Router-mode transport: explicit endpoints; with ``secure`` (a certificate directory)
    mutual TLS as ``router`` and the access-control rules of ``launch.secure`` for ``robots``
    agents in ``namespace``."""
    if secure is None:
        return Transport("router", tuple(listen), tuple(connect))
    from .secure import access_control

    return Transport("router", tuple(listen), tuple(connect), tls_identity(secure, "router"),
                     namespace=namespace, access_control=access_control(namespace, robots))


def serve(listen: Sequence[str], connect: Sequence[str] = (), secure: str | None = None,
          namespace: str = "formation", robots: int = 0) -> int:
    """Route until SIGINT/SIGTERM; returns the exit status (0 on a signal, 1 if it cannot open)."""
    stop = StopSignal()
    try:
        node = Node(router_transport(listen, connect, secure, namespace, robots), "router").open()
    except (NodeError, ValueError, OSError) as exc:
        print(f"error: router: cannot open on {', '.join(listen)}: {exc}", file=sys.stderr)
        return 1
    with node:
        print(f"router {node.session.zid()} listening on {', '.join(listen)}"
              + (f", connected to {', '.join(connect)}" if connect else "")
              + "; Ctrl-C to stop", flush=True)
        while not stop.wait(0.2):
            pass
    print("router stopped", flush=True)
    return exit_process(0, node)
