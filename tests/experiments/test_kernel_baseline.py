"""The numpy baseline of ``experiments.bench.kernel_baseline`` solves the kernel's smoothing problem.

Same sigma points, square root and terminal projection, different arithmetic
(vectorised numpy, LAPACK, one smoother per CUF horizon), so the two agree to
rounding times the problem's conditioning: 1e-8 absolute on x̂_1 here.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents import controller
from agents.config import ControllerConfig
from experiments.bench.kernel_baseline import drift_points_np, numpy_first_mean
from agents.model import build_problem, drift_of
from tests.support import random_view


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
@pytest.mark.parametrize("m", [1, 2, 4])
def test_numpy_baseline_agrees_with_the_kernel(m, mode):
    config = ControllerConfig() if mode == "infinite" else ControllerConfig(taus=(1.0, 2.0, 3.0))
    rng = np.random.default_rng(300 + m)
    for _ in range(4):
        problem = build_problem(random_view(rng, m), config)
        fast = controller.smoothed_first_mean(problem, mode, config)
        np.testing.assert_allclose(numpy_first_mean(problem, mode, config), fast, rtol=0, atol=1e-8)


def test_vectorised_drift_is_the_models():
    rng = np.random.default_rng(5)
    for use_reference in (True, False):
        config = ControllerConfig(use_reference=use_reference)
        problem = build_problem(random_view(rng, 3), config)
        x = problem.x0 + rng.normal(scale=0.5, size=(7, problem.n))
        want = np.array([drift_of(problem, row) for row in x])
        np.testing.assert_allclose(drift_points_np(x, problem), want, rtol=1e-12, atol=1e-12)


def test_numpy_baseline_agrees_on_a_runs_views_where_covariances_are_projected():
    """The random views above rarely project; most views of a pentagon-infinite run do (indefinite
    P⁻ from the negative centre weight: the eigenvalue cut, the projection's factor and its
    pseudo-inverse in the gains). Both implementations agree there too."""
    from analysis.closedloop import local_view, run_recorded
    from launch import catalog

    plan = catalog.plan("pentagon-infinite", duration=4.0)
    _, rec = run_recorded(plan.scenario, plan.config)
    config, projected = plan.config, 0
    for k in range(0, rec.completed_steps, 4):
        for i in range(rec.states.shape[1]):
            problem = build_problem(local_view(rec.states[k], i, None, rec.deltas[k]), config)
            projected += bool(controller.forward(problem, "infinite", config)[0][6][1:].any())
            np.testing.assert_allclose(numpy_first_mean(problem, "infinite", config),
                                       controller.smoothed_first_mean(problem, "infinite", config), rtol=0, atol=1e-8)
    assert projected >= 20
