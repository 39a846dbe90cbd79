"""Euler–Maruyama integration of the stochastic unicycles (docs/controller.md §1).

State of robot r: (x, y, θ, v); arrays are (R, 4), one row per robot id.

    dx = v cos θ dt,  dy = v sin θ dt,
    dθ = ω dt + σ_θ dW_θ,  dv = a dt + σ_v dW_v        (1)-(3)

ω, a are the totals (reference + correction) an agent commanded, held constant
over the control period Δt (zero-order hold) and integrated with ``substeps``
equal sub-steps h = Δt / substeps. θ is not wrapped (continuous heading).

Actuation limits (``protocol.scenario.Limits``, docs/actuation.md): the commands are
clipped first (``clip_commands``: |ω| ≤ max_omega, |a| ≤ max_accel), and the speed,
a state, is held in [min_speed, max_speed] after *every* sub-step
(``speed_range``), noise included: a motor saturates whatever pushes it. Values
inside the limits pass through ``np.minimum``/``np.maximum`` unchanged, bit for bit.

Reproducibility: each period draws exactly one block of standard normals of
shape (substeps, 2, R) from the given ``numpy.random.Generator``, whatever the
commands are, so the same seed and the same commands give the same trajectory
bit for bit.
"""

from __future__ import annotations

import numpy as np

from protocol.errors import ScenarioError

from .sensing import obstacle_array, obstacle_clearance

BLOCK_MAX = 64  # up to this many robots, the whole-block draw (the records of earlier versions)


def noise_rng(seed: int) -> np.random.Generator:
    """The world's dynamics noise stream: ``default_rng([seed, 1])``."""
    return np.random.default_rng([seed, 1])


def fault_rng(seed: int) -> np.random.Generator:
    """The world's fault-injection stream: ``default_rng([seed, 2])``."""
    return np.random.default_rng([seed, 2])


def obstacle_fault_rng(seed: int) -> np.random.Generator:
    """The noise stream of the sensed obstacles (``faults.obs_noise_pos``): ``default_rng([seed, 3])``,
    apart from the faults' stream so that adding obstacles leaves the neighbours' noise unchanged."""
    return np.random.default_rng([seed, 3])


def step(states: np.ndarray, omega: np.ndarray, accel: np.ndarray, dt: float, substeps: int,
         sigma_theta: float, sigma_v: float, rng: np.random.Generator,
         speed_range: tuple[float, float] | None = None, limited: np.ndarray | None = None) -> np.ndarray:
    """States after one control period Δt.

    states (R, 4) [x, y, θ, v]; omega, accel (R,) rad/s, m/s² (held);
    speed_range (lo, hi): v is held in [lo, hi] after every sub-step; ``limited``, an (R,)
    bool array, is set where that bound acted. Returns a new (R, 4) array.
    """
    s = np.array(states, dtype=float, copy=True)
    omega = np.asarray(omega, dtype=float)
    accel = np.asarray(accel, dtype=float)
    n = s.shape[0]
    h = dt / substeps
    xi = rng.standard_normal((substeps, 2, n))
    sq = np.sqrt(h)
    x, y, th, v = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
    for k in range(substeps):
        c, sn = np.cos(th), np.sin(th)
        x = x + v * c * h
        y = y + v * sn * h
        th = th + omega * h + sigma_theta * sq * xi[k, 0]
        v = v + accel * h + sigma_v * sq * xi[k, 1]
        if speed_range is not None:
            held = np.minimum(np.maximum(v, speed_range[0]), speed_range[1])
            if limited is not None:
                limited |= held != v
            v = held
    return np.column_stack([x, y, th, v])


def initial_states(scenario) -> np.ndarray:
    """(count, 4) array of [x, y, θ, v] at t = 0 for a ``protocol.scenario.Scenario``.

    Explicit ``robots.initial`` if given; else from ``default_rng(seed)``:
    up to BLOCK_MAX robots, draw all positions uniform in [−box, box]² (one
    (count, 2) block) until every pair is at least ``min_separation`` apart;
    above (a whole block is then almost never separated: 100 robots in a 50 m
    box have ≈ 25 close pairs on average), place the robots one at a time,
    each drawn uniform until it is ``min_separation`` from those placed
    (random sequential addition); then headings uniform in
    [−heading_spread, heading_spread]; every speed is ``robots.speed``.

    Obstacles: a drawn start whose disc (``world.collision_radius``) overlaps an obstacle is
    refused, ``ScenarioError`` naming the obstacle, the robot and the seed (no re-draw: the
    draw, and so every run without obstacles, stays as it was). ``launch.catalog.plan``
    calls this before any process starts; explicit starts are checked by the parser.
    """
    r = scenario.robots
    if r.initial is not None:
        return np.array(r.initial, dtype=float)
    rng = np.random.default_rng(scenario.seed)
    p = _block_positions(rng, r) if r.count <= BLOCK_MAX else _sequential_positions(rng, r)
    theta = rng.uniform(-r.heading_spread, r.heading_spread, size=r.count)
    states = np.column_stack([p, theta, np.full(r.count, r.speed)])
    if scenario.obstacles:
        _refuse_start_inside(scenario, states)
    return states


def _refuse_start_inside(scenario, states: np.ndarray) -> None:
    """ScenarioError for the first (obstacle, robot) pair, by obstacle then robot, in contact at t = 0."""
    obstacles = obstacle_array(scenario.obstacles)
    gap = obstacle_clearance(states, obstacles, scenario.world.collision_radius)   # (R, K)
    hits = np.argwhere(gap.T < 0)          # (obstacle, robot), sorted by obstacle then robot
    if len(hits):
        k, i = (int(v) for v in hits[0])
        x, y = states[i, :2].tolist()
        raise ScenarioError(
            f"obstacles[{k}]: robot {i}'s drawn start (seed {scenario.seed}, robots.box {scenario.robots.box}) "
            f"at ({x:.3f}, {y:.3f}) overlaps it by {-gap[i, k]:.3g} m with collision_radius "
            f"{scenario.world.collision_radius} m; give robots.initial, move the obstacle or change the seed")


def _block_positions(rng: np.random.Generator, r) -> np.ndarray:
    iu = np.triu_indices(r.count, 1)
    for _ in range(1_000_000):
        p = rng.uniform(-r.box, r.box, size=(r.count, 2))
        d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)
        if np.all(d[iu] >= r.min_separation):
            return p
    raise RuntimeError("robots.min_separation: could not place the robots")  # pragma: no cover


def _sequential_positions(rng: np.random.Generator, r) -> np.ndarray:
    p = np.empty((r.count, 2))
    for i in range(r.count):
        for _ in range(1_000_000):
            c = rng.uniform(-r.box, r.box, size=2)
            if i == 0 or np.min(np.linalg.norm(p[:i] - c, axis=-1)) >= r.min_separation:
                p[i] = c
                break
        else:  # pragma: no cover - ruled out by the packing check of the scenario
            raise RuntimeError("robots.min_separation: could not place the robots")
    return p


def clip_commands(omega: np.ndarray, accel: np.ndarray, omega_limit: float, accel_limit: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The one command clipping: |ω| ≤ omega_limit, |a| ≤ accel_limit (0 = no limit); the
    run's limits are ``Scenario.limits()`` (the world's, tightened by the faults')."""
    if omega_limit > 0:
        omega = np.clip(omega, -omega_limit, omega_limit)
    if accel_limit > 0:
        accel = np.clip(accel, -accel_limit, accel_limit)
    return omega, accel
