"""The process skeleton: transport options, one Zenoh session, its inbox, liveliness, stop.

Every process of the runtime (world, agents, the launcher's watch, the router,
viewers, robot backends) is a short main in the shape of zenoh-python's
examples (``z_sub.py``: parse, ``with zenoh.open(conf) as session``, declare,
loop, leave)::

    stop = StopSignal()
    transport = Transport.from_args(args, identity="agent-3", default_connect=[endpoint])
    with Node(transport, "agent 3") as node:
        node.subscribe("obs", keys.obs(3))
        commands = node.publisher(keys.cmd(3))
        node.token(keys.alive_agent(3))
        while not stop.is_set():
            event = node.next(0.25)          # (tag, sample) or None
            ...
    return exit_process(0, node)

What it takes care of, once for every process (docs/zenoh.md §3):
- **Loopback-safe configuration** (``protocol.zconfig.build_config``): multicast
  scouting off, explicit endpoints; ``--client`` and ``--secure`` (mutual TLS as
  this process's identity) make the process a client of a router.
- **One inbox.** Every subscription, liveliness watch, queryable and
  asynchronous query delivers into one queue that the main loop reads with
  ``next``, through zenoh-python's indirect callback (a Python thread of zenoh's
  per declaration, blocked until an item comes; it only puts the item in the
  queue). Nothing else runs inside a zenoh callback (the docs disallow zenoh
  calls and blocking there), and the loop sees events in the order they arrived.
- **Clean shutdown.** Leaving the ``with`` block closes the session (a process
  with an open session hangs at exit), which ends the callback threads;
  ``exit_process`` then leaves through ``os._exit`` only if one is still
  alive (a thread inside zenoh at interpreter shutdown aborts the process with
  "exception not rethrown", or hangs it: they are not daemon threads).
- **Stop.** ``StopSignal`` turns SIGINT/SIGTERM into an event the loop polls;
  the loop finishes what it is doing and leaves.

zenoh is imported here and in ``protocol.zconfig`` only; the rest of the
project sees samples through the small accessors at the end (``payload``,
``key``, ``appeared``).
"""

from __future__ import annotations

import argparse
import os
import queue
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import zenoh

from .keys import DEFAULT_NAMESPACE, check_namespace
from .zconfig import DEFAULT_LEASE_MS, ZConfigError, build_config, check_endpoint, tls_identity

THREAD_JOIN_S = 3.0   # how long leaving a node waits for its callback threads
SESSION_CLOSE_S = 5.0   # how long leaving a node waits for zenoh's session close


class NodeError(RuntimeError):
    """A session cannot be opened (or a declaration fails); the message says where and why."""


# ----------------------------------------------------------------- options
def add_transport_arguments(parser: argparse.ArgumentParser, *, listen_help: str | None = None,
                            connect_help: str | None = None) -> None:
    """Add the transport options every process shares:
    ``--listen EP`` and ``--connect EP`` (repeatable), ``--client``, ``--secure CERT_DIR``,
    ``--lease-ms MS``, ``--namespace NS``."""
    g = parser.add_argument_group("transport (Zenoh)")
    g.add_argument("--listen", action="append", default=[], metavar="EP",
                   help=listen_help or "endpoint to listen on, e.g. tcp/127.0.0.1:7447; repeatable")
    g.add_argument("--connect", action="append", default=[], metavar="EP",
                   help=connect_help or "endpoint to connect to (a router or the world); repeatable")
    g.add_argument("--client", action="store_true",
                   help="a Zenoh client of the router(s) at --connect, listening nowhere (hosts that "
                        "reach each other only through a router: peers there exchange nothing)")
    g.add_argument("--secure", metavar="CERT_DIR",
                   help="secure profile: a client of the router at --connect over mutual TLS with this "
                        "process's certificate from CERT_DIR (launch.secure); listens nowhere")
    g.add_argument("--lease-ms", type=int, metavar="MS",
                   help=f"Zenoh link lease: a frozen peer is seen gone after about this long "
                        f"(default: the scenario's network.lease_ms, else {DEFAULT_LEASE_MS})")
    g.add_argument("--namespace", metavar="NS",
                   help=f"key-expression namespace of the run (default: the scenario's, else "
                        f"{DEFAULT_NAMESPACE!r})")


@dataclass(frozen=True)
class Transport:
    """How one process reaches the others: everything its Zenoh session needs.

    mode            "peer" | "client" | "router".
    listen/connect  endpoints (``tcp/127.0.0.1:7447``, ``tls/host:port``, ...).
    tls             {"ca", "cert", "key"} PEM files of this process's identity (mutual TLS).
    lease_ms        ``transport/link/tx/lease``.
    namespace       the run's key-expression namespace.
    access_control  a router's ACL section (``launch.secure``).
    handshake_ms    ``transport/unicast/open_timeout``: a handshake that does not complete in
                    this long is retried (None: zenoh's default).
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    tls: Mapping[str, str] | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    namespace: str = DEFAULT_NAMESPACE
    access_control: Mapping[str, Any] | None = field(default=None, compare=False)
    handshake_ms: int | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace, *, identity: str, default_listen: Sequence[str] = (),
                  default_connect: Sequence[str] = (), lease_ms: int | None = None,
                  namespace: str | None = None) -> "Transport":
        """The transport of the options of ``add_transport_arguments``.

        ``identity``: this process's certificate name under ``--secure`` (``world``,
        ``agent-3``, ``viewer``...). ``default_*``, ``lease_ms``, ``namespace``: the
        scenario's values, used where the option is absent. Raises ``ZConfigError``
        naming the option.
        """
        listen = tuple(check_endpoint("--listen", e) for e in (args.listen or default_listen))
        connect = tuple(check_endpoint("--connect", e) for e in (args.connect or default_connect))
        ns = check_namespace(args.namespace or namespace or DEFAULT_NAMESPACE)
        lease = args.lease_ms if args.lease_ms is not None else (lease_ms or DEFAULT_LEASE_MS)
        if args.secure or args.client:
            flag = "--secure" if args.secure else "--client"
            if not args.connect:
                raise ZConfigError(f"{flag}: needs --connect (the router)")
            tls = tls_identity(args.secure, identity) if args.secure else None
            return cls("client", (), connect, tls, lease, ns)
        return cls("peer", listen, connect, None, lease, ns)

    def zenoh_config(self) -> "zenoh.Config":
        conf = build_config(self.mode, listen=self.listen, connect=self.connect, lease_ms=self.lease_ms,
                            tls=self.tls, access_control=self.access_control)
        if self.handshake_ms is not None:
            conf.insert_json5("transport/unicast/open_timeout", str(int(self.handshake_ms)))
        return conf

    def describe(self) -> str:
        """One line for logs: mode and endpoints."""
        parts = [self.mode + (" (mutual TLS)" if self.tls else "")]
        if self.listen:
            parts.append("listen " + ", ".join(self.listen))
        if self.connect:
            parts.append("connect " + ", ".join(self.connect))
        return "; ".join(parts)


# ----------------------------------------------------------------- stop
class StopSignal:
    """SIGINT/SIGTERM as an event the main loop polls (installed on construction).

    ``signum`` is the first signal received; ``count`` how many arrived (a second
    one lets a caller escalate).

    The handler takes no lock. A ``threading.Event().set()`` in it deadlocks when a
    second signal lands while the first handler is inside ``set`` (or while the main
    thread is inside the event's ``wait``): the event's lock is not reentrant. That
    happens: a launcher killed with SIGKILL sends each child its death signal once
    per thread of the launcher (``PR_SET_PDEATHSIG``, ``launch.processes``). So the
    handler only assigns attributes and writes a byte to a non-blocking socket pair
    that ``wait`` selects on (the self-pipe pattern).
    """

    def __init__(self, signals: Iterable[int] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self._stopped = False
        self.signum: int | None = None
        self.count = 0
        self._wake_r, self._wake_w = socket.socketpair()
        for end in (self._wake_r, self._wake_w):
            end.setblocking(False)
        self._wakers: list[Callable[[], Any]] = []
        for s in signals:
            signal.signal(s, self._on_signal)

    def on_set(self, wake: Callable[[], Any]) -> None:
        """Also call ``wake()`` when the signal is set (at once if it already is), e.g. a
        ``Node``'s ``wake`` so that a loop blocked in ``next`` sees the stop now rather than
        at its timeout. It runs inside the signal handler: it must take no lock
        (``queue.SimpleQueue.put`` is documented as safe there)."""
        self._wakers.append(wake)
        if self._stopped:
            wake()

    def _on_signal(self, signum, _frame) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum
        self.set()

    def set(self) -> None:
        """Stop without a signal (e.g. the run ended); safe in a signal handler."""
        if not self._stopped:
            self._stopped = True
            try:
                self._wake_w.send(b"\0")
            except OSError:  # full (cannot be, one byte) or closed: the flag is set anyway
                pass
            for wake in tuple(self._wakers):
                try:
                    wake()
                except Exception:  # a waker must not break a signal handler; the flag is set
                    pass

    def is_set(self) -> bool:
        return self._stopped

    def wait(self, timeout: float) -> bool:
        """Sleep up to ``timeout`` s, waking at once on a stop; True if stopped."""
        if not self._stopped:
            try:
                select.select([self._wake_r], [], [], max(0.0, timeout))
            except (OSError, ValueError):  # closed: fall back to a plain sleep
                time.sleep(max(0.0, timeout))
        return self._stopped

    def close(self) -> None:
        for end in (self._wake_r, self._wake_w):
            end.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass


# ----------------------------------------------------------------- node
class Node:
    """One process's Zenoh session, its declarations and its inbox (a context manager).

    ``name`` is for log lines. Opening retries for up to ``open_timeout`` s (0:
    once), giving up early when ``should_stop()`` turns true; ``NodeError`` when it cannot.
    """

    def __init__(self, transport: Transport, name: str, *, open_timeout: float = 0.0,
                 should_stop: Callable[[], bool] = lambda: False) -> None:
        self.transport, self.name = transport, name
        self._open_timeout, self._should_stop = open_timeout, should_stop
        self.session: "zenoh.Session | None" = None
        self._inbox: "queue.SimpleQueue[tuple[str, Any]]" = queue.SimpleQueue()
        self._declared: list[Any] = []      # kept referenced until close (a dropped channel subscriber is undeclared)
        self._threads: list[threading.Thread] = []
        self.clean = True                   # False once leaving found a callback thread still alive

    # -- life
    def __enter__(self) -> "Node":
        return self if self.session is not None else self.open()

    def open(self) -> "Node":
        """Open the session (``with`` does it too); ``NodeError`` when it cannot be opened."""
        conf = self.transport.zenoh_config()
        deadline = time.monotonic() + self._open_timeout
        while True:
            try:
                self.session = zenoh.open(conf)
                return self
            except Exception as exc:
                if time.monotonic() >= deadline or self._should_stop():
                    raise NodeError(f"{self.name}: cannot open a Zenoh session ({self.transport.describe()}): "
                                    f"{exc}. Is the port in use, or the router/world not running?") from None
                conf = self.transport.zenoh_config()   # a Config is consumed by zenoh.open
                time.sleep(0.2)

    def __exit__(self, *_exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the session (undeclaring everything) and join the callback threads. A close that has
        not returned after ``SESSION_CLOSE_S`` is left behind (logged; ``clean`` turns False,
        so that ``exit_process`` leaves at once): a process on its way out must not hang
        in the middleware, least of all one that drives robots."""
        if self.session is not None:
            session, self.session = self.session, None

            def close_session() -> None:
                try:
                    session.close()
                except Exception as exc:  # zenoh #2492: a harmless error on close
                    print(f"{self.name}: error closing the session: {exc}", file=sys.stderr, flush=True)

            closer = threading.Thread(target=close_session, daemon=True, name=f"{self.name}-close")
            closer.start()
            closer.join(SESSION_CLOSE_S)
            if closer.is_alive():
                print(f"{self.name}: the Zenoh session did not close within {SESSION_CLOSE_S:g} s; "
                      "leaving without it", file=sys.stderr, flush=True)
                self._declared.clear()
                self.clean = False
                return
        self._declared.clear()
        deadline = time.monotonic() + THREAD_JOIN_S
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        self.clean = not any(t.is_alive() for t in self._threads)

    # -- declarations
    def _into_inbox(self, tag: str, declare: Callable[[Any], Any]) -> Any:
        """``declare(handler)`` with a handler that puts each item into the inbox as
        ``(tag, item)``; returns what ``declare`` returned.

        The handler is zenoh-python's indirect callback: a Python thread of zenoh's that
        blocks in its channel until an item comes (or the declaration ends with the
        session) and calls ``SimpleQueue.put`` (C, no lock of ours). Not a channel and a
        pump of our own: a channel's ``recv`` wakes every 100 ms to check for signals and
        takes the GIL to do so (zenoh-python ``src/handlers.rs``, CHECK_SIGNALS_INTERVAL).
        Three such pumps in each of 100 agents woke 3,000 times a second on two cores and
        cut into every controller call. The thread is found by what it adds to
        ``threading.enumerate()`` (zenoh starts it before ``declare`` returns) and joined
        on ``close``."""
        inbox = self._inbox
        before = set(threading.enumerate())
        declared = declare(zenoh.handlers.Callback(lambda item: inbox.put((tag, item)), indirect=True))
        started = [t for t in threading.enumerate() if t not in before]
        for t in started:
            t.name = f"{self.name}-{tag}"
        self._threads = [t for t in self._threads if t.is_alive()] + started
        return declared

    def subscribe(self, tag: str, key: str) -> None:
        """Samples on ``key`` arrive in the inbox as ``(tag, sample)``, in order, all of them
        (a consumer that wants only the newest takes the last one it drained)."""
        self._declared.append(self._into_inbox(tag, lambda h: self.session.declare_subscriber(key, h)))

    def subscribe_polled(self, key: str, size: int = 4096) -> Any:
        """A subscription read by ``drain`` instead of the inbox: samples wait in a ring of
        the newest ``size`` and no thread wakes for them. For a consumer that looks a few
        times a second at a stream that comes faster (a viewer at display pace): each
        sample through the inbox wakes a Python thread, on cores the run needs."""
        sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(size))
        self._declared.append(sub)
        return sub

    @staticmethod
    def drain(sub: Any, limit: int = 100_000) -> list[Any]:
        """The samples waiting on a ``subscribe_polled`` subscription, oldest first."""
        out = []
        try:
            while len(out) < limit:
                sample = sub.try_recv()
                if sample is None:
                    break
                out.append(sample)
        except Exception:  # the session closed
            pass
        return out

    def watch_liveliness(self, tag: str, key: str, history: bool = True) -> None:
        """Liveliness tokens matching ``key`` arrive as ``(tag, sample)``: ``appeared(sample)``
        is True on a join, False on a leave (clean undeclare, crash, or lease expiry)."""
        self._declared.append(self._into_inbox(
            tag, lambda h: self.session.liveliness().declare_subscriber(key, h, history=history)))

    def queryable(self, tag: str, key: str) -> None:
        """Queries on ``key`` arrive as ``(tag, query)``; answer with ``answer``."""
        self._declared.append(self._into_inbox(tag, lambda h: self.session.declare_queryable(key, h)))

    def publisher(self, key: str, *, express: bool = True, block: bool = True):
        """A publisher on ``key``. ``block``: congestion control BLOCK (a message the
        receiver must get, e.g. an observation or a command: zenoh's default DROP waits
        only ~1 ms for room and loses it under load); False: DROP (for viewers)."""
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key, express=express, congestion_control=cc)
        self._declared.append(pub)
        return pub

    def token(self, key: str):
        """Declare a liveliness token on ``key`` (undeclared when the node closes)."""
        tok = self.session.liveliness().declare_token(key)
        self._declared.append(tok)
        return tok

    def query(self, key: str, timeout: float = 1.0) -> list[bytes]:
        """Payloads of the OK replies to a query on ``key`` (blocking up to ``timeout`` s).
        A network error gives an empty list (logged), never an exception."""
        try:
            return [r.ok.payload.to_bytes() for r in self.session.get(key, timeout=timeout) if r.ok is not None]
        except Exception as exc:
            print(f"{self.name}: query {key} failed: {exc}", file=sys.stderr, flush=True)
            return []

    def query_async(self, tag: str, key: str, timeout: float = 1.0) -> None:
        """Send a query on ``key``; its replies arrive as ``(tag, reply)``; ``reply_payload``
        gives an OK reply's bytes (None for an error reply). Never blocks the loop."""
        try:
            self._into_inbox(tag, lambda h: self.session.get(key, h, timeout=timeout))
        except Exception as exc:
            print(f"{self.name}: query {key} failed: {exc}", file=sys.stderr, flush=True)

    def answer(self, query: Any, key: str, payload: bytes | None) -> None:
        """Reply ``payload`` on ``key`` to a query from ``queryable`` (nothing if None), then
        finish the query. A querier that has gone does not raise here."""
        try:
            if payload is not None:
                query.reply(key, payload)
        except Exception as exc:
            print(f"{self.name}: query on {key} not answered: {exc}", file=sys.stderr, flush=True)
        finally:
            query.drop()

    def new_timestamp(self):
        return self.session.new_timestamp()

    def routers_connected(self) -> bool:
        """True while this session is connected to at least one router."""
        return bool(self.session.info.routers_zid())

    # -- the loop's input
    def next(self, timeout: float) -> tuple[str, Any] | None:
        """The next ``(tag, item)`` of any declaration, or None after ``timeout`` s."""
        try:
            if timeout <= 0:
                return self._inbox.get_nowait()
            return self._inbox.get(timeout=timeout)
        except queue.Empty:
            return None

    def next_nowait(self) -> tuple[str, Any] | None:
        return self.next(0.0)

    def wake(self) -> None:
        """Put a ``("wake", None)`` event into the inbox: ``next`` returns at once. Safe in a
        signal handler (``SimpleQueue.put`` takes no lock a handler could deadlock on);
        ``StopSignal.on_set(node.wake)`` makes a stop end a blocked ``next``."""
        self._inbox.put(("wake", None))


def exit_process(code: int, nodes: "Node | Iterable[Node]" = ()) -> int:
    """``code``, to return from ``main``; or leave at once through ``os._exit(code)`` when a
    node's callback thread is still alive (it would abort or hang the interpreter's shutdown)."""
    nodes = [nodes] if isinstance(nodes, Node) else list(nodes)
    if all(n.clean for n in nodes):
        return code
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


# ----------------------------------------------------------------- samples
def payload(sample: Any) -> bytes:
    """A sample's payload bytes."""
    return sample.payload.to_bytes()


def key(sample: Any) -> str:
    """A sample's (or query's) key expression."""
    return str(sample.key_expr)


def appeared(sample: Any) -> bool:
    """True for a liveliness join (PUT), False for a leave (DELETE)."""
    return sample.kind == zenoh.SampleKind.PUT


def reply_payload(reply: Any) -> bytes | None:
    """An OK query reply's payload, None for an error reply."""
    return None if reply.ok is None else reply.ok.payload.to_bytes()
