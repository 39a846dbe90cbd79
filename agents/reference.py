"""The reference law (CONTROL.md section 2): the one implementation.

Tanner–Jadbabaie–Pappas flocking in double-integrator form, projected on the
unicycle. For agent i with neighbours j and nominal distances δ_ij:

    q_i   = v_i e(θ_i)
    ∇V_ij = 2 (ρ² − δ_ij²) / ρ⁴ · (p_i − p_j),   ρ = |p_i − p_j|
    w_i   = −k_v Σ_j (q_i − q_j) − k_p Σ_j ∇V_ij
    a_R   = e(θ_i) · w_i,   ω_R = e⊥(θ_i) · w_i / max(v_i, v_min)

with V(ρ) = δ²/ρ² + 2 log ρ of the paper's section 2. Guard: ρ² is floored at
rho_min² so that sigma points of the smoother that fall onto a neighbour give
a large but finite push (a real observation that close is rejected earlier,
at the view). Compiled with numba so that the smoother kernel calls it
directly; it is also callable from Python.
"""

from __future__ import annotations

import numba


@numba.njit(cache=True, error_model="numpy")
def reference_law_cs(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """(ω_R, a_R) of one agent from its neighbours, headings given as cos/sin.

    c, s            cos θ, sin θ of the agent's heading; v its speed (m/s).
    dx, dy          (M,) p_i − p_j per neighbour, m.
    c_nb, s_nb      (M,) cos θ_j, sin θ_j of the neighbours; v_nb (M,) speeds.
    delta           (M,) nominal distances δ_ij, m.
    Returns (omega_R rad/s, a_R m/s²). (The smoother calls this for every
    sigma point: trigonometry is done once per angle by the caller.)
    """
    qx = v * c
    qy = v * s
    wx = 0.0
    wy = 0.0
    rho2_min = rho_min * rho_min
    for j in range(dx.shape[0]):
        rho2 = dx[j] * dx[j] + dy[j] * dy[j]
        if rho2 < rho2_min:
            rho2 = rho2_min
        g = 2.0 * (rho2 - delta[j] * delta[j]) / (rho2 * rho2)
        wx -= k_v * (qx - v_nb[j] * c_nb[j]) + k_p * g * dx[j]
        wy -= k_v * (qy - v_nb[j] * s_nb[j]) + k_p * g * dy[j]
    accel = c * wx + s * wy
    omega = (-s * wx + c * wy) / max(v, v_min)
    return omega, accel


@numba.njit(cache=True, error_model="numpy")
def pair_reference_law_cs(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """:func:`reference_law_cs` for an agent whose only neighbour is one other (Fig. 1).

    Scalars throughout; dx, dy are p_self − p_other.
    """
    rho2 = dx * dx + dy * dy
    rho2_min = rho_min * rho_min
    if rho2 < rho2_min:
        rho2 = rho2_min
    g = 2.0 * (rho2 - delta * delta) / (rho2 * rho2)
    wx = -(k_v * (v * c - v_nb * c_nb) + k_p * g * dx)
    wy = -(k_v * (v * s - v_nb * s_nb) + k_p * g * dy)
    accel = c * wx + s * wy
    omega = (-s * wx + c * wy) / max(v, v_min)
    return omega, accel
