"""The process skeleton's options (protocol.node.Transport), without opening a session."""

from __future__ import annotations

import argparse
import time

import pytest

from protocol.node import Transport, add_transport_arguments
from protocol.zconfig import ZConfigError


def parse(*argv):
    p = argparse.ArgumentParser()
    add_transport_arguments(p)
    return p.parse_args(list(argv))


def test_defaults_come_from_the_scenario_values_given():
    t = Transport.from_args(parse(), identity="world", default_listen=["tcp/127.0.0.1:7000"],
                            lease_ms=1500, namespace="run1")
    assert (t.mode, t.listen, t.connect, t.lease_ms, t.namespace) == \
        ("peer", ("tcp/127.0.0.1:7000",), (), 1500, "run1")


def test_options_override_the_scenario():
    t = Transport.from_args(parse("--listen", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2",
                                  "--lease-ms", "900", "--namespace", "x"),
                            identity="world", default_listen=["tcp/127.0.0.1:7000"], lease_ms=1500)
    assert (t.listen, t.connect, t.lease_ms, t.namespace) == (("tcp/127.0.0.1:1",), ("tcp/127.0.0.1:2",), 900, "x")


def test_client_listens_nowhere_and_needs_a_router():
    t = Transport.from_args(parse("--client", "--connect", "tcp/127.0.0.1:2"), identity="agent-0",
                            default_listen=["tcp/127.0.0.1:7000"])
    assert (t.mode, t.listen) == ("client", ())
    with pytest.raises(ZConfigError, match="--client: needs --connect"):
        Transport.from_args(parse("--client"), identity="agent-0")


def test_secure_names_the_missing_certificate(tmp_path):
    with pytest.raises(ZConfigError, match="agent-3.pem is missing|ca.pem is missing"):
        Transport.from_args(parse("--secure", str(tmp_path), "--connect", "tls/127.0.0.1:2"), identity="agent-3")


def test_a_bad_endpoint_names_the_option():
    with pytest.raises(ZConfigError, match="--connect"):
        Transport.from_args(parse("--connect", "nowhere"), identity="world")


def test_a_polled_subscription_keeps_the_newest_in_order_and_wakes_no_thread():
    import threading
    import time

    from protocol.node import Node
    from protocol.zconfig import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    node = Node(Transport.from_args(parse("--listen", ep), identity="viewer"), "test")
    with node:
        threads = threading.active_count()
        sub = node.subscribe_polled("t/polled", size=3)
        assert threading.active_count() == threads and node.drain(sub) == []
        pub = node.publisher("t/polled")
        for i in range(5):
            pub.put(str(i).encode())
        deadline = time.monotonic() + 5
        got = []
        while len(got) < 3 and time.monotonic() < deadline:
            got += [s.payload.to_bytes() for s in node.drain(sub)]
            time.sleep(0.02)
        assert got == [b"2", b"3", b"4"]          # the ring's newest three, oldest first
        assert node.next(0.05) is None            # nothing went through the inbox
    assert node.drain(sub) == []                  # a closed session drains nothing, raises nothing


def test_a_session_close_that_hangs_is_left_behind_and_the_node_is_not_clean(monkeypatch):
    import threading
    import time

    import protocol.node as node_mod
    from protocol.node import Node

    class Hanging:
        released = threading.Event()

        def close(self):
            self.released.wait(30)

    monkeypatch.setattr(node_mod, "SESSION_CLOSE_S", 0.2)
    node = Node(Transport.from_args(parse(), identity="world"), "test")
    node.session = Hanging()
    start = time.monotonic()
    node.close()
    assert time.monotonic() - start < 2.0 and node.session is None and node.clean is False
    Hanging.released.set()


_BURST_CHILD = r'''
import queue
import signal
from protocol.node import StopSignal
stop = StopSignal()
inbox = queue.Queue()
print("ready", flush=True)
while not stop.is_set():          # the world's loop: an inbox read, then a stop poll
    try:
        inbox.get(timeout=0.001)
    except queue.Empty:
        pass
    stop.wait(0.001)
# The rest of the burst may still be arriving: the interpreter's shutdown restores the
# default handlers, so ignore them from here (the processes leave through exit_process).
signal.signal(signal.SIGTERM, signal.SIG_IGN)
print("stopped", stop.count, flush=True)
'''


def test_a_burst_of_stop_signals_stops_the_loop_and_never_deadlocks_it():
    """A launcher killed with SIGKILL sends each child SIGTERM once per launcher thread
    (PR_SET_PDEATHSIG): signals land inside the handler of the one before. A handler that
    took a lock (``threading.Event.set``) hung the world in ~15 % of such bursts."""
    import os
    import signal
    import subprocess
    import sys

    from tests.support import REPO, env

    for _ in range(8):
        child = subprocess.Popen([sys.executable, "-c", _BURST_CHILD], stdout=subprocess.PIPE, text=True,
                                 cwd=REPO, env=env())
        try:
            assert child.stdout.readline().strip() == "ready"
            for _ in range(300):
                os.kill(child.pid, signal.SIGTERM)
            out, _ = child.communicate(timeout=5)
        finally:
            child.kill()
            child.wait()
        assert child.returncode == 0 and out.startswith("stopped"), out


def test_a_stop_wakes_a_waiting_thread_at_once():
    import threading

    from protocol.node import StopSignal

    stop = StopSignal(signals=())
    woke = []
    waiter = threading.Thread(target=lambda: woke.append((stop.wait(30.0), time.monotonic())))
    waiter.start()
    time.sleep(0.05)
    asked = time.monotonic()
    stop.set()
    waiter.join(5)
    assert woke and woke[0][0] is True and woke[0][1] - asked < 1.0
    assert stop.is_set() and stop.wait(0.0) and stop.signum is None
