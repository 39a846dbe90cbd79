"""The obstacle clearance cost in the smoother (docs/controller.md §11).

The fast obstacle kernel against the filterpy oracle of the same augmented model,
the paper's kernel untouched where obstacles cannot matter, frame invariance, a
robot heading at an obstacle turned away, CUF's target set, and the clear refusals
(the IPLS smoother, mpc baseline). Oracle tolerances are those of
tests/agents/test_controller_oracle.py.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agents import controller, smoother
from agents.config import ConfigError, ControllerConfig
from agents.model import build_problem, obstacle_rows
from agents.view import LocalView, Neighbor, Obstacle
from analysis.closedloop import local_view
from tests.support import random_view

ATOL = 1e-7
RTOL = 1e-6
CUF_TAUS = (1.0, 2.0, 3.0)


def _near_obstacles(rng: np.random.Generator, view: LocalView, robot_radius: float) -> LocalView:
    """The view with 1-3 discs each 0.2-3 m (clearance) from the agent or one of its neighbours."""
    robots = [(0.0, 0.0)] + [nb.rel_pos for nb in view.neighbors]
    obstacles = []
    for _ in range(rng.integers(1, 4)):
        px, py = robots[rng.integers(len(robots))]
        radius = rng.uniform(0.5, 1.5)
        a = rng.uniform(-math.pi, math.pi)
        dist = radius + robot_radius + rng.uniform(0.2, 3.0)
        obstacles.append(Obstacle((px + dist * math.cos(a), py + dist * math.sin(a)), radius))
    return dataclasses.replace(view, obstacles=tuple(obstacles))


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
@pytest.mark.parametrize("m", [1, 4])
def test_fast_obstacle_kernel_matches_filterpy_oracle_near_obstacles(m, mode):
    config = ControllerConfig() if mode == "infinite" else ControllerConfig(taus=CUF_TAUS)
    slow = config.replace(backend="filterpy")
    rng = np.random.default_rng(500 + 10 * m + len(mode))
    for _ in range(10):
        problem = build_problem(_near_obstacles(rng, random_view(rng, m), config.robot_radius), config)
        assert problem.k >= 1
        fast = controller.correction(problem, mode, config)
        oracle = controller.correction(problem, mode, slow)
        assert fast.x1.shape == (problem.n + 2,)
        np.testing.assert_allclose(fast.x1, oracle.x1, rtol=RTOL, atol=ATOL * config.dt)
        np.testing.assert_allclose(fast.u, oracle.u, rtol=RTOL, atol=ATOL)


def test_obstacle_kernel_with_a_plug_in_law_matches_the_oracle():
    config = ControllerConfig(reference="agents.reference:consensus")
    rng = np.random.default_rng(41)
    for _ in range(3):
        problem = build_problem(_near_obstacles(rng, random_view(rng, 2), config.robot_radius), config)
        fast = controller.correction(problem, "infinite", config)
        oracle = controller.correction(problem, "infinite", config.replace(backend="filterpy"))
        np.testing.assert_allclose(fast.u, oracle.u, rtol=RTOL, atol=ATOL)


def _projects(problem, mode, config) -> bool:
    passes, _ = controller.forward(problem, mode, config)
    return bool(np.any(passes[6]))


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_obstacles_out_of_reach_leave_the_papers_correction_unchanged(mode):
    """Obstacles 500 m away: zero rows at every sigma point, and p feeds back into nothing.

    The paper's state is the leading block of the augmented one (Cholesky is lower
    triangular, c = α²(n + κ) = 3 for both with κ = 3 − n), so the correction is the
    paper kernel's to rounding, on states where neither kernel projects an indefinite
    covariance (there the extra rows change the projection, docs/controller.md §11).
    """
    config = ControllerConfig() if mode == "infinite" else ControllerConfig(taus=CUF_TAUS)
    rng = np.random.default_rng(17)
    checked = 0
    while checked < 6:
        view = random_view(rng, int(rng.integers(1, 5)))
        far = dataclasses.replace(view, obstacles=(Obstacle((500.0, -500.0), 2.0), Obstacle((-600.0, 0.0), 1.0)))
        plain, augmented = build_problem(view, config), build_problem(far, config)
        if _projects(plain, mode, config) or _projects(augmented, mode, config):
            continue
        checked += 1
        np.testing.assert_allclose(controller.correction(augmented, mode, config).u,
                                   controller.correction(plain, mode, config).u, rtol=0, atol=1e-11)


def test_views_without_obstacles_never_use_the_obstacle_kernel():
    smoother.law_forward_obstacle.cache_clear()
    rng = np.random.default_rng(3)
    for mode in ("infinite", "cuf"):
        controller.compute_control(random_view(rng, 2), mode, ControllerConfig(taus=CUF_TAUS))
    assert smoother.law_forward_obstacle.cache_info().currsize == 0


def _scene_view(states: np.ndarray, i: int, deltas: np.ndarray, discs: list[tuple[float, float, float]]) -> LocalView:
    """Robot i's view of world ``states`` with the world-frame discs (x, y, r) in its body frame."""
    x, y, th = states[i, :3]
    c, s = math.cos(th), math.sin(th)
    obstacles = tuple(Obstacle((c * (ox - x) + s * (oy - y), -s * (ox - x) + c * (oy - y)), r) for ox, oy, r in discs)
    return dataclasses.replace(local_view(states, i, None, deltas), obstacles=obstacles)


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_obstacle_correction_is_invariant_under_a_rotation_and_translation_of_the_scene(mode):
    config = ControllerConfig() if mode == "infinite" else ControllerConfig(taus=CUF_TAUS)
    states = np.array([[0.0, 0.0, 0.3, 2.0], [-4.0, 1.0, 0.1, 1.8], [-3.0, -4.0, 0.5, 2.2]])
    deltas = np.array([[0.0, 5.0, 5.0], [5.0, 0.0, 5.0], [5.0, 5.0, 0.0]])
    discs = [(5.0, 2.5, 1.0), (2.0, -3.0, 0.7)]
    base = controller.compute_control(_scene_view(states, 0, deltas, discs), mode, config)
    phi, shift = 1.1, np.array([30.0, -12.0])
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    moved = states.copy()
    moved[:, :2] = states[:, :2] @ rot.T + shift
    moved[:, 2] += phi
    moved_discs = [tuple(rot @ np.array([ox, oy]) + shift) + (r,) for ox, oy, r in discs]
    turned = controller.compute_control(_scene_view(moved, 0, deltas, moved_discs), mode, config)
    assert base.omega_corr != 0.0
    assert turned.omega_corr == pytest.approx(base.omega_corr, abs=1e-8)
    assert turned.accel_corr == pytest.approx(base.accel_corr, abs=1e-8)


def _heading_at_disc(speed: float) -> LocalView:
    """The agent at speed v heading at a disc 6 m ahead (slightly to its left), its neighbour 5 m behind."""
    return LocalView(speed, (Neighbor(1, (-5.0, 0.0), 0.0, speed, 5.0),), (Obstacle((6.0, 0.3), 1.0),))


def _min_smoothed_clearance(problem, mode, config) -> float:
    passes, ends = controller.forward(problem, mode, config)
    paths = smoother.backward_trajectories(passes, ends)          # (horizons, N + 1, n + 2)
    n = problem.n
    centre, grown = problem.obstacles[0, :2], problem.obstacles[0, 2]
    own = paths[..., n:n + 2]
    gaps = np.linalg.norm(own - centre, axis=-1) - grown
    return float(np.nanmin(gaps))


@pytest.mark.parametrize("mode,lam,speed", [("infinite", 100.0, 2.5), ("cuf", 100.0, 2.5),
                                            ("infinite", 1.0, 1.0), ("infinite", 100.0, 1.0)])
def test_a_robot_heading_at_an_obstacle_is_turned_away(mode, lam, speed):
    config = ControllerConfig(lam=lam)
    view = _heading_at_disc(speed)
    plain = controller.compute_control(dataclasses.replace(view, obstacles=()), mode, config)
    cmd = controller.compute_control(view, mode, config)
    assert cmd.omega_corr < plain.omega_corr - 1e-3        # away from the disc on its left: clockwise
    assert cmd.omega_corr < 0.0
    assert _min_smoothed_clearance(build_problem(view, config), mode, config) >= 0.0


def test_cuf_in_formation_keeps_correcting_while_an_obstacle_is_ahead():
    config = ControllerConfig()
    formed = LocalView(2.0, (Neighbor(1, (-5.0, 0.0), 0.0, 2.0, 5.0),))
    assert controller.compute_control(formed, "cuf", config).omega_corr == 0.0
    ahead = dataclasses.replace(formed, obstacles=(Obstacle((15.0, 0.5), 1.0),))
    cmd = controller.compute_control(ahead, "cuf", config)
    assert cmd.in_formation and cmd.omega_corr != 0.0
    beside = dataclasses.replace(formed, obstacles=(Obstacle((3.0, 6.0), 1.0),))   # clear of the course
    cmd = controller.compute_control(beside, "cuf", config)
    assert cmd.in_formation and cmd.omega_corr == 0.0 and cmd.accel_corr == 0.0


def test_obstacle_rows_are_the_clearance_penalty():
    m, margin = 2, 2.0
    obstacles = np.array([[3.0, 0.5, 1.2], [-1.0, 4.0, 0.7]])
    x = np.array([-4.0, 1.0, 2.0, -3.0, 0.1, 1.5, 0.2, -0.1, 1.0, 1.2, 0.4, 0.6])   # 4M + 4
    out = np.empty(m + 1)
    obstacle_rows(x, m, obstacles, margin, out)
    robots = [x[10:12], x[10:12] - x[[0, 2]], x[10:12] - x[[1, 3]]]
    for j, p in enumerate(robots):
        gaps = np.linalg.norm(p - obstacles[:, :2], axis=1) - obstacles[:, 2]
        assert out[j] ** 2 == pytest.approx(np.sum(np.maximum(0.0, margin - gaps) ** 2), rel=1e-12)


def test_the_posterior_linearisation_smoother_refuses_obstacles_naming_the_alternatives():
    config = ControllerConfig(smoother="iterated-posterior")     # "iterated": tests/agents/test_iterated_obstacles.py
    with pytest.raises(ConfigError, match="smoother=iterated or smoother=unscented"):
        controller.compute_control(_heading_at_disc(2.0), "infinite", config)


def test_the_mpc_baseline_refuses_obstacles():
    with pytest.raises(ConfigError, match="obstacles"):
        controller.compute_control(_heading_at_disc(2.0), "mpc", ControllerConfig())


def test_the_envelope_keeps_the_obstacles_of_a_view_it_clamps():
    from agents.envelope import Envelope

    config = ControllerConfig(max_speed=3.0)
    view = LocalView(2.0, (Neighbor(1, (-5.0, 0.0), 0.0, 9.0, 5.0),), (Obstacle((6.0, 0.3), 1.0),))
    admitted, clamped = Envelope(config).admit(view)
    assert clamped == (1,) and admitted.neighbors[0].speed == 3.0
    assert admitted.obstacles == view.obstacles
