"""Typed messages that cross the wire, validated on construction.

Every message is a frozen dataclass; ``__post_init__`` checks types, sizes and
finiteness and raises ``ProtocolError`` whose message names the field (e.g.
``command.omega: must be finite, got nan``). Plain Python values only (no
numpy): these records are built by ``protocol.codec.decode`` from untrusted
bytes and by the world and agent processes before ``encode``.

Units: metres, seconds, radians; angles in observations are relative and
wrapped to (−π, π] by the sender (the world); they are only checked finite here.

Limits (documented, enforced): at most ``MAX_ROBOTS`` robots in a message,
at most ``MAX_NEIGHBORS`` neighbours in an Observation (and corrections in a
Command), at most ``MAX_OBSTACLES`` sensed obstacles in an Observation, a
Formation's ``deltas`` matrix for at most ``MAX_MATRIX_ROBOTS`` robots (larger
formations travel as ``points``), ids in ``[0, MAX_ROBOT_ID]``, names at most
``MAX_NAME_LEN`` characters. Encoded sizes at these limits
(msgpack, float64): WorldState of 1,024 robots ≈ 38 kB, Observation of 1,023
neighbours and 64 obstacles ≈ 44 kB, Formation of 1,024 points ≈ 20 kB, a 128×128 deltas
matrix ≈ 148 kB; all below ``protocol.codec.MAX_PAYLOAD_BYTES`` (checked by
tests/experiments/test_swarm.py). How many neighbours an observation really holds is the
scenario's ``sensing`` (k for knearest; ``sensing.max_neighbors`` caps
complete and range sensing); how many obstacles, ``sensing.max_obstacles``
(the nearest within ``sensing.obstacle_range``, ``world.sensing.sense_obstacles``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

MAX_ROBOTS = 1024
MAX_NEIGHBORS = MAX_ROBOTS - 1
MAX_OBSTACLES = 64  # sensed obstacles in one Observation (the world sends the nearest first)
MAX_MATRIX_ROBOTS = 128  # a deltas matrix beyond this is ≥ 150 kB on the wire: use points
MAX_ROBOT_ID = 1_000_000
MAX_NAME_LEN = 128
MAX_STEP = 2 ** 53  # steps and versions stay exact in a float64 and in JSON


class ProtocolError(ValueError):
    """A message is unusable. ``reason`` classifies it for counters.

    reason: one of "oversized", "malformed", "schema", "kind", "field",
    "non_finite" (see ``protocol.codec``); the message names the field.
    """

    def __init__(self, message: str, reason: str = "field") -> None:
        super().__init__(message)
        self.reason = reason


# Validation helpers ------------------------------------------------------

def _finite(*values: Any) -> bool:
    """Every value is a finite float: the common case, checked without formatting a field name."""
    for v in values:
        if type(v) is not float or v - v != 0.0:  # inf - inf and nan - nan are nan
            return False
    return True


def _int(where: str, value: Any, lo: int = 0, hi: int = MAX_STEP) -> int:
    if type(value) is int and lo <= value <= hi:  # the common case first (bool is not int here)
        return value
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(f"{where}: expected an integer, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise ProtocolError(f"{where}: must be in [{lo}, {hi}], got {value}")
    return int(value)


def _float(where: str, value: Any) -> float:
    if type(value) is float and value - value == 0.0:  # finite float: the common case first
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(f"{where}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ProtocolError(f"{where}: must be finite, got {value}", "non_finite")
    return value


def _bool(where: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ProtocolError(f"{where}: expected true or false, got {type(value).__name__}")
    return value


def _seq(where: str, value: Any, max_len: int = MAX_ROBOTS, exact: int | None = None) -> tuple:
    if not isinstance(value, (list, tuple)):
        raise ProtocolError(f"{where}: expected a list, got {type(value).__name__}")
    if exact is not None and len(value) != exact:
        raise ProtocolError(f"{where}: expected {exact} entries, got {len(value)}")
    if len(value) > max_len:
        raise ProtocolError(f"{where}: at most {max_len} entries, got {len(value)}")
    return tuple(value)


def _unique_ids(where: str, ids: list[int]) -> None:
    seen: set[int] = set()
    for i in ids:
        if i in seen:
            raise ProtocolError(f"{where}: ids must be unique, id {i} appears more than once")
        seen.add(i)


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


# Messages ----------------------------------------------------------------

@dataclass(frozen=True)
class ObservedNeighbor:
    """Neighbour m as seen by agent i (docs/controller.md §6).

    id           m's robot id.
    rel_pos      (x, y) of p_m − p_i in i's body frame, m.
    rel_heading  θ_m − θ_i, rad, wrapped by the sender.
    speed        v_m, m/s.
    """

    id: int
    rel_pos: tuple[float, float]
    rel_heading: float
    speed: float

    def __post_init__(self) -> None:
        i, pos = self.id, self.rel_pos
        if (type(i) is int and 0 <= i <= MAX_ROBOT_ID and type(pos) in (tuple, list) and len(pos) == 2
                and _finite(pos[0], pos[1], self.rel_heading, self.speed)):
            _set(self, "rel_pos", (pos[0], pos[1]))  # valid as given (the world's and the decoder's case)
            return
        _set(self, "id", _int("neighbors.id", self.id, 0, MAX_ROBOT_ID))
        where = f"neighbors[id={self.id}]"
        pos = _seq(f"{where}.rel_pos", self.rel_pos, exact=2)
        _set(self, "rel_pos", (_float(f"{where}.rel_pos[0]", pos[0]), _float(f"{where}.rel_pos[1]", pos[1])))
        _set(self, "rel_heading", _float(f"{where}.rel_heading", self.rel_heading))
        _set(self, "speed", _float(f"{where}.speed", self.speed))


@dataclass(frozen=True)
class ObservedObstacle:
    """A static disc obstacle as sensed by agent i.

    rel_pos  (x, y) of c_o − p_i in i's body frame, m (the disc's centre).
    radius   r_o, m, > 0.
    """

    rel_pos: tuple[float, float]
    radius: float

    def __post_init__(self) -> None:
        pos, r = self.rel_pos, self.radius
        if type(pos) in (tuple, list) and len(pos) == 2 and _finite(pos[0], pos[1], r) and r > 0.0:
            _set(self, "rel_pos", (pos[0], pos[1]))  # valid as given (the world's and the decoder's case)
            return
        pos = _seq("obstacles.rel_pos", self.rel_pos, exact=2)
        _set(self, "rel_pos", (_float("obstacles.rel_pos[0]", pos[0]), _float("obstacles.rel_pos[1]", pos[1])))
        radius = _float("obstacles.radius", self.radius)
        if radius <= 0.0:
            raise ProtocolError(f"obstacles.radius: must be > 0, got {radius}")
        _set(self, "radius", radius)


@dataclass(frozen=True)
class Observation:
    """What the world sends agent ``agent_id`` at control step ``step``.

    t                  simulated time t_k = k Δt, s.
    own_speed          v_i, m/s (odometry).
    neighbors          the observed neighbours (sensing graph), unique ids,
                       never the agent itself.
    formation_version  version of the Formation these observations go with.
    obstacles          the sensed static obstacles, nearest first (at most
                       MAX_OBSTACLES; optional on the wire, absent = none).
    """

    agent_id: int
    step: int
    t: float
    own_speed: float
    neighbors: tuple[ObservedNeighbor, ...] = ()
    formation_version: int = 0
    obstacles: tuple[ObservedObstacle, ...] = ()

    def __post_init__(self) -> None:
        _set(self, "agent_id", _int("observation.agent_id", self.agent_id, 0, MAX_ROBOT_ID))
        _set(self, "step", _int("observation.step", self.step))
        _set(self, "t", _float("observation.t", self.t))
        _set(self, "own_speed", _float("observation.own_speed", self.own_speed))
        nbs = _seq("observation.neighbors", self.neighbors, MAX_NEIGHBORS)
        for nb in nbs:
            if not isinstance(nb, ObservedNeighbor):
                raise ProtocolError("observation.neighbors: every entry must be an ObservedNeighbor")
        ids = [nb.id for nb in nbs]
        _unique_ids("observation.neighbors", ids)
        if self.agent_id in ids:
            raise ProtocolError(f"observation.neighbors: contains the agent itself (id {self.agent_id})")
        _set(self, "neighbors", nbs)
        _set(self, "formation_version", _int("observation.formation_version", self.formation_version))
        obstacles = _seq("observation.obstacles", self.obstacles, MAX_OBSTACLES)
        for ob in obstacles:
            if not isinstance(ob, ObservedObstacle):
                raise ProtocolError("observation.obstacles: every entry must be an ObservedObstacle")
        _set(self, "obstacles", obstacles)


@dataclass(frozen=True)
class NeighborCorrection:
    """The correction (ω_m, a_m) an agent expects neighbour ``id`` to apply."""

    id: int
    omega_corr: float
    accel_corr: float

    def __post_init__(self) -> None:
        _set(self, "id", _int("neighbor_corrections.id", self.id, 0, MAX_ROBOT_ID))
        where = f"neighbor_corrections[id={self.id}]"
        _set(self, "omega_corr", _float(f"{where}.omega_corr", self.omega_corr))
        _set(self, "accel_corr", _float(f"{where}.accel_corr", self.accel_corr))


_COMMAND_FLOATS = tuple((name, f"command.{name}") for name in
                        ("omega", "accel", "omega_ref", "accel_ref", "omega_corr", "accel_corr", "compute_ms"))


# Command.solver_status values that mean the solver converged (IPOPT's two successes, the
# iterated smoother's "converged"); any other non-empty status is a command from a solver that
# did not converge (the best iterate), counted as ``solver_not_converged`` in a run's metrics.
CONVERGED_STATUSES = frozenset({"converged", "Solve_Succeeded", "Solved_To_Acceptable_Level"})


@dataclass(frozen=True)
class Command:
    """Agent ``agent_id``'s answer to its observation of step ``step``.

    omega, accel            total command to apply, rad/s and m/s².
    omega_ref, accel_ref    the reference-law part (ω_R, a_R).
    omega_corr, accel_corr  the optimal correction (ω, a).
    neighbor_corrections    what it expects of each neighbour (u_m of (12); on the wire for viewers
                            and diagnostics, not in the record: R·M numbers per step).
    compute_ms              the controller's wall time, ms (≥ 0).
    in_formation            the agent's own view is inside F (63).
    solver_status           an optimising controller's solver status (mode "mpc": IPOPT's
                            return status, e.g. "Solve_Succeeded"; smoother "iterated":
                            "converged", "max_iter", "stalled" or "diverged"); "" for the others.
                            ``CONVERGED_STATUSES`` are the ones that count as converged.
    solver_iters            its iteration count; -1 when there is no solver.
    clamped_neighbors       ids of the neighbours this agent observed outside the physical envelope
                            (speed beyond the actuation limits, or a change between consecutive
                            observations no bounded command could make) and clamped into it for its
                            model (docs/actuation.md); optional on the wire (absent = none).
    """

    agent_id: int
    step: int
    omega: float
    accel: float
    omega_ref: float = 0.0
    accel_ref: float = 0.0
    omega_corr: float = 0.0
    accel_corr: float = 0.0
    neighbor_corrections: tuple[NeighborCorrection, ...] = ()
    compute_ms: float = 0.0
    in_formation: bool = False
    solver_status: str = ""
    solver_iters: int = -1
    clamped_neighbors: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        _set(self, "agent_id", _int("command.agent_id", self.agent_id, 0, MAX_ROBOT_ID))
        _set(self, "step", _int("command.step", self.step))
        for name, where in _COMMAND_FLOATS:
            _set(self, name, _float(where, getattr(self, name)))
        if self.compute_ms < 0:
            raise ProtocolError(f"command.compute_ms: must be >= 0, got {self.compute_ms}")
        ncs = _seq("command.neighbor_corrections", self.neighbor_corrections, MAX_NEIGHBORS)
        for nc in ncs:
            if not isinstance(nc, NeighborCorrection):
                raise ProtocolError("command.neighbor_corrections: every entry must be a NeighborCorrection")
        _unique_ids("command.neighbor_corrections", [nc.id for nc in ncs])
        _set(self, "neighbor_corrections", ncs)
        _set(self, "in_formation", _bool("command.in_formation", self.in_formation))
        if not isinstance(self.solver_status, str) or len(self.solver_status) > MAX_NAME_LEN:
            raise ProtocolError(f"command.solver_status: expected a string of at most {MAX_NAME_LEN} characters")
        _set(self, "solver_iters", _int("command.solver_iters", self.solver_iters, -1))
        clamped = tuple(_int("command.clamped_neighbors", i, 0, MAX_ROBOT_ID)
                        for i in _seq("command.clamped_neighbors", self.clamped_neighbors, MAX_NEIGHBORS))
        _unique_ids("command.clamped_neighbors", list(clamped))
        _set(self, "clamped_neighbors", clamped)


@dataclass(frozen=True)
class WorldState:
    """The truth at step ``step`` (for viewers): states[r] = (x, y, θ, v) of robot ids[r]."""

    step: int
    t: float
    ids: tuple[int, ...]
    states: tuple[tuple[float, float, float, float], ...]

    def __post_init__(self) -> None:
        _set(self, "step", _int("world_state.step", self.step))
        _set(self, "t", _float("world_state.t", self.t))
        ids = tuple(_int("world_state.ids", i, 0, MAX_ROBOT_ID) for i in _seq("world_state.ids", self.ids))
        _unique_ids("world_state.ids", list(ids))
        rows = _seq("world_state.states", self.states, exact=len(ids))
        states = tuple(
            tuple(row) if type(row) in (tuple, list) and len(row) == 4 and _finite(*row) else
            tuple(_float(f"world_state.states[{r}][{c}]", v)
                  for c, v in enumerate(_seq(f"world_state.states[{r}]", row, exact=4)))
            for r, row in enumerate(rows))
        _set(self, "ids", ids)
        _set(self, "states", states)


@dataclass(frozen=True)
class Formation:
    """The formation in force, over robot ids 0..M−1 after slot assignment.

    version        increases by one at every change (starts at 0).
    name           a label, e.g. "polygon" or "lattice".
    deltas         M×M symmetric matrix, deltas[i][j] = δ_ij (m) for robots i
                   and j, zero diagonal, positive off the diagonal
                   (M ≤ MAX_MATRIX_ROBOTS); empty when ``points`` is given.
    use_reference  False drops the reference law (Fig. 9).
    points         M target positions (x, y), m, robot-indexed (robot i's
                   slot), pairwise distinct: δ_ij = |q_i − q_j| (O(M) on the
                   wire instead of O(M²)); empty when ``deltas`` is given.
    Exactly one of ``deltas`` and ``points`` is non-empty.
    """

    version: int
    name: str
    deltas: tuple[tuple[float, ...], ...] = ()
    use_reference: bool = True
    points: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        _set(self, "version", _int("formation.version", self.version))
        if not isinstance(self.name, str):
            raise ProtocolError(f"formation.name: expected a string, got {type(self.name).__name__}")
        if len(self.name) > MAX_NAME_LEN:
            raise ProtocolError(f"formation.name: at most {MAX_NAME_LEN} characters")
        rows = _seq("formation.deltas", self.deltas, MAX_MATRIX_ROBOTS)
        m = len(rows)
        deltas = tuple(
            tuple(_float(f"formation.deltas[{i}][{j}]", v)
                  for j, v in enumerate(_seq(f"formation.deltas[{i}]", row, exact=m)))
            for i, row in enumerate(rows))
        for i in range(m):
            if deltas[i][i] != 0.0:
                raise ProtocolError(f"formation.deltas[{i}][{i}]: diagonal must be 0, got {deltas[i][i]}")
            for j in range(i + 1, m):
                a, b = deltas[i][j], deltas[j][i]
                if a <= 0:
                    raise ProtocolError(f"formation.deltas[{i}][{j}]: must be > 0, got {a}")
                if abs(a - b) > 1e-9 * max(1.0, abs(a)):
                    raise ProtocolError(f"formation.deltas[{i}][{j}]: matrix must be symmetric ({a} != {b})")
        points = tuple(
            (_float(f"formation.points[{i}][0]", p[0]), _float(f"formation.points[{i}][1]", p[1]))
            for i, p in enumerate(_seq(f"formation.points[{i}]", row, exact=2)
                                  for i, row in enumerate(_seq("formation.points", self.points))))
        if len(set(points)) != len(points):
            first = next(i for i, p in enumerate(points) if points.index(p) != i)
            raise ProtocolError(f"formation.points[{first}]: duplicates point {points.index(points[first])} "
                                f"({points[first][0]}, {points[first][1]})")
        if bool(deltas) == bool(points):
            raise ProtocolError("formation.deltas: exactly one of deltas and points must be given")
        _set(self, "deltas", deltas)
        _set(self, "points", points)
        _set(self, "use_reference", _bool("formation.use_reference", self.use_reference))

    @property
    def size(self) -> int:
        """M, the number of robots the formation covers."""
        return len(self.points) or len(self.deltas)

    def delta(self, i: int, j: int) -> float:
        """δ_ij, m."""
        if self.points:
            (xi, yi), (xj, yj) = self.points[i], self.points[j]
            return math.hypot(xi - xj, yi - yj)
        return self.deltas[i][j]


RECORD_STREAMS = ("step", "final", "event")
MAX_RECORD_DEPTH = 6


_JSON_ATOMS = frozenset((type(None), bool, int, str))


def _json_plain(value: Any) -> bool:
    """True if ``value`` is a JSON-like value built of exactly the plain types (dict, list,
    tuple, str keys, None/bool/int/str, finite float) within MAX_RECORD_DEPTH: the fast check
    of every record line (a step row of a large team is thousands of numbers), with no copy
    and no path built. False sends the value to ``_json_value``, which accepts subclasses
    (e.g. numpy floats) or raises the error naming the field."""
    isfinite = math.isfinite
    stack = [(value, 0)]
    while stack:
        v, d = stack.pop()
        t = type(v)
        if t is dict or t is list or t is tuple:
            if d + 1 > MAX_RECORD_DEPTH and v:
                return False
            items = v.items() if t is dict else enumerate(v)
            for k, x in items:
                if t is dict and type(k) is not str:
                    return False
                tx = type(x)
                if tx is float:
                    if not isfinite(x):
                        return False
                elif tx not in _JSON_ATOMS:
                    stack.append((x, d + 1))
        elif t is float:
            if not isfinite(v):
                return False
        elif t not in _JSON_ATOMS:
            return False
    return True


def _json_value(where: str, value: Any, depth: int = 0) -> Any:
    """A JSON-like value (None, bool, int, finite float, str, list, str-keyed map), copied."""
    if depth > MAX_RECORD_DEPTH:
        raise ProtocolError(f"{where}: nested deeper than {MAX_RECORD_DEPTH}")
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ProtocolError(f"{where}: must be finite, got {value}", "non_finite")
        return value
    if isinstance(value, (list, tuple)):
        return [_json_value(f"{where}[{i}]", v, depth + 1) for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ProtocolError(f"{where}: keys must be strings, got {type(k).__name__}")
            out[k] = _json_value(f"{where}.{k}", v, depth + 1)
        return out
    raise ProtocolError(f"{where}: unsupported type {type(value).__name__}")


@dataclass(frozen=True)
class RecordLine:
    """A line of the run's record, as the world writes it, for viewers ({ns}/viewer/record).

    stream            "step" or "final" (a trajectory.jsonl line) or "event" (events.jsonl).
    origin_ns         the run's log time origin, ns since the epoch (meta.json).
    collision_radius  the scenario's world.collision_radius, m.
    body              the line: a JSON object (str keys; None, bool, int, finite float, str,
                      lists, maps; at most MAX_RECORD_DEPTH deep). Its fields are checked by
                      the viewer that draws them (``world.foxglove_channels``).
    obstacles         the scenario's static obstacles, (x, y, radius) in m, world frame, on
                      every line so that a viewer that joins late draws them (optional on
                      the wire: absent means none).
    """

    stream: str
    origin_ns: int
    collision_radius: float
    body: dict
    obstacles: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if self.stream not in RECORD_STREAMS:
            raise ProtocolError(f"record_line.stream: expected one of {RECORD_STREAMS}, got {self.stream!r}")
        _set(self, "origin_ns", _int("record_line.origin_ns", self.origin_ns, 0, 2 ** 63 - 1))
        _set(self, "collision_radius", _float("record_line.collision_radius", self.collision_radius))
        if not isinstance(self.body, dict):
            raise ProtocolError(f"record_line.body: expected a map, got {type(self.body).__name__}")
        if not _json_plain(self.body):
            _set(self, "body", _json_value("record_line.body", self.body))
        if self.obstacles:
            obstacles = []
            for k, ob in enumerate(_seq("record_line.obstacles", self.obstacles, MAX_ROBOTS)):
                x, y, r = (_float(f"record_line.obstacles[{k}][{j}]", v)
                           for j, v in enumerate(_seq(f"record_line.obstacles[{k}]", ob, exact=3)))
                if r <= 0:
                    raise ProtocolError(f"record_line.obstacles[{k}][2]: radius must be > 0, got {r}")
                obstacles.append((x, y, r))
            _set(self, "obstacles", tuple(obstacles))
        else:
            _set(self, "obstacles", ())

