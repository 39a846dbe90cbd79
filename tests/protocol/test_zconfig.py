"""Session configuration: on loopback a peer opens at once; across machines zenoh's scouting delay stays."""

from __future__ import annotations

import time

import pytest

from protocol.zconfig import build_config, free_port, is_loopback


@pytest.mark.parametrize("endpoint, loopback", [
    ("tcp/127.0.0.1:7447", True), ("tls/localhost:7447", True), ("tcp/[::1]:7447", True),
    ("tcp/127.0.1.1:1", True), ("tcp/0.0.0.0:7447", False), ("tcp/10.0.0.1:7447", False),
    ("tls/robot.local:7447", False),
])
def test_loopback_endpoints_are_recognised(endpoint, loopback):
    assert is_loopback(endpoint) is loopback


def test_the_scouting_delay_is_zero_on_loopback_only():
    assert build_config("peer", connect=["tcp/127.0.0.1:7447"]).get_json("scouting/delay") == "0"
    assert build_config("peer", listen=["tcp/0.0.0.0:7447"]).get_json("scouting/delay") == "null"
    assert build_config("peer", listen=["tcp/127.0.0.1:1"], connect=["tcp/10.0.0.2:7447"]
                        ).get_json("scouting/delay") == "null"


def test_a_loopback_peer_connects_and_receives_without_the_delay():
    import zenoh

    port = free_port()
    got = []
    with zenoh.open(build_config("peer", listen=[f"tcp/127.0.0.1:{port}"])) as world:
        world.declare_subscriber("t/x", lambda s: got.append(bytes(s.payload)))
        start = time.monotonic()
        with zenoh.open(build_config("peer", connect=[f"tcp/127.0.0.1:{port}"])) as agent:
            opened = time.monotonic() - start
            pub = agent.declare_publisher("t/x")
            deadline = time.monotonic() + 5
            while not got and time.monotonic() < deadline:
                pub.put(b"hello")
                time.sleep(0.02)
    assert got and got[0] == b"hello"
    assert opened < 5.0    # a broken connect would block on retries; the speed is a benchmark's
