"""The obstacle study's field generator, the path-integral check's independent obstacle cost,
and the shipped obstacle scenarios."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from agents.config import ControllerConfig
from agents.model import build_problem, obstacle_rows
from analysis import obstacle_study, pi_obstacles
from analysis.closedloop import local_view


def test_the_field_generator_keeps_its_gaps_corridor_and_starts_clear_and_is_seeded():
    starts = np.array([[0.0, 0.0, 0.0, 1.0], [10.0, 0.0, 0.0, 1.0]])
    corridor = (5.0, 30.0, -6.0, 6.0)
    field = obstacle_study.obstacle_field(6, np.random.default_rng(3), starts, corridor=corridor, gap=2.0,
                                          start_clear=1.5)
    assert len(field) == 6
    again = obstacle_study.obstacle_field(6, np.random.default_rng(3), starts, corridor=corridor, gap=2.0,
                                          start_clear=1.5)
    assert field == again
    xs = [o.x for o in field]
    assert xs == sorted(xs)
    for i, a in enumerate(field):
        assert corridor[0] <= a.x <= corridor[1] and corridor[2] <= a.y <= corridor[3]
        assert 0.6 <= a.radius <= 1.5
        assert np.min(np.hypot(starts[:, 0] - a.x, starts[:, 1] - a.y)) - a.radius >= 1.5 - 1e-3
        for b in field[i + 1:]:
            assert np.hypot(a.x - b.x, a.y - b.y) - a.radius - b.radius >= 2.0 - 2e-3
    with pytest.raises(ValueError, match="placed only"):
        obstacle_study.obstacle_field(200, np.random.default_rng(0), starts, corridor=corridor)


def test_the_study_scenarios_are_valid_runs_with_the_same_field_for_every_controller():
    from protocol.scenario import load_scenario
    base = load_scenario(obstacle_study.SCENARIOS / "pentagon-obstacles.toml")
    a = obstacle_study.scenario_for(base, obstacle_study.Case("dense", "cuf", 4), 10.0)
    b = obstacle_study.scenario_for(base, obstacle_study.Case("dense", "reference", 4), 10.0)
    c = obstacle_study.scenario_for(base, obstacle_study.Case("dense", "cuf", 5), 10.0)
    assert a.obstacles == b.obstacles != c.obstacles
    assert len(a.obstacles) == obstacle_study.DENSITIES["dense"] and a.controller == "cuf"
    assert obstacle_study.scenario_for(base, obstacle_study.Case("shipped", "cuf", 1), 10.0).obstacles == base.obstacles


def test_the_independent_obstacle_cost_equals_the_controllers_rows():
    """pi_obstacles writes k_obs in numpy, per pair; the controller's rows (O4) are its aggregate."""
    config = ControllerConfig(obstacle_weight=300.0, obstacle_margin=1.5)
    rng = np.random.default_rng(4)
    for st in pi_obstacles.obstacle_states(4, rng, config.robot_radius):
        view = local_view(st["states"], 0, None, st["deltas"], obstacles=st["obstacles"])
        problem = build_problem(view, config)
        plain = build_problem(dataclasses.replace(view, obstacles=()), config)
        body = np.array([(*ob.rel_pos, ob.radius) for ob in view.obstacles])
        x0, drift, cost, sigma2, controlled = pi_obstacles.augmented_model(plain, body, config)
        xs = x0 + rng.normal(0.0, 1.0, (16, x0.size)) * (np.arange(x0.size) < x0.size - 2)
        xs[:, -2:] = rng.normal(0.0, 2.0, (16, 2))        # displaced agents
        base = pi_obstacles.pim.cost_rows(np.ascontiguousarray(xs[:, :-2]), plain.m, plain.mu, plain.qdiag)
        rows = np.empty(plain.m + 1)
        for x, k, k0 in zip(xs, cost(xs), base):
            obstacle_rows(x, plain.m, problem.obstacles, config.obstacle_margin, rows)
            assert k - k0 == pytest.approx(config.obstacle_weight * np.sum(rows ** 2), rel=1e-12, abs=1e-9)
        assert np.all(sigma2[-2:] == 0) and list(controlled) == list(range(2 * plain.m, 4 * plain.m + 2))


def test_the_smc_model_of_the_obstacle_cost_is_the_same_cost():
    config = ControllerConfig()
    st = pi_obstacles.obstacle_states(1, np.random.default_rng(9), config.robot_radius)[0]
    view = local_view(st["states"], 0, None, st["deltas"], obstacles=st["obstacles"])
    plain = build_problem(dataclasses.replace(view, obstacles=()), config)
    body = np.array([(*ob.rel_pos, ob.radius) for ob in view.obstacles])
    x0, drift, cost, *_ = pi_obstacles.augmented_model(plain, body, config)
    model = pi_obstacles.smc_model(plain, body, config)
    xs = x0 + np.random.default_rng(1).normal(0.0, 0.7, (8, x0.size))
    h = model.measure(xs)
    np.testing.assert_allclose(np.sum(model.qdiag * (h - model.mu) ** 2, axis=1), cost(xs), rtol=1e-12)
    np.testing.assert_allclose(model.drift(xs), drift(xs), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["pentagon-obstacles", "swarm-obstacles"])
def test_the_shipped_obstacle_scenarios_are_valid_and_state_their_obstacle_cost(name):
    from agents.recipe import run_config
    from protocol.scenario import load_scenario
    sc = load_scenario(obstacle_study.SCENARIOS / f"{name}.toml")
    config = run_config(sc)
    assert len(sc.obstacles) >= 5
    assert config.obstacle_weight == 1e4 and config.obstacle_margin == 2.0
    assert config.robot_radius == sc.world.collision_radius
    assert config.reference == "agents.reference:flocking_cruise"


@pytest.mark.slow
def test_pentagon_obstacles_the_correction_avoids_the_field_the_reference_law_does_not():
    """30 s of the shipped scenario on the runtime's own loop: CUF without a contact, the
    reference law (blind to obstacles) in contact, on the same seed."""
    from agents.recipe import run_config
    from analysis.sweep import episode
    from protocol.scenario import load_scenario
    sc = load_scenario(obstacle_study.SCENARIOS / "pentagon-obstacles.toml").with_overrides(seed=7, duration=30.0)
    cuf = episode(sc, "cuf", run_config(sc))
    ref = episode(sc, "reference", run_config(sc))
    assert cuf["obstacle_collisions"] == 0 and cuf["min_obstacle_clearance"] > 0.2
    assert ref["obstacle_collisions"] > 0 and ref["min_obstacle_clearance"] < 0
    assert cuf["collisions"] == 0
