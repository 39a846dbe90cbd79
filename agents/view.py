"""What an agent knows (its local view) and what it decides (its command).

These are the controller's public input and output (docs/controller.md §6).
Everything is in the agent's body frame: the agent sits at the origin with
heading 0. Plain values only: no numpy arrays cross this API.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


class ViewError(ValueError):
    """A local view is unusable; the message names the field."""


def wrap_angle(a: float) -> float:
    """Wrap an angle to (−π, π]."""
    w = math.remainder(a, 2.0 * math.pi)
    return math.pi if w == -math.pi else w


@dataclass(frozen=True)
class Neighbor:
    """One observed neighbour m, in the observing agent's body frame.

    id           the neighbour's robot id.
    rel_pos      (x, y) of p_m − p_i, m, in i's body frame.
    rel_heading  θ_m − θ_i, rad (wrapped to (−π, π] on construction).
    speed        v_m, m/s.
    delta        δ_im, the nominal distance to keep, m.
    """

    id: int
    rel_pos: tuple[float, float]
    rel_heading: float
    speed: float
    delta: float

    @classmethod
    def from_observed(cls, id: int, rel_pos: tuple[float, float], rel_heading: float, speed: float,
                      delta: float) -> "Neighbor":
        """A neighbour from a decoded wire ``ObservedNeighbor`` (``agents.wire``), whose types,
        finiteness and heading were validated at the boundary: only what the wire cannot
        know is checked here (distance 0, δ > 0), so nothing is validated twice."""
        if rel_pos[0] == 0.0 and rel_pos[1] == 0.0 or math.hypot(*rel_pos) < 1e-9:
            raise ViewError(f"neighbors[id={id}].rel_pos: neighbour coincides with the agent (distance 0): "
                            "a collision")
        if not delta > 0:
            raise ViewError(f"neighbors[id={id}].delta: nominal distance must be > 0, got {delta}")
        nb = object.__new__(cls)
        for name, value in (("id", id), ("rel_pos", rel_pos), ("rel_heading", wrap_angle(rel_heading)),
                            ("speed", speed), ("delta", float(delta))):
            object.__setattr__(nb, name, value)
        return nb

    def __post_init__(self) -> None:
        where = f"neighbors[id={self.id}]"
        if isinstance(self.id, bool) or not isinstance(self.id, int) or self.id < 0:
            raise ViewError(f"neighbors: id must be a non-negative integer, got {self.id!r}")
        try:
            x, y = self.rel_pos
        except (TypeError, ValueError):
            raise ViewError(f"{where}.rel_pos: expected two numbers [x, y]") from None
        pos = (_number(f"{where}.rel_pos[0]", x), _number(f"{where}.rel_pos[1]", y))
        if math.hypot(*pos) < 1e-9:
            raise ViewError(f"{where}.rel_pos: neighbour coincides with the agent (distance 0): a collision")
        object.__setattr__(self, "rel_pos", pos)
        object.__setattr__(self, "rel_heading", wrap_angle(_number(f"{where}.rel_heading", self.rel_heading)))
        object.__setattr__(self, "speed", _number(f"{where}.speed", self.speed))
        delta = _number(f"{where}.delta", self.delta)
        if delta <= 0:
            raise ViewError(f"{where}.delta: nominal distance must be > 0, got {delta}")
        object.__setattr__(self, "delta", delta)


@dataclass(frozen=True)
class Obstacle:
    """One sensed static disc obstacle, in the observing agent's body frame.

    rel_pos  (x, y) of the disc's centre minus p_i, m, in i's body frame.
    radius   the disc's radius, m (> 0); the robot's own radius is the
             controller's ``robot_radius`` (the world's collision radius).
    """

    rel_pos: tuple[float, float]
    radius: float

    def __post_init__(self) -> None:
        try:
            x, y = self.rel_pos
        except (TypeError, ValueError):
            raise ViewError("obstacles.rel_pos: expected two numbers [x, y]") from None
        object.__setattr__(self, "rel_pos", (_number("obstacles.rel_pos[0]", x), _number("obstacles.rel_pos[1]", y)))
        radius = _number("obstacles.radius", self.radius)
        if radius <= 0:
            raise ViewError(f"obstacles.radius: must be > 0, got {radius}")
        object.__setattr__(self, "radius", radius)


@dataclass(frozen=True)
class LocalView:
    """Agent i's observation of itself, its neighbours and the obstacles it senses at one instant.

    own_speed  v_i, m/s (odometry).
    neighbors  the observed neighbours, in any order; ids are unique.
    obstacles  the sensed obstacles, nearest first (none: the paper's setting).
    """

    own_speed: float
    neighbors: tuple[Neighbor, ...]
    obstacles: tuple[Obstacle, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "own_speed", _number("own_speed", self.own_speed))
        obstacles = tuple(self.obstacles)
        for ob in obstacles:
            if not isinstance(ob, Obstacle):
                raise ViewError("obstacles: every entry must be an Obstacle")
        object.__setattr__(self, "obstacles", obstacles)
        nbs = tuple(self.neighbors)
        for nb in nbs:
            if not isinstance(nb, Neighbor):
                raise ViewError("neighbors: every entry must be a Neighbor")
        ids = [nb.id for nb in nbs]
        if len(set(ids)) != len(ids):
            raise ViewError(f"neighbors: ids must be unique, got {ids}")
        object.__setattr__(self, "neighbors", nbs)


@dataclass(frozen=True)
class ExpectedCorrection:
    """The correction (ω_m, a_m) agent i expects neighbour m to apply."""

    id: int
    omega_corr: float
    accel_corr: float


@dataclass(frozen=True)
class ControlResult:
    """An agent's decision for one control period.

    omega_ref, accel_ref    reference law (ω_R, a_R), rad/s and m/s².
    omega_corr, accel_corr  the optimal correction (ω, a) (42)/(52).
    neighbors               corrections expected of each neighbour (recorded by the world).
    in_formation            the agent's own view is inside F (63).
    compute_ms              wall time of the computation, ms.
    solver_status           mode "mpc": IPOPT's return status; "" otherwise.
    solver_iters            mode "mpc": IPOPT's iteration count; -1 otherwise.
    """

    omega_ref: float
    accel_ref: float
    omega_corr: float
    accel_corr: float
    neighbors: tuple[ExpectedCorrection, ...] = ()
    in_formation: bool = False
    compute_ms: float = 0.0
    solver_status: str = ""
    solver_iters: int = -1

    @property
    def omega(self) -> float:
        """Total turning rate ω_R + ω to apply."""
        return self.omega_ref + self.omega_corr

    @property
    def accel(self) -> float:
        """Total acceleration a_R + a to apply."""
        return self.accel_ref + self.accel_corr


def _number(where: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ViewError(f"{where}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ViewError(f"{where}: must be finite, got {value}")
    return value
