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
