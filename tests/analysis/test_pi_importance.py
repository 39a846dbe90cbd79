"""The importance-sampled path-integral check on states of a record (analysis/pi_importance.py)."""

from __future__ import annotations

import json

import numpy as np

from analysis import pi_importance as pii
from analysis import pi_montecarlo as pim
from analysis.closedloop import local_view
from world.record import RunWriter


def _record(tmp_path):
    tier, states, deltas = pim.pentagon_states(1, np.random.default_rng(4))[1]     # a "mid" state
    w = RunWriter(tmp_path / "run", "name = 'x'\n")
    w.event("formation", version=0, deltas=deltas)
    z = np.zeros((5, 4))
    for k in range(3):
        w.step(k, 0.1 * k, states, z, np.zeros((5, 2)), [1.0] * 5, [], 0)
    w.close()
    return tmp_path / "run"


def test_the_smoother_feedback_proposal_starts_at_the_smoothers_own_correction():
    from agents.config import ControllerConfig
    from agents.controller import correction
    from agents.model import build_problem
    tier, states, deltas = pim.pentagon_states(1, np.random.default_rng(4))[1]
    config = ControllerConfig(lam=1.0)
    problem = build_problem(local_view(states, 0, None, deltas), config)
    proposal, info = pii.smoother_feedback(problem, config)
    u0 = correction(problem, "infinite", config).u
    np.testing.assert_allclose(proposal(0, problem.x0[None, :])[0], u0, atol=1e-12)
    assert proposal(5, np.repeat(problem.x0[None, :], 3, axis=0)).shape == (3, u0.size)


def test_quick_check_on_a_record_writes_its_figure_and_is_resumable(tmp_path):
    run = _record(tmp_path)
    res = pii.run_is_check(tmp_path / "out", [run], per_run=2, paths=1_000)
    assert res["config"]["states"] == 2
    assert (tmp_path / "out" / "is_check.png").stat().st_size > 10_000
    for key in ("lam1_is", "lam10_is", "lam100_is", "lam100_plain"):
        assert key in res["summary"]
    lines = (tmp_path / "out" / "is_states.jsonl").read_text().splitlines()
    pii.run_is_check(tmp_path / "out", [run], per_run=2, paths=1_000)
    assert (tmp_path / "out" / "is_states.jsonl").read_text().splitlines() == lines
    rec = json.loads(lines[0])
    assert set(rec["by_lam"]) == {"1", "10", "100"} and "plain" in rec["by_lam"]["100"]
