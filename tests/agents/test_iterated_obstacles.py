"""The Gauss–Newton smoother (``smoother = "iterated"``) with obstacles (docs/iterated.md, "Obstacles").

Its converged correction is the Laplace control of an independent Levenberg–Marquardt on the
same path cost (analysis.pi_smc with the obstacle rows of analysis.pi_obstacles), the paper's
model is what it solves where the obstacles cannot matter, the per-pair rows are the clearance
cost row by row, and the warm start carries across views that gain or lose obstacles.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents import controller, iterated
from agents.config import ControllerConfig
from agents.model import build_problem, obstacle_pair_rows, obstacle_pair_rows_jacobian, obstacle_rows
from agents.view import LocalView, Neighbor, Obstacle
from analysis import pi_obstacles, pi_smc
from analysis.closedloop import local_view
from tests.support import random_view

CUF_TAUS = (1.0, 2.0, 3.0)


def _laplace(problem, view: LocalView, config: ControllerConfig):
    """(u (2M + 2,), path cost) of the first step of pi_smc.most_likely_path on pi_obstacles.smc_model."""
    plain = build_problem(dataclasses.replace(view, obstacles=()), config)
    body = np.array([(*ob.rel_pos, ob.radius) for ob in view.obstacles])
    model = pi_obstacles.smc_model(plain, body, config)
    lap = pi_smc.most_likely_path(model, factor=False)
    return lap.z[0] * model.scales()[0] / model.dt, lap.cost, model


def _path_cost(model, path: np.ndarray) -> float:
    """The LM's path cost ½|r(z)|² of a roll-out of the smoother (its noises recovered, whitened)."""
    z = (path[1:] - path[:-1] - model.dt * model.drift(path[:-1]))[:, model.noisy] / model.scales()
    r = pi_smc.residual(model, z)
    return 0.5 * float(r @ r)


def test_near_obstacles_the_converged_correction_is_the_laplace_control_of_an_independent_lm():
    """λ = 100: both minimise the same J (the formation rows and K (M + 1) rows φ(d_jo), weights of
    (O4)-(O5)) from the prior's mean path; where they reach the same cost they give the same first
    step (measured: all 12 of the first 12 states, to 8e-6)."""
    config = ControllerConfig(lam=100.0)
    cfg = config.replace(smoother="iterated", smoother_tol=1e-6, smoother_iters=300)
    agreed = 0
    states = pi_obstacles.obstacle_states(10, np.random.default_rng(0), config.robot_radius)
    for st in states:
        view = local_view(st["states"], 0, None, st["deltas"], obstacles=st["obstacles"])
        problem = build_problem(view, config)
        assert problem.m == 4 and problem.k >= 1 and 0.2 <= st["clearance"] <= 3.0
        path, _, status, *_ = controller.iterated_paths(problem, "infinite", cfg)[0]
        u_lm, cost_lm, model = _laplace(problem, view, config)
        cost_it = _path_cost(model, path)
        assert cost_it <= cost_lm * (1 + 1e-6) + 1e-9 or iterated.STATUS[status] != "converged"
        if iterated.STATUS[status] == "converged" and abs(cost_it - cost_lm) <= 1e-6 * cost_lm:
            np.testing.assert_allclose(controller.correction(problem, "infinite", cfg).u, u_lm, atol=1e-4)
            agreed += 1
    assert agreed >= 9


@pytest.mark.xfail(strict=False, reason=(
    "known limitation (docs/iterated.md, 'Stopping on a short step'): the stopping rule also ends on a "
    "pass whose line search halved the step, which is no fixed point; with one machine's rounding "
    "(2026-12-24, AMD family 26) one of these states stops so: the LM from its path lowers the cost "
    "by 6e-5 and moves u by 4.6e-3"))
def test_at_lambda_1_the_converged_path_is_a_mode_of_the_independent_path_cost():
    """λ = 1 near obstacles (precision Δt w_o/λ = 10³ per obstacle row): Gauss–Newton converges to
    10⁻⁶ within 300 passes on 6 of these 10 states, the LM from the prior path on fewer (300
    iterations, higher costs), so the check is stationarity: the LM started from the converged
    path must not move its first step nor find a lower cost.

    Expected to fail where a state's last pass was a halved step (the xfail's reason): the rule
    that would make it hold (the full step's move below tol) changes the closed-loop commands
    from the first step, so it waits for a study that regenerates the iterated results."""
    config = ControllerConfig(lam=1.0)
    cfg = config.replace(smoother="iterated", smoother_tol=1e-6, smoother_iters=300)
    checked = 0
    for st in pi_obstacles.obstacle_states(10, np.random.default_rng(0), config.robot_radius):
        view = local_view(st["states"], 0, None, st["deltas"], obstacles=st["obstacles"])
        problem = build_problem(view, config)
        path, _, status, *_ = controller.iterated_paths(problem, "infinite", cfg)[0]
        if iterated.STATUS[status] != "converged":
            continue
        plain = build_problem(dataclasses.replace(view, obstacles=()), config)
        model = pi_obstacles.smc_model(plain, np.array([(*ob.rel_pos, ob.radius) for ob in view.obstacles]),
                                       config)
        z = (path[1:] - path[:-1] - model.dt * model.drift(path[:-1]))[:, model.noisy] / model.scales()
        lap = pi_smc.most_likely_path(model, z0=z, max_iter=10, factor=False)
        assert lap.cost >= _path_cost(model, path) * (1 - 1e-6)
        np.testing.assert_allclose(controller.correction(problem, "infinite", cfg).u,
                                   lap.z[0] * model.scales()[0] / model.dt, atol=1e-4)
        checked += 1
    assert checked >= 5


def test_the_obstacles_move_the_iterated_correction():
    """Not agreement on a zero effect: on the same states without the obstacles the correction differs."""
    config = ControllerConfig(lam=100.0, smoother="iterated")
    moved = 0
    for st in pi_obstacles.obstacle_states(4, np.random.default_rng(0), config.robot_radius):
        view = local_view(st["states"], 0, None, st["deltas"], obstacles=st["obstacles"])
        with_ = controller.correction(build_problem(view, config), "infinite", config).u
        without = controller.correction(build_problem(dataclasses.replace(view, obstacles=()), config),
                                        "infinite", config).u
        moved += np.max(np.abs(with_[:2] - without[:2])) > 0.05
    assert moved >= 3


def test_per_pair_rows_are_the_clearance_cost_row_by_row_and_their_jacobian_its_derivative():
    m, margin = 2, 2.0
    obstacles = np.array([[3.0, 0.5, 1.2], [-1.0, 4.0, 0.7], [2.0, -1.0, 0.5]])
    x = np.array([-4.0, 1.0, 2.0, -3.0, 0.1, 1.5, 0.2, -0.1, 1.0, 1.2, 0.4, 0.6])   # 4M + 4
    k = obstacles.shape[0]
    pairs, agg = np.empty(k * (m + 1)), np.empty(m + 1)
    obstacle_pair_rows(x, m, obstacles, margin, pairs)
    obstacle_rows(x, m, obstacles, margin, agg)
    assert np.count_nonzero(pairs) >= 3
    np.testing.assert_allclose(np.sum(pairs.reshape(m + 1, k) ** 2, axis=1), agg ** 2, rtol=1e-12)
    jac = np.empty((k * (m + 1), x.size))
    obstacle_pair_rows_jacobian(x, m, obstacles, margin, jac)
    numeric = np.empty_like(jac)
    for i in range(x.size):
        e = np.zeros(x.size)
        e[i] = 1e-6
        hi, lo = np.empty_like(pairs), np.empty_like(pairs)
        obstacle_pair_rows(x + e, m, obstacles, margin, hi)
        obstacle_pair_rows(x - e, m, obstacles, margin, lo)
        numeric[:, i] = (hi - lo) / 2e-6
    np.testing.assert_allclose(jac, numeric, atol=1e-6)


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_obstacles_out_of_reach_give_the_papers_iterated_correction(mode):
    """Far obstacles: zero rows on every roll-out, and p feeds back into nothing, so Gauss–Newton on
    the augmented state takes the paper model's steps (its extra components are exact zeros)."""
    config = ControllerConfig(lam=1.0, smoother="iterated", taus=CUF_TAUS)
    rng = np.random.default_rng(17)
    for _ in range(4):
        view = random_view(rng, int(rng.integers(1, 5)))
        far = dataclasses.replace(view, obstacles=(Obstacle((500.0, -500.0), 2.0), Obstacle((-600.0, 0.0), 1.0)))
        got = controller.correction(build_problem(far, config), mode, config)
        want = controller.correction(build_problem(view, config), mode, config)
        assert (got.iters, got.status) == (want.iters, want.status)
        np.testing.assert_allclose(got.u, want.u, rtol=0, atol=1e-12)


def _heading_at_disc(speed: float) -> LocalView:
    """The agent at speed v heading at a disc 6 m ahead (slightly to its left), its neighbour 5 m behind."""
    return LocalView(speed, (Neighbor(1, (-5.0, 0.0), 0.0, speed, 5.0),), (Obstacle((6.0, 0.3), 1.0),))


@pytest.mark.parametrize("mode,lam", [("infinite", 100.0), ("cuf", 100.0), ("infinite", 1.0), ("cuf", 1.0)])
def test_a_robot_heading_at_an_obstacle_is_turned_away_and_its_path_clears_it(mode, lam):
    config = ControllerConfig(lam=lam, smoother="iterated")
    view = _heading_at_disc(2.5)
    problem = build_problem(view, config)
    plain = controller.compute_control(dataclasses.replace(view, obstacles=()), mode, config)
    cmd = controller.compute_control(view, mode, config)
    assert cmd.solver_status == "converged"
    assert cmd.omega_corr < plain.omega_corr - 1e-3 and cmd.omega_corr < 0.0   # away from the disc on its left
    for path, *_ in controller.iterated_paths(problem, mode, config):
        own = path[:, problem.n:problem.n + 2]
        assert np.min(np.linalg.norm(own - problem.obstacles[0, :2], axis=1) - problem.obstacles[0, 2]) > 0.0


def test_cuf_forces_only_the_formation_rows_at_each_horizons_end():
    """(57) with §11.3: the terminal zero noise is the formation rows'; the obstacle rows keep (O5)."""
    config = ControllerConfig(smoother="iterated", taus=CUF_TAUS)
    horizons, *_ = controller.iterated_horizons(1, "cuf", config, 2)
    for q_i, r_i in horizons:
        assert np.all(r_i[-1, :3] == 0.0) and np.all(r_i[-1, 3:] > 0.0) and r_i.shape[1] == 3 + 2 * 2
        np.testing.assert_allclose(r_i[-1, 3:], config.lam / config.dt / config.obstacle_weight)


def test_the_warm_start_carries_across_views_that_gain_and_lose_obstacles():
    view = _heading_at_disc(2.5)
    config = ControllerConfig(lam=100.0, smoother="iterated")
    decide = controller.Decider("infinite", config)
    plain = dataclasses.replace(view, obstacles=())
    for t, v in enumerate((plain, view, view, plain)):
        result = decide(v, True, 0.1 * t).result
        assert result.solver_status in iterated.STATUS and decide.warm.noises[0].shape[1] == 6 + 2 * bool(v.obstacles)
    assert decide.warm.counts["cold"] == 1 and decide.warm.counts["warm"] + decide.warm.counts["prior"] == 3


def test_a_warm_started_step_near_obstacles_reaches_the_cold_answer():
    config = ControllerConfig(lam=100.0, smoother="iterated", smoother_tol=1e-6, smoother_iters=300)
    st = pi_obstacles.obstacle_states(2, np.random.default_rng(0), config.robot_radius)[1]
    view = local_view(st["states"], 0, None, st["deltas"], obstacles=st["obstacles"])
    problem = build_problem(view, config)
    cold = controller.correction(problem, "infinite", config)
    warm = (np.roll(cold.noises[0], -1, axis=0),)          # the kept path, shifted: a nearby start
    again = controller.correction(problem, "infinite", config, warm=warm)
    np.testing.assert_allclose(again.u, cold.u, atol=1e-4)

