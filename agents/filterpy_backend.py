"""filterpy backend: the same smoothing problem solved with filterpy's UKF.

Slow (per-sigma-point Python loops) but independent of the compiled kernel:
the test oracle and a user's cross-check (``backend = "filterpy"``).

filterpy is driven correctly for this problem (see docs/zenoh.md §4):

* the process noise changes every step (e^{β t_k}, (58)), so ``ukf.Q`` is set
  before every predict, and the backward pass is written here with filterpy's
  own pieces (``sigma_points``, ``unscented_transform``) because
  ``UnscentedKalmanFilter.rts_smoother`` ignores its ``Qs`` (filterpy #287);
* the CUF terminal update has R = 0 (57), which filterpy's default
  ``np.linalg.inv`` rejects (#214): ``ukf.inv`` is the same generalised
  inverse the fast backend uses, and the sigma-point square root is the same
  ``psd_cholesky`` (filterpy takes rows of an upper factor, so it gets Lᵀ);
* every CUF horizon runs its own forward and backward pass (no sharing), so the
  fast backend's shared-horizon recursion is checked, not copied;
* with obstacles (docs/controller.md §11) the augmented state, its displacement
  rows and the obstacle rows of h are written here in numpy (``_obstacle_model``),
  independently of ``model.obstacle_rows`` and the fast obstacle kernel, and every
  row of h goes through the sigma points (no exact linear rows).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform

from .config import ControllerConfig
from .model import Problem, drift_of, measure_of, noise_schedules
from .smoother import psd_cholesky, psd_solve


def psd_sqrt_upper(a: np.ndarray) -> np.ndarray:
    """Upper factor U = Lᵀ of ``psd_cholesky`` (filterpy's ``sqrt_method`` convention)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    lower, w = np.zeros_like(a), np.zeros_like(a)
    psd_cholesky(a, lower, w)
    return lower.T.copy()


def psd_inverse(a: np.ndarray) -> np.ndarray:
    """The generalised inverse of ``psd_solve`` as a matrix."""
    a = np.ascontiguousarray(np.atleast_2d(a), dtype=np.float64)
    lower, w = np.zeros_like(a), np.zeros_like(a)
    projected = psd_cholesky(a, lower, w)
    out = np.eye(a.shape[0])
    psd_solve(lower, w, projected, out)
    return out


def _obstacle_model(problem: Problem, config: ControllerConfig):
    """(fx, hx, sigma2 (n + 2,), qdiag (4M + 1,), mu (4M + 1,)) of the obstacle model, in numpy.

    State (paper's x, p_x, p_y), dp = v e(θ) dt; h = (formation rows (15), then for the
    agent and each neighbour j: sqrt(Σ_o max(0, m_o − (|p_j − c_o| − R_o))²)), p_j = p − Δ_j.
    """
    m, n0, dt = problem.m, problem.n, config.dt
    centres, grown = problem.obstacles[:, :2], problem.obstacles[:, 2]

    def fx(x, _dt):
        paper = x[:n0] + dt * drift_of(problem, x[:n0])
        return np.concatenate([paper, x[n0:] + dt * x[2 * m + 1] * np.array([np.cos(x[2 * m]), np.sin(x[2 * m])])])

    def hx(x):
        own = x[n0:]
        robots = np.vstack([own, own - np.column_stack([x[:m], x[m:2 * m]])])       # (M + 1, 2)
        gaps = np.linalg.norm(robots[:, None, :] - centres[None], axis=-1) - grown[None]
        rows = np.sqrt(np.sum(np.maximum(0.0, config.obstacle_margin - gaps) ** 2, axis=1))
        return np.concatenate([measure_of(problem, x[:n0]), rows])

    sigma2 = np.concatenate([problem.sigma2, np.zeros(2)])
    qdiag = np.concatenate([problem.qdiag, np.full(m + 1, config.obstacle_weight)])
    mu = np.concatenate([problem.mu, np.zeros(m + 1)])
    return fx, hx, sigma2, qdiag, mu


def _make_ukf(problem: Problem, config: ControllerConfig) -> UnscentedKalmanFilter:
    n, p = problem.n, 3 * problem.m
    dt = config.dt

    def fx(x, _dt):
        return x + dt * drift_of(problem, x)

    def hx(x):
        return measure_of(problem, x)

    if problem.k:
        fx, hx, _, _, _ = _obstacle_model(problem, config)
        n, p = n + 2, p + problem.m + 1
    kappa = config.kappa_for(n)
    points = MerweScaledSigmaPoints(n, alpha=config.ut_alpha, beta=config.ut_beta, kappa=kappa,
                                    sqrt_method=psd_sqrt_upper)

    ukf = UnscentedKalmanFilter(dim_x=n, dim_z=p, dt=dt, hx=hx, fx=fx, points=points)
    ukf.inv = psd_inverse
    return ukf


def _jacobian(problem: Problem, x: np.ndarray) -> np.ndarray:
    """∂h/∂x (3M, n) of (15), written out in numpy for this backend."""
    m = problem.m
    jac = np.zeros((3 * m, x.shape[0]))        # zero columns for the displacement p (obstacles)
    r = np.hypot(x[:m], x[m:2 * m])
    idx = np.arange(m)
    jac[idx, idx] = x[:m] / r
    jac[idx, m + idx] = x[m:2 * m] / r
    jac[m + idx, 2 * m] = 1.0
    jac[m + idx, 2 * m + 2 + idx] = -1.0
    jac[2 * m + idx, 2 * m + 1] = 1.0
    jac[2 * m + idx, 3 * m + 2 + idx] = -1.0
    return jac


def _onto_formation(problem: Problem, x: np.ndarray, p_prior: np.ndarray, iters: int) -> np.ndarray:
    """Backtracking Newton steps onto h(x) = μ in the metric of P⁻ (as the fast backend)."""
    upper = psd_sqrt_upper(p_prior)
    cov = upper.T @ upper                      # P⁻ as its square root sees it (projected if indefinite)
    mu = np.asarray(problem.mu)

    def residual(z):                           # the formation rows only (§11)
        return float(np.sum((measure_of(problem, z) - mu) ** 2))

    best = residual(x)
    for _ in range(iters):
        if best < 1e-20:
            break
        jac = _jacobian(problem, x)
        gain = cov @ jac.T @ psd_inverse(jac @ cov @ jac.T)
        full = x + gain @ (mu - measure_of(problem, x))
        for halving in range(30):
            trial = x + 0.5 ** halving * (full - x)
            res = residual(trial)
            if res < best:
                break
        else:
            break
        x, best = trial, res
    return x


def smooth_horizon(problem: Problem, config: ControllerConfig, steps: int, beta: float,
                   terminal: bool) -> np.ndarray:
    """Smoothed means x̂_0..x̂_N (N+1, n) of one horizon (unscented RTS, per-step Q).

    terminal: the last update has zero measurement noise (CUF (57)), followed
    by config.terminal_iters Newton steps onto h(x) = μ.
    """
    ukf = _make_ukf(problem, config)
    sigma2, qdiag, mu, x0 = problem.sigma2, problem.qdiag, problem.mu, problem.x0
    if problem.k:
        _, _, sigma2, qdiag, mu = _obstacle_model(problem, config)
        x0 = np.concatenate([x0, np.zeros(2)])     # p(0) = 0 exactly
    qk, rk = noise_schedules(sigma2, qdiag, config, steps, beta)
    mu = np.asarray(mu, dtype=np.float64)
    ukf.x = x0.copy()
    ukf.P = np.zeros((x0.size, x0.size))
    xs, ps = [ukf.x.copy()], [ukf.P.copy()]
    forced = np.arange(mu.size) < 3 * problem.m    # (57) zeroes the formation rows' noise only
    for k in range(1, steps + 1):
        ukf.Q = np.diag(qk[k - 1])
        ukf.predict()
        r = np.diag(np.where(forced, 0.0, rk[k])) if (terminal and k == steps) else np.diag(rk[k])
        ukf.update(mu, R=r)
        if terminal and k == steps and config.terminal_iters > 0:
            ukf.x = _onto_formation(problem, ukf.x, ukf.P_prior, config.terminal_iters)
        xs.append(ukf.x.copy())
        ps.append(ukf.P.copy())

    # Backward pass (Särkkä 2008, URTS), as filterpy's rts_smoother but with Q_k.
    points = ukf.points_fn
    wm, wc = ukf.Wm, ukf.Wc
    xs_s = [x.copy() for x in xs]
    for k in range(steps - 1, 0, -1):
        sigmas = points.sigma_points(xs[k], ps[k])
        sigmas_f = np.array([ukf.fx(s, config.dt) for s in sigmas])
        xb, pb = unscented_transform(sigmas_f, wm, wc, np.diag(qk[k]))
        pxb = sum(wc[i] * np.outer(sigmas[i] - xs[k], sigmas_f[i] - xb) for i in range(len(sigmas)))
        gain = pxb @ psd_inverse(pb)
        xs_s[k] = xs[k] + gain @ (xs_s[k + 1] - xb)
    return np.array(xs_s)


def smoothed_first_mean(problem: Problem, mode: str, config: ControllerConfig) -> np.ndarray:
    """x̂_1 of a mode (CUF: uniform average over the horizons), as the fast backend."""
    if mode == "infinite":
        return smooth_horizon(problem, config, config.horizon_steps, config.beta, terminal=False)[1]
    if mode == "cuf":
        firsts = [smooth_horizon(problem, config, n_i, 0.0, terminal=True)[1] for n_i in config.tau_steps]
        return np.mean(firsts, axis=0)
    raise ValueError(f"mode: no smoother for {mode!r}")
