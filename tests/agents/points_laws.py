"""Reference laws with points forms that ``reference.resolve`` must refuse (tests/agents/test_controller_laws.py)."""

from __future__ import annotations

import numba

from agents import reference


@numba.njit(cache=True, error_model="numpy")
def off_by_rounding(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """The default law; its points form below sums the neighbours in the other order."""
    return reference.flocking(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min)


@reference.points_form(off_by_rounding)
@numba.njit(cache=True, error_model="numpy")
def off_by_rounding_points(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min, omega, accel):
    """``flocking_points`` with the neighbours taken last to first: other rounding, so refused."""
    reference.flocking_points(c, s, v, dx[::-1], dy[::-1], c_nb[::-1], s_nb[::-1], v_nb[::-1], delta[::-1],
                              k_v, k_p, v_min, rho_min, omega, accel)


@numba.njit(cache=True, error_model="numpy")
def borrowed(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """The default law, with the shipped points form of another module registered for it."""
    return reference.flocking(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min)


reference.points_form(borrowed)(reference.flocking_points)


@numba.njit(cache=True, error_model="numpy")
def unfloored(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """The default law without its ρ floor: finite at resolve's first trial, not on a neighbour."""
    return reference.flocking(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, 0.0)


@reference.points_form(unfloored)
@numba.njit(cache=True, error_model="numpy")
def unfloored_points(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min, omega, accel):
    """Its points form (the same unfloored law)."""
    reference.flocking_points(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, 0.0, omega, accel)
