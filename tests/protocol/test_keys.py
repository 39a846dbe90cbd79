"""Key expressions and the zenoh config builder."""

import json

import pytest

from protocol.keys import Keys, KeyExprError
from protocol.zconfig import ZConfigError, build_config


def test_keys_derive_from_the_namespace():
    k = Keys("run7")
    assert k.obs(3) == "run7/agent/3/obs"
    assert k.cmd(3) == "run7/agent/3/cmd"
    assert k.all_cmds == "run7/agent/*/cmd"
    assert k.world_state == "run7/world/state"
    assert k.formation == "run7/formation"
    assert k.alive_agent(3) == "run7/alive/agent/3"
    assert k.alive_world == "run7/alive/world"
    assert Keys().obs(0) == "formation/agent/0/obs"


def test_agent_ids_are_parsed_back_strictly():
    k = Keys()
    assert k.agent_of_cmd("formation/agent/12/cmd") == 12
    assert k.agent_of_token("formation/alive/agent/4") == 4
    for bad in ("formation/agent/x/cmd", "formation/agent/01/cmd", "other/agent/1/cmd",
                "formation/agent/1/obs", "formation/agent//cmd"):
        assert k.agent_of_cmd(bad) is None


@pytest.mark.parametrize("ns", ["", "a/*", "a//b", "a b", "x/**", "$x"])
def test_bad_namespaces_are_rejected(ns):
    with pytest.raises(KeyExprError, match="namespace"):
        Keys(ns)


def test_default_config_is_loopback_safe():
    conf = build_config(listen=["tcp/127.0.0.1:7000"], connect=["tcp/127.0.0.1:7001"], lease_ms=1000)
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7000"]
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7001"]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1000
    assert json.loads(build_config().get_json("listen/endpoints")) == []


def test_bad_transport_settings_name_the_field():
    with pytest.raises(ZConfigError, match="mode"):
        build_config(mode="satellite")
    with pytest.raises(ZConfigError, match="connect"):
        build_config(connect=["127.0.0.1:7447"])
    with pytest.raises(ZConfigError, match="lease_ms"):
        build_config(lease_ms=5)
