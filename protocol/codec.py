"""msgpack encoding of the messages, with strict decoding at the boundary.

Wire format (schema version ``SCHEMA_VERSION``): one msgpack map

    {"schema": 1, "kind": "<kind>", <field>: <value>, ...}

with exactly the fields of the message's dataclass (``protocol.messages``);
kinds: "observation", "command", "world_state", "formation", "record_line"
(viewers; its body is a map as written to the record). Nested records
are compact arrays:

    Observation.neighbors             [[id, [x, y], rel_heading, speed], ...]
    Observation.obstacles             [[[x, y], radius], ...]   (optional, nearest first,
                                      at most MAX_OBSTACLES = 64 entries)
    Command.neighbor_corrections      [[id, omega_corr, accel_corr], ...]
    WorldState.states / Formation.deltas / Formation.points  lists of lists of floats

``decode`` rejects, always with ``ProtocolError`` (``.reason`` in brackets):
payloads over ``MAX_PAYLOAD_BYTES`` (oversized), bytes that are not exactly
one msgpack value or use extension types (malformed), a missing or wrong
schema version (schema), an unknown or unexpected kind (kind), missing,
unknown, mistyped or mis-sized fields (field) and NaN / inf (non_finite).
The message always names the field.

Optional fields (``OPTIONAL``, added after schema 1 was fixed): written only when
not at their default and decoded as the default when absent, so a peer of an older
version reads these messages and its messages are read here
(``Command.clamped_neighbors``, ``Observation.obstacles``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import msgpack

from .messages import (Command, Formation, NeighborCorrection, ObservedNeighbor, ObservedObstacle, Observation,
                       ProtocolError, RecordLine, WorldState)

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 256 * 1024  # the largest valid message (a 128×128 deltas matrix) is ≈ 148 kB

KINDS: dict[str, type] = {
    "observation": Observation,
    "command": Command,
    "world_state": WorldState,
    "formation": Formation,
    "record_line": RecordLine,
}
_KIND_OF = {cls: kind for kind, cls in KINDS.items()}
_FIELDS = {cls: tuple(f.name for f in dataclasses.fields(cls)) for cls in KINDS.values()}
OPTIONAL: dict[type, dict[str, Any]] = {Command: {"clamped_neighbors": ()},   # field -> default (absent)
                                        Observation: {"obstacles": ()},
                                        RecordLine: {"obstacles": ()}}

M = TypeVar("M")


def kind_of(message: Any) -> str:
    """The wire kind of a message instance."""
    try:
        return _KIND_OF[type(message)]
    except KeyError:
        raise ProtocolError(f"kind: cannot encode {type(message).__name__}", "kind") from None


def encode(message: Any) -> bytes:
    """Bytes of a (valid) message."""
    kind = kind_of(message)
    body: dict[str, Any] = {"schema": SCHEMA_VERSION, "kind": kind}
    optional = OPTIONAL.get(type(message), {})
    for name in _FIELDS[type(message)]:
        value = getattr(message, name)
        if name in optional and value == optional[name]:
            continue
        body[name] = value
    if kind == "observation":
        body["neighbors"] = [[nb.id, list(nb.rel_pos), nb.rel_heading, nb.speed] for nb in message.neighbors]
        if "obstacles" in body:
            body["obstacles"] = [[list(ob.rel_pos), ob.radius] for ob in message.obstacles]
    elif kind == "command":
        body["neighbor_corrections"] = [[nc.id, nc.omega_corr, nc.accel_corr]
                                        for nc in message.neighbor_corrections]
        if "clamped_neighbors" in body:
            body["clamped_neighbors"] = list(message.clamped_neighbors)
    elif kind == "world_state":
        body["ids"] = list(message.ids)
        body["states"] = [list(s) for s in message.states]
    elif kind == "record_line" and "obstacles" in body:
        body["obstacles"] = [list(ob) for ob in message.obstacles]
    elif kind == "formation":
        body["deltas"] = [list(row) for row in message.deltas]
        body["points"] = [list(p) for p in message.points]
    data = msgpack.packb(body, use_bin_type=True)
    if len(data) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"{kind}: encoded size {len(data)} B exceeds {MAX_PAYLOAD_BYTES} B", "oversized")
    return data


def decode(data: bytes | bytearray | memoryview, expect: type[M] | None = None) -> M:
    """The message in ``data``; ``expect`` restricts the kind (e.g. ``Command``)."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"payload: expected bytes, got {type(data).__name__}", "malformed")
    if len(data) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"payload: {len(data)} B exceeds the limit of {MAX_PAYLOAD_BYTES} B", "oversized")
    try:
        body = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True, use_list=True,
                               ext_hook=_reject_ext)
    except ProtocolError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types
        raise ProtocolError(f"payload: not a single msgpack value ({type(exc).__name__}: {exc})",
                            "malformed") from None
    if not isinstance(body, dict):
        raise ProtocolError(f"payload: expected a msgpack map, got {type(body).__name__}", "malformed")
    schema = body.get("schema")
    if isinstance(schema, bool) or schema != SCHEMA_VERSION:
        raise ProtocolError(f"schema: expected schema version {SCHEMA_VERSION}, got {schema!r}", "schema")
    kind = body.get("kind")
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ProtocolError(f"kind: unknown message kind {kind!r}; known: {', '.join(KINDS)}", "kind")
    if expect is not None and cls is not expect:
        raise ProtocolError(f"kind: expected {_KIND_OF[expect]!r}, got {kind!r}", "kind")
    fields = _FIELDS[cls]
    unknown = sorted(str(k) for k in body if k not in fields and k not in ("schema", "kind"))
    if unknown:
        raise ProtocolError(f"{kind}: unknown field(s) {', '.join(unknown)}")
    optional = OPTIONAL.get(cls, {})
    missing = [f for f in fields if f not in body and f not in optional]
    if missing:
        raise ProtocolError(f"{kind}.{missing[0]}: missing")
    values = {f: body[f] if f in body else optional[f] for f in fields}
    try:
        if cls is Observation:
            values["neighbors"] = tuple(_neighbor(i, row) for i, row in
                                        enumerate(_list("observation.neighbors", values["neighbors"])))
            if "obstacles" in body:
                values["obstacles"] = tuple(_obstacle(i, row) for i, row in
                                            enumerate(_list("observation.obstacles", body["obstacles"])))
        elif cls is Command:
            values["neighbor_corrections"] = tuple(
                _correction(i, row) for i, row in
                enumerate(_list("command.neighbor_corrections", values["neighbor_corrections"])))
            if "clamped_neighbors" in body:
                values["clamped_neighbors"] = tuple(_list("command.clamped_neighbors", body["clamped_neighbors"]))
        return cls(**values)
    except ProtocolError:
        raise
    except (TypeError, ValueError) as exc:  # e.g. a str where a list was expected
        raise ProtocolError(f"{kind}: {exc}") from None


def _reject_ext(code: int, data: bytes) -> Any:
    raise ProtocolError(f"payload: msgpack extension type {code} is not allowed", "malformed")


def _list(where: str, value: Any) -> list:
    if not isinstance(value, list):
        raise ProtocolError(f"{where}: expected a list, got {type(value).__name__}")
    return value


def _neighbor(i: int, row: Any) -> ObservedNeighbor:
    row = _list(f"observation.neighbors[{i}]", row)
    if len(row) != 4:
        raise ProtocolError(f"observation.neighbors[{i}]: expected [id, [x, y], rel_heading, speed]")
    return ObservedNeighbor(row[0], row[1], row[2], row[3])


def _obstacle(i: int, row: Any) -> ObservedObstacle:
    row = _list(f"observation.obstacles[{i}]", row)
    if len(row) != 2:
        raise ProtocolError(f"observation.obstacles[{i}]: expected [[x, y], radius]")
    try:
        return ObservedObstacle(row[0], row[1])
    except ProtocolError as exc:   # the entry's position in the list, which the record cannot know
        raise ProtocolError(f"observation.obstacles[{i}]: {exc}", exc.reason) from None


def _correction(i: int, row: Any) -> NeighborCorrection:
    row = _list(f"command.neighbor_corrections[{i}]", row)
    if len(row) != 3:
        raise ProtocolError(f"command.neighbor_corrections[{i}]: expected [id, omega_corr, accel_corr]")
    return NeighborCorrection(row[0], row[1], row[2])
