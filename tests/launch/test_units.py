"""Small pieces of the launcher: scenario lookup, --param values, the summary table."""

from __future__ import annotations

import pytest

from launch import catalog
from launch.report import summary_table


def test_a_shipped_scenario_is_found_by_name_with_or_without_suffix():
    assert catalog.resolve("pentagon-cuf") == catalog.resolve("pentagon-cuf.toml")
    assert catalog.resolve("pentagon-cuf").parent == catalog.SCENARIO_DIR


def test_a_path_wins_over_a_shipped_name(tmp_path, monkeypatch):
    mine = tmp_path / "pentagon-cuf"
    mine.write_text('name = "mine"\n')
    monkeypatch.chdir(tmp_path)
    assert catalog.resolve("pentagon-cuf") == mine.resolve()


@pytest.mark.parametrize("text, expected", [
    ("lam=50", ("lam", 50)), ("taus=[1, 2]", ("taus", [1, 2])),
    ("use_reference=false", ("use_reference", False)), ("backend=fast", ("backend", "fast")),
])
def test_param_values_are_toml(text, expected):
    assert catalog.parse_param(text) == expected


def test_param_needs_a_name_and_a_value():
    with pytest.raises(catalog.ScenarioError, match="--param"):
        catalog.parse_param("lam")


def test_params_are_merged_and_validated():
    plan = catalog.with_params(catalog.plan("pentagon-infinite"), ["beta=0.25"])
    assert plan.controller_table["beta"] == 0.25
    with pytest.raises(catalog.ScenarioError, match="beta"):
        catalog.with_params(plan, ["beta=-1"])


def test_summary_says_not_reached_and_names_every_metric():
    table = summary_table({"time_to_formation": None, "min_distance": 4.5, "collisions": 0,
                           "completed_steps": 600, "formation_error_final": 1.25, "completed": True,
                           "compute_ms_median": 2.5, "compute_ms_p99": 9.0, "missed_steps": 3,
                           "fallbacks": 3})
    assert "not reached" in table and "4.500 m" in table and "3 / 3" in table
    for words in ("min pairwise distance", "collisions", "final formation error", "compute median",
                  "compute p99", "missed steps"):
        assert words in table


def test_summary_shows_obstacle_contacts_only_when_the_scenario_has_obstacles():
    table = summary_table({"obstacle_collisions": 17, "min_obstacle_clearance": -0.711})
    assert "obstacle contacts (robot-steps)  17" in table and "min obstacle clearance" in table
    assert "-0.711 m" in table
    assert "obstacle" not in summary_table({"obstacle_collisions": 0, "min_obstacle_clearance": None})


def test_summary_gives_the_time_to_formation():
    assert "16.1 s" in summary_table({"time_to_formation": 16.1})


def test_a_param_reaches_the_worlds_record_and_cost():
    from launch import catalog, runner

    plan = catalog.plan("pentagon-infinite")
    argv = runner.world_argv(plan, __import__("pathlib").Path("/tmp/x"), "tcp/127.0.0.1:1", [], 5.0,
                             params=["lam=1", "beta=0.25"])
    assert argv[argv.index("--param") + 1] == "lam=1" and argv.count("--param") == 2


def test_param_parsing_has_one_place():
    from agents.config import ConfigError, parse_override
    from protocol.scenario import ScenarioError, parse_param

    assert parse_param("taus=[1, 2]") == parse_override("taus=[1, 2]") == ("taus", [1, 2])
    assert parse_param("backend=fast") == ("backend", "fast")
    with pytest.raises(ScenarioError):
        parse_param("nothing")
    with pytest.raises(ConfigError):
        parse_override("nothing")
