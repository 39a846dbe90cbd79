"""``python -m launch view``: watch a run live in Foxglove (or Lichtblick) over WebSocket.

    python -m launch view [--connect EP ...] [--namespace NS] [--port 8765] [--host 127.0.0.1]
                          [--client] [--secure CERT_DIR]

A read-only Zenoh node (``protocol.node``): it subscribes to what the world
publishes for viewers — every record line on ``{ns}/viewer/record``
(``protocol.messages.RecordLine``), ``{ns}/world/state`` and the formation
(``{ns}/formation``, put on change and queried on arrival) — and watches the
world's liveliness token. It publishes, declares and answers nothing, so it cannot
slow or change the run: the world sends record lines with congestion control DROP
(never waiting for a viewer) and only while one subscribes.

It serves the Foxglove WebSocket protocol (``foxglove.start_server``, subprotocol
``foxglove.sdk.v1``) with the same channels as the run's ``run.mcap``: the
record lines go through the same ``world.foxglove_channels.RunChannels``. Open
``ws://HOST:PORT`` in Foxglove (Open connection -> Foxglove WebSocket) and import
the shipped layout (``viewing/foxglove_layout.json``).

It may start before the world (it waits, saying so) or attach to a run already
going, here or through a router on another machine (``--connect``, ``--client``).
It runs at a lower CPU priority (``--nice``) and draws at most ``--max-rate`` step
rows per wall-clock second (default 30, a display's pace: a lockstep run steps
faster than anyone watches, and every row drawn costs the run's two cores CPU).
The newest row wins; rows in between are counted, not drawn (the run's
``run.mcap`` has them all); events are all drawn, in order, each after the row
before it;
a late joiner asks for the formation in force and misses only the events before
it came (e.g. the time to formation). When no record lines arrive (an older world,
or lines dropped under congestion) the world state still moves the robots (rows
without commands). When the world leaves, it waits for the next run.

Exit status: 0 on SIGINT/SIGTERM; 1 the WebSocket port cannot be bound (in use) or
the Zenoh session cannot be opened; 2 bad command line.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any, Sequence

EXIT_OK, EXIT_ERROR, EXIT_USAGE = 0, 1, 2
DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
WAIT_NOTE_S = 10.0     # s between "waiting for a world" lines
STATE_FALLBACK = 2     # world-state steps without a record line before rows come from the state
LOG_FIRST = 10         # log lines per rejection reason
POLL_EVERY_ROW_S = 0.005   # --max-rate 0: how often the record lines are read


def say(msg: str) -> None:
    print(f"view: {msg}", file=sys.stderr, flush=True)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    from protocol.node import add_transport_arguments

    p = argparse.ArgumentParser(
        prog="python -m launch view", description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Exit status: 0 stopped by SIGINT/SIGTERM, 1 the port is in use or Zenoh cannot be "
               "opened, 2 bad command line.")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765; 0: any free port)")
    p.add_argument("--nice", type=int, default=10,
                   help="lower this process's CPU priority by N (default 10: the run's processes come "
                        "first; a viewer that falls behind draws only the newest row)")
    p.add_argument("--max-rate", type=float, default=30.0, metavar="HZ",
                   help="draw at most HZ step rows per wall second, the newest first (default 30; "
                        "0: every row). Events are always drawn")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default 127.0.0.1; 0.0.0.0 serves other machines)")
    add_transport_arguments(p, connect_help=f"the world's endpoint or a router (default {DEFAULT_CONNECT}); "
                                            "repeatable")
    args = p.parse_args(argv)
    if not 0 <= args.port < 65536:
        p.error(f"--port: expected 0..65535, got {args.port}")
    if not args.max_rate >= 0 or args.max_rate == float("inf"):
        p.error(f"--max-rate: expected a rate >= 0 (0: every row), got {args.max_rate}")
    return args


class LiveView:
    """Record lines, world states and formations in; Foxglove channels out (one Context).

    Not thread-safe: the viewer's loop calls it. Counts what it had to reject.
    Step rows are paced: ``offer`` queues the newest, ``draw_due`` draws it once
    ``1 / max_rate`` s have passed since the last drawn row (``max_rate`` 0: at once).
    """

    def __init__(self, context: Any, max_rate: float = 0.0) -> None:
        self.context = context
        self.gap = 1.0 / max_rate if max_rate > 0 else 0.0
        self.pending = None           # the newest step RecordLine not drawn yet
        self.next_draw = 0.0          # time.monotonic() from which the next row may be drawn
        self.channels = None          # RunChannels of the current run (made at its first line)
        self.rejected: dict[str, int] = {}
        self.skipped = 0              # step rows not drawn because a newer one was queued
        self.ended = False            # the world of the current channels has left
        self.world_up = False         # the world's liveliness token is there
        self.last_step: int | None = None     # the last row drawn
        self.last_record_step: int | None = None
        self._formations: dict[int, Any] = {}

    def reject(self, reason: str, detail: str) -> None:
        n = self.rejected[reason] = self.rejected.get(reason, 0) + 1
        if n <= LOG_FIRST or n % 1000 == 0:
            say(f"rejected ({reason}): {detail}" + (f" [{n} so far]" if n > LOG_FIRST else ""))

    def _ensure(self, origin_ns: int, radius: float, obstacles=()) -> Any:
        if self.channels is None:
            import numpy as np

            from world.foxglove_channels import RunChannels

            self.channels = RunChannels(self.context, origin_ns, radius, np.array(obstacles, float).reshape(-1, 3))
            for version, deltas in self._formations.items():
                self.channels.set_formation(version, deltas)
        return self.channels

    def new_run(self) -> None:
        """The world (re)appeared: start the channels' state afresh at its first line."""
        if self.channels is not None:
            for ch in [self.channels.tf, self.channels.poses, self.channels.scene, self.channels.events,
                       self.channels.metrics, *self.channels.robots]:
                ch.close()
        self.channels = None
        self.pending = None   # a row of the run that ended
        self.last_step = self.last_record_step = None
        self._formations = {}
        self.ended = False

    def formation(self, data: bytes) -> None:
        from protocol.codec import decode
        from protocol.messages import Formation, ProtocolError

        try:
            f = decode(data, expect=Formation)
        except ProtocolError as exc:
            self.reject(exc.reason, f"formation: {exc}")
            return
        self._formations[f.version] = f.deltas
        if self.channels is not None:
            self.channels.set_formation(f.version, f.deltas)

    def decode_record(self, data: bytes):
        """The RecordLine in ``data``, or None (counted)."""
        from protocol.codec import decode
        from protocol.messages import ProtocolError, RecordLine

        try:
            return decode(data, expect=RecordLine)
        except ProtocolError as exc:
            self.reject(exc.reason, f"record line: {exc}")
            return None

    def offer(self, line) -> None:
        """A step row: it replaces a queued one (counted as skipped)."""
        self.skipped += self.pending is not None
        self.pending = line
        step = line.body.get("step")
        if isinstance(step, int):   # record lines are arriving: no rows from the world state
            self.last_record_step = step

    def draw_due(self, now: float, force: bool = False) -> None:
        """Draw the queued row if its time has come (or ``force``: before an event)."""
        if self.pending is not None and (force or now >= self.next_draw):
            line, self.pending = self.pending, None
            self.next_draw = now + self.gap
            self.record(line)

    def record(self, line) -> None:
        """Draw one decoded RecordLine."""
        body = line.body
        if line.stream != "event":
            step = body.get("step")
            if not isinstance(step, int):
                self.reject("field", "record line: a row without an integer step")
                return
            self.last_record_step = step
            if self.last_step is not None and step <= self.last_step:
                return  # already drawn from the world state
        try:
            self._ensure(line.origin_ns, line.collision_radius, line.obstacles).line(line.stream, body)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            self.reject("field", f"record line ({line.stream}): {exc!r}")
            return
        if line.stream != "event":
            self.last_step = body["step"]

    def handle(self, tag: str, item: Any, *, node: Any, keys: Any, url: str) -> None:
        """A liveliness change of the world or a formation (put or reply)."""
        from protocol.node import appeared, payload, reply_payload

        if tag == "world":
            if appeared(item) and not self.world_up:
                self.world_up = True
                if self.ended:   # a new run: its steps start again at 0
                    self.new_run()
                node.query_async("formation-reply", keys.formation)
                say(f"world is up; streaming to {url}")
            elif not appeared(item) and self.world_up:
                self.world_up, self.ended = False, True
                say(f"the world left after step {self.last_step}; waiting for the next run")
        elif tag == "formation":
            self.formation(payload(item))
        elif tag == "formation-reply":
            data = reply_payload(item)
            if data is not None:
                self.formation(data)

    def world_state(self, data: bytes) -> None:
        """A row from the world state when record lines have stopped arriving."""
        from protocol.codec import decode
        from protocol.messages import ProtocolError, WorldState

        try:
            ws = decode(data, expect=WorldState)
        except ProtocolError as exc:
            self.reject(exc.reason, f"world state: {exc}")
            return
        behind = self.last_record_step is None or ws.step - self.last_record_step > STATE_FALLBACK
        if not behind or (self.last_step is not None and ws.step <= self.last_step):
            return
        now = time.monotonic()
        if now < self.next_draw:
            self.skipped += 1
            return
        self.next_draw = now + self.gap
        origin = time.time_ns() - int(round(ws.t * 1e9))
        row = {"step": ws.step, "t": ws.t, "states": [list(s) for s in ws.states], "commands": None,
               "compute_ms": None, "fallback": [], "formation_version": max(self._formations, default=0)}
        self._ensure(origin, 0.2).line("step", row)
        self.last_step = ws.step


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    import foxglove

    from protocol.keys import Keys
    from protocol.node import Node, NodeError, StopSignal, Transport, exit_process, payload
    from protocol.zconfig import ZConfigError
    from protocol.keys import KeyExprError

    try:
        transport = Transport.from_args(args, identity="viewer", default_connect=[DEFAULT_CONNECT])
    except (ZConfigError, KeyExprError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    keys = Keys(transport.namespace)
    if args.nice > 0:
        import os

        os.nice(args.nice)
    stop = StopSignal()
    context = foxglove.Context()
    try:
        server = foxglove.start_server(name="formation-runtime", host=args.host, port=args.port,
                                       context=context)
    except RuntimeError as exc:
        print(f"error: view: cannot serve the Foxglove WebSocket on {args.host}:{args.port}: {exc}. "
              "Is another viewer running? Pick another port with --port.", file=sys.stderr)
        return EXIT_ERROR
    url = f"ws://{args.host}:{server.port}"
    say(f"serving {url} (Foxglove: Open connection -> Foxglove WebSocket -> {url}; "
        f"layout: viewing/foxglove_layout.json)")
    view = LiveView(context, args.max_rate)
    node = Node(transport, "view", open_timeout=30.0, should_stop=stop.is_set)
    try:
        node.open()
    except NodeError as exc:
        server.stop()
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    with node:
        # Record lines and world states are polled at display pace (no thread wakes per
        # message, on the cores the run needs); liveliness and formations come through the inbox.
        records = node.subscribe_polled(keys.viewer_record, size=4096)
        states = node.subscribe_polled(keys.world_state, size=64)
        node.subscribe("formation", keys.formation)
        node.watch_liveliness("world", keys.alive_world)
        # launch --view starts the agents once this line is out (launch.runner.VIEWER_READY)
        say(f"subscribed to {keys.namespace}/viewer/record, world/state, formation ({transport.describe()}); "
            f"waiting for a world on {keys.alive_world}")
        next_note = time.monotonic() + WAIT_NOTE_S
        period = view.gap if view.gap > 0 else POLL_EVERY_ROW_S

        def poll() -> None:
            for sample in node.drain(records):
                line = view.decode_record(payload(sample))
                if line is None:
                    continue
                if line.stream == "step" and view.gap > 0:
                    view.offer(line)
                else:   # an event (after the row before it), or every row (--max-rate 0)
                    view.draw_due(time.monotonic(), force=True)
                    view.record(line)
            for sample in node.drain(states):
                view.world_state(payload(sample))
            view.draw_due(time.monotonic())

        while not stop.is_set():
            ev = node.next(period)
            poll()   # before a liveliness change or a formation: what came before it
            if ev is not None:
                view.handle(*ev, node=node, keys=keys, url=url)
            elif not view.world_up and time.monotonic() >= next_note:
                say(f"still waiting for a world on {keys.alive_world} via {', '.join(transport.connect)} "
                    "(start a run, or check --connect and --namespace)")
                next_note = time.monotonic() + WAIT_NOTE_S
    server.stop()
    if view.rejected:
        say(f"rejected {sum(view.rejected.values())} messages: {view.rejected}")
    if view.skipped:
        say(f"{view.skipped} step rows not drawn (--max-rate {args.max_rate:g}, or the viewer fell behind; "
            "run.mcap has every row)")
    say("stopped")
    return exit_process(EXIT_OK, node)


if __name__ == "__main__":
    sys.exit(main())
