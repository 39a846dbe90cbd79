"""Optimal enhancement: the correction lowers the discounted cost (17) of the
reference law, measured in closed loop with the world's noise and common
random numbers (same starts, same noise streams for both controllers)."""

from __future__ import annotations

import numpy as np
import pytest

from agents.config import ControllerConfig
from tests.support import simulate

SEEDS = 10


def _starts(robots: int):
    for seed in range(SEEDS):
        rng = np.random.default_rng(100 + seed)
        while True:
            p = rng.uniform(-6, 6, (robots, 2))
            d = np.linalg.norm(p[:, None] - p[None], axis=-1)
            if d[np.triu_indices(robots, 1)].min() > 2:
                break
        start = np.column_stack([p, rng.uniform(-np.pi / 3, np.pi / 3, robots), np.ones(robots)])
        deltas = np.full((robots, robots), 5.0)
        np.fill_diagonal(deltas, 0.0)
        yield seed, start, deltas


@pytest.mark.parametrize("robots", [2, 3])
def test_infinite_horizon_correction_lowers_the_discounted_cost_of_the_reference(robots):
    config = ControllerConfig()
    costs = np.array([(simulate(start, deltas, "reference", config, seed, 10.0),
                       simulate(start, deltas, "infinite", config, seed, 10.0))
                      for seed, start, deltas in _starts(robots)])
    reference, infinite = costs.mean(axis=0)
    print(f"\n{robots} robots, {SEEDS} seeds: mean discounted cost reference {reference:.1f}, "
          f"infinite {infinite:.1f}; lower on {(costs[:, 1] < costs[:, 0]).sum()}/{SEEDS} seeds")
    assert infinite < reference
    assert (costs[:, 1] < costs[:, 0]).sum() >= SEEDS // 2
