"""The far-state report's closed-loop summary (analysis.far_states_report): counts from the saved rows."""

from __future__ import annotations

from analysis import far_states_report as fr


def _row(smoother, seed, ttf, counts=None, hist=None):
    return {"case": "pentagon-cuf:lam=1", "smoother": smoother, "seed": seed, "duration": 60.0,
            "time_to_formation": ttf, "formation_error_final": 0.5, "min_distance": 3.0, "collisions": 0,
            "compute_ms_median": 2.0, "compute_ms_p90": 5.0, "status_counts": counts or {},
            "passes_histogram": hist or {}}


def test_closed_summary_counts_successes_statuses_and_passes_per_smoother():
    rows = [_row("unscented", 1, 17.0), _row("unscented", 2, None),
            _row("iterated", 1, 20.0, {"converged": 90, "max_iter": 6, "stalled": 4}, {2: 80, 50: 20}),
            _row("iterated", 2, 22.0, {"converged": 100}, {2: 100})]
    by = {c["smoother"]: c for c in fr.closed_summary(rows)}
    assert (by["unscented"]["successes"], by["unscented"]["runs"]) == (1, 2)
    assert by["unscented"]["not_converged_share"] is None and by["unscented"]["passes_median"] is None
    it = by["iterated"]
    assert it["status_counts"] == {"converged": 190, "max_iter": 6, "stalled": 4}
    assert it["not_converged_share"] == 10 / 200
    assert (it["ttf_median"], it["ttf_min"], it["ttf_max"]) == (21.0, 20.0, 22.0)
    assert it["passes_median"] == 2 and it["passes_at_most_2"] == 0.9


def test_the_per_seed_table_marks_runs_not_reached_and_not_made():
    text = fr.closed_text([_row("unscented", 1, None), _row("iterated", 1, 20.0), _row("unscented", 2, 18.0)])
    assert "| pentagon-cuf:lam=1 | – → 20.0 | 18.0 → n/a |" in text


def test_a_fresh_draw_has_its_own_records_and_its_own_verdicts(tmp_path, monkeypatch):
    from analysis import far_states as fs
    assert fs.set_tag("far", 1.0, 0) == "far_lam1"            # the shipped set keeps its name
    assert fs.set_tag("far", 1.0, 7) == "far_lam1_seed7"
    assert fs.set_tag("near", 100.0, 2) == "near_lam100_seed2"
    monkeypatch.setattr(fs, "OUT", tmp_path)
    for name in ("far_lam1.part0.jsonl", "far_lam1_seed7.part0.jsonl", "far_lam1_seed7.part1.jsonl",
                 "far_lam1_seed12.jsonl", "far_lam100.jsonl"):
        (tmp_path / name).write_text("")
    assert fr.fresh_tags() == ["far_lam1_seed12", "far_lam1_seed7"]
    good = {"by_smoother": {"iterated": {"median_abs_diff_omega": 0.03, "median_abs_diff_accel": 0.02,
                                         "corr_omega": 0.995}}}
    bad = {"by_smoother": {"iterated": {"median_abs_diff_omega": 0.06, "median_abs_diff_accel": 0.02,
                                        "corr_omega": 0.98}}}
    assert fr.verdicts(good).count(": met") == 3
    assert fr.verdicts(bad).splitlines() == ["- median abs dω ≤ 0.05 rad/s: NOT met",
                                             "- median abs da ≤ 0.1 m/s²: met",
                                             "- correlation of ω ≥ 0.99: NOT met"]


def test_results_name_the_fresh_draws_beside_the_shipped_set(tmp_path):
    import json
    from experiments.reproduce.report import far_states_section
    by = lambda w, a, c: {"median_abs_diff_omega": w, "median_abs_diff_accel": a, "corr_omega": c}  # noqa: E731
    entry = lambda it, un, states: {"states": states, "formation_error_range": [6.0, 24.0],  # noqa: E731
                                    "smc_median_se": [0.03, 0.035], "by_smoother": {"unscented": un, "iterated": it}}
    summary = {"far_lam1": entry(by(0.029, 0.023, 0.998), by(0.308, 0.758, 0.962), 30),
               "far_lam1_seed1": entry(by(0.043, 0.036, 0.9965), by(0.246, 0.597, 0.954), 30),
               "near_lam1": entry(by(0.008, 0.007, 0.978), by(0.008, 0.008, 0.977), 8)}
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(summary))
    text = far_states_section(path)
    assert "| 0.029 | 0.023 | 0.998 |" in text
    assert ("far_lam1_seed1 (30 states), the iterated smoother median |Δω| 0.043 rad/s, |Δa| 0.036 m/s², "
            "corr ω 0.997 (the unscented: median |Δω| 0.246 rad/s") in text
    assert "near_lam1" not in text
    del summary["far_lam1_seed1"]
    path.write_text(json.dumps(summary))
    assert "other seeds" not in far_states_section(path)


def test_the_tradeoff_table_shows_the_cost_tolerance_and_the_passes():
    rows = [{"passes_cap": 50, "tol": 0.01, "median_abs_diff_omega": 0.029, "median_abs_diff_accel": 0.023,
             "corr_omega": 0.9983, "median_ms": 62.0},                       # a row written before the column
            {"passes_cap": 50, "tol": 0.01, "cost_tol": 0.1, "mean_passes": 23.7, "median_abs_diff_omega": 0.034,
             "median_abs_diff_accel": 0.033, "corr_omega": 0.998, "median_ms": 24.0}]
    lines = fr.tradeoff_text(rows).splitlines()
    assert lines[0].startswith("| at most passes | tolerance | cost tolerance (nats) | mean passes |")
    assert lines[2] == "| 50 | 0.01 | 0 | – | 0.029 | 0.023 | 0.9983 | 62 |"
    assert lines[3] == "| 50 | 0.01 | 0.1 | 23.7 | 0.034 | 0.033 | 0.9980 | 24 |"
    assert fr.tradeoff_text(None) == "(not run)"
