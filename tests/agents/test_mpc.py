"""The MPC baseline (agents/mpc.py): its model is the controller's model, IPOPT
solves it to optimality, and the "mpc" mode gives a usable command."""

from __future__ import annotations

import json

import casadi as cs
import numpy as np
import pytest

from agents.config import ControllerConfig
from agents.controller import compute_control
from agents.model import build_problem, drift_of
from agents import mpc
from tests.support import polygon, polygon_deltas, random_view, view_from_scene

CONFIG = ControllerConfig()
# Small and fast: M ≤ 2, the MX graph (no SX expansion, whose build takes seconds).
SMALL = mpc.MPCConfig(expand=False)


@pytest.mark.parametrize("m", [1, 2, 4])
def test_symbolic_drift_equals_the_controllers_drift_on_random_states(m):
    rng = np.random.default_rng(10 + m)
    problem = build_problem(random_view(rng, m), CONFIG)
    xs = cs.SX.sym("x", problem.n)
    f = cs.Function("f", [xs], [mpc.drift_sym(xs, m, list(problem.delta), problem.params)])
    for _ in range(100):
        x = problem.x0 + rng.normal(0.0, 3.0, problem.n)
        np.testing.assert_allclose(np.array(f(x)).ravel(), drift_of(problem, x), rtol=0, atol=1e-12)


def test_symbolic_drift_without_the_reference_law():
    rng = np.random.default_rng(3)
    config = CONFIG.replace(use_reference=False)
    problem = build_problem(random_view(rng, 2), config)
    xs = cs.SX.sym("x", problem.n)
    f = cs.Function("f", [xs], [mpc.drift_sym(xs, 2, list(problem.delta), problem.params)])
    x = problem.x0 + rng.normal(0.0, 1.0, problem.n)
    np.testing.assert_allclose(np.array(f(x)).ravel(), drift_of(problem, x), rtol=0, atol=1e-12)


def test_decision_variables_are_own_and_neighbour_controls_over_the_horizon():
    problem = build_problem(random_view(np.random.default_rng(1), 2), CONFIG)
    sol = mpc.solve(problem, CONFIG, SMALL)
    assert sol.u.shape == (2 * 2 + 2, 20)          # 2(M + 1) × N, N = 10 s / 0.5 s
    assert sol.x.shape == (problem.n, 21)
    np.testing.assert_array_equal(sol.x[:, 0], problem.x0)


@pytest.mark.parametrize("m", [1, 2])
def test_ipopt_solves_to_optimality_and_kkt_holds(m):
    rng = np.random.default_rng(20 + m)
    for _ in range(2):
        problem = build_problem(random_view(rng, m), CONFIG)
        sol = mpc.solve(problem, CONFIG, SMALL)
        assert sol.status == "Solve_Succeeded" and sol.success
        grad_inf, hess_min = mpc.optimality(problem, CONFIG, sol, SMALL)
        # Unconstrained NLP: ∇J = 0 (relative to the scale of R, λ/σ² = 1e4) and ∇²J ⪰ 0.
        assert grad_inf < 1e-6
        assert hess_min > 0
        # No other control beats it: small perturbations raise the cost.
        nlp = mpc.nlp_for(problem, CONFIG, SMALL)
        p = np.concatenate([problem.x0, problem.delta])
        w = sol.u.reshape(-1, order="F")
        for _ in range(5):
            dw = rng.normal(0.0, 1e-3, w.size)
            assert float(nlp.rollout(w + dw, p)[0]) > sol.cost


def test_paper_literal_euler_still_solves_small_cases():
    problem = build_problem(random_view(np.random.default_rng(5), 1), CONFIG)
    sol = mpc.solve(problem, CONFIG, mpc.MPCConfig(substeps=1, expand=False))
    assert sol.status == "Solve_Succeeded"


def test_in_formation_the_mpc_correction_vanishes():
    # Three robots on a triangle of side 5, same heading and speed: the
    # reference law is at rest, the cost is 0 with no correction.
    tri = polygon(3)
    states = np.column_stack([tri, np.full(3, 0.4), np.full(3, 1.0)])
    view = view_from_scene(states, 0, polygon_deltas(3))
    u = mpc.first_control(build_problem(view, CONFIG), CONFIG, SMALL)
    assert np.max(np.abs(u)) < 1e-9


def test_mode_mpc_returns_a_finite_command():
    view = random_view(np.random.default_rng(7), 2)
    cmd = compute_control(view, "mpc", CONFIG)
    values = [cmd.omega_ref, cmd.accel_ref, cmd.omega_corr, cmd.accel_corr]
    values += [v for nb in cmd.neighbors for v in (nb.omega_corr, nb.accel_corr)]
    assert np.all(np.isfinite(values))
    assert len(cmd.neighbors) == 2 and cmd.compute_ms > 0
    assert abs(cmd.omega_corr) + abs(cmd.accel_corr) > 0   # outside F the baseline does correct


def test_warm_start_from_the_shifted_solution_reaches_the_same_optimum():
    problem = build_problem(random_view(np.random.default_rng(9), 2), CONFIG)
    cold = mpc.solve(problem, CONFIG, SMALL)
    warm = mpc.solve(problem, CONFIG, SMALL, warm=mpc.shift(cold.u, 0.1, SMALL))
    assert warm.status == "Solve_Succeeded"
    np.testing.assert_allclose(warm.u, cold.u, atol=1e-7)
    assert warm.iters <= cold.iters


def test_shift_by_one_mpc_step_drops_the_first_interval():
    u = np.arange(12, dtype=float).reshape(2, 6)
    np.testing.assert_array_equal(mpc.shift(u, 0.5)[:, :5], u[:, 1:])
    np.testing.assert_array_equal(mpc.shift(u, 0.5)[:, 5], u[:, 5])
    np.testing.assert_allclose(mpc.shift(u, 0.1)[:, 0], 0.8 * u[:, 0] + 0.2 * u[:, 1])


def test_controller_object_warm_starts_across_calls():
    rng = np.random.default_rng(11)
    view = random_view(rng, 1)
    ctl = mpc.MPCController(CONFIG, SMALL)
    u1 = ctl.correction(build_problem(view, CONFIG))
    u2 = ctl.correction(build_problem(view, CONFIG))     # same state: the optimum again
    np.testing.assert_allclose(u1, u2, atol=1e-7)
    assert ctl.last is not None and ctl.last.status == "Solve_Succeeded"


def test_quick_comparison_writes_its_figure_and_table(tmp_path):
    from analysis.mpc_compare import run_mpc_compare
    res = run_mpc_compare(tmp_path, quick=True)
    assert (tmp_path / "mpc_compare.png").stat().st_size > 10_000
    assert (tmp_path / "mpc_compare.json").is_file()
    assert res["timing"]["count"] == 3 and res["timing"]["median_mpc_ms"] > 0
    loops = res["closed_loop"]
    assert loops["in_process"] and len(loops["mpc"]["formation_error"]) == len(loops["infinite"]["formation_error"])
    assert loops["mpc"]["mpc_solves"] == 5 * 3


@pytest.mark.slow   # about 2-3 minutes: runs the closed loop of Fig. 8 with the iterated smoother
def test_the_iterated_smoother_is_added_on_the_saved_states_and_loop(tmp_path):
    from analysis.mpc_compare import add_iterated, run_mpc_compare
    run_mpc_compare(tmp_path, quick=True, lam=1.0)
    res = add_iterated(tmp_path, repeats=1)
    assert res["iterated"]["count"] == res["timing"]["count"] == 3
    assert all(r["passes"] >= 1 and np.all(np.isfinite(r["u_iterated"])) for r in res["iterated"]["states"])
    loops = res["closed_loop"]
    assert loops["iterated"]["t"] == loops["infinite"]["t"]
    assert sum(loops["iterated"]["status_counts"].values()) == 5 * 3
    saved = json.loads((tmp_path / "mpc_compare.json").read_text())
    assert "iterated" in saved["closed_loop"] and saved["lam"] == 1.0


def test_mode_mpc_with_a_held_controller_warm_starts_and_reports_ipopt():
    view = random_view(np.random.default_rng(12), 1)
    ctl = mpc.MPCController(CONFIG, SMALL)
    first = compute_control(view, "mpc", CONFIG, ctl)
    second = compute_control(view, "mpc", CONFIG, ctl)     # same view: warm from the shifted optimum
    assert first.solver_status == second.solver_status == "Solve_Succeeded"
    assert 0 <= second.solver_iters <= first.solver_iters
    assert compute_control(view, "infinite", CONFIG).solver_iters == -1
    assert compute_control(view, "infinite", CONFIG).solver_status == ""


def test_the_wire_command_carries_the_solver_status_and_iterations():
    from protocol.codec import decode, encode
    from protocol.messages import Command, ProtocolError
    cmd = Command(agent_id=1, step=3, omega=0.1, accel=0.0, solver_status="Solve_Succeeded", solver_iters=7)
    back = decode(encode(cmd), Command)
    assert (back.solver_status, back.solver_iters) == ("Solve_Succeeded", 7)
    assert (Command(1, 3, 0.0, 0.0).solver_status, Command(1, 3, 0.0, 0.0).solver_iters) == ("", -1)
    with pytest.raises(ProtocolError, match="command.solver_iters"):
        Command(1, 3, 0.0, 0.0, solver_iters=-2)
    with pytest.raises(ProtocolError, match="command.solver_status"):
        Command(1, 3, 0.0, 0.0, solver_status=5)


def test_the_record_keeps_the_solver_status_per_robot_and_step(tmp_path):
    from world.record import RunWriter, read_record
    w = RunWriter(tmp_path / "run", "name = 'x'\n")
    z = np.zeros((2, 4))
    w.step(0, 0.0, z, z, np.zeros((2, 2)), [1.0, 2.0], [], 0, solver=[["Solve_Succeeded", 12], None])
    w.step(1, 0.1, z, z, np.zeros((2, 2)), [1.0, 2.0], [], 0)
    w.close()
    rec = read_record(tmp_path / "run")
    assert rec.solver_status == [["Solve_Succeeded", ""], ["", ""]]
    np.testing.assert_array_equal(rec.solver_iters, [[12, -1], [-1, -1]])
