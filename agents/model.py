"""The agent's stochastic model (6)-(12) and cost (14)-(16), seen from agent i.

State layout of this package (CONTROL.md section 3 leaves the order free):

    x = (Δx_1..Δx_M, Δy_1..Δy_M, θ, v, θ_1..θ_M, v_1..v_M),   n = 4M + 2
    Δx_m = x − x_m, Δy_m = y − y_m   (own position minus the neighbour's)

Measurement (15): h(x) = (r_1..r_M, θ − θ_1..θ − θ_M, v − v_1..v − v_M), and
μ (16) = (δ_1..δ_M, 0.., 0..). Controlled components (B's columns): θ, v, θ_m,
v_m; Σ = λ B R⁻¹ Bᵀ (23)-(24) is diagonal with σ² there and 0 on Δx, Δy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from .config import ControllerConfig
from .reference import pair_reference_law_cs, reference_law_cs
from .view import LocalView


@dataclass(frozen=True)
class Problem:
    """One agent's smoothing problem at one instant (all arrays read-only).

    x0       (n,)  the current state x̃_0 = x in the layout above.
    delta    (M,)  nominal distances δ_m.
    mu       (3M,) the measurement μ of (16).
    sigma2   (n,)  diagonal of Σ (23).
    qdiag    (3M,) diagonal of Q (14).
    params   (7,)  (k_v, k_p, v_min, rho_min, use_reference, dt, fixed_speed).
    ids      neighbour ids in layout order (ascending).
    """

    x0: np.ndarray
    delta: np.ndarray
    mu: np.ndarray
    sigma2: np.ndarray
    qdiag: np.ndarray
    params: np.ndarray
    ids: tuple[int, ...]

    @property
    def m(self) -> int:
        return self.delta.shape[0]

    @property
    def n(self) -> int:
        return self.x0.shape[0]


def build_problem(view: LocalView, config: ControllerConfig, frame_rotation: float = 0.0) -> Problem:
    """The state x and the model's constants from a body-frame view.

    In the body frame θ = 0 and p_i = 0, so Δx_m = −rel_pos_x, Δy_m = −rel_pos_y
    and θ_m = rel_heading (wrapped to (−π, π]). frame_rotation φ ≠ 0 states the
    same scene in a frame rotated by −φ (own heading φ): f and the cost are
    invariant under it (section 3), so the correction is too, up to the
    unscented transform's choice of square root.
    """
    # Canonical order (by id): the unscented transform's sigma points depend on
    # the order of the state's components, so without it the correction would
    # depend on the order in which observations happen to be listed.
    nbs = sorted(view.neighbors, key=lambda nb: nb.id)
    m = len(nbs)
    rel = np.array([nb.rel_pos for nb in nbs], dtype=np.float64).reshape(m, 2)
    if frame_rotation:
        c, s = np.cos(frame_rotation), np.sin(frame_rotation)
        rel = rel @ np.array([[c, s], [-s, c]])
    x0 = np.empty(4 * m + 2)
    x0[:m] = -rel[:, 0]
    x0[m:2 * m] = -rel[:, 1]
    x0[2 * m] = frame_rotation
    x0[2 * m + 1] = view.own_speed
    x0[2 * m + 2:3 * m + 2] = [frame_rotation + nb.rel_heading for nb in nbs]
    x0[3 * m + 2:] = [nb.speed for nb in nbs]
    delta = np.array([nb.delta for nb in nbs], dtype=np.float64)
    mu = np.concatenate([delta, np.zeros(2 * m)])
    speed_noise = 0.0 if config.fixed_speed else 1.0
    sigma2 = np.concatenate([np.zeros(2 * m),
                             [config.sigma_theta ** 2, speed_noise * config.sigma_v ** 2],
                             np.full(m, config.sigma_theta_nb ** 2),
                             np.full(m, speed_noise * config.sigma_v_nb ** 2)])
    qdiag = np.concatenate([np.full(m, config.q_r), np.full(m, config.q_theta), np.full(m, config.q_v)])
    params = model_params(config)
    arrays = (x0, delta, mu, sigma2, qdiag, params)
    for a in arrays:
        a.setflags(write=False)
    return Problem(*arrays, ids=tuple(nb.id for nb in nbs))


def model_params(config: ControllerConfig) -> np.ndarray:
    """(k_v, k_p, v_min, rho_min, use_reference, dt, fixed_speed) packed for the kernels."""
    return np.array([config.k_v, config.k_p, config.v_min, config.rho_min,
                     1.0 if config.use_reference else 0.0, config.dt,
                     1.0 if config.fixed_speed else 0.0])


@numba.njit(cache=True, error_model="numpy")
def drift(x, m, delta, params, out, trig):
    """f(x) of (12) for one state x (n,), written into out (n,).

    trig (2, M + 1) is scratch for cos/sin of θ, θ_1..θ_M (computed once here).
    """
    k_v, k_p, v_min, rho_min, use_ref = params[0], params[1], params[2], params[3], params[4]
    v = x[2 * m + 1]
    trig[0, m] = np.cos(x[2 * m])
    trig[1, m] = np.sin(x[2 * m])
    c, s = trig[0, m], trig[1, m]
    for j in range(m):
        trig[0, j] = np.cos(x[2 * m + 2 + j])
        trig[1, j] = np.sin(x[2 * m + 2 + j])
        vj = x[3 * m + 2 + j]
        out[j] = v * c - vj * trig[0, j]             # (6)
        out[m + j] = v * s - vj * trig[1, j]         # (7)
    if use_ref > 0.5:
        w, a = reference_law_cs(c, s, v, x[:m], x[m:2 * m], trig[0, :m], trig[1, :m],
                                x[3 * m + 2:], delta, k_v, k_p, v_min, rho_min)
        out[2 * m] = w                                # (8)
        out[2 * m + 1] = a                            # (9)
        for j in range(m):
            # The neighbour's reference with the agent as its only neighbour (Fig. 1).
            wj, aj = pair_reference_law_cs(trig[0, j], trig[1, j], x[3 * m + 2 + j], -x[j], -x[m + j],
                                           c, s, v, delta[j], k_v, k_p, v_min, rho_min)
            out[2 * m + 2 + j] = wj                   # (10)
            out[3 * m + 2 + j] = aj                   # (11)
    else:
        for i in range(2 * m, 4 * m + 2):
            out[i] = 0.0
    if params[6] > 0.5:                               # fixed speeds: dv = dv_m = 0
        out[2 * m + 1] = 0.0
        for j in range(m):
            out[3 * m + 2 + j] = 0.0


@numba.njit(cache=True, error_model="numpy")
def measure(x, m, out):
    """h(x) of (15) for one state x (n,), written into out (3M,)."""
    th = x[2 * m]
    v = x[2 * m + 1]
    for j in range(m):
        out[j] = np.sqrt(x[j] * x[j] + x[m + j] * x[m + j])
        out[m + j] = th - x[2 * m + 2 + j]
        out[2 * m + j] = v - x[3 * m + 2 + j]


def drift_of(problem: Problem, x: np.ndarray | None = None) -> np.ndarray:
    """f(x) as a new array (x defaults to the problem's x0)."""
    x = problem.x0 if x is None else np.ascontiguousarray(x, dtype=np.float64)
    out = np.empty(problem.n)
    drift(x, problem.m, problem.delta, problem.params, out, np.empty((2, problem.m + 1)))
    return out


def measure_of(problem: Problem, x: np.ndarray | None = None) -> np.ndarray:
    """h(x) as a new array (x defaults to the problem's x0)."""
    x = problem.x0 if x is None else np.ascontiguousarray(x, dtype=np.float64)
    out = np.empty(3 * problem.m)
    measure(x, problem.m, out)
    return out


def in_formation(problem: Problem, config: ControllerConfig) -> bool:
    """x0 ∈ F of (63): every distance, relative heading and speed within tolerance."""
    err = measure_of(problem) - problem.mu
    m = problem.m
    return bool(np.all(np.abs(err[:m]) <= config.eps_r)
                and np.all(np.abs(err[m:2 * m]) <= config.eps_theta)
                and np.all(np.abs(err[2 * m:]) <= config.eps_v))


def controlled_slice(m: int) -> slice:
    """Indices of the controlled components (θ, v, θ_m, v_m) in the layout."""
    return slice(2 * m, 4 * m + 2)


def noise_schedules(problem: Problem, config: ControllerConfig, steps: int, beta: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Per-step covariance diagonals of the smoothing problem (56)-(59).

    Returns (qk (steps, n), rk (steps + 1, 3M)): qk[k] = Δt Σ e^{β t_k} for
    k = 0..N−1 (Cov ε_k), rk[k] = (λ/Δt) Q⁻¹ e^{β t_k} for k = 1..N (Cov η_k;
    row 0 is unused). β = 0 gives the CUF schedule before its terminal step.
    """
    dt = config.dt
    t = np.arange(steps + 1) * dt
    grow = np.exp(beta * t)
    qk = dt * problem.sigma2[None, :] * grow[:steps, None]
    rk = (config.lam / dt) / problem.qdiag[None, :] * grow[:, None]
    return qk, rk
