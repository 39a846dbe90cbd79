"""The iterated smoothers (agents/iterated.py): exact where linear, the most likely path where not,
and the default path untouched."""

from __future__ import annotations

import dataclasses
import json
import io

import numba
import numpy as np
import pytest

from agents import controller, iterated, probe, smoother
from agents.config import ConfigError, ControllerConfig
from agents.model import build_problem
from analysis import pi_smc
from tests.support import random_view

_RNG = np.random.default_rng(0)
N_X, N_Z = 6, 3
A_LIN = np.eye(N_X) + 0.03 * _RNG.normal(size=(N_X, N_X))
B_LIN = 0.1 * _RNG.normal(size=N_X)
H_LIN = _RNG.normal(size=(N_Z, N_X))


@numba.njit
def _linear_propagate(points, out, m, delta, params):
    for q in range(points.shape[0]):
        for i in range(points.shape[1]):
            acc = B_LIN[i]
            for j in range(points.shape[1]):
                acc += A_LIN[i, j] * points[q, j]
            out[q, i] = acc


@numba.njit
def _linear_measure(points, m, out):
    for q in range(points.shape[0]):
        for i in range(out.shape[1]):
            acc = 0.0
            for j in range(points.shape[1]):
                acc += H_LIN[i, j] * points[q, j]
            out[q, i] = acc


def _exact_posterior(x0, qk, rk, mu):
    """Batch Gaussian conditioning of the linear model: the exact smoothed means x̂_1..x̂_N."""
    steps = qk.shape[0]
    mean, xk = np.zeros(steps * N_X), x0.copy()
    for k in range(steps):
        xk = A_LIN @ xk + B_LIN
        mean[k * N_X:(k + 1) * N_X] = xk
    pw = [np.linalg.matrix_power(A_LIN, j) for j in range(steps + 1)]
    cov = np.zeros((steps * N_X, steps * N_X))
    for i in range(steps):
        for j in range(steps):
            cov[i * N_X:(i + 1) * N_X, j * N_X:(j + 1) * N_X] = sum(
                pw[i - l] @ np.diag(qk[l]) @ pw[j - l].T for l in range(min(i, j) + 1))
    hb = np.kron(np.eye(steps), H_LIN)
    gain = cov @ hb.T @ np.linalg.pinv(hb @ cov @ hb.T + np.diag(rk[1:].ravel()))
    return (mean + gain @ (np.tile(mu, steps) - hb @ mean)).reshape(steps, N_X)


@pytest.mark.parametrize("linearise", [0, 1])
@pytest.mark.parametrize("terminal", [False, True])
def test_linear_gaussian_one_pass_is_exact_and_the_second_confirms_it(linearise, terminal):
    kernel = iterated.model_kernel(_linear_propagate, _linear_measure, "test_linear")
    steps = 15
    x0 = _RNG.normal(size=N_X)
    qk = np.tile(np.array([0, 0, 1, 1, 0.5, 0.5]) * 1e-2, (steps, 1))
    rk = np.full((steps + 1, N_Z), 0.3)
    if terminal:
        rk[steps] = 0.0                          # CUF's zero terminal noise (57)
    delta = np.array([2.0])
    params = np.zeros(7)
    params[5] = 0.1
    path, passes, status, residuals, firsts, _, _ = kernel(x0, 1, delta, params, qk, rk, 1.0, 0.0, 3.0 - N_X,
                                                           10, 1e-9, linearise, np.zeros((0, N_X)))
    mu = np.zeros(N_Z)
    mu[0] = 2.0
    np.testing.assert_allclose(path[1:], _exact_posterior(x0, qk, rk, mu), atol=1e-10)
    assert iterated.STATUS[status] == "converged"
    assert passes == 2


def _states(m, count, seed, lam=1.0):
    rng = np.random.default_rng(seed)
    config = ControllerConfig(lam=lam)
    return [build_problem(random_view(rng, m), config) for _ in range(count)], config


@pytest.mark.parametrize("m", [1, 2, 4])
def test_iterated_reaches_the_most_likely_path_of_an_independent_levenberg_marquardt(m):
    """The Gauss–Newton smoother's fixed point is the MAP path of (53): analysis.pi_smc's LM (numpy,
    whitened noises, roll-out Jacobian), started from the converged path, must not move it."""
    problems, config = _states(m, 6, 100 + m)
    cfg = config.replace(smoother="iterated", smoother_tol=1e-6, smoother_iters=300)
    checked = 0
    for problem in problems:
        path, _, status, *_ = controller.iterated_paths(problem, "infinite", cfg)[0]
        if iterated.STATUS[status] != "converged":
            continue
        model = pi_smc.problem_model(problem, config)
        x = path
        z = (x[1:] - x[:-1] - config.dt * model.drift(x[:-1]))[:, model.noisy] / model.scales()
        lap = pi_smc.most_likely_path(model, z0=z, max_iter=50)
        u_lm = lap.z[0] * model.scales()[0] / config.dt
        u_it = controller.correction(problem, "infinite", cfg).u
        np.testing.assert_allclose(u_it, u_lm, atol=1e-4)   # GN converges linearly here: ~10 × tol
        checked += 1
    assert checked >= 2


def test_the_default_smoother_is_the_one_pass_kernel_bit_for_bit():
    problems, config = _states(4, 3, 7, lam=100.0)
    for mode in ("infinite", "cuf"):
        for problem in problems:
            got = controller.correction(problem, mode, config)
            passes, ends = controller.forward(problem, mode, config)
            x1 = smoother.backward_first_mean(*passes, ends)
            assert np.array_equal(got.x1, x1)
            assert (got.status, got.iters) == ("", -1)


def test_first_posterior_pass_is_the_unscented_smoother():
    problems, config = _states(4, 3, 8, lam=100.0)
    cfg = config.replace(smoother="iterated-posterior", smoother_iters=1)
    for problem in problems:
        np.testing.assert_allclose(controller.correction(problem, "infinite", cfg).u,
                                   controller.correction(problem, "infinite", config).u, atol=1e-9)


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_command_reports_passes_and_status(mode):
    view = random_view(np.random.default_rng(3), 2)
    cmd = controller.compute_control(view, mode, ControllerConfig(lam=1.0, smoother="iterated", taus=(1.0, 2.0)))
    assert cmd.solver_status in iterated.STATUS
    assert cmd.solver_iters >= 1
    assert np.isfinite(cmd.omega_corr) and np.isfinite(cmd.accel_corr)


def test_max_iter_is_reported_and_the_command_is_still_finite():
    view = random_view(np.random.default_rng(4), 4)
    cmd = controller.compute_control(view, "infinite", ControllerConfig(lam=1.0, smoother="iterated",
                                                                       smoother_iters=1, smoother_tol=1e-12))
    assert (cmd.solver_status, cmd.solver_iters) == ("max_iter", 1)
    assert np.isfinite(cmd.omega_corr)


def test_works_with_a_pluggable_reference_law():
    view = random_view(np.random.default_rng(5), 2)
    cmd = controller.compute_control(view, "infinite", ControllerConfig(
        lam=1.0, smoother="iterated", reference="agents.reference:consensus"))
    assert np.isfinite(cmd.omega_corr) and cmd.solver_iters >= 1


def test_probe_accepts_the_smoother_field():
    line = json.dumps({"mode": "infinite", "own_speed": 1.0, "params": {"smoother": "iterated", "lam": 1.0},
                       "neighbors": [{"id": 1, "rel_pos": [8.0, 0.0], "rel_heading": 0.0, "speed": 1.0,
                                      "delta": 5.0}]})
    out = io.StringIO()
    assert probe.run(io.StringIO(line + "\n"), out) == 0
    assert np.isfinite(json.loads(out.getvalue())["omega_corr"])


@pytest.mark.parametrize("changes, field", [({"smoother": "ekf"}, "smoother"),
                                            ({"smoother": "iterated", "backend": "filterpy"}, "smoother"),
                                            ({"smoother_iters": 0}, "smoother_iters"),
                                            ({"smoother_tol": -1.0}, "smoother_tol"),
                                            ({"smoother_cost_tol": -0.1}, "smoother_cost_tol"),
                                            ({"smoother_cost_tol": float("nan")}, "smoother_cost_tol")])
def test_bad_smoother_settings_name_the_field(changes, field):
    with pytest.raises(ConfigError, match=field):
        ControllerConfig(**changes)


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_the_riccati_gauss_newton_kernel_takes_the_sigma_point_kernels_steps(mode):
    """``gauss_newton_template`` (the "iterated" kernel) solves the same linearised problem as
    ``ipls_template`` with linearise = 1 (the linear RTS smoother of the Jacobian model): the
    same residual of every pass to rounding, hence the same path. (CUF: the old kernel's passes
    keep the exact terminal zero (57), the new one the merit's variance R_FLOOR; with weights of
    10⁸ the two drift apart after the first passes, so there only the first pass is compared.)"""
    problems, config = _states(4, 3, 21)
    cfg = config.replace(smoother="iterated", taus=(1.0, 2.0))
    horizons, alpha, ut_beta, kappa = controller.iterated_horizons(4, mode, cfg)
    q, r = horizons[-1]
    none = np.zeros((0, 18))
    for problem in problems:
        args = (problem.x0, 4, problem.delta, problem.params, q, r, alpha, ut_beta, kappa, 8, 1e-12)
        old = iterated.law_kernel(problem.law)(*args, 1, none)
        new = iterated.law_gauss_newton(problem.law)(*args, 0.0, none, np.zeros((0, 3)), 0.0)
        if mode == "cuf":
            np.testing.assert_allclose(new[3][0], old[3][0], rtol=1e-3, atol=1e-3)
            continue
        assert old[1] == new[1]
        ran = ~np.isnan(old[3])
        np.testing.assert_allclose(new[3][ran], old[3][ran], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(new[0][1], old[0][1], atol=1e-6)


@pytest.mark.parametrize("terminal", [False, True])
def test_the_riccati_gauss_newton_kernel_is_exact_on_a_linear_gaussian_model(terminal):
    kernel = iterated.model_gauss_newton(_linear_propagate, _linear_measure, "test_linear")
    steps = 15
    x0 = _RNG.normal(size=N_X)
    qk = np.tile(np.array([0, 0, 1, 1, 0.5, 0.5]) * 1e-2, (steps, 1))
    rk = np.full((steps + 1, N_Z), 0.3)
    if terminal:
        rk[steps] = 0.0
    params = np.zeros(7)
    params[5] = 0.1
    path, passes, status, *_ = kernel(x0, 1, np.array([2.0]), params, qk, rk, 1.0, 0.0, 3.0 - N_X, 10, 1e-9, 0.0,
                                      np.zeros((0, N_X)), np.zeros((0, 3)), 0.0)
    mu = np.zeros(N_Z)
    mu[0] = 2.0
    if terminal:      # the merit's terminal variance is R_FLOOR, not 0
        rk[steps] = iterated.R_FLOOR
    np.testing.assert_allclose(path[1:], _exact_posterior(x0, qk, rk, mu), atol=1e-7)
    assert iterated.STATUS[status] == "converged"


def _view_ids(view, ids):
    return dataclasses.replace(view, neighbors=tuple(dataclasses.replace(nb, id=i) for nb, i in zip(view.neighbors, ids)))


def test_the_decider_warm_starts_only_with_the_same_neighbour_set():
    view = random_view(np.random.default_rng(30), 2)
    config = ControllerConfig(lam=1.0, smoother="iterated")
    decide = controller.Decider("infinite", config)
    first = decide(view, True, 0.0).result
    assert decide.warm.counts == {"warm": 0, "prior": 0, "cold": 1}
    assert first.solver_status in iterated.STATUS and first.solver_iters >= 1
    again = decide(view, True, 0.1).result
    assert decide.warm.counts["warm"] + decide.warm.counts["prior"] == 1
    assert again.solver_status in iterated.STATUS and again.solver_iters >= 1
    other = _view_ids(view, [nb.id + 10 for nb in view.neighbors])       # same scene, other robots
    changed = decide(other, True, 0.2).result
    assert decide.warm.counts["cold"] == 2
    cold = controller.compute_control(other, "infinite", config)
    assert (changed.omega_corr, changed.accel_corr, changed.solver_iters) == (cold.omega_corr, cold.accel_corr,
                                                                              cold.solver_iters)


def test_a_warm_start_less_likely_than_the_prior_path_is_not_taken():
    view = random_view(np.random.default_rng(31), 2)
    config = ControllerConfig(lam=1.0, smoother="iterated")
    problem = build_problem(view, config)
    steps = controller.iterated_steps(problem.m, "infinite", config)
    bad = (np.full((steps[0], problem.n), 5.0),)           # 5 rad, 5 m/s per step: absurd
    cold = controller.correction(problem, "infinite", config)
    offered = controller.correction(problem, "infinite", config, warm=bad)
    assert offered.started == (False,) and cold.started == (False,)
    assert np.array_equal(offered.u, cold.u)


def test_the_warm_start_shifts_by_the_steps_elapsed_and_clears():
    warm = iterated.WarmStart()
    eps = np.arange(12.0).reshape(4, 3)
    warm.keep("k", 1.0, (eps,), (False,), False)
    np.testing.assert_array_equal(warm.initial("k", 1.2, 0.1, (4,))[0], np.vstack([eps[2:], np.zeros((2, 3))]))
    np.testing.assert_array_equal(warm.initial("k", None, 0.1, (4,))[0], np.vstack([eps[1:], np.zeros((1, 3))]))
    assert warm.initial("other", 1.1, 0.1, (4,)) == ()
    assert warm.initial("k", 1.5, 0.1, (4,)) == ()         # the whole horizon has passed
    warm.clear()
    assert warm.initial("k", 1.1, 0.1, (4,)) == ()


def test_the_passes_fast_parts_give_the_bits_of_their_generic_forms():
    """The Gauss–Newton pass's fast parts on the paper's model give the same bits as the generic
    forms they stand for (docs/iterated.md, "Cost"): h's Jacobian from its 6M structurally non-zero
    differences against h at all 2n + 1 shifted points, and the no-allocation roll-out of a path
    against F applied one point at a time; at random states, one with a neighbour at ρ = 0."""
    from agents import reference
    from agents.jitcache import specialise
    from agents.model import law_parts

    _, drift_cs, _, suffix = law_parts(reference.DEFAULT_LAW)
    row = specialise(iterated.row_template, suffix, inline=True, drift_cs=drift_cs)
    prop = specialise(iterated.propagate_template, suffix, row=row)
    fast_roll = specialise(iterated.rollout_template, suffix, options=iterated.NO_RC_HELPER, row=row)
    slow_roll = specialise(iterated.rollout_points_template, suffix, propagate=prop)
    generic_h = specialise(iterated.h_linear_template, suffix, measure_points=smoother.measure_points)
    paper_h = iterated.h_linear_paper
    propagate_work, points_work = iterated.propagate_work, iterated.points_work
    no_obstacles = np.zeros((0, 3))

    @numba.njit
    def both(x, eps, m, delta, params, hstep, hbar, hmat, path_out):
        n, p = x.shape[0], 3 * m
        pts, zs = np.empty((2 * n + 1, n)), np.empty((2 * n + 1, p))
        paper_h(x, m, hstep, pts, zs, hbar[0], hmat[0], no_obstacles, 0.0)
        generic_h(x, m, hstep, pts, zs, hbar[1], hmat[1], no_obstacles, 0.0)
        for k in range(2):
            for i in range(n):
                path_out[k, 0, i] = x[i]
        fast_roll(path_out[0], eps, m, delta, params, propagate_work(n, m))
        slow_roll(path_out[1], eps, m, delta, params, points_work(n, m))

    rng = np.random.default_rng(17)
    config = ControllerConfig(lam=1.0)
    for m in (1, 2, 4, 4, 6):
        problem = build_problem(random_view(rng, m), config)
        x = problem.x0.copy()
        if m == 4:
            x[1] = x[m + 1] = 0.0                   # a neighbour on the agent
        n = x.shape[0]
        eps = 0.05 * rng.normal(size=(25, n))
        eps[:, :2 * m] = 0.0                        # no noise on Δx, Δy
        hbar, hmat = np.zeros((2, 3 * m)), np.full((2, 3 * m, n), np.nan)
        path_out = np.zeros((2, 26, n))
        both(x, eps, m, problem.delta, problem.params, 7.7e-5, hbar, hmat, path_out)
        assert np.array_equal(hbar[0], hbar[1]) and np.array_equal(hmat[0], hmat[1]), m
        assert np.array_equal(path_out[0], path_out[1]), m
        assert np.isfinite(path_out).all() and np.count_nonzero(hmat[0]) == 6 * m - (2 if m == 4 else 0)


def test_the_cost_tolerance_stops_a_crawl_and_is_off_by_default():
    """``smoother_cost_tol`` (nats): off by default (the shipped commands); when set, the passes an
    accepted step lowering the path cost by less than it would have taken are not run, the
    command is reported converged, and it stays within the far-state accuracy's reach of the
    default's (docs/iterated.md, "Where the infinite horizon's tail goes")."""
    assert ControllerConfig().smoother_cost_tol == 0.0
    problems, config = _states(4, 4, 5)
    base = config.replace(smoother="iterated", lam=1.0)
    loose = base.replace(smoother_cost_tol=0.1)
    fewer = 0
    for problem in problems:
        a = controller.correction(problem, "infinite", base)
        b = controller.correction(problem, "infinite", loose)
        assert b.iters <= a.iters and b.status == "converged"
        assert np.abs(b.u - a.u).max() < 0.1
        fewer += b.iters < a.iters
    assert fewer >= 1
