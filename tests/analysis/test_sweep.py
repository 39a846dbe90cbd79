"""The enhancement sweep (analysis/sweep.py): in-process episodes with the world's dynamics,
resumable, and the tables and heat map it writes."""

from __future__ import annotations

import json

import numpy as np

from analysis import sweep


def test_quick_sweep_writes_table_figure_and_resumes_without_rerunning(tmp_path):
    res = sweep.run_sweep(tmp_path, seeds=1, quick=True)
    assert res["config"]["episodes_done"] == res["config"]["episodes_planned"] == 6   # 3 controllers x 2 laws
    assert (tmp_path / "sweep.png").stat().st_size > 10_000
    assert (tmp_path / "sweep_consensus.png").stat().st_size > 10_000
    md = (tmp_path / "sweep.md").read_text()
    assert "| 3 | 0.1 | 1 | infinite |" in md and "consensus law" in md
    assert {(c["law"], c["mode"]) for c in res["cells"]} == {
        (law, m) for law in sweep.LAWS for m, _ in sweep.CONTROLLERS}
    lines = (tmp_path / "sweep_quick.jsonl").read_text().splitlines()
    again = sweep.run_sweep(tmp_path, seeds=1, quick=True)
    assert (tmp_path / "sweep_quick.jsonl").read_text().splitlines() == lines
    assert again["cells"] == res["cells"]
    # an episode whose setting and seed lack the other controllers (a worker ahead) is not compared
    extra = json.loads(lines[0]) | {"seed": 2, "key": "reference|0.1|3|1|2", "mode": "reference"}
    (tmp_path / "sweep_quick.part1.jsonl").write_text(json.dumps(extra) + "\n")
    third = sweep.run_sweep(tmp_path, seeds=1, quick=True)
    assert third["config"]["episodes_done"] == 7 and third["config"]["episodes_paired"] == 6
    assert third["cells"] == res["cells"]


def test_a_sweep_cell_sets_the_world_and_model_noise_together():
    cell = sweep.Cell("infinite", 1.0, 0.3, 8, 2.5, 4)
    sc = sweep.scenario_for(cell, 60.0)
    cfg = sweep.config_for(cell, sc)
    assert (sc.robots.count, sc.robots.speed, sc.seed) == (8, 2.5, 4)
    assert sc.world.sigma_theta == sc.world.sigma_v == 0.3
    assert cfg.sigma_theta == cfg.sigma_v == cfg.sigma_theta_nb == cfg.sigma_v_nb == 0.3
    assert cfg.lam == 1.0 and not sc.stop_when_formed


def test_episodes_with_common_random_numbers_differ_only_by_the_controller():
    cell = sweep.Cell("reference", None, 0.1, 3, 1.0, 2)
    sc = sweep.scenario_for(cell, 1.0)
    a = sweep.episode(sc, "reference", sweep.config_for(cell, sc))
    b = sweep.episode(sc, "reference", sweep.config_for(cell, sc))
    assert a["formation_error_final"] == b["formation_error_final"]      # deterministic
    c = sweep.episode(sc, "infinite", sweep.config_for(sweep.Cell("infinite", 1.0, 0.1, 3, 1.0, 2), sc))
    assert c["formation_error_final"] != a["formation_error_final"] and c["control_effort"] > 0
    assert a["control_effort"] == 0.0 and np.isfinite(c["state_cost"])


def test_terminal_study_pairs_the_two_updates_per_seed(tmp_path):
    res = sweep.terminal_study(tmp_path, seeds=1, duration=0.5)
    assert set(res["by_seed"][1]) == {"default", "plain"}
    assert json.loads((tmp_path / "terminal_quick.json").read_text())["seeds"] == 1


def test_the_second_law_is_the_model_and_the_reference_and_keeps_its_own_keys():
    paper = sweep.Cell("reference", None, 0.1, 3, 1.0, 2)
    other = sweep.Cell("reference", None, 0.1, 3, 1.0, 2, "consensus")
    assert paper.key == "reference|0.1|3|1|2"             # records from before laws were swept stay valid
    assert other.key == "consensus|reference|0.1|3|1|2" and other.group != paper.group
    sc = sweep.scenario_for(other, 1.0)
    assert sweep.config_for(other, sc).reference == "agents.reference:consensus"
    assert sweep.config_for(paper, sc).reference == "agents.reference:flocking"
    a = sweep.episode(sc, "reference", sweep.config_for(paper, sc))
    b = sweep.episode(sc, "reference", sweep.config_for(other, sc))
    assert a["formation_error_final"] != b["formation_error_final"]    # the law drives the robots


def test_smoother_study_pairs_the_default_and_the_iterated_smoother_on_the_same_cell(tmp_path):
    one = {"sigmas": (0.1,), "sizes": (3,), "speeds": (1.0,)}
    res = sweep.smoother_study(tmp_path, seeds=1, duration=0.5, cells_=one)
    assert res["config"]["episodes_paired"] == 2
    by = {c["smoother"]: c for c in res["cells"]}
    assert by["unscented"]["status_counts"] == {} and by["unscented"]["not_converged_share"] is None
    assert sum(by["iterated"]["status_counts"].values()) == 3 * 5      # 3 robots, 5 steps
    lines = (tmp_path / "smoother_quick.jsonl").read_text().splitlines()
    again = sweep.smoother_study(tmp_path, seeds=1, duration=0.5, cells_=one)     # resumed, not rerun
    assert (tmp_path / "smoother_quick.jsonl").read_text().splitlines() == lines
    assert again["cells"] == res["cells"]
