"""The run as Foxglove channels: names, schemas, and the messages of each record line.

One set of channels serves the MCAP file the world writes (``McapRecord``), the
``launch export`` rebuild from the JSON Lines record and the live view's WebSocket
server: every one of them feeds the same record lines, as written to
``trajectory.jsonl`` and ``events.jsonl`` (``world.record``), to ``RunChannels.line``,
so the three give the same messages. The functions that turn a line into messages
are pure; ``RunChannels`` only remembers what a line needs from earlier ones (the
formations by version, the trails, the fallback reasons of the step, the time to
formation). Channels (names fixed: tests, the shipped layout and users rely on them):

    /tf               foxglove.FrameTransform   world -> robot_<i>, every row; yaw quaternion
    /poses            foxglove.PosesInFrame     every robot's pose in ``world``, every row
    /scene            foxglove.SceneUpdate      entity "robots": unicycle triangles, collision
                                                discs (radius: scenario world.collision_radius),
                                                ids; "edges": the formation's edges
                                                (``formation_edges``) coloured by |r_mn - δ_mn|
                                                (green 0 -> red >= EDGE_ERROR_RED m), every row;
                                                "trails": the last TRAIL_POINTS positions, one
                                                every TRAIL_EVERY steps, sent at those steps;
                                                "obstacle/<k>" (k: the scenario's [[obstacles]]
                                                order): a grey disc of the obstacle's radius at
                                                its centre, every row (static, but a Foxglove
                                                client that connects or seeks later sees them)
    /robot_<i>/state  JSON (ROBOT_STATE_SCHEMA) x, y, θ, v, ω_ref, a_ref, ω_corr, a_corr,
                                                compute_ms, fallback and its reason
    /metrics          JSON (METRICS_SCHEMA)     formation error Σ_{m<n}|r_mn − δ_mn|, min pair
                                                distance, every shown pair's r_mn and δ_mn
                                                (Figs. 5, 7), time to formation once reached
    /events           foxglove.Log              join, leave, timeout, fallback, formation,
                                                formed, rejected, start, stop, ...

Rows are a step's line (state at t_k and the commands over [t_k, t_k+1)) or the final
line (state reached; no commands: the command fields are null). Log time of a row, and
of an event that carries t: ``origin_ns`` + round(t · 1e9), the run's start time
(meta.json ``log_time_origin_ns``) plus simulated time, so a player replays at
simulated pace; an event without t (before step 0) takes the time of the last row
(or the origin). Messages carry the same time in their ``timestamp`` fields.

Large teams (100+ robots): one triangle list holds every glyph, texts and discs are
one per robot, trails are bounded (TRAIL_POINTS per robot), the drawn edges are each
robot's nearest-δ partners, and above ``ALL_PAIRS_MAX`` robots the /metrics pairs are
those edges, not all R(R−1)/2 pairs (the formation error still sums over all pairs).
"""

from __future__ import annotations

import json
import math
from collections import deque
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

FRAME = "world"
TOPIC_TF = "/tf"
TOPIC_POSES = "/poses"
TOPIC_SCENE = "/scene"
TOPIC_METRICS = "/metrics"
TOPIC_EVENTS = "/events"
TOPICS_FIXED = (TOPIC_TF, TOPIC_POSES, TOPIC_SCENE, TOPIC_METRICS, TOPIC_EVENTS)
SCHEMAS = {TOPIC_TF: "foxglove.FrameTransform", TOPIC_POSES: "foxglove.PosesInFrame",
           TOPIC_SCENE: "foxglove.SceneUpdate", TOPIC_EVENTS: "foxglove.Log"}

TRAIL_EVERY = 5          # steps between trail points (0.5 s at Δt = 0.1 s)
TRAIL_POINTS = 20        # trail points kept per robot (10 s at the above)
ALL_PAIRS_MAX = 12       # up to this many robots every pair is a /metrics pair
EDGE_ERROR_RED = 2.0     # |r − δ| (m) drawn fully red
GLYPH_LENGTH = 1.2       # unicycle triangle, nose to tail, m
GLYPH_WIDTH = 0.7        # m
OBSTACLE_HEIGHT = 0.02   # m, an obstacle's disc (a flat cylinder) ...
OBSTACLE_Z = -0.03       # m, ... centred here: under the robots' glyphs and discs at z = 0


def robot_frame(i: int) -> str:
    return f"robot_{int(i)}"


def state_topic(i: int) -> str:
    return f"/robot_{int(i)}/state"


_NUM = {"type": ["number", "null"]}
ROBOT_STATE_SCHEMA = {
    "title": "formation.RobotState",
    "description": "One robot at one record row: truth state and the command applied over the step",
    "type": "object",
    "properties": {
        "robot": {"type": "integer"}, "step": {"type": "integer"}, "t": {"type": "number"},
        "x": {"type": "number", "description": "m"}, "y": {"type": "number", "description": "m"},
        "theta": {"type": "number", "description": "heading, rad"},
        "v": {"type": "number", "description": "speed, m/s"},
        "omega_ref": {**_NUM, "description": "reference-law turn rate, rad/s"},
        "a_ref": {**_NUM, "description": "reference-law acceleration, m/s^2"},
        "omega_corr": {**_NUM, "description": "optimal correction, rad/s"},
        "a_corr": {**_NUM, "description": "optimal correction, m/s^2"},
        "compute_ms": {**_NUM, "description": "the agent's controller wall time, ms"},
        "fallback": {"type": "boolean"},
        "fallback_reason": {"type": ["string", "null"]},
    },
}
METRICS_SCHEMA = {
    "title": "formation.Metrics",
    "description": "Team metrics at one record row",
    "type": "object",
    "properties": {
        "step": {"type": "integer"}, "t": {"type": "number"},
        "formation_version": {"type": "integer"},
        "formation_error": {**_NUM, "description": "sum over pairs of |r_mn - delta_mn|, m"},
        "min_distance": {**_NUM, "description": "smallest pairwise distance, m"},
        "time_to_formation": {**_NUM, "description": "first t in F (63), s; null until reached"},
        "pairs": {"type": "array", "items": {"type": "object", "properties": {
            "m": {"type": "integer"}, "n": {"type": "integer"},
            "r": {"type": "number"}, "delta": {**_NUM}}}},
    },
}
JSON_SCHEMAS = {TOPIC_METRICS: METRICS_SCHEMA}

WARNING_EVENTS = {"leave", "timeout", "fallback", "rejected", "deadline_miss", "start_incomplete",
                  "unknown_token"}
ERROR_EVENTS = {"error"}


# ------------------------------------------------------------------ pure parts
from foxglove.messages import (Color, CylinderPrimitive, FrameTransform, KeyValuePair,  # noqa: E402
                               LinePrimitive, LinePrimitiveLineType, Log, LogLevel, Point3, Pose, PosesInFrame,
                               Quaternion, SceneEntity, SceneUpdate, TextPrimitive, Timestamp,
                               TriangleListPrimitive, Vector3)

_IDENTITY = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
_UPRIGHT = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
_ROBOT = Color(r=0.12, g=0.47, b=0.71, a=1.0)
_TRAIL = Color(r=0.12, g=0.47, b=0.71, a=0.5)
_DISC = Color(r=0.9, g=0.2, b=0.2, a=0.35)
_TEXT = Color(r=0.0, g=0.0, b=0.0, a=1.0)
_EDGE = Color(r=0.5, g=0.5, b=0.5, a=1.0)
_OBSTACLE = Color(r=0.45, g=0.45, b=0.45, a=0.85)
_LEVELS = 32  # edge colours are quantised to this many steps (one Color object each)
_ERROR_COLOURS = tuple(Color(r=e / (_LEVELS - 1), g=1.0 - e / (_LEVELS - 1), b=0.0, a=1.0)
                       for e in range(_LEVELS))
_TRIANGLE = ((GLYPH_LENGTH * 2 / 3, 0.0), (-GLYPH_LENGTH / 3, GLYPH_WIDTH / 2),
             (-GLYPH_LENGTH / 3, -GLYPH_WIDTH / 2))


def log_time(origin_ns: int, t: float) -> int:
    """Nanoseconds since the epoch of simulated time t (s)."""
    return int(origin_ns) + int(round(float(t) * 1e9))


def stamp(ns: int) -> Timestamp:
    return Timestamp(int(ns // 1_000_000_000), int(ns % 1_000_000_000))


def yaw_quaternion(theta: float) -> Quaternion:
    """Rotation θ about z (w set: the default w = 0 is no rotation at all)."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def error_colour(err: float) -> Color:
    """Green at |r − δ| = 0 to red at EDGE_ERROR_RED m and beyond (alpha 1)."""
    e = min(max(err / EDGE_ERROR_RED, 0.0), 1.0)
    return _ERROR_COLOURS[int(round(e * (_LEVELS - 1)))]


class Poses:
    """The pieces of one row's robot poses that several messages share (R robots).

    xy (R, 2), theta (R,); position[i] Vector3, point[i] Point3 (z = 0), rotation[i]
    the yaw quaternion.
    """

    __slots__ = ("xy", "theta", "position", "point", "rotation")

    def __init__(self, states: np.ndarray):
        self.xy = states[:, :2]
        self.theta = states[:, 2]
        xs, ys, ths = self.xy[:, 0].tolist(), self.xy[:, 1].tolist(), self.theta.tolist()
        self.position = [Vector3(x=x, y=y, z=0.0) for x, y in zip(xs, ys)]
        self.point = [Point3(x=x, y=y, z=0.0) for x, y in zip(xs, ys)]
        self.rotation = [yaw_quaternion(th) for th in ths]


def frame_transforms(p: Poses, ns: int) -> list[FrameTransform]:
    """One FrameTransform world -> robot_<i> per robot."""
    ts = stamp(ns)
    return [FrameTransform(timestamp=ts, parent_frame_id=FRAME, child_frame_id=robot_frame(i),
                           translation=pos, rotation=rot)
            for i, (pos, rot) in enumerate(zip(p.position, p.rotation))]


def poses_in_frame(p: Poses, ns: int) -> PosesInFrame:
    """Every robot's pose in ``world`` (robot i is pose i)."""
    return PosesInFrame(timestamp=stamp(ns), frame_id=FRAME,
                        poses=[Pose(position=pos, orientation=rot) for pos, rot in zip(p.position, p.rotation)])


def formation_edges(deltas: np.ndarray, rel_tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(I, J), I < J: the formation's drawn edges, each robot to its nearest-δ partners.

    A pair (m, n) is an edge when δ_mn is the smallest δ of m or of n (within rel_tol):
    a polygon's sides, a line's consecutive pairs. At most a few per robot, so the
    drawing stays readable and bounded for 100+ robots; the set changes with the shape.
    """
    n = len(deltas)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    d = np.where(np.eye(n, dtype=bool), np.inf, np.asarray(deltas, dtype=float))
    near = d <= d.min(axis=1, keepdims=True) * (1 + rel_tol)
    i, j = np.nonzero(np.triu(near | near.T, 1))
    return i.astype(np.int64), j.astype(np.int64)


def metric_pairs(deltas: np.ndarray | None, robots: int) -> tuple[np.ndarray, np.ndarray]:
    """(I, J) of the /metrics pairs: all pairs up to ALL_PAIRS_MAX robots, else the drawn edges."""
    if robots <= ALL_PAIRS_MAX or deltas is None:
        i, j = np.triu_indices(robots, 1)
        return i.astype(np.int64), j.astype(np.int64)
    return formation_edges(deltas)


def robots_entity(p: Poses, radius: float, ns: int) -> SceneEntity:
    """Entity "robots": one triangle list of unicycle glyphs (nose along θ), ids, collision discs."""
    points = []
    for (x, y), th in zip(p.xy.tolist(), p.theta.tolist()):
        c, s = math.cos(th), math.sin(th)
        points += [Point3(x=x + c * bx - s * by, y=y + s * bx + c * by, z=0.0) for bx, by in _TRIANGLE]
    texts = [TextPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=0.5), orientation=_UPRIGHT),
                           billboard=True, font_size=14.0, scale_invariant=True, color=_TEXT, text=str(i))
             for i, (x, y) in enumerate(p.xy.tolist())]
    size = Vector3(x=2 * radius, y=2 * radius, z=0.02)
    discs = [CylinderPrimitive(pose=Pose(position=pos, orientation=_UPRIGHT), size=size, bottom_scale=1.0,
                               top_scale=1.0, color=_DISC) for pos in p.position] if radius > 0 else []
    return SceneEntity(timestamp=stamp(ns), frame_id=FRAME, id="robots",
                       triangles=[TriangleListPrimitive(pose=_IDENTITY, points=points, color=_ROBOT)],
                       texts=texts, cylinders=discs)


def obstacle_id(k: int) -> str:
    """The /scene entity id of obstacle k (the scenario's [[obstacles]] order)."""
    return f"obstacle/{int(k)}"


def obstacle_entities(obstacles: np.ndarray, ns: int) -> list[SceneEntity]:
    """Entities "obstacle/<k>": one grey disc per obstacle (O, 3) [x, y, radius] m, world frame,
    lifetime 0 (until replaced); metadata x, y, radius."""
    ts = stamp(ns)
    out = []
    for k, (x, y, r) in enumerate(np.asarray(obstacles, dtype=float).reshape(-1, 3).tolist()):
        disc = CylinderPrimitive(pose=Pose(position=Vector3(x=x, y=y, z=OBSTACLE_Z), orientation=_UPRIGHT),
                                 size=Vector3(x=2 * r, y=2 * r, z=OBSTACLE_HEIGHT), bottom_scale=1.0,
                                 top_scale=1.0, color=_OBSTACLE)
        meta = [KeyValuePair(key="x", value=repr(x)), KeyValuePair(key="y", value=repr(y)),
                KeyValuePair(key="radius", value=repr(r))]
        out.append(SceneEntity(timestamp=ts, frame_id=FRAME, id=obstacle_id(k), cylinders=[disc],
                               metadata=meta))
    return out


def edges_entity(p: Poses, pairs: tuple[np.ndarray, np.ndarray], r: Sequence[float],
                 deltas: np.ndarray | None, ns: int) -> SceneEntity:
    """Entity "edges": the formation's edges (pairs), coloured by |r_mn − δ_mn|; r (P,) m."""
    points, colours = [], []
    if deltas is not None:
        for a, b, rab, dab in zip(pairs[0].tolist(), pairs[1].tolist(), r, deltas[pairs].tolist()):
            colour = error_colour(abs(rab - dab))
            points += [p.point[a], p.point[b]]
            colours += [colour, colour]
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_IDENTITY, thickness=1.5,
                           scale_invariant=True, color=_EDGE, points=points, colors=colours)] if points else []
    return SceneEntity(timestamp=stamp(ns), frame_id=FRAME, id="edges", lines=lines)


def trails_entity(trails: Sequence[Sequence[Point3]], ns: int) -> SceneEntity:
    """Entity "trails": one line strip per robot through its kept positions (oldest first)."""
    lines = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_IDENTITY, thickness=2.0,
                           scale_invariant=True, color=_TRAIL, points=list(pts))
             for pts in trails if len(pts) > 1]
    return SceneEntity(timestamp=stamp(ns), frame_id=FRAME, id="trails", lines=lines)


def _f(v: Any) -> float | None:
    return None if v is None else float(v)


def robot_states(row: Mapping[str, Any], reasons: Mapping[int, str]) -> list[dict[str, Any]]:
    """The /robot_<i>/state messages of a row (command fields null on the final row)."""
    states = row["states"]
    commands = row.get("commands")
    compute = row.get("compute_ms")
    fallback = set(int(i) for i in row.get("fallback", ()))
    step, t = int(row["step"]), float(row["t"])
    none4 = (None, None, None, None)
    out = []
    for i, s in enumerate(states):
        cmd = commands[i] if commands is not None else none4
        out.append({"robot": i, "step": step, "t": t,
                    "x": float(s[0]), "y": float(s[1]), "theta": float(s[2]), "v": float(s[3]),
                    "omega_ref": _f(cmd[0]), "a_ref": _f(cmd[1]),
                    "omega_corr": _f(cmd[2]), "a_corr": _f(cmd[3]),
                    "compute_ms": _f(compute[i]) if compute is not None else None,
                    "fallback": i in fallback,
                    "fallback_reason": reasons.get(i) if i in fallback else None})
    return out


def pair_distances(p: Poses, pairs: tuple[np.ndarray, np.ndarray]) -> list[float]:
    """r_mn of the pairs, m."""
    d = p.xy[pairs[0]] - p.xy[pairs[1]]
    return np.hypot(d[:, 0], d[:, 1]).tolist()


def team_metrics(row: Mapping[str, Any], p: Poses, deltas: np.ndarray | None,
                 pairs: tuple[np.ndarray, np.ndarray], r: Sequence[float], all_pairs: bool,
                 time_to_formation: float | None) -> dict[str, Any]:
    """The /metrics message of a row: E = Σ_{m<n}|r_mn − δ_mn| over all pairs (world.metrics),
    min distance over all pairs, r_mn and δ_mn of the shown pairs (r: theirs, m)."""
    dl = deltas[pairs].tolist() if deltas is not None else [None] * len(r)
    if all_pairs:
        err = sum(abs(a - b) for a, b in zip(r, dl)) if deltas is not None else None
        rmin = min(r) if r else None
    else:
        full = np.linalg.norm(p.xy[:, None, :] - p.xy[None, :, :], axis=-1)
        iu = np.triu_indices(len(p.xy), 1)
        err = float(np.sum(np.abs(full[iu] - deltas[iu]))) if deltas is not None else None
        rmin = float(np.min(full[iu]))
    return {"step": int(row["step"]), "t": float(row["t"]),
            "formation_version": int(row.get("formation_version", 0)),
            "formation_error": err, "min_distance": rmin, "time_to_formation": time_to_formation,
            "pairs": [{"m": a, "n": b, "r": rab, "delta": dab}
                      for a, b, rab, dab in zip(pairs[0].tolist(), pairs[1].tolist(), r, dl)]}


def event_text(event: Mapping[str, Any]) -> str:
    """A one-line description of an events.jsonl entry."""
    kind = event.get("kind", "?")
    skip = {"wall", "step", "t", "kind", "deltas", "initial"}
    rest = {k: v for k, v in event.items() if k not in skip}
    body = json.dumps(rest, separators=(",", ":"), sort_keys=True)
    if len(body) > 400:
        body = body[:397] + "..."
    where = f"step {event['step']}: " if event.get("step") is not None else ""
    return f"{where}{kind} {body}" if rest else f"{where}{kind}"


def event_log(event: Mapping[str, Any], ns: int) -> Log:
    """foxglove.Log of an event (level Warning for leave/timeout/fallback/rejected...)."""
    kind = str(event.get("kind", "?"))
    level = (LogLevel.Error if kind in ERROR_EVENTS else LogLevel.Warning if kind in WARNING_EVENTS
             else LogLevel.Info)
    return Log(timestamp=stamp(ns), level=level, message=event_text(event), name=kind, file="", line=0)


# ------------------------------------------------------------------ channels
class RunChannels:
    """The run's channels on one ``foxglove.Context``; feed it record lines in record order.

    origin_ns          log time of t = 0 (ns since the epoch).
    collision_radius   m, drawn as a disc around each robot.
    obstacles          (O, 3) [x, y, radius] of the scenario's static discs, m (None: none),
                       drawn in every /scene update (``obstacle_entities``).
    The /robot_<i>/state channels are made at the first row (R known then).
    """

    def __init__(self, context, origin_ns: int, collision_radius: float = 0.2,
                 obstacles: np.ndarray | None = None):
        import foxglove
        from foxglove import channels

        self.origin_ns = int(origin_ns)
        self.radius = float(collision_radius)
        self.obstacles = np.zeros((0, 3)) if obstacles is None else np.asarray(obstacles, float).reshape(-1, 3)
        self._ctx = context
        self.tf = channels.FrameTransformChannel(TOPIC_TF, context=context)
        self.poses = channels.PosesInFrameChannel(TOPIC_POSES, context=context)
        self.scene = channels.SceneUpdateChannel(TOPIC_SCENE, context=context)
        self.events = channels.LogChannel(TOPIC_EVENTS, context=context)
        self.metrics = foxglove.Channel(TOPIC_METRICS, schema=METRICS_SCHEMA, context=context)
        self.robots: list = []
        self.formations: dict[int, np.ndarray] = {}
        self._pairs: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._trail: deque = deque(maxlen=TRAIL_POINTS)  # of per-robot Point3 lists
        self._reasons: dict[int, str] = {}
        self._reason_step: int | None = None
        self.time_to_formation: float | None = None
        self.last_ns = self.origin_ns
        self.rows = 0
        self._json = json.JSONEncoder(check_circular=False, separators=(",", ":"))

    def _robot_channels(self, count: int) -> None:
        import foxglove

        while len(self.robots) < count:
            self.robots.append(foxglove.Channel(state_topic(len(self.robots)), schema=ROBOT_STATE_SCHEMA,
                                                context=self._ctx))

    def set_formation(self, version: int, deltas: Any) -> None:
        """Remember a formation (from its event, or a late joiner's formation query)."""
        self.formations[int(version)] = np.asarray(deltas, dtype=float)

    def line(self, stream: str, body: Mapping[str, Any]) -> None:
        """One record line: ``stream`` "step" / "final" (trajectory.jsonl) or "event"."""
        if stream == "event":
            self.event(body)
        elif stream in ("step", "final"):
            self.row(body)
        else:
            raise ValueError(f"stream: expected step, final or event, got {stream!r}")

    def event(self, event: Mapping[str, Any]) -> None:
        kind = event.get("kind")
        t = event.get("t")
        ns = log_time(self.origin_ns, t) if t is not None else self.last_ns
        ns = max(ns, self.last_ns)
        if kind == "formation" and "version" in event and "deltas" in event:
            self.set_formation(event["version"], event["deltas"])
        elif kind == "formed" and t is not None and self.time_to_formation is None:
            self.time_to_formation = float(t)
        elif kind == "fallback":
            self._reasons = {int(k): str(v) for k, v in (event.get("reasons") or {}).items()}
            self._reason_step = event.get("step")
        self.events.log(event_log(event, ns), log_time=ns)
        self.last_ns = ns

    def row(self, row: Mapping[str, Any]) -> None:
        states = np.asarray(row["states"], dtype=float).reshape(-1, 4)
        count = len(states)
        step = int(row["step"])
        ns = max(log_time(self.origin_ns, row["t"]), self.last_ns)
        version = int(row.get("formation_version", 0))
        deltas = self.formations.get(version)
        if deltas is not None and deltas.shape != (count, count):
            deltas = None
        key = (version if deltas is not None else -1, count)
        if key not in self._pairs:
            edges = formation_edges(deltas) if deltas is not None else (np.zeros(0, np.int64),) * 2
            self._pairs[key] = (metric_pairs(deltas, count), edges)
        pairs, edges = self._pairs[key]
        self._robot_channels(count)
        p = Poses(states)
        r = pair_distances(p, pairs)
        for msg in frame_transforms(p, ns):
            self.tf.log(msg, log_time=ns)
        self.poses.log(poses_in_frame(p, ns), log_time=ns)
        entities = [robots_entity(p, self.radius, ns),
                    edges_entity(p, edges, pair_distances(p, edges), deltas, ns),
                    *obstacle_entities(self.obstacles, ns)]
        # Trails change every TRAIL_EVERY steps; a SceneUpdate replaces only the entities it
        # holds, so the trails are sent then (and at the first and final rows) only.
        if step % TRAIL_EVERY == 0 or not self._trail or row.get("final"):
            if len(self._trail) and len(self._trail[0]) != count:
                self._trail.clear()
            self._trail.append(p.point)
            entities.append(trails_entity([list(pts) for pts in zip(*self._trail)], ns))
        self.scene.log(SceneUpdate(entities=entities), log_time=ns)
        reasons = self._reasons if self._reason_step == step else {}
        dumps = self._json.encode
        for ch, msg in zip(self.robots, robot_states(row, reasons)):
            ch.log(dumps(msg).encode(), log_time=ns)
        self.metrics.log(dumps(team_metrics(row, p, deltas, pairs, r, count <= ALL_PAIRS_MAX,
                                            self.time_to_formation)).encode(), log_time=ns)
        self.last_ns = ns
        self.rows += 1


def record_order(rows: Sequence[Mapping[str, Any]], events: Sequence[Mapping[str, Any]]
                 ) -> Iterable[tuple[str, Mapping[str, Any]]]:
    """(stream, line) of a record read back, in the order the world wrote them.

    The world writes every event of step k (its ``step`` field; None before step 0)
    before row k, and the "stop" event after the final row; events are in file
    order. So: before row k, the events not yet given whose step is None or ≤ k,
    except "stop"; after the last row, the rest.
    """
    pending = deque(events)
    for row in rows:
        k = int(row["step"])
        while pending and pending[0].get("kind") != "stop" and (
                pending[0].get("step") is None or int(pending[0]["step"]) <= k):
            yield "event", pending.popleft()
        yield ("final" if row.get("final") else "step"), row
    while pending:
        yield "event", pending.popleft()


def run_metadata(scenario_text: str, meta: Mapping[str, Any]) -> dict[str, dict[str, str]]:
    """MCAP metadata records: "scenario" (the TOML as run), "run" (seed, times, command
    line), "versions"."""
    versions = {str(k): str(v) for k, v in (meta.get("versions") or {}).items()}
    try:
        from importlib import metadata as md
        versions.setdefault("foxglove-sdk", md.version("foxglove-sdk"))
    except Exception:
        pass
    run = {"seed": str(meta.get("seed", "")), "start_time": str(meta.get("start_time", "")),
           "log_time_origin_ns": str(meta.get("log_time_origin_ns", "")),
           "command_line": json.dumps(meta.get("command_line", [])),
           "scenario_file": str(meta.get("scenario_file", ""))}
    return {"scenario": {"toml": scenario_text}, "run": run, "versions": versions}


def origin_of(meta: Mapping[str, Any]) -> int:
    """The log time origin (ns) of a run's meta.json (``start_unix`` for older records)."""
    if isinstance(meta.get("log_time_origin_ns"), int):
        return int(meta["log_time_origin_ns"])
    if isinstance(meta.get("start_unix"), (int, float)):
        return int(round(float(meta["start_unix"]) * 1e9))
    raise KeyError("log_time_origin_ns")


class McapRecord:
    """``run.mcap`` of a run: a foxglove Context with one MCAP writer and the run's channels.

    collision_radius and obstacles ((O, 3) [x, y, radius], m) as ``RunChannels``: the
    scenario's (``world.record.scenario_obstacles`` of the scenario text).

    Use as a context manager or call ``close()`` on every stop path (an unclosed
    file has no summary and readers reject it: ``launch export`` rebuilds it).
    """

    def __init__(self, path, scenario_text: str, meta: Mapping[str, Any], collision_radius: float = 0.2,
                 obstacles: np.ndarray | None = None):
        import foxglove
        from foxglove.mcap import MCAPWriteOptions

        self.path = path
        self.context = foxglove.Context()
        # compression_threads=0: zstd on this thread, no pool competing with the agents' cores
        self._writer = foxglove.open_mcap(path, allow_overwrite=True, context=self.context,
                                          writer_options=MCAPWriteOptions(compression_threads=0))
        for name, record in run_metadata(scenario_text, meta).items():
            self._writer.write_metadata(name, record)
        self.channels = RunChannels(self.context, origin_of(meta), collision_radius, obstacles)
        self._closed = False

    def line(self, stream: str, body: Mapping[str, Any]) -> None:
        self.channels.line(stream, body)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> "McapRecord":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
