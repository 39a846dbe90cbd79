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
    rho2_min = rho_min * rho_min
    for q in range(c.shape[0]):
        omega[q] = 0.0
        accel[q] = 0.0
    for j in range(dx.shape[0] - 1, -1, -1):
        for q in range(c.shape[0]):
            rho2 = max(dx[j, q] * dx[j, q] + dy[j, q] * dy[j, q], rho2_min)
            g = 2.0 * (rho2 - delta[j] * delta[j]) / (rho2 * rho2)
            omega[q] -= k_v * (v[q] * c[q] - v_nb[j, q] * c_nb[j, q]) + k_p * g * dx[j, q]
            accel[q] -= k_v * (v[q] * s[q] - v_nb[j, q] * s_nb[j, q]) + k_p * g * dy[j, q]
    for q in range(c.shape[0]):
        wx, wy = omega[q], accel[q]
        accel[q] = c[q] * wx + s[q] * wy
        omega[q] = (-s[q] * wx + c[q] * wy) / max(v[q], v_min)


@numba.njit(cache=True, error_model="numpy")
def borrowed(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """The default law, with the shipped points form of another module registered for it."""
    return reference.flocking(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min)


reference.points_form(borrowed)(reference.flocking_points)
