"""The fast smoother against filterpy used correctly (the oracle).

Both backends solve the same smoothing problem (docs/controller.md §4) with the
same sigma points (α = 1, β = 0, κ = 3 − n) and the same square root, so they
must agree to rounding. Tolerance: the kernels sum in different orders, so they
differ by ~1e-16 relative per operation; the backward gains multiply that by
the conditioning of the predicted covariances (condition numbers up to ~1e8
are seen a few steps in, where Δx, Δy have just started to spread), so we
allow 1e-7 absolute (rad/s, m/s²) plus 1e-6 relative. Observed: ≤ 2e-11.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents import controller
from agents.config import ControllerConfig
from agents.model import build_problem
from tests.support import random_view

ATOL = 1e-7
RTOL = 1e-6
STATES = 20


# The oracle runs every CUF horizon separately (that is what it checks), so on
# the 20 states per size CUF uses three horizons; the paper's ten are checked
# on a few states below. Both exercise the shared forward pass, the terminal
# updates and the horizon average.
CUF_TAUS = (1.0, 2.0, 3.0)


def _check_against_oracle(m: int, mode: str, config: ControllerConfig, states: int, seed: int) -> None:
    slow = config.replace(backend="filterpy")
    rng = np.random.default_rng(seed)
    for _ in range(states):
        problem = build_problem(random_view(rng, m), config)
        fast = controller.correction(problem, mode, config)
        oracle = controller.correction(problem, mode, slow)     # filterpy_backend.smoothed_first_mean
        np.testing.assert_allclose(fast.x1, oracle.x1, rtol=RTOL, atol=ATOL * config.dt)
        np.testing.assert_allclose(fast.u, oracle.u, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
@pytest.mark.parametrize("m", [1, 2, 4])
def test_fast_smoother_matches_filterpy_oracle(m, mode):
    config = ControllerConfig() if mode == "infinite" else ControllerConfig(taus=CUF_TAUS)
    _check_against_oracle(m, mode, config, STATES, seed=1000 * m + len(mode))


def test_fast_cuf_with_the_papers_ten_horizons_matches_filterpy_oracle():
    _check_against_oracle(4, "cuf", ControllerConfig(), 3, seed=77)


def test_filterpy_backend_is_selectable_through_the_config():
    rng = np.random.default_rng(7)
    view = random_view(rng, 2)
    fast = controller.compute_control(view, "infinite", ControllerConfig())
    slow = controller.compute_control(view, "infinite", ControllerConfig(backend="filterpy"))
    assert slow.omega_corr == pytest.approx(fast.omega_corr, abs=ATOL)
    assert slow.accel_corr == pytest.approx(fast.accel_corr, abs=ATOL)
