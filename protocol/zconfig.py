"""A ``zenoh.Config`` from (mode, listen endpoints, connect endpoints, lease).

Defaults are loopback-safe (docs/zenoh.md §1): multicast scouting off, and the
session listens only on the endpoints given (none by default, instead of all
interfaces). The world listens on ``DEFAULT_ENDPOINT``; agents connect to it.
Endpoints are plain configuration (``tcp/HOST:PORT``, ``tls/HOST:PORT``...), so
the same processes run across machines.

Connect retries are shortened (first retry after 200 ms, at most every 1 s) so
an agent started before the world, or left behind by a world that restarts,
connects within about a second.

On loopback (every endpoint on 127.0.0.1, ``localhost`` or ``[::1]``, the
default of a run on one machine) ``scouting/delay`` is 0: a peer's open then
returns at once instead of waiting zenoh's 500 ms for peers to scout (measured:
502 ms against 2 ms per open, docs/benchmarks.md). Nothing is lost by it: the
world waits for every agent's liveliness token, which an agent declares after its
subscriptions, and an agent queries the formation again when the world appears.
Across machines the delay keeps zenoh's default, so a session reaches its remote
peers before it declares.

``lease_ms`` sets ``transport/link/tx/lease``: a frozen peer is seen gone
after about this long (zenoh's default is 10 000 ms).
"""

from __future__ import annotations

import json
from typing import Iterable, Mapping

SESSION_MODES = ("peer", "client", "router")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_LEASE_MS = 3000


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that was free a moment ago (the one place that picks ports)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class ZConfigError(ValueError):
    """A transport setting is unusable; the message names it."""


def check_endpoint(where: str, endpoint: str) -> str:
    """``endpoint`` if it looks like ``proto/address`` (e.g. ``tcp/127.0.0.1:7447``)."""
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise ZConfigError(f"{where}: expected an endpoint like tcp/127.0.0.1:7447, got {endpoint!r}")
    proto, _, address = endpoint.partition("/")
    if not proto or not address or any(c.isspace() for c in endpoint):
        raise ZConfigError(f"{where}: expected an endpoint like tcp/127.0.0.1:7447, got {endpoint!r}")
    return endpoint


def is_loopback(endpoint: str) -> bool:
    """``endpoint`` names a loopback address (``tcp/127.0.0.1:7447``, ``tls/localhost:1``, ``tcp/[::1]:7``)."""
    host = endpoint.partition("/")[2].rpartition(":")[0].strip("[]")
    return host == "localhost" or host == "::1" or host.startswith("127.")


def tls_identity(directory, name: str) -> dict[str, str]:
    """The PEM files of identity ``name`` in a certificate directory (``launch.secure``):
    ``ca.pem``, ``<name>.pem``, ``<name>-key.pem``; ``ZConfigError`` names a missing one."""
    from pathlib import Path

    d = Path(directory).resolve()
    files = {"ca": d / "ca.pem", "cert": d / f"{name}.pem", "key": d / f"{name}-key.pem"}
    for path in files.values():
        if not path.is_file():
            raise ZConfigError(f"--secure: {path} is missing")
    return {k: str(v) for k, v in files.items()}


def build_config(mode: str = "peer", listen: Iterable[str] = (), connect: Iterable[str] = (),
                 lease_ms: int | None = DEFAULT_LEASE_MS, tls: Mapping[str, str] | None = None,
                 access_control: Mapping | None = None):
    """The zenoh.Config of a session (imports zenoh lazily).

    tls             {"ca", "cert", "key"}: PEM files of the run's CA and of this process's
                    identity, used for both listening and connecting, mutual TLS on
                    (``launch.secure``).
    access_control  the ``access_control`` section of a router (``launch.secure``).
    """
    import zenoh

    if mode not in SESSION_MODES:
        raise ZConfigError(f"mode: expected one of {SESSION_MODES}, got {mode!r}")
    listen = [check_endpoint("listen", e) for e in listen]
    connect = [check_endpoint("connect", e) for e in connect]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen + connect and all(is_loopback(e) for e in listen + connect):
        conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("connect/retry", "{period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2}")
    if lease_ms is not None:
        if isinstance(lease_ms, bool) or not isinstance(lease_ms, int) or lease_ms < 100:
            raise ZConfigError(f"lease_ms: expected an integer >= 100, got {lease_ms!r}")
        conf.insert_json5("transport/link/tx/lease", str(lease_ms))
    if tls is not None:
        conf.insert_json5("transport/link/tls", json.dumps({
            "root_ca_certificate": tls["ca"], "enable_mtls": True,
            "listen_certificate": tls["cert"], "listen_private_key": tls["key"],
            "connect_certificate": tls["cert"], "connect_private_key": tls["key"],
        }))
    if access_control is not None:
        conf.insert_json5("access_control", json.dumps(dict(access_control)))
    return conf
