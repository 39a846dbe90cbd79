"""Scenario files (TOML): load, validate, write back.

``load_scenario(path)`` / ``parse_scenario(text)`` return a frozen ``Scenario``;
every error is a ``ScenarioError`` naming the field (``robots.speed: must be >
0, got -1``); unknown keys are rejected. ``dump_scenario(s)`` writes a TOML
text that loads back to the same scenario (the record's ``scenario.toml``).

Format and defaults (every key optional except where marked)::

    name = "scenario"          # label of the run
    seed = 0                   # integer >= 0, all randomness derives from it
    duration = 60.0            # s of simulated time, > 0
    controller = "reference"   # reference | cuf | infinite | mpc (the agents' mode); TOML
                               # forbids this key next to a [controller] table, so
                               # the mode may instead be [controller] mode = "cuf"
    stop_when_formed = false   # stop at the first step where every robot's view is in F (63)
    stepping = "lockstep"      # lockstep | realtime

    [robots]
    count = 5                  # 2..1024 (protocol.messages.MAX_ROBOTS)
    speed = 1.0                # common initial speed, m/s, > 0
    box = 10.0                 # positions uniform in [-box, box]^2, m
    min_separation = 2.0       # no pair closer than this at the start, m
    heading_spread = pi/3      # headings uniform in [-spread, spread], rad
    initial = [[x, y, theta, v], ...]   # explicit start (count rows); overrides the draw

    [formation]                # also the value of each event's `formation`
    shape = "polygon"          # polygon | line | explicit | lattice | points
    side = 5.0                 # polygon: side length, m
    spacing = 5.0              # line: δ_ab = spacing·|a − b|; lattice: bond length, m
    deltas = [[...], ...]      # explicit: count×count symmetric matrix over vertices
                               # (count <= protocol.messages.MAX_MATRIX_ROBOTS = 128)
    lattice = "hex"            # lattice: hex (triangular, 6 neighbours) | square (4)
    region = "disc"            # lattice: disc (centred at 0) | rect (centred at 0)
    # radius = 30.0            # lattice, disc: radius, m (no default: the smallest disc
                               # around 0 that holds count lattice sites)
    size = [40.0, 30.0]        # lattice, rect: [width, height], m (no default: the
                               # smallest square around 0 that holds count sites)
    points = [[x, y], ...]     # points: count distinct target positions, m; δ_ab = |q_a − q_b|
    slots = "assigned"         # assigned | by_id (docs/controller.md §5; world.formation)
    use_reference = true       # false drops the reference law (Fig. 9)
    # a lattice keeps its `count` sites nearest the centre (world.formation.lattice_points);
    # a region that holds fewer is an error naming formation.radius / formation.size

    [sensing]
    graph = "complete"         # complete | knearest | range
    k = 2                      # knearest: neighbours per robot, 1..min(count-1, max_neighbors)
    radius = 10.0              # range: sensing radius, m
    max_neighbors = 64         # at most this many neighbours in one observation, 1..1023:
                               # complete sensing needs count-1 <= max_neighbors (else an
                               # error naming it); range keeps the max_neighbors nearest
    obstacle_range = 10.0      # an obstacle is sensed when its surface, |p_i − c_o| − r_o,
                               # is at most this far, m, > 0
    max_obstacles = 8          # the nearest this many sensed obstacles (by surface distance,
                               # ties by lower index) go in an observation, nearest first,
                               # 0..64 (protocol.messages.MAX_OBSTACLES); 0 senses none

    [world]
    dt = 0.1                   # control period Δt, s
    substeps = 10              # Euler–Maruyama sub-steps per Δt
    sigma_theta = 0.1          # heading noise intensity, rad/√s
    sigma_v = 0.1              # speed noise intensity, m/s/√s
    command_timeout = 5.0      # lockstep: wall s to wait for a step's commands
    max_command_age = 0.5      # realtime: oldest usable command, s of simulated time
    collision_radius = 0.2     # a pair closer than this is a collision, m
    max_speed = 10.0           # actuation limits (on by default; docs/actuation.md), > 0:
    max_omega = 10.0           #   |v| ≤ max_speed m/s (the integrated state, every sub-step),
    max_accel = 10.0           #   |ω| ≤ max_omega rad/s, |a| ≤ max_accel m/s² (the commands)
    reverse = true             # may v go negative (down to −max_speed)? false: v ≥ 0

    [[events]]                 # scheduled formation changes (Fig. 9)
    t = 60.0                   # s, applied at the first step with t_k >= t
    formation = { shape = "line", spacing = 5.0, use_reference = false, slots = "by_id" }

    [[obstacles]]              # static disc obstacles (none by default), world frame, m
    x = 10.0                   # centre (required)
    y = 0.0                    # centre (required)
    radius = 1.5               # > 0 (required)
    # robot i touches obstacle o when |p_i − c_o| − r_o − world.collision_radius < 0:
    # counted (metrics obstacle_collisions), not prevented. A start inside an obstacle is
    # refused: robots.initial here, a drawn start by the world's draw (world.dynamics.
    # initial_states; launch checks it before anything starts), naming the obstacle and robot.

    [faults]                   # world side, seeded, all off by default
    obs_noise_pos = 0.0        # std of added position noise in observations (neighbours and
                               # sensed obstacle centres), m
    obs_noise_heading = 0.0    # std of added relative-heading noise, rad
    drop_prob = 0.0            # probability an observation is not sent
    delay_steps = 0            # observations show the state of delay_steps steps ago
    accel_limit = 0.0          # a tighter |a| limit than world.max_accel (0 = none), m/s²
    omega_limit = 0.0          # a tighter |ω| limit than world.max_omega (0 = none), rad/s

    [network]
    namespace = "formation"
    endpoint = "tcp/127.0.0.1:7447"   # the world listens here, agents connect here
    lease_ms = 3000            # zenoh link lease (a frozen process is seen gone after it)

    [controller]               # agents.config fields by name; kept raw here,
    lam = 100                  # validated by agents.config.from_mapping
    reference = "agents.reference:flocking"   # the reference law, module:function (shipped:
                               # flocking, the paper's (8)-(9); consensus); see agents.reference

    [backend]                  # what the world drives (see "The ROS 2 backend" below)
    kind = "sim"               # sim (default: the integrator) | ros2 (robots over rmw_zenoh)
    router = "tcp/127.0.0.1:7447"   # ros2: the robots' router (rmw_zenohd); the world is its client
    domain = 0                 # ros2: ROS_DOMAIN_ID, 0..232
    namespaces = ["tb3_0", ...]     # ros2: one per robot in robot-id order (count = robots.count)
    pose = "odom"              # odom: nav_msgs/msg/Odometry on <ns>/odom | pose: PoseStamped on <ns>/pose
    offsets = [[x, y, θ], ...] # odom only: each robot's odom origin in the common frame (default zeros)
    cmd = "twist"              # twist | twist_stamped: geometry_msgs/msg/Twist(Stamped) on <ns>/cmd_vel
    max_speed = 0.22           # m/s: commanded v clipped to [0, max_speed], 0 < max_speed <= world.max_speed
    max_omega = 2.84           # rad/s: |ω| clipped, 0 < max_omega <= world.max_omega
    pose_timeout = 0.5         # s: an older pose leaves its robot unobserved (and stopped), > 0

The ROS 2 backend (kind "ros2") steps in real time (``stepping`` must be
"realtime"), measures the robots instead of integrating them, so the
``[world]`` noise fields (``sigma_theta``, ``sigma_v``, ``substeps``) are
ignored; ``dt`` is its control period. ``[faults]`` still apply to the
observations. ``robots.initial``/``box`` only matter to the simulated robots
that ``python -m launch ... --ros2-sim`` starts (their start poses).

Actuation limits: ``Scenario.limits()`` (``Limits``) is the one envelope every robot
is held to and every agent clips its own command to: the ``[world]`` limits,
tightened by ``faults.omega_limit`` / ``faults.accel_limit`` when those are set and,
with the ROS 2 backend, by ``backend.max_speed`` / ``backend.max_omega`` (its
robots never reverse, as before). ``robots.speed`` and every ``robots.initial`` speed
must lie inside it.

Randomness (numpy ``default_rng``): initial conditions from
``default_rng(seed)`` (positions, then headings, redrawing positions until
separated), the world's noise from ``default_rng([seed, 1])`` (dynamics) and
``default_rng([seed, 2])`` (faults) and ``default_rng([seed, 3])`` (the sensed obstacles'
position noise, drawn only when there are obstacles). See ``world.dynamics.initial_states``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

from . import paper
from .keys import KeyExprError, check_namespace
from .messages import MAX_MATRIX_ROBOTS, MAX_NEIGHBORS, MAX_OBSTACLES, MAX_ROBOTS
from .ros2 import CMD_TYPES, POSE_TYPES, check_namespace as ros_namespace
from .zconfig import DEFAULT_ENDPOINT, DEFAULT_LEASE_MS, ZConfigError, check_endpoint

from .errors import ScenarioError  # noqa: E402  (defined in the leaf, re-exported here)

CONTROLLERS = ("reference", "cuf", "infinite", "mpc")
STEPPINGS = ("lockstep", "realtime")
SHAPES = ("polygon", "line", "explicit", "lattice", "points")
LATTICES = ("hex", "square")
REGIONS = ("disc", "rect")
DEFAULT_MAX_NEIGHBORS = 64
DEFAULT_OBSTACLE_RANGE = 10.0   # m, surface distance within which a robot senses an obstacle
DEFAULT_MAX_OBSTACLES = 8       # the nearest this many are sensed (the wire carries at most MAX_OBSTACLES)
MIN_POINT_GAP = 1e-6  # formation.points closer than this (m) are duplicates
SLOTS = ("assigned", "by_id")
GRAPHS = ("complete", "knearest", "range")
BACKENDS = ("sim", "ros2")
POSE_SOURCES = tuple(POSE_TYPES)   # odom, pose (protocol.ros2: the message type and topic of each)
CMD_KINDS = tuple(CMD_TYPES)       # twist, twist_stamped
DEFAULT_EPS = {"eps_r": paper.EPS_R, "eps_theta": paper.EPS_THETA, "eps_v": paper.EPS_V}   # F (63)


def parse_param(text: str) -> tuple[str, Any]:
    """``NAME=VALUE`` of a command-line ``--param``, VALUE in TOML syntax (a bare word is a string).

    ``lam=50`` → ("lam", 50), ``taus=[1, 2]`` → ("taus", [1, 2]),
    ``use_reference=false`` → ("use_reference", False), ``backend=fast`` → ("backend", "fast").
    The one parser of ``--param`` (launch, world, agents); ``ScenarioError`` when malformed.
    """
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise ScenarioError(f"--param: expected NAME=VALUE, got {text!r}")
    try:
        return name, tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        return name, value.strip()


@dataclass(frozen=True)
class RobotsSpec:
    count: int = 5
    speed: float = 1.0
    box: float = 10.0
    min_separation: float = 2.0
    heading_spread: float = math.pi / 3
    initial: tuple[tuple[float, float, float, float], ...] | None = None


@dataclass(frozen=True)
class FormationSpec:
    shape: str = "polygon"
    side: float = 5.0
    spacing: float = 5.0
    deltas: tuple[tuple[float, ...], ...] | None = None
    slots: str = "assigned"
    use_reference: bool = True
    lattice: str = "hex"
    region: str = "disc"
    radius: float | None = None
    size: tuple[float, float] | None = None
    points: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class SensingSpec:
    graph: str = "complete"
    k: int = 2
    radius: float = 10.0
    max_neighbors: int = DEFAULT_MAX_NEIGHBORS
    obstacle_range: float = DEFAULT_OBSTACLE_RANGE
    max_obstacles: int = DEFAULT_MAX_OBSTACLES


@dataclass(frozen=True)
class ObstacleSpec:
    """A static disc obstacle: centre (x, y) and radius, metres, in the world frame."""

    x: float
    y: float
    radius: float


@dataclass(frozen=True)
class WorldSpec:
    dt: float = 0.1
    substeps: int = 10
    sigma_theta: float = 0.1
    sigma_v: float = 0.1
    command_timeout: float = 5.0
    max_command_age: float = 0.5
    collision_radius: float = 0.2
    max_speed: float = 10.0
    max_omega: float = 10.0
    max_accel: float = 10.0
    reverse: bool = True


@dataclass(frozen=True)
class Limits:
    """The actuation envelope of a run (``Scenario.limits()``, the one owner).

    max_speed, max_omega, max_accel  |v| m/s, |ω| rad/s, |a| m/s²;
    min_speed                        the lowest speed: −max_speed when reversing is
                                     allowed, else 0.
    """

    max_speed: float
    max_omega: float
    max_accel: float
    min_speed: float

    @property
    def reverse(self) -> bool:
        return self.min_speed < 0


@dataclass(frozen=True)
class FormationEvent:
    t: float
    formation: FormationSpec


@dataclass(frozen=True)
class FaultsSpec:
    obs_noise_pos: float = 0.0
    obs_noise_heading: float = 0.0
    drop_prob: float = 0.0
    delay_steps: int = 0
    accel_limit: float = 0.0
    omega_limit: float = 0.0


@dataclass(frozen=True)
class NetworkSpec:
    namespace: str = "formation"
    endpoint: str = DEFAULT_ENDPOINT
    lease_ms: int = DEFAULT_LEASE_MS


@dataclass(frozen=True)
class Scenario:
    """A validated scenario; ``controller_params`` is the raw ``[controller]`` table."""

    name: str = "scenario"
    seed: int = 0
    duration: float = 60.0
    controller: str = "reference"
    stop_when_formed: bool = False
    stepping: str = "lockstep"
    robots: RobotsSpec = field(default_factory=RobotsSpec)
    formation: FormationSpec = field(default_factory=FormationSpec)
    sensing: SensingSpec = field(default_factory=SensingSpec)
    world: WorldSpec = field(default_factory=WorldSpec)
    events: tuple[FormationEvent, ...] = ()
    faults: FaultsSpec = field(default_factory=FaultsSpec)
    network: NetworkSpec = field(default_factory=NetworkSpec)
    controller_params: Mapping[str, Any] = field(default_factory=dict)
    backend: "BackendSpec" = field(default_factory=lambda: BackendSpec())
    obstacles: tuple[ObstacleSpec, ...] = ()

    @property
    def steps(self) -> int:
        """Number of control steps in ``duration``."""
        return int(round(self.duration / self.world.dt))

    def limits(self) -> Limits:
        """The actuation envelope: ``[world]`` limits, tightened by the faults' and (ROS 2) the backend's."""
        w, f, b = self.world, self.faults, self.backend
        speed, omega, accel = w.max_speed, w.max_omega, w.max_accel
        reverse = w.reverse
        if f.omega_limit > 0:
            omega = min(omega, f.omega_limit)
        if f.accel_limit > 0:
            accel = min(accel, f.accel_limit)
        if b.kind == "ros2":
            speed, omega, reverse = min(speed, b.max_speed), min(omega, b.max_omega), False
        return Limits(speed, omega, accel, -speed if reverse else 0.0)

    def eps(self) -> tuple[float, float, float]:
        """(ε_r, ε_θ, ε_v) of F (63): the [controller] values or the paper's defaults."""
        return tuple(float(self.controller_params.get(k, v)) for k, v in DEFAULT_EPS.items())

    def with_overrides(self, **changes: Any) -> "Scenario":
        """A copy with top-level fields changed (e.g. seed, duration), validated again."""
        text = dump_scenario(replace(self, **changes))
        return parse_scenario(text)


# Loading -----------------------------------------------------------------

def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"scenario: cannot read {path}: {exc.strerror}") from None
    return parse_scenario(text)


def parse_scenario(text: str) -> Scenario:
    """Validate a scenario from its TOML text."""
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario: not valid TOML: {exc}") from None
    return from_dict(raw)


def from_dict(raw: Mapping[str, Any]) -> Scenario:
    """Validate a scenario from its parsed table."""
    r = _Table("", raw)
    r.only("name", "seed", "duration", "controller", "stop_when_formed", "stepping", "robots",
           "formation", "sensing", "world", "events", "faults", "network", "controller", "backend", "obstacles")
    name = r.string("name", "scenario")
    seed = r.integer("seed", 0, lo=0)
    duration = r.number("duration", 60.0, positive=True)
    # TOML cannot hold both `controller = "cuf"` and a `[controller]` table:
    # either form is accepted, the table's `mode` key naming the mode.
    controller_raw = raw.get("controller", "reference")
    if isinstance(controller_raw, Mapping):
        controller_params = dict(controller_raw)
        controller = _Table("controller", {"mode": controller_params.pop("mode", "reference")}).choice(
            "mode", "reference", CONTROLLERS)
    else:
        controller_params = {}
        controller = r.choice("controller", "reference", CONTROLLERS)
    stop = r.boolean("stop_when_formed", False)
    stepping = r.choice("stepping", "lockstep", STEPPINGS)

    robots = _robots(r.table("robots"))
    formation = _formation(r.table("formation"), robots.count)
    sensing = _sensing(r.table("sensing"), robots.count)
    world = _world(r.table("world"))
    events = tuple(_event(t, robots.count) for t in r.tables("events"))
    faults = _faults(r.table("faults"))
    network = _network(r.table("network"))
    for key in DEFAULT_EPS:
        if key in controller_params:
            _Table("controller", controller_params).number(key, 0.0, positive=True)
    if round(duration / world.dt) < 1:
        raise ScenarioError(f"duration: {duration} s is shorter than one step of world.dt = {world.dt} s")
    backend = _backend(r.table("backend"), robots.count, stepping)
    for key in ("max_speed", "max_omega"):
        if getattr(backend, key) > getattr(world, key):
            raise ScenarioError(f"backend.{key}: {getattr(backend, key)} exceeds world.{key} = "
                                f"{getattr(world, key)} (the world's limits bound the backend's)")
    _check_speeds(robots, Scenario(world=world).limits(), world)   # the backend's limit binds its commands only
    obstacles = tuple(_obstacle(t) for t in r.tables("obstacles"))
    _check_initial_clear(robots, obstacles, world)
    return Scenario(name, seed, duration, controller, stop, stepping, robots, formation, sensing,
                    world, events, faults, network, controller_params, backend, obstacles)


def _robots(t: "_Table") -> RobotsSpec:
    t.only("count", "speed", "box", "min_separation", "heading_spread", "initial")
    count = t.integer("count", 5, lo=2, hi=MAX_ROBOTS)
    speed = t.number("speed", 1.0, positive=True)
    box = t.number("box", 10.0, positive=True)
    sep = t.number("min_separation", 2.0, non_negative=True)
    spread = t.number("heading_spread", math.pi / 3, non_negative=True)
    initial = None
    if "initial" in t.raw:
        initial = t.matrix("initial", rows=count, cols=4)
    elif sep > 0 and count * math.pi * (sep / 2) ** 2 > 0.5 * (2 * box + sep) ** 2:
        raise ScenarioError(f"robots.min_separation: {count} robots {sep} m apart do not fit "
                            f"in a box of half-width {box} m")
    return RobotsSpec(count, speed, box, sep, spread, initial)


def _formation(t: "_Table", count: int) -> FormationSpec:
    t.only("shape", "side", "spacing", "deltas", "slots", "use_reference", "lattice", "region", "radius",
           "size", "points")
    shape = t.choice("shape", "polygon", SHAPES)
    side = t.number("side", 5.0, positive=True)
    spacing = t.number("spacing", 5.0, positive=True)
    lattice = t.choice("lattice", "hex", LATTICES)
    region = t.choice("region", "disc", REGIONS)
    radius = t.number("radius", 1.0, positive=True) if "radius" in t.raw else None
    size = None
    if "size" in t.raw:
        size = t.matrix("size", rows=1, cols=2, flat=True)[0]
        for j, v in enumerate(size):
            if v <= 0:
                raise ScenarioError(f"{t.where('size')}[{j}]: must be > 0, got {v}")
    for key in ("radius", "size"):
        if key in t.raw and shape != "lattice":
            raise ScenarioError(f"{t.where(key)}: only with shape = \"lattice\"")
    if shape == "lattice":
        if radius is not None and region != "disc":
            raise ScenarioError(f"{t.where('radius')}: only with region = \"disc\" (rect takes size)")
        if size is not None and region != "rect":
            raise ScenarioError(f"{t.where('size')}: only with region = \"rect\" (disc takes radius)")
        from_region = _lattice_capacity(lattice, spacing, region, radius, size)
        if from_region is not None and from_region < count:
            key = "radius" if region == "disc" else "size"
            raise ScenarioError(f"{t.where(key)}: a {lattice} lattice of spacing {spacing} m holds only "
                                f"{from_region} sites in this {region}, fewer than robots.count = {count}; "
                                f"enlarge formation.{key} or omit it")
    deltas = None
    if shape == "explicit":
        if "deltas" not in t.raw:
            raise ScenarioError(f"{t.where('deltas')}: required when shape = \"explicit\"")
        if count > MAX_MATRIX_ROBOTS:
            raise ScenarioError(f"{t.where('deltas')}: an explicit matrix covers at most {MAX_MATRIX_ROBOTS} "
                                f"robots, robots.count = {count}; use shape = \"points\"")
        deltas = t.matrix("deltas", rows=count, cols=count)
        for i in range(count):
            if deltas[i][i] != 0:
                raise ScenarioError(f"{t.where('deltas')}[{i}][{i}]: diagonal must be 0")
            for j in range(i + 1, count):
                if deltas[i][j] <= 0 or deltas[i][j] != deltas[j][i]:
                    raise ScenarioError(f"{t.where('deltas')}[{i}][{j}]: must be > 0 and symmetric")
    elif "deltas" in t.raw:
        raise ScenarioError(f"{t.where('deltas')}: only with shape = \"explicit\"")
    points = None
    if shape == "points":
        if "points" not in t.raw:
            raise ScenarioError(f"{t.where('points')}: required when shape = \"points\"")
        value = t.raw["points"]
        if isinstance(value, list) and len(value) != count:
            raise ScenarioError(f"{t.where('points')}: expected robots.count = {count} points [x, y], "
                                f"got {len(value)}")
        points = t.matrix("points", rows=count, cols=2)
        dup = _duplicate_point(points, MIN_POINT_GAP)
        if dup is not None:
            i, j = dup
            raise ScenarioError(f"{t.where('points')}[{j}]: duplicates point {i} {list(points[i])} (closer than "
                                f"{MIN_POINT_GAP} m); every target point must be distinct")
    elif "points" in t.raw:
        raise ScenarioError(f"{t.where('points')}: only with shape = \"points\"")
    slots = t.choice("slots", "assigned", SLOTS)
    use_reference = t.boolean("use_reference", True)
    return FormationSpec(shape, side, spacing, deltas, slots, use_reference, lattice, region, radius, size,
                         points)


def _duplicate_point(points, gap: float) -> tuple[int, int] | None:
    """(i, j), i < j, of the first pair (by j) closer than ``gap``, or None (sweep along x)."""
    order = sorted(range(len(points)), key=lambda i: points[i])
    found = None
    for a, i in enumerate(order):
        for j in order[a + 1:]:
            if points[j][0] - points[i][0] >= gap:
                break
            if math.hypot(points[j][0] - points[i][0], points[j][1] - points[i][1]) < gap:
                pair = (min(i, j), max(i, j))
                found = pair if found is None or pair[1] < found[1] else found
    return found


def _lattice_capacity(lattice: str, spacing: float, region: str, radius: float | None,
                      size: tuple[float, float] | None) -> int | None:
    """Sites of the lattice inside its region, or None for the default (as large as needed).

    The same site rule as ``world.formation.lattice_points`` (a site on the
    boundary, within 1e-9 relative, is inside); counted here, in pure Python,
    so that a scenario is refused before anything starts.
    """
    if (radius if region == "disc" else size) is None:
        return None
    ext = radius if region == "disc" else max(size) / 2
    area = math.pi * radius ** 2 if region == "disc" else size[0] * size[1]
    cell = spacing ** 2 * (math.sqrt(3) / 2 if lattice == "hex" else 1.0)
    if area / cell > 4 * MAX_ROBOTS:  # far more than any team; no need to count
        return int(area / cell)
    n = int(ext / spacing) + 2
    tol = 1e-9 * max(1.0, ext)
    count = 0
    for j in range(-2 * n, 2 * n + 1):
        for i in range(-2 * n, 2 * n + 1):
            x, y = (i + 0.5 * j, j * math.sqrt(3) / 2) if lattice == "hex" else (i, j)
            x, y = x * spacing, y * spacing
            if region == "disc":
                count += math.hypot(x, y) <= radius + tol
            else:
                count += abs(x) <= size[0] / 2 + tol and abs(y) <= size[1] / 2 + tol
    return count


def _obstacle(t: "_Table") -> ObstacleSpec:
    t.only("x", "y", "radius")
    return ObstacleSpec(t.number("x", 0.0, required=True), t.number("y", 0.0, required=True),
                        t.number("radius", 0.0, positive=True, required=True))


def _check_initial_clear(robots: RobotsSpec, obstacles: tuple[ObstacleSpec, ...], world: WorldSpec) -> None:
    """No robot given by ``robots.initial`` starts with its disc (world.collision_radius) overlapping an
    obstacle. Drawn starts are checked where they are drawn (the world's initial states)."""
    if robots.initial is None:
        return
    for k, ob in enumerate(obstacles):
        for i, (x, y, *_rest) in enumerate(robots.initial):
            gap = math.hypot(x - ob.x, y - ob.y) - ob.radius - world.collision_radius
            if gap < 0:
                raise ScenarioError(f"obstacles[{k}]: robot {i} starts inside it (robots.initial[{i}] at "
                                    f"({x}, {y}) overlaps the disc by {-gap:.3g} m with collision_radius "
                                    f"{world.collision_radius} m)")


def _sensing(t: "_Table", count: int) -> SensingSpec:
    t.only("graph", "k", "radius", "max_neighbors", "obstacle_range", "max_obstacles")
    graph = t.choice("graph", "complete", GRAPHS)
    cap = t.integer("max_neighbors", DEFAULT_MAX_NEIGHBORS, lo=1, hi=MAX_NEIGHBORS)
    k = t.integer("k", min(2, count - 1), lo=1, hi=count - 1)
    radius = t.number("radius", 10.0, positive=True)
    if graph == "knearest" and k > cap:
        raise ScenarioError(f"sensing.k: must be <= sensing.max_neighbors = {cap}, got {k}")
    if graph == "complete" and count - 1 > cap:
        raise ScenarioError(f"sensing.max_neighbors: complete sensing gives each of the {count} robots "
                            f"{count - 1} neighbours, more than max_neighbors = {cap}; use graph = "
                            f"\"knearest\" or \"range\", or raise sensing.max_neighbors (at most {MAX_NEIGHBORS})")
    obstacle_range = t.number("obstacle_range", DEFAULT_OBSTACLE_RANGE, positive=True)
    max_obstacles = t.integer("max_obstacles", DEFAULT_MAX_OBSTACLES, lo=0, hi=MAX_OBSTACLES)
    return SensingSpec(graph, k, radius, cap, obstacle_range, max_obstacles)


def _world(t: "_Table") -> WorldSpec:
    t.only("dt", "substeps", "sigma_theta", "sigma_v", "command_timeout", "max_command_age",
           "collision_radius", "max_speed", "max_omega", "max_accel", "reverse")
    return WorldSpec(
        dt=t.number("dt", 0.1, positive=True),
        substeps=t.integer("substeps", 10, lo=1, hi=10_000),
        sigma_theta=t.number("sigma_theta", 0.1, non_negative=True),
        sigma_v=t.number("sigma_v", 0.1, non_negative=True),
        command_timeout=t.number("command_timeout", 5.0, positive=True),
        max_command_age=t.number("max_command_age", 0.5, positive=True),
        collision_radius=t.number("collision_radius", 0.2, non_negative=True),
        max_speed=t.number("max_speed", 10.0, positive=True),
        max_omega=t.number("max_omega", 10.0, positive=True),
        max_accel=t.number("max_accel", 10.0, positive=True),
        reverse=t.boolean("reverse", True),
    )


def _check_speeds(robots: RobotsSpec, limits: Limits, world: WorldSpec) -> None:
    """The robots start inside the envelope (else an error naming the field)."""
    if robots.speed > limits.max_speed:
        raise ScenarioError(f"robots.speed: {robots.speed} m/s exceeds the speed limit {limits.max_speed} m/s "
                            "(world.max_speed)")
    for i, row in enumerate(robots.initial or ()):
        v = row[3]
        if not limits.min_speed <= v <= limits.max_speed:
            why = (f"world.max_speed = {limits.max_speed}" if v > 0 else
                   "world.reverse = false" if not world.reverse else f"-world.max_speed = {limits.min_speed}")
            raise ScenarioError(f"robots.initial[{i}][3]: speed {v} m/s is outside the actuation limits ({why})")


def _event(t: "_Table", count: int) -> FormationEvent:
    t.only("t", "formation")
    when = t.number("t", 0.0, non_negative=True, required=True)
    if "formation" not in t.raw:
        raise ScenarioError(f"{t.where('formation')}: required")
    return FormationEvent(when, _formation(t.table("formation"), count))


def _faults(t: "_Table") -> FaultsSpec:
    t.only("obs_noise_pos", "obs_noise_heading", "drop_prob", "delay_steps", "accel_limit", "omega_limit")
    drop = t.number("drop_prob", 0.0, non_negative=True)
    if drop > 1:
        raise ScenarioError(f"faults.drop_prob: must be <= 1, got {drop}")
    return FaultsSpec(
        obs_noise_pos=t.number("obs_noise_pos", 0.0, non_negative=True),
        obs_noise_heading=t.number("obs_noise_heading", 0.0, non_negative=True),
        drop_prob=drop,
        delay_steps=t.integer("delay_steps", 0, lo=0, hi=10_000),
        accel_limit=t.number("accel_limit", 0.0, non_negative=True),
        omega_limit=t.number("omega_limit", 0.0, non_negative=True),
    )


def _network(t: "_Table") -> NetworkSpec:
    t.only("namespace", "endpoint", "lease_ms")
    ns = t.string("namespace", "formation")
    try:
        check_namespace(ns)
        endpoint = check_endpoint("network.endpoint", t.string("endpoint", DEFAULT_ENDPOINT))
    except (KeyExprError, ZConfigError) as exc:
        raise ScenarioError(str(exc) if "network." in str(exc) else f"network.{exc}") from None
    lease = t.integer("lease_ms", DEFAULT_LEASE_MS, lo=100, hi=3_600_000)
    return NetworkSpec(ns, endpoint, lease)


# The world backend ([backend]) ----------------------------------------------

@dataclass(frozen=True)
class BackendSpec:
    """``[backend]``: the simulator, or ROS 2 robots over rmw_zenoh (module docstring)."""

    kind: str = "sim"
    router: str = DEFAULT_ENDPOINT
    domain: int = 0
    namespaces: tuple[str, ...] = ()
    pose: str = "odom"
    offsets: tuple[tuple[float, float, float], ...] | None = None
    cmd: str = "twist"
    max_speed: float = 0.22
    max_omega: float = 2.84
    pose_timeout: float = 0.5


def _backend(t: "_Table", count: int, stepping: str) -> BackendSpec:
    t.only(*(f.name for f in BackendSpec.__dataclass_fields__.values()))
    kind = t.choice("kind", "sim", BACKENDS)
    try:
        router = check_endpoint("backend.router", t.string("router", DEFAULT_ENDPOINT))
    except ZConfigError as exc:
        raise ScenarioError(str(exc)) from None
    spec = dict(kind=kind, router=router, domain=t.integer("domain", 0, lo=0, hi=232),
                pose=t.choice("pose", "odom", POSE_SOURCES), cmd=t.choice("cmd", "twist", CMD_KINDS),
                max_speed=t.number("max_speed", 0.22, positive=True),
                max_omega=t.number("max_omega", 2.84, positive=True),
                pose_timeout=t.number("pose_timeout", 0.5, positive=True))
    names = t.raw.get("namespaces", [])
    if not isinstance(names, list):
        raise ScenarioError(f"{t.where('namespaces')}: expected a list of strings, got {names!r:.60}")
    try:
        spec["namespaces"] = tuple(ros_namespace(f"{t.where('namespaces')}[{i}]", ns) for i, ns in enumerate(names))
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    if "offsets" in t.raw:
        if spec["pose"] != "odom":
            raise ScenarioError(f"{t.where('offsets')}: only with pose = \"odom\" (poses are in the common frame)")
        spec["offsets"] = t.matrix("offsets", rows=count, cols=3)
    if kind == "ros2":
        if len(spec["namespaces"]) != count:
            raise ScenarioError(f"{t.where('namespaces')}: {len(spec['namespaces'])} namespaces for "
                                f"robots.count = {count}; give one per robot, in robot-id order")
        if len(set(spec["namespaces"])) != count:
            raise ScenarioError(f"{t.where('namespaces')}: must be distinct, got {list(spec['namespaces'])}")
        if stepping != "realtime":
            raise ScenarioError(f'stepping: must be "realtime" with backend.kind = "ros2" (robots do not '
                                f'wait), got {stepping!r}')
    return BackendSpec(**spec)


class _Table:
    """A TOML table with a dotted location, for error messages."""

    def __init__(self, path: str, raw: Any) -> None:
        if not isinstance(raw, Mapping):
            raise ScenarioError(f"{path or 'scenario'}: expected a table, got {type(raw).__name__}")
        self.path, self.raw = path, raw

    def where(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def only(self, *keys: str) -> None:
        unknown = sorted(set(self.raw) - set(keys))
        if unknown:
            raise ScenarioError(f"{self.where(unknown[0])}: unknown key; known: {', '.join(keys)}")

    def table(self, key: str) -> "_Table":
        return _Table(self.where(key), self.raw.get(key, {}))

    def tables(self, key: str) -> list["_Table"]:
        value = self.raw.get(key, [])
        if not isinstance(value, list):
            raise ScenarioError(f"{self.where(key)}: expected an array of tables ([[{key}]])")
        return [_Table(f"{self.where(key)}[{i}]", v) for i, v in enumerate(value)]

    def string(self, key: str, default: str) -> str:
        value = self.raw.get(key, default)
        if not isinstance(value, str) or not value:
            raise ScenarioError(f"{self.where(key)}: expected a non-empty string, got {value!r}")
        return value

    def choice(self, key: str, default: str, options: tuple[str, ...]) -> str:
        value = self.raw.get(key, default)
        if value not in options:
            raise ScenarioError(f"{self.where(key)}: expected one of {', '.join(options)}, got {value!r}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value = self.raw.get(key, default)
        if not isinstance(value, bool):
            raise ScenarioError(f"{self.where(key)}: expected true or false, got {value!r}")
        return value

    def integer(self, key: str, default: int, lo: int | None = None, hi: int | None = None) -> int:
        value = self.raw.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{self.where(key)}: expected an integer, got {value!r}")
        if lo is not None and value < lo:
            raise ScenarioError(f"{self.where(key)}: must be >= {lo}, got {value}")
        if hi is not None and value > hi:
            raise ScenarioError(f"{self.where(key)}: must be <= {hi}, got {value}")
        return value

    def number(self, key: str, default: float, positive: bool = False, non_negative: bool = False,
               required: bool = False) -> float:
        if required and key not in self.raw:
            raise ScenarioError(f"{self.where(key)}: required")
        value = self.raw.get(key, default)
        value = _num(self.where(key), value)
        if positive and value <= 0:
            raise ScenarioError(f"{self.where(key)}: must be > 0, got {value}")
        if non_negative and value < 0:
            raise ScenarioError(f"{self.where(key)}: must be >= 0, got {value}")
        return value

    def matrix(self, key: str, rows: int, cols: int, flat: bool = False) -> tuple[tuple[float, ...], ...]:
        value = self.raw.get(key)
        where = self.where(key)
        if flat:  # a single row written as a plain list, e.g. size = [w, h]
            if not isinstance(value, list) or len(value) != cols:
                raise ScenarioError(f"{where}: expected {cols} numbers, got {value!r:.60}")
            return (tuple(_num(f"{where}[{j}]", v) for j, v in enumerate(value)),)
        if not isinstance(value, list) or len(value) != rows:
            raise ScenarioError(f"{where}: expected {rows} rows, got {value!r:.60}")
        out = []
        for i, row in enumerate(value):
            if not isinstance(row, list) or len(row) != cols:
                raise ScenarioError(f"{where}[{i}]: expected {cols} numbers")
            out.append(tuple(_num(f"{where}[{i}][{j}]", v) for j, v in enumerate(row)))
        return tuple(out)


def _num(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ScenarioError(f"{where}: must be finite, got {value}")
    return value


# Writing -----------------------------------------------------------------

def dump_scenario(s: Scenario) -> str:
    """TOML text of a scenario, every value explicit (loads back equal)."""
    lines = [f"name = {_toml(s.name)}", f"seed = {s.seed}", f"duration = {_toml(s.duration)}",
             f"stop_when_formed = {_toml(s.stop_when_formed)}",
             f"stepping = {_toml(s.stepping)}", ""]
    robots = {k: v for k, v in vars(s.robots).items() if v is not None}
    for title, values in (("robots", robots), ("formation", _formation_dict(s.formation)),
                          ("sensing", vars(s.sensing)), ("world", vars(s.world)),
                          ("faults", vars(s.faults)), ("network", vars(s.network)),
                          ("controller", {"mode": s.controller, **s.controller_params})):
        lines.append(f"[{title}]")
        lines += [f"{k} = {_toml(v)}" for k, v in values.items()]
        lines.append("")
    for ev in s.events:
        lines += ["[[events]]", f"t = {_toml(ev.t)}", f"formation = {_toml(_formation_dict(ev.formation))}", ""]
    for ob in s.obstacles:
        lines += ["[[obstacles]]", f"x = {_toml(ob.x)}", f"y = {_toml(ob.y)}", f"radius = {_toml(ob.radius)}", ""]
    if s.backend != BackendSpec():
        lines += ["[backend]"] + [f"{k} = {_toml(v)}" for k, v in vars(s.backend).items() if v is not None] + [""]
    return "\n".join(lines)


def _formation_dict(f: FormationSpec) -> dict[str, Any]:
    return {k: v for k, v in vars(f).items() if v is not None}


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_key(k)} = {_toml(x)}" for k, x in v.items()) + " }"
    raise ScenarioError(f"scenario: cannot write a value of type {type(v).__name__}")


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else _toml(k)
