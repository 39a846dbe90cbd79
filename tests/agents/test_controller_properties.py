"""Behaviour of the corrections that docs/controller.md and the controller issue specify."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents import controller, smoother
from agents.config import ConfigError, ControllerConfig, from_mapping
from agents.controller import compute_control
from agents.model import build_problem, measure_of
from agents.view import LocalView, Neighbor, ViewError
from tests.support import polygon, polygon_deltas, random_scene, random_view, view_from_scene

CONFIG = ControllerConfig()


def _by_id(cmd):
    return {nb.id: (nb.omega_corr, nb.accel_corr) for nb in cmd.neighbors}


def _rotate_translate(states: np.ndarray, angle: float, shift) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    out = states.copy()
    out[:, :2] = states[:, :2] @ np.array([[c, s], [-s, c]]) + np.asarray(shift)
    out[:, 2] = states[:, 2] + angle
    return out


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_common_rotation_and_translation_of_the_scene_leaves_the_correction_unchanged(mode):
    rng = np.random.default_rng(21)
    deltas = polygon_deltas(4)
    for _ in range(3):
        scene = random_scene(rng, 4)
        moved = _rotate_translate(scene, float(rng.uniform(-np.pi, np.pi)), rng.uniform(-50, 50, 2))
        a = compute_control(view_from_scene(scene, 0, deltas), mode, CONFIG)
        b = compute_control(view_from_scene(moved, 0, deltas), mode, CONFIG)
        assert b.omega_corr == pytest.approx(a.omega_corr, abs=1e-8)
        assert b.accel_corr == pytest.approx(a.accel_corr, abs=1e-8)
        for nid, (w, acc) in _by_id(a).items():
            assert _by_id(b)[nid] == pytest.approx((w, acc), abs=1e-8)


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_model_stated_in_a_rotated_frame_gives_the_same_correction_near_formation(mode):
    # f and the cost are invariant under a common rotation (section 3); the
    # unscented transform's Cholesky square root is not rotation-equivariant,
    # so agreement is to the transform's accuracy, tight near the formation.
    rng = np.random.default_rng(22)
    vertices, deltas = polygon(5), polygon_deltas(5)
    for _ in range(3):
        scene = np.column_stack([vertices + rng.normal(0, 0.3, (5, 2)), rng.normal(0, 0.1, 5),
                                 1.0 + rng.normal(0, 0.05, 5)])
        view = view_from_scene(scene, 0, deltas)
        u0 = controller.correction(build_problem(view, CONFIG), mode, CONFIG).u
        u1 = controller.correction(build_problem(view, CONFIG, frame_rotation=float(rng.uniform(-3, 3))),
                                   mode, CONFIG).u
        np.testing.assert_allclose(u1, u0, atol=2e-2 * np.abs(u0).max() + 1e-6)


@pytest.mark.parametrize("mode", ["infinite", "cuf"])
def test_permuting_neighbours_permutes_their_corrections_and_keeps_the_own(mode):
    rng = np.random.default_rng(23)
    scene = random_scene(rng, 5)
    deltas = polygon_deltas(5)
    a = compute_control(view_from_scene(scene, 2, deltas, order=[0, 1, 3, 4]), mode, CONFIG)
    b = compute_control(view_from_scene(scene, 2, deltas, order=[4, 0, 3, 1]), mode, CONFIG)
    assert (b.omega_corr, b.accel_corr) == (a.omega_corr, a.accel_corr)
    assert [nb.id for nb in b.neighbors] == [4, 0, 3, 1]
    assert _by_id(b) == _by_id(a)


def _pentagon_view(heading=0.3, speed=1.0):
    scene = np.column_stack([polygon(5), np.full(5, heading), np.full(5, speed)])
    return view_from_scene(scene, 0, polygon_deltas(5))


def test_in_formation_the_infinite_horizon_correction_is_nearly_zero():
    cmd = compute_control(_pentagon_view(), "infinite", CONFIG)
    assert abs(cmd.omega_ref) < 1e-12 and abs(cmd.accel_ref) < 1e-12
    assert abs(cmd.omega_corr) < 1e-4 and abs(cmd.accel_corr) < 1e-4
    assert all(abs(w) < 1e-4 and abs(a) < 1e-4 for w, a in _by_id(cmd).values())


def test_cuf_inside_the_formation_set_applies_exactly_zero():
    view = _pentagon_view()
    # Perturb within F (63): 5 cm, 5°, 5 cm/s are inside ε_r, ε_θ, ε_v.
    nbs = tuple(Neighbor(nb.id, (nb.rel_pos[0] + 0.05, nb.rel_pos[1]), nb.rel_heading + math.radians(5),
                         nb.speed + 0.05, nb.delta) for nb in view.neighbors)
    cmd = compute_control(LocalView(view.own_speed, nbs), "cuf", CONFIG)
    assert cmd.in_formation
    assert (cmd.omega_corr, cmd.accel_corr) == (0.0, 0.0)
    assert all(v == (0.0, 0.0) for v in _by_id(cmd).values())


def test_cuf_resumes_correcting_once_outside_the_formation_set():
    view = _pentagon_view()
    nbs = (Neighbor(view.neighbors[0].id, (view.neighbors[0].rel_pos[0] + 1.0, view.neighbors[0].rel_pos[1]),
                    view.neighbors[0].rel_heading, view.neighbors[0].speed, view.neighbors[0].delta),
           ) + view.neighbors[1:]
    cmd = compute_control(LocalView(view.own_speed, nbs), "cuf", CONFIG)
    assert not cmd.in_formation
    assert abs(cmd.omega_corr) + abs(cmd.accel_corr) > 0.0


@pytest.mark.parametrize("m", [1, 2, 4])
def test_cuf_smoothed_trajectory_ends_on_the_formation_for_every_horizon(m):
    rng = np.random.default_rng(24 + m)
    for _ in range(5):
        problem = build_problem(random_view(rng, m), CONFIG)
        passes, ends = controller.forward(problem, "cuf", CONFIG)
        means = smoother.backward_trajectories(passes, ends)
        for h, end in enumerate(ends):
            miss = np.abs(measure_of(problem, means[h, end]) - problem.mu)
            assert miss.max() < 1e-8, f"horizon {CONFIG.taus[h]} s misses F by {miss.max():.2e}"


def test_terminal_iters_zero_keeps_the_plain_unscented_update_which_hits_headings_and_speeds():
    config = CONFIG.replace(terminal_iters=0)
    problem = build_problem(random_view(np.random.default_rng(5), 3), config)
    passes, ends = controller.forward(problem, "cuf", config)
    means = smoother.backward_trajectories(passes, ends)
    m = problem.m
    for h, end in enumerate(ends):
        miss = measure_of(problem, means[h, end]) - problem.mu
        assert np.abs(miss[m:]).max() < 1e-8   # h is linear in headings and speeds


def test_reference_mode_applies_the_reference_law_only():
    cmd = compute_control(random_view(np.random.default_rng(3), 3), "reference", CONFIG)
    assert (cmd.omega_corr, cmd.accel_corr) == (0.0, 0.0)
    assert cmd.omega == cmd.omega_ref and cmd.accel == cmd.accel_ref


def test_dropping_the_reference_law_zeroes_the_reference_part():
    cmd = compute_control(random_view(np.random.default_rng(3), 3), "infinite",
                          CONFIG.replace(use_reference=False))
    assert (cmd.omega_ref, cmd.accel_ref) == (0.0, 0.0)
    assert math.isfinite(cmd.omega_corr) and math.isfinite(cmd.accel_corr)


def test_reference_law_pushes_apart_when_too_close_and_pulls_when_too_far():
    # Neighbour straight ahead, same heading and speed: only the potential acts.
    near = compute_control(LocalView(1.0, (Neighbor(1, (2.0, 0.0), 0.0, 1.0, 5.0),)), "reference", CONFIG)
    far = compute_control(LocalView(1.0, (Neighbor(1, (8.0, 0.0), 0.0, 1.0, 5.0),)), "reference", CONFIG)
    assert near.accel_ref < 0 < far.accel_ref
    assert abs(near.omega_ref) < 1e-12 and abs(far.omega_ref) < 1e-12


# ---- bad input -----------------------------------------------------------

@pytest.mark.parametrize("build, where", [
    (lambda: Neighbor(1, (float("nan"), 0.0), 0.0, 1.0, 5.0), "rel_pos[0]"),
    (lambda: Neighbor(1, (1.0, float("inf")), 0.0, 1.0, 5.0), "rel_pos[1]"),
    (lambda: Neighbor(1, (1.0, 1.0), "north", 1.0, 5.0), "rel_heading"),
    (lambda: Neighbor(1, (1.0, 1.0), 0.0, True, 5.0), "speed"),
    (lambda: Neighbor(1, (1.0, 1.0), 0.0, 1.0, -5.0), "delta"),
    (lambda: Neighbor(1, (0.0, 0.0), 0.0, 1.0, 5.0), "coincides"),
    (lambda: Neighbor(1, (1.0,), 0.0, 1.0, 5.0), "rel_pos"),
    (lambda: Neighbor(-1, (1.0, 1.0), 0.0, 1.0, 5.0), "id"),
    (lambda: LocalView(float("nan"), ()), "own_speed"),
    (lambda: LocalView(1.0, (Neighbor(1, (1.0, 1.0), 0.0, 1.0, 5.0),) * 2), "unique"),
])
def test_bad_views_raise_an_error_that_names_the_field(build, where):
    with pytest.raises(ViewError, match=where.replace("[", r"\[").replace("]", r"\]")):
        build()


@pytest.mark.parametrize("mode", ["cuf", "infinite"])
def test_smoother_modes_need_a_neighbour(mode):
    with pytest.raises(ViewError, match="neighbour"):
        compute_control(LocalView(1.0, ()), mode, CONFIG)


def test_unknown_mode_is_rejected():
    with pytest.raises(ConfigError, match="mode"):
        compute_control(random_view(np.random.default_rng(1), 1), "mpc-typo", CONFIG)


@pytest.mark.parametrize("values, where", [
    ({"lamda": 1.0}, "lamda"),
    ({"lam": -1.0}, "lam"),
    ({"lam": float("nan")}, "lam"),
    ({"dt": "0.1"}, "dt"),
    ({"taus": [1.0, 0.5]}, "taus"),
    ({"taus": [1.05]}, "taus"),
    ({"taus": []}, "taus"),
    ({"horizon_T": 10.05}, "horizon_T"),
    ({"sigma_theta_nb": 0.05}, "sigma_theta_nb"),
    ({"ut_kappa": "x"}, "ut_kappa"),
    ({"backend": "matlab"}, "backend"),
    ({"use_reference": 1}, "use_reference"),
    ({"terminal_iters": -1}, "terminal_iters"),
])
def test_bad_configs_raise_an_error_that_names_the_field(values, where):
    with pytest.raises(ConfigError, match=where):
        from_mapping(values)


def test_config_defaults_are_the_papers():
    c = ControllerConfig()
    assert (c.lam, c.sigma_theta, c.sigma_v, c.q_r, c.dt, c.beta, c.horizon_T) == (100, 0.1, 0.1, 100, 0.1, 0.5, 10)
    assert c.taus == tuple(float(t) for t in range(1, 11))
    assert (c.eps_r, c.eps_v) == (0.1, 0.1) and c.eps_theta == pytest.approx(math.radians(10))
    assert (c.ut_alpha, c.ut_beta, c.ut_kappa) == (1.0, 0.0, None) and c.kappa_for(18) == -15


def test_fixed_speed_variant_keeps_speeds_and_matches_the_oracle():
    config = CONFIG.replace(fixed_speed=True)
    view = LocalView(1.0, (Neighbor(1, (8.0, 2.0), 0.2, 1.0, 5.0),))
    fast = compute_control(view, "infinite", config)
    slow = compute_control(view, "infinite", config.replace(backend="filterpy"))
    assert fast.accel_ref == 0.0 and fast.accel_corr == 0.0 and fast.neighbors[0].accel_corr == 0.0
    assert fast.omega_corr != 0.0
    assert slow.omega_corr == pytest.approx(fast.omega_corr, abs=1e-9)
    assert slow.neighbors[0].omega_corr == pytest.approx(fast.neighbors[0].omega_corr, abs=1e-9)


def test_the_projections_factor_treats_a_rounding_negative_pivot_as_zero():
    """The PSD projection V Λ₊ Vᵀ is refactored; a pivot a little below −tol there is rounding
    (PSD by construction), a zero column: the columns after it are still computed."""
    import numba

    @numba.njit
    def factor(a, out, tol, floor):
        return smoother._cholesky_semidefinite(a, out, tol, floor)

    rng = np.random.default_rng(3)
    b = rng.normal(size=(5, 5))
    a = np.zeros((6, 6))
    a[1:, 1:] = b @ b.T
    a[0, 0] = -1e-9                      # a zero eigenvalue on e_0, rounded below −tol
    tol = 1e-12 * np.abs(np.diag(a)).max()
    out = np.zeros((6, 6))
    assert not factor(a, out, tol, tol)   # schol's rule stops at the first column
    assert factor(a, out, tol, np.inf)    # the projection's: a zero pivot
    assert np.all(out[:, 0] == 0.0)
    np.testing.assert_allclose(out @ out.T, np.pad(b @ b.T, ((1, 0), (1, 0))), rtol=0, atol=1e-12)
