"""The iterated smoother's warm start on closed-loop states (agents.iterated.WarmStart): started from
the previous step's path, Gauss–Newton reaches the cold start's answer."""

from __future__ import annotations

import numpy as np

from agents import controller, iterated
from analysis.closedloop import local_view, run_recorded
from launch import catalog


def test_warm_started_steps_converge_to_the_cold_answer_on_a_closed_loop_sequence():
    plan = catalog.with_params(catalog.plan("pentagon-infinite-lam1", duration=1.5), ["smoother=iterated"])
    _, rec = run_recorded(plan.scenario, plan.config)
    config = plan.config.replace(smoother_tol=1e-6, smoother_iters=400)   # both run to the fixed point
    warm = iterated.WarmStart()
    agree = 0
    for k in range(rec.completed_steps):
        view = local_view(rec.states[k], 0, None, rec.deltas[k])
        w = controller.compute_control(view, "infinite", config, None, warm, float(rec.t[k]))
        c = controller.compute_control(view, "infinite", config)
        if w.solver_status == c.solver_status == "converged":
            assert abs(w.omega_corr - c.omega_corr) < 1e-3 and abs(w.accel_corr - c.accel_corr) < 1e-3
            agree += 1
    assert warm.counts["warm"] >= rec.completed_steps - 2       # the warm path was taken, not the prior's
    assert agree >= rec.completed_steps // 2


def test_a_run_counts_its_non_converged_commands_in_the_metrics():
    plan = catalog.with_params(catalog.plan("pentagon-infinite-lam1", duration=0.3),
                               ["smoother=iterated", "smoother_iters=1", "smoother_tol=1e-12"])
    m, rec = run_recorded(plan.scenario, plan.config)
    commands = sum(1 for row in rec.solver_status for st in row if st)
    assert commands == 5 * rec.completed_steps
    assert m["solver_status_counts"] == {"max_iter": commands}
    assert m["solver_not_converged"] == commands


def test_the_default_smoother_reports_no_solver_in_the_metrics():
    plan = catalog.plan("pentagon-infinite-lam1", duration=0.3)
    m, _ = run_recorded(plan.scenario, plan.config)
    assert (m["solver_status_counts"], m["solver_not_converged"]) == ({}, 0)
