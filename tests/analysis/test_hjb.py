"""The Markov chain approximation solver and the Fig. 3 comparison."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from analysis import hjb, mca


def _lq_1d(h: float):
    """dx = u dt + σ dW, cost ½(q x² + r u²), discount β on [−3, 3] with step h."""
    q, r, beta, sigma = 1.0, 1.0, 0.5, 0.5
    x = np.arange(-3.0, 3.0 + 1e-9, h)
    u = np.arange(-4.0, 4.0 + 1e-9, h / 2)
    problem = mca.Problem(axes=(mca.Axis(x),), drift=np.zeros((x.size, 1)),
                          diffusion=np.array([sigma ** 2]), cost=q * x ** 2, control_axes=(0,),
                          controls=(u,), r=(r,), beta=beta)
    # Discounted scalar Riccati: P²/r + β P − q = 0; V = ½ P x² + σ² P / (2β), u* = −P x / r.
    p = r * (-beta + math.sqrt(beta ** 2 + 4 * q / r)) / 2
    return problem, x, -p * x / r, 0.5 * p * x ** 2 + sigma ** 2 * p / (2 * beta)


def _double_integrator(h: float):
    """dx = v dt, dv = u dt + σ dW (noise on v only, as positions in Fig. 3), cost ½(x² + v² + u²)."""
    beta, sigma = 0.5, 0.3
    g = np.arange(-3.0, 3.0 + 1e-9, h)
    pts = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    u = np.arange(-4.0, 4.0 + 1e-9, h / 2)
    problem = mca.Problem(axes=(mca.Axis(g), mca.Axis(g)),
                          drift=np.stack([pts[:, 1], np.zeros(len(pts))], axis=1),
                          diffusion=np.array([0.0, sigma ** 2]), cost=(pts ** 2).sum(axis=1),
                          control_axes=(1,), controls=(u,), r=(1.0,), beta=beta)
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    # Discounting by β shifts A by −β/2 in the Riccati equation.
    p = solve_continuous_are(a - beta / 2 * np.eye(2), b, np.eye(2), np.eye(1))
    return problem, pts, -(pts @ (b.T @ p).T)[:, 0]


def test_mca_matches_the_discounted_lq_solution_in_1d():
    h = 0.05
    problem, x, u_star, v_star = _lq_1d(h)
    sol = mca.solve(problem, tol=1e-4)
    assert sol.converged
    inner = np.abs(x) <= 1.5     # away from the reflecting faces at ±3
    # The upwind chain is first order in h (K&D ch. 5); the control grid adds at
    # most h/4 (its step is h/2). Measured error here: 0.56 h; allow h.
    assert np.max(np.abs(sol.policy[inner, 0] - u_star[inner])) <= h
    assert np.max(np.abs(sol.value[inner] - v_star[inner])) <= h
    # The value-function read-out of (20) is the same control, without the control grid.
    grad = mca.gradient_control(problem, sol.value)
    assert np.max(np.abs(grad[inner, 0] - u_star[inner])) <= h


def test_mca_double_integrator_converges_at_first_order():
    errors = {}
    for h in (0.2, 0.1):
        problem, pts, u_star = _double_integrator(h)
        sol = mca.solve(problem, tol=1e-3)
        assert sol.converged
        inner = np.all(np.abs(pts) <= 1.0, axis=1)
        errors[h] = np.max(np.abs(sol.policy[inner, 0] - u_star[inner]))
    # First order: halving h about halves the error (measured 0.162 → 0.098,
    # ≈ 1.65×; the control grid's h/4 keeps it from a clean 2×), and the error
    # stays within 1.5 h (measured 0.81 h and 0.98 h).
    assert errors[0.2] / errors[0.1] >= 1.4
    for h, e in errors.items():
        assert e <= 1.5 * h, (h, e)


def test_the_control_minimum_over_the_product_grid_equals_the_separable_one():
    grid = hjb.Fig3Grid(n_pos=4, pos_step=3.0, n_ang=3, ang_step=0.2, n_ctrl=5, ctrl_step=0.85)
    config = hjb.smoother_config().replace(lam=1.0)
    problem = hjb.hjb_problem(grid, config)
    chain = mca._Chain(problem)
    rng = np.random.default_rng(0)
    v = rng.normal(size=problem.size) * 100
    separable, _ = chain.bellman(v)
    # Brute force over all 25 (ω, ω_1) pairs with the same Δt(x).
    u = grid.controls
    brute = np.full(problem.size, np.inf)
    for w in u:
        for w1 in u:
            total = chain.base + chain.gamma * v
            for i, gp, gm in chain.free:
                dp, dm = chain.differences(v, i)
                total = total + gp * dp + gm * dm
            for (i, uu, gp, gm, cu), val in zip(chain.ctrl, (w, w1)):
                k = int(np.argmin(np.abs(uu - val)))
                dp, dm = chain.differences(v, i)
                total = total + cu[:, k] + gp[:, k] * dp + gm[:, k] * dm
            brute = np.minimum(brute, total)
    np.testing.assert_allclose(separable, brute, rtol=1e-12, atol=1e-9)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig3")
    return out, hjb.run_fig3(out, quick=True, progress=False)


def test_run_fig3_quick_writes_the_figure_and_finite_agreement_numbers(quick_run):
    out, res = quick_run
    assert (out / "fig3.png").stat().st_size > 10_000
    assert json.loads((out / "fig3.json").read_text()) == json.loads(json.dumps(res))
    assert res["mca"]["converged"]
    assert res["grid"]["cells"] == hjb.QUICK_GRID.cells
    assert res["mca"]["wall_s"] > 0 and res["smoother"]["wall_s"] > 0
    for scope in ("agreement_all_cells", "agreement_slice"):
        for comp in ("omega", "omega_1"):
            a = res[scope][comp]["all"]
            for key in ("sign_agreement", "exact_match", "mean_abs_mca", "mean_abs_smoother",
                        "corr_gradient_raw"):
                assert a[key] is not None and math.isfinite(a[key]), (scope, comp, key)


def test_paper_grid_has_25600_cells_and_225_controls_centred_at_zero():
    g = hjb.PAPER_GRID
    assert g.cells == 25_600 and g.n_ctrl ** 2 == 225
    assert g.controls[g.n_ctrl // 2] == 0.0 and np.allclose(g.controls, -g.controls[::-1])
    assert g.angles[g.n_ang // 2] == 0.0
    assert np.allclose(np.diff(g.positions), 1.05) and np.allclose(np.diff(g.angles), 0.078)


@pytest.fixture(scope="module")
def strong_quick_solution():
    """The quick grid with λ = 1 (corrections of a control step and more, unlike λ = 100)."""
    grid = hjb.QUICK_GRID
    problem = hjb.hjb_problem(grid, hjb.smoother_config().replace(lam=1.0))
    return grid, problem, mca.solve(problem, tol=1e-2)


def test_mca_control_is_zero_in_formation(strong_quick_solution):
    grid, problem, sol = strong_quick_solution
    states = hjb.grid_states(grid)
    r = np.hypot(states[:, 0], states[:, 1])
    formed = (np.abs(r - grid.delta) <= grid.pos_step / 2) & (states[:, 2] == states[:, 3])
    assert formed.sum() >= 8
    assert np.any(sol.policy[~formed] != 0)             # not a map of zeros
    assert np.all(sol.policy[formed] == 0)


def test_mca_solution_is_symmetric_under_exchanging_the_agents(strong_quick_solution):
    # (Δx, Δy, θ, θ_1) → (−Δx, −Δy, θ_1, θ) swaps the roles: V is invariant, ω ↔ ω_1.
    grid, problem, sol = strong_quick_solution
    shape = problem.shape
    v = sol.value.reshape(shape)
    swapped = np.transpose(v[::-1, ::-1], (0, 1, 3, 2))
    np.testing.assert_allclose(v, swapped, rtol=1e-9, atol=1e-6)
    pol = sol.policy.reshape(shape + (2,))
    np.testing.assert_array_equal(pol[..., 0], np.transpose(pol[::-1, ::-1, :, :, 1], (0, 1, 3, 2)))


def test_value_and_policy_iteration_reach_the_same_solution():
    grid = hjb.Fig3Grid(n_pos=6, pos_step=3.5, n_ang=4, ang_step=0.156, n_ctrl=7, ctrl_step=1.7)
    problem = hjb.hjb_problem(grid, hjb.smoother_config().replace(lam=1.0))
    by_policy = mca.solve(problem, tol=1e-3, method="policy")
    by_value = mca.solve(problem, tol=1e-3, method="value")
    assert by_policy.converged and by_value.converged
    np.testing.assert_allclose(by_policy.value, by_value.value, atol=2e-3)
    assert np.mean(by_policy.policy == by_value.policy) >= 0.99    # ties aside
