"""Codec: every message round-trips; every bad-input class is rejected by name."""

import math

import msgpack
import pytest

from protocol.codec import MAX_PAYLOAD_BYTES, SCHEMA_VERSION, decode, encode
from protocol.messages import MAX_NEIGHBORS, MAX_OBSTACLES
from protocol.messages import (Command, Formation, NeighborCorrection, ObservedNeighbor, ObservedObstacle,
                               Observation, ProtocolError, WorldState)

OBS = Observation(agent_id=2, step=7, t=0.7, own_speed=2.5,
                  neighbors=(ObservedNeighbor(0, (1.5, -2.0), 0.3, 2.4),
                             ObservedNeighbor(4, (-3.0, 0.25), -3.1, 0.0)),
                  formation_version=1)
CMD = Command(agent_id=2, step=7, omega=0.1, accel=-0.2, omega_ref=0.05, accel_ref=-0.1,
              omega_corr=0.05, accel_corr=-0.1,
              neighbor_corrections=(NeighborCorrection(0, 0.01, 0.02),), compute_ms=1.25,
              in_formation=True)
STATE = WorldState(step=3, t=0.3, ids=(0, 1), states=((0.0, 1.0, 0.5, 2.5), (-1.0, 2.0, -0.1, 2.4)))
FORM = Formation(version=2, name="line", deltas=((0.0, 5.0), (5.0, 0.0)), use_reference=False)


@pytest.mark.parametrize("message", [OBS, CMD, STATE, FORM, Observation(0, 0, 0.0, 1.0)])
def test_every_message_round_trips(message):
    assert decode(encode(message)) == message
    assert decode(encode(message), expect=type(message)) == message


def raw(message, **changes):
    body = msgpack.unpackb(encode(message))
    body.update(changes)
    return msgpack.packb(body)


def reject(data, reason, words, expect=None):
    with pytest.raises(ProtocolError) as info:
        decode(data, expect=expect)
    assert info.value.reason == reason
    for w in words:
        assert w in str(info.value)


def test_malformed_msgpack_is_rejected():
    reject(b"\xc1\xff\x00", "malformed", ["payload"])
    reject(encode(CMD) + b"\x00", "malformed", ["payload"])
    reject(msgpack.packb([1, 2, 3]), "malformed", ["map"])
    reject(msgpack.packb(msgpack.ExtType(5, b"x")), "malformed", ["extension"])


def test_wrong_schema_version_is_rejected():
    reject(raw(CMD, schema=SCHEMA_VERSION + 1), "schema", ["schema"])
    body = msgpack.unpackb(encode(CMD))
    del body["schema"]
    reject(msgpack.packb(body), "schema", ["schema"])


def test_unknown_or_unexpected_kind_is_rejected():
    reject(raw(CMD, kind="teleport"), "kind", ["kind", "teleport"])
    reject(encode(OBS), "kind", ["expected 'command'"], expect=Command)


@pytest.mark.parametrize("field,value,words", [
    ("omega", "fast", ["command.omega", "number"]),
    ("step", 1.5, ["command.step", "integer"]),
    ("step", -1, ["command.step"]),
    ("agent_id", True, ["command.agent_id"]),
    ("in_formation", 1, ["command.in_formation"]),
    ("neighbor_corrections", [[0, 0.1]], ["neighbor_corrections[0]"]),
    ("neighbor_corrections", "x", ["neighbor_corrections"]),
    ("compute_ms", -1.0, ["compute_ms"]),
])
def test_wrong_types_and_sizes_are_rejected(field, value, words):
    reject(raw(CMD, **{field: value}), "field", words)


def test_wrong_sizes_in_observations_and_states_are_rejected():
    reject(raw(OBS, neighbors=[[0, [1.0], 0.0, 1.0]]), "field", ["rel_pos"])
    reject(raw(OBS, neighbors=[[0, [1.0, 2.0], 0.0, 1.0]] * 2), "field", ["unique"])
    reject(raw(STATE, states=[[0.0, 1.0, 2.0]]), "field", ["world_state.states"])
    reject(raw(FORM, deltas=[[0.0, 5.0], [4.0, 0.0]]), "field", ["symmetric"])
    reject(raw(FORM, deltas=[[0.0, -5.0], [-5.0, 0.0]]), "field", ["formation.deltas[0][1]"])
    reject(raw(OBS, neighbors=[[0, [1.0, 2.0], 0.0, 1.0]] * (MAX_NEIGHBORS + 1)), "field", ["at most"])


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_nan_and_inf_are_rejected(value):
    reject(raw(CMD, accel=value), "non_finite", ["command.accel", "finite"])
    reject(raw(OBS, neighbors=[[0, [value, 2.0], 0.0, 1.0]]), "non_finite", ["rel_pos[0]"])


def test_unknown_and_missing_fields_are_rejected():
    reject(raw(CMD, turbo=1), "field", ["unknown field", "turbo"])
    body = msgpack.unpackb(encode(CMD))
    del body["accel"]
    reject(msgpack.packb(body), "field", ["command.accel", "missing"])


def test_oversized_payload_is_rejected():
    reject(b"\x00" * (MAX_PAYLOAD_BYTES + 1), "oversized", ["payload", str(MAX_PAYLOAD_BYTES)])


def test_constructing_an_invalid_message_names_the_field():
    with pytest.raises(ProtocolError, match="observation.own_speed"):
        Observation(0, 0, 0.0, math.nan)
    with pytest.raises(ProtocolError, match="contains the agent itself"):
        Observation(1, 0, 0.0, 1.0, (ObservedNeighbor(1, (1.0, 0.0), 0.0, 1.0),))


def test_record_line_bodies_are_checked_fast_and_named_when_bad():
    import numpy as np
    import pytest

    from protocol.messages import MAX_RECORD_DEPTH, ProtocolError, RecordLine, _json_plain

    ok = {"step": 1, "states": [[0.0, 1.5, -2.0, 1.0]] * 3, "fallback": [], "note": None, "x": (1, 2)}
    assert _json_plain(ok) and RecordLine("step", 1, 0.2, ok).body == ok
    assert RecordLine("step", 1, 0.2, {"v": np.float64(2.0)}).body == {"v": 2.0}   # slow path accepts
    with pytest.raises(ProtocolError, match=r"record_line.body.states\[1\]\[2\]: must be finite"):
        RecordLine("step", 1, 0.2, {"states": [[0.0] * 4, [0.0, 0.0, float("nan"), 0.0]]})
    deep: list = []
    for _ in range(MAX_RECORD_DEPTH):
        deep = [deep, 1]
    with pytest.raises(ProtocolError, match="nested deeper"):
        RecordLine("event", 1, 0.2, {"d": deep})
    with pytest.raises(ProtocolError, match="keys must be strings"):
        RecordLine("event", 1, 0.2, {"m": {1: 2}})


# obstacles (an optional field of Observation) ----------------------------------

OBS_OB = Observation(agent_id=2, step=7, t=0.7, own_speed=2.5, neighbors=OBS.neighbors, formation_version=1,
                     obstacles=(ObservedObstacle((3.0, -0.5), 1.25), ObservedObstacle((-6.0, 2.0), 0.5)))


def test_an_observation_with_obstacles_round_trips_nearest_first():
    assert decode(encode(OBS_OB), expect=Observation) == OBS_OB
    assert msgpack.unpackb(encode(OBS_OB))["obstacles"] == [[[3.0, -0.5], 1.25], [[-6.0, 2.0], 0.5]]


def test_no_obstacles_is_an_absent_key_and_an_absent_key_is_none():
    assert "obstacles" not in msgpack.unpackb(encode(OBS))       # what an older peer writes and reads
    body = msgpack.unpackb(encode(OBS_OB))
    del body["obstacles"]
    assert decode(msgpack.packb(body)).obstacles == ()


def test_too_many_obstacles_are_refused_naming_the_field():
    many = tuple(ObservedObstacle((float(k), 1.0), 0.5) for k in range(MAX_OBSTACLES + 1))
    with pytest.raises(ProtocolError, match="observation.obstacles: at most 64"):
        Observation(0, 0, 0.0, 1.0, obstacles=many)
    reject(raw(OBS_OB, obstacles=[[[float(k), 1.0], 0.5] for k in range(MAX_OBSTACLES + 1)]), "field",
           ["observation.obstacles", "at most 64"])
    assert len(decode(raw(OBS_OB, obstacles=[[[float(k), 1.0], 0.5] for k in range(MAX_OBSTACLES)])).obstacles) == 64


@pytest.mark.parametrize("row, reason, words", [
    ([[math.nan, 1.0], 0.5], "non_finite", ["observation.obstacles[1]", "rel_pos[0]", "finite"]),
    ([[1.0, 1.0], math.inf], "non_finite", ["observation.obstacles[1]", "radius", "finite"]),
    ([[1.0, 1.0], 0.0], "field", ["observation.obstacles[1]", "radius", "> 0"]),
    ([[1.0, 1.0], -2.0], "field", ["observation.obstacles[1]", "radius", "> 0"]),
    ([[1.0], 0.5], "field", ["observation.obstacles[1]", "rel_pos", "2 entries"]),
    ([1.0, 1.0, 0.5], "field", ["observation.obstacles[1]", "[[x, y], radius]"]),
    ("disc", "field", ["observation.obstacles[1]", "list"]),
    ([["a", 1.0], 0.5], "field", ["observation.obstacles[1]", "number"]),
])
def test_a_malformed_obstacle_is_refused_at_decode_naming_it(row, reason, words):
    reject(raw(OBS_OB, obstacles=[[[3.0, -0.5], 1.25], row]), reason, words)


def test_obstacles_that_are_not_a_list_are_refused():
    reject(raw(OBS_OB, obstacles={"x": 1}), "field", ["observation.obstacles", "list"])
    with pytest.raises(ProtocolError, match="ObservedObstacle"):
        Observation(0, 0, 0.0, 1.0, obstacles=(((1.0, 2.0), 0.5),))
