"""Pluggable reference laws: ``[controller] reference = "module:function"`` (agents.reference)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agents import controller, reference
from agents.config import ConfigError, ControllerConfig, from_mapping
from agents.recipe import run_config
from agents.controller import compute_control
from agents.model import build_problem, drift_of
from tests.support import polygon, polygon_deltas, random_view, view_from_scene

CONSENSUS = "agents.reference:consensus"
USER_COPY = "experiments.bench.kernel:user_flocking"       # the default law's equations, plugged in as a user would


def _pentagon_view(heading=0.3, speed=1.0):
    scene = np.column_stack([polygon(5), np.full(5, heading), np.full(5, speed)])
    return view_from_scene(scene, 0, polygon_deltas(5))


def test_the_default_law_is_the_papers_flocking_law():
    assert ControllerConfig().reference == reference.DEFAULT_LAW == "agents.reference:flocking"


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_the_default_law_named_as_a_user_law_gives_the_same_corrections(mode):
    # Same equations through the plug-in path: same compiled arithmetic, same bits.
    rng = np.random.default_rng(41)
    for _ in range(3):
        view = random_view(rng, 3)
        a = compute_control(view, mode, ControllerConfig())
        b = compute_control(view, mode, ControllerConfig(reference=USER_COPY))
        assert (a.omega_ref, a.accel_ref, a.omega_corr, a.accel_corr) == \
            (b.omega_ref, b.accel_ref, b.omega_corr, b.accel_corr)


def test_the_consensus_law_follows_its_equations():
    view = random_view(np.random.default_rng(3), 3)
    config = ControllerConfig(reference=CONSENSUS, k_v=0.7, k_p=1.3)
    problem = build_problem(view, config)
    m, x = problem.m, problem.x0
    th, v = x[2 * m], x[2 * m + 1]
    dx, dy, th_nb, v_nb = x[:m], x[m:2 * m], x[2 * m + 2:3 * m + 2], x[3 * m + 2:]
    rho2 = dx ** 2 + dy ** 2
    g = 2 * (rho2 - problem.delta ** 2) / rho2 ** 2
    omega = 0.7 * np.sum(np.sin(th_nb - th))
    accel = np.sum(0.7 * (v_nb - v) - 1.3 * g * (np.cos(th) * dx + np.sin(th) * dy))
    f = drift_of(problem)
    assert f[2 * m] == pytest.approx(omega, abs=1e-12)
    assert f[2 * m + 1] == pytest.approx(accel, abs=1e-12)


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_the_consensus_law_runs_through_compute_control_with_finite_corrections(mode):
    config = ControllerConfig(reference=CONSENSUS)
    rng = np.random.default_rng(17)
    for m in (1, 2, 4):
        cmd = compute_control(random_view(rng, m), mode, config)
        values = [cmd.omega_ref, cmd.accel_ref, cmd.omega_corr, cmd.accel_corr]
        values += [c for nb in cmd.neighbors for c in (nb.omega_corr, nb.accel_corr)]
        assert all(math.isfinite(c) for c in values)
        assert abs(cmd.omega_corr) + abs(cmd.accel_corr) > 0.0


def test_the_consensus_law_and_its_infinite_horizon_correction_vanish_in_formation():
    cmd = compute_control(_pentagon_view(), "infinite", ControllerConfig(reference=CONSENSUS))
    assert abs(cmd.omega_ref) < 1e-12 and abs(cmd.accel_ref) < 1e-12
    assert abs(cmd.omega_corr) < 1e-4 and abs(cmd.accel_corr) < 1e-4
    assert all(abs(nb.omega_corr) < 1e-4 and abs(nb.accel_corr) < 1e-4 for nb in cmd.neighbors)


def test_the_consensus_law_under_cuf_applies_exactly_zero_in_formation():
    cmd = compute_control(_pentagon_view(), "cuf", ControllerConfig(reference=CONSENSUS))
    assert cmd.in_formation
    assert (cmd.omega_corr, cmd.accel_corr) == (0.0, 0.0)


def test_a_different_law_gives_a_different_correction():
    view = random_view(np.random.default_rng(5), 2)
    a = compute_control(view, "infinite", ControllerConfig())
    b = compute_control(view, "infinite", ControllerConfig(reference=CONSENSUS))
    assert a.omega_ref != b.omega_ref and a.omega_corr != b.omega_corr


def test_a_user_law_matches_the_filterpy_oracle():
    config = ControllerConfig(reference=CONSENSUS)
    problem = build_problem(random_view(np.random.default_rng(9), 2), config)
    fast = controller.correction(problem, "infinite", config)
    slow = controller.correction(problem, "infinite", config.replace(backend="filterpy"))
    np.testing.assert_allclose(fast.u, slow.u, rtol=1e-6, atol=1e-7)


SHIPPED = ("agents.reference:flocking", CONSENSUS, "agents.reference:flocking_cruise")


def _law_inputs(rng, m, count):
    """(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta) at count points, (M, count) neighbour rows; one point
    on a neighbour (the ρ floor), one below v_min."""
    th, th_nb = rng.uniform(-np.pi, np.pi, count), rng.uniform(-np.pi, np.pi, (m, count))
    dx, dy = rng.uniform(-8.0, 8.0, (m, count)), rng.uniform(-8.0, 8.0, (m, count))
    dx[0, 0] = dy[0, 0] = 0.0
    v = rng.uniform(0.0, 2.5, count)
    v[1] = 0.02
    return (np.cos(th), np.sin(th), v, dx, dy, np.cos(th_nb), np.sin(th_nb), rng.uniform(0.0, 2.5, (m, count)),
            rng.uniform(3.0, 9.0, m))


@pytest.mark.parametrize("spec", SHIPPED)
def test_each_shipped_law_has_a_points_form_that_gives_its_bits_at_every_point(spec):
    law = reference.resolve(spec)          # resolve's own trial of the points form passes too
    points = reference.points_form_of(law)
    assert points is not None
    rng = np.random.default_rng(5)
    gains = (0.7, 1.3, 0.1, 1e-3)
    for m in (1, 2, 5, 8):
        c, s, v, dx, dy, c_nb, s_nb, v_nb, delta = _law_inputs(rng, m, 40)
        omega, accel = np.empty(40), np.empty(40)
        points(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, *gains, omega, accel)
        for q in range(40):
            want = law(c[q], s[q], v[q], dx[:, q].copy(), dy[:, q].copy(), c_nb[:, q].copy(), s_nb[:, q].copy(),
                       v_nb[:, q].copy(), delta, *gains)
            assert (omega[q], accel[q]) == want, (spec, m, q)


@pytest.mark.parametrize("use_ref, fixed", [(1.0, 0.0), (0.0, 0.0), (1.0, 1.0)])
def test_the_drift_at_the_points_through_a_points_form_gives_the_per_point_paths_bits(use_ref, fixed):
    # The default law (points form: structure of arrays) against the same equations as a user law
    # without one (the per-point path), at sigma-point-like clouds with some centre copies.
    from agents import model
    soa, per_point = model.law_points(reference.DEFAULT_LAW), model.law_points(USER_COPY)
    assert soa.py_func.__qualname__.startswith("drift_points_soa_template")      # the two paths really
    assert per_point.py_func.__qualname__.startswith("drift_points_template")    # differ
    rng = np.random.default_rng(17)
    for m in (1, 3, 4, 8):
        n = 4 * m + 2
        npts = 2 * n + 1
        view = random_view(rng, m)
        problem = build_problem(view, ControllerConfig())
        params = problem.params.copy()
        params[4], params[6] = use_ref, fixed
        sig = problem.x0 + rng.normal(0.0, 0.5, (npts, n))
        same = np.zeros(npts, dtype=np.bool_)
        same[[3, 3 + n]] = True
        sig[[3, 3 + n]] = sig[0]
        tc, ts = np.cos(sig[:, 2 * m + 2:3 * m + 2]), np.sin(sig[:, 2 * m + 2:3 * m + 2])
        oc, os_ = np.cos(sig[:, 2 * m]), np.sin(sig[:, 2 * m])
        outs = []
        for kernel in (soa, per_point):
            prop, fx = np.full((npts, n), np.nan), np.empty(n)
            scratch = (np.empty(n), np.empty(m), np.empty(m), fx) + model._scratch_law(m)
            kernel(sig, same, m, problem.delta.copy(), params, tc.copy(), ts.copy(), oc.copy(), os_.copy(), 0.1,
                   prop, *scratch, np.empty((model.points_rows(m, n), npts)))
            outs.append(prop)
        assert outs[0].tobytes() == outs[1].tobytes(), m
        assert np.isfinite(outs[0]).all()
    one = build_problem(random_view(rng, 4), ControllerConfig())
    assert drift_of(one).tobytes() == drift_of(dataclasses.replace(one, law=USER_COPY)).tobytes()


@pytest.mark.parametrize("name, says", [("off_by_rounding", "bit for bit"), ("borrowed", "law's own module"),
                                        ("unfloored", "stay finite")])
def test_a_points_form_that_is_not_its_laws_is_refused(name, says):
    with pytest.raises(ConfigError) as err:
        run_config(None, {"reference": f"tests.agents.points_laws:{name}"})
    assert str(err.value).startswith("reference: ") and "points form" in str(err.value)
    assert says in str(err.value)


@pytest.mark.parametrize("value, says", [
    ("flocking", "module:function"),
    ("no_such_module_here:law", "cannot import module 'no_such_module_here'"),
    ("agents.reference:no_such_law", "has no function 'no_such_law'"),
    ("agents.view:wrap_angle", "numba.njit"),
    ("agents.reference:pair_reference_law_cs", None),     # 13 parameters but scalars: the trial call fails
    ("agents.smoother:ut_weights", "takes (n, alpha, beta, kappa)"),
    (3, "module:function"),
])
def test_a_bad_reference_is_a_config_error_naming_the_field(value, says):
    # resolved once, at the edge (agents.recipe), not by the config's constructor
    with pytest.raises(ConfigError) as err:
        run_config(None, {"reference": value})
    assert str(err.value).startswith("reference: ")
    if says:
        assert says in str(err.value)


def test_a_mode_with_its_own_model_of_the_law_refuses_a_user_law():
    with pytest.raises(ConfigError, match="reference"):
        compute_control(random_view(np.random.default_rng(1), 1), "mpc", ControllerConfig(reference=CONSENSUS))


CRUISE = "agents.reference:flocking_cruise"


def test_the_cruise_law_is_the_papers_law_plus_cruise_control_on_the_speed():
    rng = np.random.default_rng(8)
    for _ in range(3):
        view = random_view(rng, 3)
        paper = drift_of(build_problem(view, ControllerConfig()))
        problem = build_problem(view, ControllerConfig(reference=CRUISE))
        cruise = drift_of(problem)
        m, v = problem.m, problem.x0[2 * problem.m + 1]
        assert cruise[2 * m] == pytest.approx(paper[2 * m], abs=1e-12)               # ω_R unchanged
        assert cruise[2 * m + 1] == pytest.approx(
            paper[2 * m + 1] + reference.CRUISE_GAIN * (reference.CRUISE_SPEED - v), abs=1e-12)
    formed = _pentagon_view(speed=reference.CRUISE_SPEED)      # in formation at v_c it vanishes
    f = drift_of(build_problem(formed, ControllerConfig(reference=CRUISE)))
    assert abs(f[2 * 4]) < 1e-9 and abs(f[2 * 4 + 1]) < 1e-9


def test_the_cruise_law_with_obstacles_matches_the_filterpy_oracle():
    from tests.agents.test_controller_obstacles import _near_obstacles
    config = ControllerConfig(reference=CRUISE)
    rng = np.random.default_rng(17)
    for _ in range(3):
        problem = build_problem(_near_obstacles(rng, random_view(rng, 3), config.robot_radius), config)
        fast = controller.correction(problem, "infinite", config)
        oracle = controller.correction(problem, "infinite", config.replace(backend="filterpy"))
        np.testing.assert_allclose(fast.u, oracle.u, rtol=1e-6, atol=1e-7)   # the obstacle oracle tests' tolerance
