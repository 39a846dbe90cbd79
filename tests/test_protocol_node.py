"""The process skeleton's options (protocol.node.Transport), without opening a session."""

from __future__ import annotations

import argparse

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
