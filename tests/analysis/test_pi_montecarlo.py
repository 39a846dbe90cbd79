"""The Monte-Carlo path-integral estimator (analysis/pi_montecarlo.py) against a
closed form, and the smoother-vs-Monte-Carlo check it feeds."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from agents.config import ControllerConfig
from agents.model import build_problem
from analysis import pi_montecarlo as pim
from tests.support import polygon, polygon_deltas, view_from_scene

# A damped oscillator with noise on the speed only (like Δx, Δy: an uncontrolled
# component driven by a controlled one), quadratic state cost on both.
A = np.array([[0.0, 1.0], [-0.5, -0.3]])
SIGMA2 = np.array([0.0, 0.25])
QDIAG = np.array([1.0, 2.0])
MU = np.array([0.5, 0.0])
DT, STEPS, LAM = 0.1, 30, 0.2   # λ small enough that the cost moves the paths: the control is resolved


def exact_first_mean(x0, beta, filter_only=False, start=0, lam=LAM):
    """E[x̃_{k+1} | x̃_k = x0, y_{k+1}..y_N = μ] (k = ``start``; 0: E[x̃_1 | y_1..y_N]) of the
    linear-Gaussian model (54)-(55), (58)-(59), by a Kalman filter and an RTS smoother
    (P_k = 0): the PI control in closed form."""
    f = np.eye(2) + DT * A
    xs, ps, xp, pp = [np.array(x0, float)], [np.zeros((2, 2))], [None], [None]
    for k in range(start, STEPS):
        x_pred = f @ xs[-1]
        p_pred = f @ ps[-1] @ f.T + np.diag(DT * SIGMA2 * math.exp(beta * k * DT))
        r = np.diag(lam / DT / QDIAG * math.exp(beta * (k + 1) * DT))
        gain = p_pred @ np.linalg.inv(p_pred + r)
        xs.append(x_pred + gain @ (MU - x_pred))
        ps.append(p_pred - gain @ p_pred)
        xp.append(x_pred)
        pp.append(p_pred)
    if filter_only:
        return xs[1]
    xsm = xs[-1]
    for k in range(STEPS - start - 1, 0, -1):
        c = ps[k] @ f.T @ np.linalg.pinv(pp[k + 1])
        xsm = xs[k] + c @ (xsm - xp[k + 1])
    return xsm


def mc_estimate(x0, beta, paths, seed, proposal=None, lam=LAM):
    x0 = np.asarray(x0, float)
    return pim.estimate_pi(x0, lambda x: x @ A.T,
                           lambda x: ((x - MU) ** 2) @ QDIAG,
                           SIGMA2, np.array([1]), DT, STEPS, beta, lam, paths,
                           np.random.default_rng(seed), proposal=proposal)


def exact_control(x0, beta, lam=LAM):
    """The closed-form PI control u(x0) of the linear-Gaussian problem (speed component)."""
    x0 = np.asarray(x0, float)
    return (exact_first_mean(x0, beta, lam=lam)[1] - x0[1]) / DT - (A @ x0)[1]


def optimal_feedback(beta, lam):
    """The exact time-varying optimal feedback u_k(x) = a_k + g_k·x of the linear-Gaussian
    problem (affine in x: read off at x = 0 and the unit vectors), as a proposal."""
    gains = []
    for k in range(STEPS):
        def u(x):
            return (exact_first_mean(x, beta, start=k, lam=lam)[1] - x[1]) / DT - (A @ x)[1]
        a = u(np.zeros(2))
        gains.append((a, np.array([u(np.eye(2)[0]) - a, u(np.eye(2)[1]) - a])))
    return lambda k, x: (gains[k][0] + x @ gains[k][1])[:, None]


@pytest.mark.parametrize("beta", [0.0, 0.5])
@pytest.mark.parametrize("x0", [(2.0, 0.0), (-1.0, 1.5)])
def test_monte_carlo_matches_the_linear_gaussian_closed_form(beta, x0):
    est = mc_estimate(x0, beta, 40_000, seed=1)
    u_exact = (exact_first_mean(x0, beta)[1] - x0[1]) / DT - (A @ np.array(x0))[1]
    assert est.ess > 1000
    assert abs(est.u[0] - u_exact) < 4 * est.se[0]
    assert est.se[0] < 0.1 * abs(u_exact)         # the test has power: the control is resolved
    assert 0.5 < est.se_batch[0] / est.se[0] < 2.0
    np.testing.assert_allclose(est.x1, exact_first_mean(x0, beta), atol=5 * est.se[0] * DT + 1e-12)


def test_importance_sampling_with_a_zero_proposal_is_plain_monte_carlo():
    plain = mc_estimate((2.0, 0.0), 0.5, 3_000, seed=7)
    zero = mc_estimate((2.0, 0.0), 0.5, 3_000, seed=7, proposal=lambda k, x: np.zeros((x.shape[0], 1)))
    np.testing.assert_array_equal(plain.u, zero.u)
    assert plain.ess == zero.ess


@pytest.mark.parametrize("beta", [0.0, 0.5])
def test_importance_sampling_with_a_poor_feedback_proposal_matches_the_closed_form(beta):
    # An arbitrary (wrong) state feedback: the Girsanov weights must undo it exactly.
    x0 = (2.0, 0.0)
    poor = lambda k, x: (0.3 - 0.4 * x[:, 1] + 0.1 * x[:, 0])[:, None]   # noqa: E731
    est = mc_estimate(x0, beta, 40_000, seed=8, proposal=poor)
    u_exact = exact_control(x0, beta)
    assert est.ess > 1000
    assert abs(est.u[0] - u_exact) < 4 * est.se[0]
    assert est.se[0] < 0.1 * abs(u_exact)
    assert 0.5 < est.se_batch[0] / est.se[0] < 2.0


def test_importance_sampling_with_the_optimal_feedback_keeps_the_weights_where_plain_mc_degenerates():
    # λ 10x smaller than above: plain Monte Carlo's weights collapse onto a few dozen
    # paths; the exact optimal feedback as proposal keeps thousands (not all: in discrete
    # time the optimal transition also narrows, which a mean shift does not), and the
    # estimate still matches the closed form.
    lam, x0, beta = 0.02, (2.0, 0.0), 0.5
    plain = mc_estimate(x0, beta, 20_000, seed=9, lam=lam)
    est = mc_estimate(x0, beta, 20_000, seed=9, proposal=optimal_feedback(beta, lam), lam=lam)
    u_exact = exact_control(x0, beta, lam=lam)
    assert plain.ess < 0.01 * plain.paths
    assert est.ess > 0.1 * est.paths and est.ess > 30 * plain.ess
    assert abs(est.u[0] - u_exact) < 4 * est.se[0]
    assert est.se[0] < 0.02 * abs(u_exact)


def test_monte_carlo_tells_the_smoother_from_the_filter():
    # The filtered mean E[x̃_1 | y_1] is a different (wrong) control: many SE away.
    x0 = (2.0, 0.0)
    est = mc_estimate(x0, 0.5, 40_000, seed=2)
    u_filter = (exact_first_mean(x0, 0.5, filter_only=True)[1] - x0[1]) / DT - (A @ np.array(x0))[1]
    assert abs(est.u[0] - u_filter) > 6 * est.se[0]


def test_monte_carlo_error_shrinks_as_one_over_root_paths():
    small = mc_estimate((2.0, 0.0), 0.5, 5_000, seed=3)
    large = mc_estimate((2.0, 0.0), 0.5, 80_000, seed=4)
    assert 2.5 < small.se[0] / large.se[0] < 6.0     # √16 = 4


def test_in_formation_the_pi_correction_is_zero_within_its_error():
    states = np.column_stack([polygon(5), np.full(5, 0.3), np.full(5, 1.0)])
    config = ControllerConfig()
    problem = build_problem(view_from_scene(states, 0, polygon_deltas(5)), config)
    est = pim.estimate_problem(problem, config, 4_000, np.random.default_rng(5))
    assert np.all(np.abs(est.u) < 4 * est.se)
    assert est.u.shape == (10,)


def test_quick_check_writes_its_figure_and_table(tmp_path):
    res = pim.run_pi_check(tmp_path, quick=True)
    data = json.loads((tmp_path / "pi_check.json").read_text())
    assert (tmp_path / "pi_check.png").stat().st_size > 10_000
    assert data["summary"] == res["summary"]
    assert len(data["states"]) == 9 and {r["tier"] for r in data["states"]} == {"near", "mid", "far"}
    for rec in data["states"]:
        assert len(rec["u_smoother"]) == len(rec["u_mc"]) == len(rec["se"]) == 10
        assert rec["ess"] > 1
    overall = res["summary"]["overall"]
    for key in ("median_abs_z", "within_2se", "correlation"):
        assert key in overall["omega"] and key in overall["accel"]


def test_command_line_help():
    with pytest.raises(SystemExit) as exc:
        pim.main(["--help"])
    assert exc.value.code == 0
