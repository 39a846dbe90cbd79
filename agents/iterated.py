"""The iterated smoothers: ``smoother = "iterated"`` (Gauss–Newton) and ``"iterated-posterior"`` (IPLS).

The correction (52) needs the *path posterior's* mean E_P{x̃_1}, P the density
(53) of the hidden model (54)-(59). The paper's unscented RTS smoother
(``agents.smoother``) approximates it with one pass: the drift is linearised
statistically about the *filtered* densities and the measurement about the
*predicted* ones, which far from the formation are far from where the
posterior lies (the predicted spread and the prior mean ignore the
measurements still to come). The fixed-interval problem is strongly
nonlinear there (the potential's 1/ρ³ force, r = |Δp|), so one pass
linearises around the wrong path.

Two iterations live here, in one kernel (``ipls_template``, ``linearise``
chooses), and docs/iterated.md derives both:

* **"iterated": Gauss–Newton on the path** (the iterated extended RTS smoother,
  Bell 1994; Särkkä & Svensson 2020), started from the prior's mean path, with
  a backtracking line search on the path cost (53). Its fixed point is the
  *mode* of the path posterior. (52) asks for the mean; measured far from
  formation at λ = 1, a tempered SMC estimate of (52) and the Laplace control
  at the mode agree to a median 0.023 rad/s, so the mode's first step is the
  PI control to that accuracy, and (53) has several local modes there: an
  iteration started from the unscented pass can settle in a worse one, a
  line search on (53) from the prior path does not (docs/iterated.md). Chosen
  as "iterated" for these reasons. Jacobians by central differences of the
  compiled drift, so any pluggable reference law works.
* **"iterated-posterior": iterated posterior linearisation (IPLS)**,
  García-Fernández, Svensson & Särkkä (2017), IEEE TAC 62(4): statistically
  linearise f and h by sigma points *with respect to the current approximation
  of the posterior marginals* N(x̂_k, P̂_k), run the linear RTS smoother on the
  linearised model, repeat. Its first pass is the unscented RTS smoother
  (Särkkä 2008); kept for comparison (it has no cost to line-search on).

One pass of the kernel (``ipls_template``), for k = 1..N, with sigma points
X of a density N(m̄, P̄) (the same UT weights and PSD-safe square root as the
default smoother, ``smoother.psd_cholesky``):

    statistical linear regression of F(x) = x + Δt f(x)   (the model (54))
        F̄ = Σ Wm F(X),  C = Cov[X, F(X)],  A = Cᵀ P̄⁺,  Ω = Cov[F(X)] − A P̄ Aᵀ
    predict  m⁻_k = F̄ + A (m_{k−1} − m̄),  P⁻_k = A P_{k−1} Aᵀ + Ω + Δt Σ e^{βt_{k−1}}
             cross-covariance D_k = P_{k−1} Aᵀ
    statistical linear regression of h (55) about N(m̄', P̄'):
        z̄, C_xz, H = C_xzᵀ P̄'⁺, Λ = Cov[h(X)] − H P̄' Hᵀ
    update   ẑ = z̄ + H (m⁻_k − m̄'),  S = H P⁻_k Hᵀ + Λ + Cov η_k,
             m_k = m⁻_k + P⁻_k Hᵀ S⁺ (μ − ẑ),  P_k = P⁻_k − P⁻_k Hᵀ S⁺ H P⁻_k
    backward G_k = D_{k+1} (P⁻_{k+1})⁺,  x̂_k = m_k + G_k (x̂_{k+1} − m⁻_{k+1}),
             P̂_k = P_k + G_k (P̂_{k+1} − P⁻_{k+1}) G_kᵀ          (Särkkä S(26)-(28))

Pass 1: (m̄, P̄) = (m_{k−1}, P_{k−1}) and (m̄', P̄') = (m⁻_k, P⁻_k): then
A P̄ Aᵀ + Ω = Cov[F(X)], D_k = C, P⁻Hᵀ = C_xz, ẑ = z̄, and the formulas are the
unscented filter and RTS smoother term by term (they are evaluated in that
form, so pass 1 equals ``smoother.forward_template``'s means to rounding).
Pass j > 1: (m̄, P̄) = (x̂_{k−1}, P̂_{k−1}), (m̄', P̄') = (x̂_k, P̂_k) of pass
j − 1, relaxed: the next linearisation point is (x̄, P̄) ← (x̄, P̄) + γ (x̂ − x̄,
P̂ − P̄), γ grown ×1.5 (to 1) while the residual falls and halved (to 1/64)
when it rises; the fixed point is the same, only the way there is damped
(far from formation the undamped iteration cycles, residuals of 1-8 rad/s
after 30 passes measured at λ = 1; damped, they fall). The residual is the
change of the correction, |x̂_1 − x̄_1|_∞ / Δt (rad/s, m/s²): the tail of the
discounted horizon, where e^{βt} makes the posterior wide, keeps moving by
~0.1 long after x̂_1 has settled, and only x̂_1 enters (52). Stop when it is
below tol or after max_iter passes; without convergence the result is the
pass whose linearisation point had the smallest residual, status "max_iter"
("diverged" if a pass went non-finite). In the linear-Gaussian case the regression is exact (Ω = Λ = 0,
A, H the model's matrices whatever the density), so pass 2 repeats pass 1:
one pass is exact, and the second only confirms it.

CUF (56)-(57): every horizon τ_i is its own fixed-interval problem (its
posterior differs, so its linearisation point does too): one IPLS per
horizon with Cov η_{N_i} = 0, the uniform average over horizons of x̂_1
(Algorithm 1) taken afterwards. The zero terminal noise needs no Newton
projection (``smoother.terminal_projection``): the re-linearised h at the
smoothed terminal density does that job, and Λ softens the constraint only by
the curvature of r across that density. Infinite horizon (58)-(59): one IPLS
with the e^{βt_k} schedules.

Cost: a pass costs about a default forward pass plus a covariance RTS pass
(n × n products per step), i.e. ~2-3 × the default per pass; CUF pays
Σ_i N_i / N_max (5.5 for the paper's τ = 1..10 s) more because its horizons
are not shared.
"""

from __future__ import annotations

import functools

import numba
import numpy as np

from . import reference
from .jitcache import INLINE, JIT_OPTIONS, specialise
from .model import NO_OBSTACLES, NO_RC, drift_scratch, law_drift, law_parts, obstacle_pair_rows, obstacle_pair_rows_jacobian
from .smoother import (measure_points, plus_minus, sigma_points, weighted_cov, weighted_mean,
                       psd_cholesky, psd_solve, psd_whiten, ut_weights)

NO_RC_HELPER = dict(NO_RC, no_cpython_wrapper=True)
"""Options of the Gauss–Newton pass's inner functions, called only from compiled code: no reference
counts (each array argument, view and tuple of scratch cost two atomic counts per call: 16 % of a
pass, perf) and no allocation."""
STATUS = ("converged", "max_iter", "diverged", "stalled")
R_FLOOR = 1e-8
"""Variance standing in for the CUF terminal Cov η = 0 (57) in the Gauss–Newton merit (the
smoothing passes themselves keep the exact zero)."""
GAMMA_MIN = 1.0 / 64.0
LIN_FLOOR = 1e-9
"""Variance floor (m², rad², (m/s)²) of the densities that passes j > 1 linearise about.

A smoothed covariance is singular where the path is determined: Δx, Δy at
k = 1, h's directions at the CUF terminal step. A regression about such a
density says nothing in the missing directions, yet the filter applies A and
H to its own, wider, covariances there (in a linear model that alone made
pass 2 wrong by 0.37 while pass 1 was exact). With the floor the regression is
defined in every direction; where P̂ vanishes it is the derivative (the
regression's limit as the spread → 0; sigma points √c · 3e-5 apart).
"""


@numba.njit(**INLINE)
def propagate_work(n, m):
    """The scratch of ``row_template`` / ``row_obstacle_template`` (n the model's dimension): xq, fx (4M + 2,),
    cq, sq (M,) and the nine ``drift_scratch`` arrays."""
    n0 = 4 * m + 2
    dx, dy, vnb, pdx, pdy, pc, ps, pv, pd = drift_scratch(m)
    return np.empty(n0), np.empty(n0), np.empty(m), np.empty(m), dx, dy, vnb, pdx, pdy, pc, ps, pv, pd


def row_template(src, q, dst, r, m, delta, params, work):
    """dst[r] = F(src[q]) = x + Δt f(x) (54) on the paper's 4M + 2 components, f the model (12);
    work: ``propagate_work``. ``drift_cs`` is bound per reference law."""
    dt = params[5]
    n0 = 4 * m + 2
    xq, fx, cq, sq, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd = work
    for i in range(n0):
        xq[i] = src[q, i]
    for a in range(m):
        cq[a] = np.cos(xq[2 * m + 2 + a])
        sq[a] = np.sin(xq[2 * m + 2 + a])
    drift_cs(xq, m, delta, params, np.cos(xq[2 * m]), np.sin(xq[2 * m]), cq, sq, fx,  # noqa: F821
             dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)
    for i in range(n0):
        dst[r, i] = xq[i] + dt * fx[i]


def row_obstacle_template(src, q, dst, r, m, delta, params, work):
    """``row_template`` for the augmented state (4M + 4) of docs/controller.md §11: F of (54) on the
    paper's components (``row_paper``, bound per law) and p + Δt v e(θ) (O3, Euler, no noise)."""
    row_paper(src, q, dst, r, m, delta, params, work)  # noqa: F821
    n0 = 4 * m + 2
    dt = params[5]
    v = src[q, 2 * m + 1]
    dst[r, n0] = src[q, n0] + dt * v * np.cos(src[q, 2 * m])
    dst[r, n0 + 1] = src[q, n0 + 1] + dt * v * np.sin(src[q, 2 * m])


def propagate_template(points, out, m, delta, params):
    """out (npts, n) = F(points) row by row (``row``, bound per model: ``row_template`` or
    ``row_obstacle_template``); the sigma-point form the IPLS kernel and generic models use."""
    work = propagate_work(points.shape[1], m)
    for q in range(points.shape[0]):
        row(points, q, out, q, m, delta, params, work)  # noqa: F821


def rollout_template(path, eps, m, delta, params, work):
    """path[k+1] = F(path[k]) + ε_k for k = 0..N−1 (eps (N, n)), from path[0]: a roll-out of the
    line search, with no allocation (``row`` bound per model; work: ``propagate_work``)."""
    for k in range(eps.shape[0]):
        row(path, k, path, k + 1, m, delta, params, work)  # noqa: F821
        for i in range(path.shape[1]):
            path[k + 1, i] += eps[k, i]


@numba.njit(**INLINE)
def points_work(n, m):
    """The scratch of ``rollout_points_template``: one point and its image."""
    return np.empty((1, n)), np.empty((1, n))


def rollout_points_template(path, eps, m, delta, params, work):
    """``rollout_template`` for any model's F at points (``propagate``, bound per model)."""
    one, img = work
    n = path.shape[1]
    for k in range(eps.shape[0]):
        for i in range(n):
            one[0, i] = path[k, i]
        propagate(one, img, m, delta, params)  # noqa: F821
        for i in range(n):
            path[k + 1, i] = img[0, i] + eps[k, i]


@numba.njit(**JIT_OPTIONS)
def _symmetrise(a):
    n = a.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            s = 0.5 * (a[i, j] + a[j, i])
            a[i, j] = s
            a[j, i] = s


@numba.njit(**JIT_OPTIONS)
def _floored(a, out):
    """out = a + LIN_FLOOR · I: the linearisation density's covariance (see ``LIN_FLOOR``)."""
    n = a.shape[0]
    for i in range(n):
        for j in range(n):
            out[i, j] = a[i, j]
        out[i, i] += LIN_FLOOR


@numba.njit(**JIT_OPTIONS)
def _path_cost(path, eps, qk, rk, mu, hx):
    """½ Σ ε²/q + ½ Σ (h − μ)²/max(r, R_FLOOR) with hx (N+1, p) = h of the path (rows 1..N)."""
    acc = 0.0
    for k in range(eps.shape[0]):
        for i in range(eps.shape[1]):
            if qk[k, i] > 0.0:
                acc += 0.5 * eps[k, i] * eps[k, i] / qk[k, i]
    for k in range(1, path.shape[0]):
        for j in range(mu.shape[0]):
            e = hx[k, j] - mu[j]
            acc += 0.5 * e * e / max(rk[k, j], R_FLOOR)
    return acc


def merit_rows_template(path, eps, qk, rk, mu, m, hx, obstacles, margin):
    """The path cost (53) of a roll-out (``_path_cost``), the merit of both kernels' line searches: h of
    every row of the path in one call of ``measure_rows`` (bound per model: ``measure_plain_template``, or
    ``measure_obstacle_points`` with the obstacles) into the scratch hx (N + 1, p)."""
    measure_rows(path, m, hx, obstacles, margin)  # noqa: F821 (bound per model)
    return _path_cost(path, eps, qk, rk, mu, hx)


def measure_plain_template(points, m, out, obstacles, margin):
    """``measure_points`` (bound per model) with the obstacle arguments, unused."""
    measure_points(points, m, out)  # noqa: F821 (bound per model)


@numba.njit(**JIT_OPTIONS)
def measure_obstacle_points(points, m, out, obstacles, margin):
    """h of the obstacle model at every row of points (npts, 4M + 4) into out (npts, 3M + K(M + 1)):
    the formation rows (15), then the per-pair obstacle rows φ(d_jo) (``model.obstacle_pair_rows``)."""
    measure_points(points, m, out)
    rows = np.empty(out.shape[1] - 3 * m)
    x = np.empty(points.shape[1])
    for q in range(points.shape[0]):
        for i in range(points.shape[1]):
            x[i] = points[q, i]
        obstacle_pair_rows(x, m, obstacles, margin, rows)
        for r in range(rows.shape[0]):
            out[q, 3 * m + r] = rows[r]


def ipls_template(x0, m, delta, params, qk, rk, alpha, beta, kappa, max_iter, tol, linearise, eps0):
    """Iterated posterior-linearisation RTS smoother of one fixed-interval problem.

    x0 (n,) the state x̃_0 (P_0 = 0); delta (M,), params (7,) as in
    ``model.build_problem``; qk (N, n) diagonals of Cov ε_k, k = 0..N−1;
    rk (N+1, 3M) diagonals of Cov η_k, k = 1..N (row 0 unused; a zero row N is
    the CUF terminal update (57)); α, β_ut, κ the UT parameters; at most
    max_iter passes; tol the fixed-point tolerance on the smoothed path;
    linearise 0: about the smoothed densities N(x̂_k, P̂_k) (posterior
    linearisation, IPLS); 1: about N(x̂_k, LIN_FLOOR · I), i.e. the derivatives
    at the smoothed path (Gauss–Newton: the iterated extended RTS smoother,
    whose fixed point is the most likely path).
    eps0 (N, n): Gauss–Newton's warm start, the noises ε_0..ε_{N−1} of a path
    (``WarmStart``; the noiseless components are ignored); its roll-out is the
    first linearisation point when its path cost (A) is lower than the prior
    path's (z = 0), else the prior path is. eps0 of another length (e.g.
    (0, n)): start from the prior path. Ignored by IPLS.
    ``propagate`` (F at sigma points), ``measure_points`` (h), ``rollout`` (a path from its noises,
    with its scratch ``r_work``) and ``_merit`` (53) are globals bound per model (``law_kernel``).

    Returns (path (N+1, n) smoothed means x̂_0..x̂_N of the returned pass,
    passes run, status code (index into ``STATUS``), residuals (max_iter,)
    with residuals[j − 1] = |x̂_1 − x̄_1|_∞ / Δt of pass j + 1 (NaN where not
    run), firsts (max_iter, n) x̂_1 of every pass (NaN where not run),
    noises (N, n) ε of the returned path (Gauss–Newton; zeros for IPLS),
    started 1 if Gauss–Newton started from eps0, else 0).
    """
    n = x0.shape[0]
    p = 3 * m
    steps = qk.shape[0]
    delta = delta.copy()
    params = params.copy()
    dt = params[5]
    mu = np.zeros(p)
    for j in range(m):
        mu[j] = delta[j]
    wm, wc, c = ut_weights(n, alpha, beta, kappa)
    sqrt_c = np.sqrt(c)
    half = sqrt_c * wm[1]
    npts = 2 * n + 1

    m_f = np.zeros((steps + 1, n))
    p_f = np.zeros((steps + 1, n, n))
    m_p = np.zeros((steps + 1, n))
    p_p = np.zeros((steps + 1, n, n))
    cross = np.zeros((steps + 1, n, n))
    lpred = np.zeros((steps + 1, n, n))
    wpred = np.zeros((steps + 1, n, n))
    proj = np.zeros(steps + 1, dtype=np.bool_)
    ms = np.zeros((steps + 1, n))
    ps = np.zeros((steps + 1, n, n))
    ml = np.zeros((steps + 1, n))
    fb = np.zeros((steps + 1, n))
    at_store = np.zeros((steps + 1, n, n)) if linearise == 1 else np.zeros((1, n, n))
    eps_old = np.zeros((steps, n))
    eps_new = np.zeros((steps, n))
    eps_t = np.zeros((steps, n))
    trial = np.zeros((steps + 1, n))
    rwork = r_work(n, m)  # noqa: F821 (bound per model)
    hx = np.empty((steps + 1, p))
    pj = np.empty((n, n))
    pl = np.zeros((steps + 1, n, n))
    best = np.zeros((steps + 1, n))
    residuals = np.full(max_iter, np.nan)
    firsts = np.full((max_iter, n), np.nan)

    lower = np.empty((n, n))
    wtmp = np.empty((n, n))
    sig = np.empty((npts, n))
    prop = np.empty((npts, n))
    dev = np.empty((npts, n))
    wdev = np.empty((npts, n))
    ybar = np.empty(n)
    ycov = np.empty((n, n))
    dy = np.empty((n, n))
    cxy = np.empty((n, n))
    at = np.empty((n, n))
    tmp = np.empty((n, n))
    tmp2 = np.empty((n, n))
    zs = np.empty((npts, p))
    zdev = np.empty((npts, p))
    wzdev = np.empty((npts, p))
    zbar = np.empty(p)
    zcov = np.empty((p, p))
    dz = np.empty((n, p))
    cxz = np.empty((n, p))
    ht = np.empty((n, p))
    ceff = np.empty((n, p))
    hph = np.empty((p, p))
    hlh = np.empty((p, p))
    s0 = np.empty((p, p))
    ls = np.empty((p, p))
    ws = np.empty((p, p))
    tw = np.empty((p, n))
    v = np.empty((p, 1))
    gram = np.empty((n, n))
    tv = np.empty((n, 1))
    gt = np.empty((n, n))
    dvec = np.empty((n, 1))
    gd = np.empty((n, 1))
    dmat = np.empty((n, n))
    mean = np.empty(n)
    cov = np.empty((n, n))
    shift = np.empty((n, 1))
    ashift = np.empty((n, 1))
    zsh = np.empty((p, 1))

    passes = 0
    status = 1
    lin_proj = False
    gamma = 1.0
    prev_res = np.inf
    best_res = np.inf
    have_best = False
    if linearise == 1:
        # Gauss–Newton starts from the prior's mean path x̄_{k+1} = F(x̄_k) (the
        # uncontrolled roll-out): from the unscented pass it was measured to
        # converge to a worse local mode (path cost 3518 against 3386 at λ = 1).
        for i in range(n):
            ml[0, i] = x0[i]
        rollout(ml, eps_old, m, delta, params, rwork)  # noqa: F821 (bound per model)
    first = 1 if linearise == 1 else 0
    j_old = 0.0
    started = 0
    if linearise == 1:
        j_old = _merit(ml, eps_old, qk, rk, mu, m, hx, NO_OBSTACLES, 0.0)
        if eps0.shape[0] == steps:
            # Warm start: the previous step's path, shifted, unless the prior path is more
            # likely (the guard against starting in a worse local mode of (53)).
            for i in range(n):
                trial[0, i] = x0[i]
            for k in range(steps):
                for i in range(n):
                    eps_t[k, i] = eps0[k, i] if qk[k, i] > 0.0 else 0.0
            rollout(trial, eps_t, m, delta, params, rwork)  # noqa: F821
            j_w = _merit(trial, eps_t, qk, rk, mu, m, hx, NO_OBSTACLES, 0.0)
            if j_w < j_old:
                started = 1
                j_old = j_w
                for k in range(steps + 1):
                    for i in range(n):
                        ml[k, i] = trial[k, i]
                for k in range(steps):
                    for i in range(n):
                        eps_old[k, i] = eps_t[k, i]
    for it in range(first, max_iter + first):
        passes = it + 1 - first
        for i in range(n):
            mean[i] = x0[i]
            m_f[0, i] = x0[i]
            for l in range(n):
                cov[i, l] = 0.0
                p_f[0, i, l] = 0.0
        for k in range(1, steps + 1):
            # --- Predict: regression of F about N(m̄, P̄) -------------------------
            if it == 0:
                psd_cholesky(cov, lower, wtmp)
                sigma_points(mean, lower, sqrt_c, sig)
            else:
                _floored(pl[k - 1], pj)
                lin_proj = psd_cholesky(pj, lower, wtmp)
                sigma_points(ml[k - 1], lower, sqrt_c, sig)
            propagate(sig, prop, m, delta, params)  # noqa: F821 (bound per model)
            weighted_mean(prop, wm, ybar)
            weighted_cov(prop, ybar, wc, dev, wdev, ycov)
            plus_minus(prop, n, dy)
            np.dot(lower, dy, cxy)                  # C[X, F(X)] = half · L ΔY
            for i in range(n):
                for l in range(n):
                    cxy[i, l] *= half
            if it == 0:
                for i in range(n):
                    m_p[k, i] = ybar[i]
                    for l in range(n):
                        p_p[k, i, l] = ycov[i, l]
                        cross[k, i, l] = cxy[i, l]
            else:
                # Aᵀ = P̄⁺ C; Ω = Cov[F] − Cᵀ P̄⁺ C; P⁻ = A P Aᵀ + Ω; D = P Aᵀ.
                for i in range(n):
                    for l in range(n):
                        at[i, l] = cxy[i, l]
                psd_solve(lower, wtmp, lin_proj, at)
                for i in range(n):
                    shift[i, 0] = mean[i] - ml[k - 1, i]
                np.dot(at.T, shift, ashift)
                if linearise == 1:
                    for i in range(n):
                        fb[k, i] = ybar[i]
                        for l in range(n):
                            at_store[k, i, l] = at[i, l]
                np.dot(cov, at, tmp)                 # P Aᵀ = D_k
                np.dot(at.T, tmp, tmp2)              # A P Aᵀ
                np.dot(cxy.T, at, gram)              # A P̄ Aᵀ
                for i in range(n):
                    m_p[k, i] = ybar[i] + ashift[i, 0]
                    for l in range(n):
                        p_p[k, i, l] = tmp2[i, l] + ycov[i, l] - gram[i, l]
                        cross[k, i, l] = tmp[i, l]
            for i in range(n):
                p_p[k, i, i] += qk[k - 1, i]
            _symmetrise(p_p[k])
            proj[k] = psd_cholesky(p_p[k], lpred[k], wpred[k])

            # --- Update: regression of h about N(m̄', P̄') ------------------------
            if it == 0:
                sigma_points(m_p[k], lpred[k], sqrt_c, sig)
                for i in range(n):
                    for l in range(n):
                        lower[i, l] = lpred[k, i, l]
            else:
                _floored(pl[k], pj)
                lin_proj = psd_cholesky(pj, lower, wtmp)
                sigma_points(ml[k], lower, sqrt_c, sig)
            measure_points(sig, m, zs)  # noqa: F821 (bound per model)
            weighted_mean(zs, wm, zbar)
            weighted_cov(zs, zbar, wc, zdev, wzdev, zcov)
            plus_minus(zs, n, dz)
            np.dot(lower, dz, cxz)
            for i in range(n):
                for j in range(p):
                    cxz[i, j] *= half
            if it == 0:
                for j in range(p):
                    v[j, 0] = mu[j] - zbar[j]
                    for l in range(p):
                        s0[j, l] = zcov[j, l]
                for i in range(n):
                    for j in range(p):
                        ceff[i, j] = cxz[i, j]
            else:
                for i in range(n):
                    for j in range(p):
                        ht[i, j] = cxz[i, j]
                psd_solve(lower, wtmp, lin_proj, ht)          # Hᵀ = P̄'⁺ C_xz
                for i in range(n):
                    shift[i, 0] = m_p[k, i] - ml[k, i]
                np.dot(ht.T, shift, zsh)
                np.dot(p_p[k], ht, ceff)                      # P⁻ Hᵀ
                np.dot(ht.T, ceff, hph)                       # H P⁻ Hᵀ
                np.dot(cxz.T, ht, hlh)                        # H P̄' Hᵀ
                for j in range(p):
                    v[j, 0] = mu[j] - zbar[j] - zsh[j, 0]
                    for l in range(p):
                        s0[j, l] = hph[j, l] + zcov[j, l] - hlh[j, l]
            for j in range(p):
                s0[j, j] += rk[k, j]
            _symmetrise(s0)
            pr = psd_cholesky(s0, ls, ws)
            for j in range(p):
                for i in range(n):
                    tw[j, i] = ceff[i, j]
            psd_whiten(ls, ws, pr, tw)
            psd_whiten(ls, ws, pr, v)
            np.dot(tw.T, v, tv)
            np.dot(tw.T, tw, gram)
            for i in range(n):
                mean[i] = m_p[k, i] + tv[i, 0]
                m_f[k, i] = mean[i]
                for l in range(n):
                    cov[i, l] = p_p[k, i, l] - gram[i, l]
            _symmetrise(cov)
            for i in range(n):
                for l in range(n):
                    p_f[k, i, l] = cov[i, l]

        # --- Backward: RTS with covariances (S(26)-(28)) -------------------------
        for i in range(n):
            ms[steps, i] = m_f[steps, i]
            for l in range(n):
                ps[steps, i, l] = p_f[steps, i, l]
        for k in range(steps - 1, -1, -1):
            for i in range(n):
                for l in range(n):
                    gt[i, l] = cross[k + 1, l, i]
            psd_solve(lpred[k + 1], wpred[k + 1], proj[k + 1], gt)   # Gᵀ = P⁻⁺ Dᵀ
            for i in range(n):
                dvec[i, 0] = ms[k + 1, i] - m_p[k + 1, i]
                for l in range(n):
                    dmat[i, l] = ps[k + 1, i, l] - p_p[k + 1, i, l]
            np.dot(gt.T, dvec, gd)
            np.dot(gt.T, dmat, tmp)
            np.dot(tmp, gt, tmp2)
            for i in range(n):
                ms[k, i] = m_f[k, i] + gd[i, 0]
                for l in range(n):
                    ps[k, i, l] = p_f[k, i, l] + tmp2[i, l]
            _symmetrise(ps[k])

        # --- Convergence and the next linearisation point -----------------------
        finite = True
        for k in range(steps + 1):
            for i in range(n):
                if not np.isfinite(ms[k, i]):
                    finite = False
        if not finite:
            status = 2
            break
        if linearise == 1:
            # Gauss–Newton in the whitened noises (shooting): the pass's smoothed path is the
            # minimiser of the problem linearised about the roll-out ml; its noises
            # ε_k = x̂_{k+1} − F̄_k − A_k (x̂_k − ml_k) give the direction, a backtracking line
            # search on the path cost (53) the step, and the next roll-out the next ml.
            for k in range(steps):
                for i in range(n):
                    shift[i, 0] = ms[k, i] - ml[k, i]
                np.dot(at_store[k + 1].T, shift, ashift)
                for i in range(n):
                    eps_new[k, i] = (ms[k + 1, i] - fb[k + 1, i] - ashift[i, 0]) if qk[k, i] > 0.0 else 0.0
            step = 1.0
            accepted = False
            j_t = j_old
            for _ls in range(30):
                for k in range(steps):
                    for i in range(n):
                        eps_t[k, i] = eps_old[k, i] + step * (eps_new[k, i] - eps_old[k, i])
                for i in range(n):
                    trial[0, i] = x0[i]
                rollout(trial, eps_t, m, delta, params, rwork)  # noqa: F821
                j_t = _merit(trial, eps_t, qk, rk, mu, m, hx, NO_OBSTACLES, 0.0)
                if j_t < j_old:
                    accepted = True
                    break
                step *= 0.5
            full = 0.0
            for i in range(n):
                d = abs(ms[1, i] - ml[1, i]) / dt
                if d > full:
                    full = d
            if not accepted:
                status = 0 if full < tol else 3
                break
            res = 0.0
            for i in range(n):
                d = abs(trial[1, i] - ml[1, i]) / dt
                if d > res:
                    res = d
            residuals[it - 1] = res
            for k in range(steps + 1):
                for i in range(n):
                    ml[k, i] = trial[k, i]
            for k in range(steps):
                for i in range(n):
                    eps_old[k, i] = eps_t[k, i]
            j_old = j_t
            for i in range(n):
                firsts[it - first, i] = ml[1, i]
            if res < tol:
                status = 0
                break
            continue
        for i in range(n):
            firsts[it - first, i] = ms[1, i]
        if it == 0:
            res = np.inf
        else:
            res = 0.0                       # fixed-point residual of the linearisation point at x̂_1
            for i in range(n):
                d = abs(ms[1, i] - ml[1, i]) / dt
                if d > res:
                    res = d
            residuals[it - 1] = res
            if res < best_res:
                best_res = res
                have_best = True
                for k in range(steps + 1):
                    for i in range(n):
                        best[k, i] = ms[k, i]
            if res < tol:
                status = 0
                break
            # Damping (relaxed fixed-point iteration): grow the step while the
            # residual falls, halve it when it rises; the fixed point is unchanged.
            if res < prev_res:
                gamma = min(1.0, 1.5 * gamma)
            else:
                gamma = max(GAMMA_MIN, 0.5 * gamma)
        prev_res = res
        g = 1.0 if it == 0 else gamma
        for k in range(steps + 1):
            for i in range(n):
                ml[k, i] += g * (ms[k, i] - ml[k, i])
                if linearise == 0:
                    for l in range(n):
                        pl[k, i, l] += g * (ps[k, i, l] - pl[k, i, l])
    if linearise == 1:
        for k in range(steps + 1):
            for i in range(n):
                best[k, i] = ml[k, i]             # the feasible path of the lowest cost reached
    elif not have_best:
        for k in range(steps + 1):
            for i in range(n):
                best[k, i] = ms[k, i] if status != 2 else np.nan
    if linearise == 0:
        eps_old[:, :] = 0.0
    return best, passes, status, residuals, firsts, eps_old, started


@numba.njit(**JIT_OPTIONS)
def f_linear_work(n, m):
    """The scratch of ``f_linear_template`` (allocated once per Gauss–Newton call, not per step)."""
    dx, dy, vnb, pdx, pdy, pc, ps, pv, pd = drift_scratch(m)
    return (np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(m), np.empty(m),
            dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)


def f_linear_template(x, m, delta, params, hstep, fbar, amat, work):
    """F(x) = x + Δt f(x) (54) into fbar (n,) and its central-difference Jacobian into amat (n, n);
    work: ``f_linear_work(n, M)``.

    Column j from F(x ± hstep e_j). The headings' cos/sin are computed once and only the
    perturbed heading's are recomputed. A neighbour's component (Δx_j, Δy_j, θ_j, v_j) enters
    only its kinematic rows, the agent's law and its own law (``model.drift_rows_template``):
    those rows are evaluated, the others keep f(x) on both sides, so their entries are the
    exact zeros the whole drift would give (the x_i part of F cancels exactly), with the same
    bits where they are not zero; the agent's θ, v take the whole drift. The Gauss–Newton pass
    multiplies by A sparsely using those zeros. ``drift_cs`` and ``drift_rows`` are bound per
    reference law (``law_gauss_newton``).
    """
    n = x.shape[0]
    dt = params[5]
    xq, f0, fx, fm, cq, sq, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd = work
    for i in range(n):
        xq[i] = x[i]
    for a in range(m):
        cq[a] = np.cos(x[2 * m + 2 + a])
        sq[a] = np.sin(x[2 * m + 2 + a])
    c0 = np.cos(x[2 * m])
    s0 = np.sin(x[2 * m])
    drift_cs(xq, m, delta, params, c0, s0, cq, sq, f0, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)  # noqa: F821
    for i in range(n):
        fbar[i] = x[i] + dt * f0[i]
    scale = dt / (2.0 * hstep)
    for j in range(n):
        a = j - 2 * m - 2
        if j < m:
            only = j
        elif j < 2 * m:
            only = j - m
        elif j < 2 * m + 2:
            only = -1
        elif j < 3 * m + 2:
            only = j - 2 * m - 2
        else:
            only = j - 3 * m - 2
        for side in range(2):
            xq[j] = x[j] + hstep if side == 0 else x[j] - hstep
            c, s = c0, s0
            if j == 2 * m:
                c = np.cos(xq[j])
                s = np.sin(xq[j])
            elif 0 <= a < m:
                cq[a] = np.cos(xq[j])
                sq[a] = np.sin(xq[j])
            if only < 0:
                drift_cs(xq, m, delta, params, c, s, cq, sq, fm,  # noqa: F821
                         dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)
            else:
                for i in range(n):
                    fm[i] = f0[i]
                drift_rows(xq, m, delta, params, c, s, cq, sq, fm, only,  # noqa: F821
                           dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)
            if side == 0:
                for i in range(n):
                    fx[i] = fm[i]
        xq[j] = x[j]
        if 0 <= a < m:
            cq[a] = np.cos(x[j])
            sq[a] = np.sin(x[j])
        for i in range(n):
            amat[i, j] = scale * (fx[i] - fm[i])
        amat[j, j] += 1.0


@numba.njit(**JIT_OPTIONS)
def f_linear_points_work(n, m):
    """The scratch of ``f_linear_points_template``: the 2n + 1 points and their images."""
    return np.empty((2 * n + 1, n)), np.empty((2 * n + 1, n))


def f_linear_points_template(x, m, delta, params, hstep, fbar, amat, work):
    """``f_linear_template`` for any model's F at points (``propagate``, bound per model): 2n + 1 points;
    work: ``f_linear_points_work(n, M)``."""
    n = x.shape[0]
    pts, img = work
    for q in range(2 * n + 1):
        for i in range(n):
            pts[q, i] = x[i]
    for j in range(n):
        pts[1 + j, j] += hstep
        pts[1 + n + j, j] -= hstep
    propagate(pts, img, m, delta, params)  # noqa: F821
    for i in range(n):
        fbar[i] = img[0, i]
        for j in range(n):
            amat[i, j] = (img[1 + j, i] - img[1 + n + j, i]) / (2.0 * hstep)


def h_linear_template(x, m, hstep, pts, zs, hbar, hmat, obstacles, margin):
    """h(x) (15) into hbar (p,) and its central-difference Jacobian into hmat (p, n); pts
    (2n + 1, n), zs (2n + 1, p) scratch. ``measure_points`` is bound per model; obstacles,
    margin unused (the signature of ``h_linear_obstacle_template``)."""
    n = x.shape[0]
    for q in range(2 * n + 1):
        for i in range(n):
            pts[q, i] = x[i]
    for j in range(n):
        pts[1 + j, j] += hstep
        pts[1 + n + j, j] -= hstep
    measure_points(pts, m, zs)  # noqa: F821
    for r in range(zs.shape[1]):
        hbar[r] = zs[0, r]
        for j in range(n):
            hmat[r, j] = (zs[1 + j, r] - zs[1 + n + j, r]) / (2.0 * hstep)


@numba.njit(**NO_RC_HELPER)
def h_linear_paper(x, m, hstep, pts, zs, hbar, hmat, obstacles, margin):
    """``h_linear_template`` for the paper's h (15), with the same bits at a fraction of the cost: the
    central differences of only the 6M entries that h's structure makes non-zero (ρ_j in Δx_j, Δy_j;
    θ − θ_j in θ, θ_j; v − v_j in v, v_j), each computed as ``measure_points`` computes it at the
    shifted points; every other entry is the exact zero those differences give. Columns past the
    paper's 4M + 2 (the obstacle model's displacement) are zero too. pts, zs, obstacles, margin
    unused (the signature of ``h_linear_template``)."""
    n = hmat.shape[1]
    for r in range(3 * m):
        for j in range(n):
            hmat[r, j] = 0.0
    th = x[2 * m]
    v = x[2 * m + 1]
    two_h = 2.0 * hstep
    for j in range(m):
        ex = x[j]
        ey = x[m + j]
        tj = x[2 * m + 2 + j]
        vj = x[3 * m + 2 + j]
        hbar[j] = np.sqrt(ex * ex + ey * ey)
        hbar[m + j] = th - tj
        hbar[2 * m + j] = v - vj
        ep = ex + hstep
        em = ex - hstep
        hmat[j, j] = (np.sqrt(ep * ep + ey * ey) - np.sqrt(em * em + ey * ey)) / two_h
        ep = ey + hstep
        em = ey - hstep
        hmat[j, m + j] = (np.sqrt(ex * ex + ep * ep) - np.sqrt(ex * ex + em * em)) / two_h
        hmat[m + j, 2 * m] = (((th + hstep) - tj) - ((th - hstep) - tj)) / two_h
        hmat[m + j, 2 * m + 2 + j] = ((th - (tj + hstep)) - (th - (tj - hstep))) / two_h
        hmat[2 * m + j, 2 * m + 1] = (((v + hstep) - vj) - ((v - hstep) - vj)) / two_h
        hmat[2 * m + j, 3 * m + 2 + j] = ((v - (vj + hstep)) - (v - (vj - hstep))) / two_h


@numba.njit(**JIT_OPTIONS)
def f_linear_obstacle_work(n, m):
    """The scratch of ``f_linear_obstacle_template``: the paper block's state, image, Jacobian and work."""
    n0 = n - 2
    return np.empty(n0), np.empty(n0), np.empty((n0, n0)), f_linear_work(n0, m)


def f_linear_obstacle_template(x, m, delta, params, hstep, fbar, amat, work):
    """``f_linear_template`` for the augmented state x (4M + 4,): the paper's block by
    ``f_linear_paper`` (bound per law), the displacement's rows (O3) exactly:
    p' = p + Δt v e(θ), ∂p'/∂p = I, ∂p'/∂θ = Δt v (−sin θ, cos θ), ∂p'/∂v = Δt e(θ);
    f does not depend on p (zero columns)."""
    n = x.shape[0]
    n0 = n - 2
    dt = params[5]
    xs, fs, a0, paper = work
    for i in range(n0):
        xs[i] = x[i]
    f_linear_paper(xs, m, delta, params, hstep, fs, a0, paper)  # noqa: F821
    for i in range(n):
        for j in range(n):
            amat[i, j] = 0.0
    for i in range(n0):
        fbar[i] = fs[i]
        for j in range(n0):
            amat[i, j] = a0[i, j]
    v = x[2 * m + 1]
    c = np.cos(x[2 * m])
    s = np.sin(x[2 * m])
    fbar[n0] = x[n0] + dt * v * c
    fbar[n0 + 1] = x[n0 + 1] + dt * v * s
    amat[n0, n0] = 1.0
    amat[n0 + 1, n0 + 1] = 1.0
    amat[n0, 2 * m] = -dt * v * s
    amat[n0, 2 * m + 1] = dt * c
    amat[n0 + 1, 2 * m] = dt * v * c
    amat[n0 + 1, 2 * m + 1] = dt * s


@numba.njit(**JIT_OPTIONS)
def h_linear_obstacle(x, m, hstep, pts, zs, hbar, hmat, obstacles, margin):
    """h of the obstacle model at x (4M + 4,) into hbar (3M + K(M + 1),) and its Jacobian into hmat:
    the formation rows (15) by central differences (``h_linear_paper``), the per-pair
    obstacle rows and their derivative exactly (``model.obstacle_pair_rows``, ``_jacobian``)."""
    n = x.shape[0]
    p0 = 3 * m
    h_linear_paper(x, m, hstep, pts, zs, hbar, hmat, obstacles, margin)
    rows = np.empty(hbar.shape[0] - p0)
    jac = np.empty((rows.shape[0], n))
    obstacle_pair_rows(x, m, obstacles, margin, rows)
    obstacle_pair_rows_jacobian(x, m, obstacles, margin, jac)
    for r in range(rows.shape[0]):
        hbar[p0 + r] = rows[r]
        for j in range(n):
            hmat[p0 + r, j] = jac[r, j]


@numba.njit(**NO_RC_HELPER)
def _cholesky(a, low):
    """low (d, d) lower with low lowᵀ = a (a symmetric positive definite); False if it is not."""
    d = a.shape[0]
    for j in range(d):
        acc = a[j, j]
        for l in range(j):
            acc -= low[j, l] * low[j, l]
        if not acc > 0.0:
            return False
        low[j, j] = np.sqrt(acc)
        for i in range(j + 1, d):
            acc = a[i, j]
            for l in range(j):
                acc -= low[i, l] * low[j, l]
            low[i, j] = acc / low[j, j]
        for i in range(j):
            low[i, j] = 0.0
    return True


@numba.njit(**NO_RC_HELPER)
def _forward_solve(low, b):
    """b (d, c) ← low⁻¹ b in place (row by row: each row's update runs along the contiguous columns,
    with the same operations in the same order as column by column)."""
    d = low.shape[0]
    for i in range(d):
        for l in range(i):
            f = low[i, l]
            for c in range(b.shape[1]):
                b[i, c] -= f * b[l, c]
        piv = low[i, i]
        for c in range(b.shape[1]):
            b[i, c] = b[i, c] / piv


@numba.njit(**NO_RC_HELPER)
def _backward_solve(low, b):
    """b (d, c) ← low⁻ᵀ b in place (row by row, as ``_forward_solve``)."""
    d = low.shape[0]
    for i in range(d - 1, -1, -1):
        for l in range(i + 1, d):
            f = low[l, i]
            for c in range(b.shape[1]):
                b[i, c] -= f * b[l, c]
        piv = low[i, i]
        for c in range(b.shape[1]):
            b[i, c] = b[i, c] / piv


def gauss_newton_template(x0, m, delta, params, qk, rk, alpha, beta, kappa, max_iter, tol, cost_tol, eps0,
                          obstacles, margin):
    """Gauss–Newton on the path cost (A) of one fixed-interval problem (``smoother = "iterated"``).

    Arguments and return as ``ipls_template`` with linearise = 1 (docs/iterated.md,
    "One Gauss–Newton pass"), and cost_tol: also converged when an accepted pass lowers the path
    cost (A) by less than this (nats; 0: off, the shipped default). The same iteration, computed
    for its cost:

    * linearisation at the roll-out x̄: A_k = ∂F/∂x, H_k = ∂h/∂x by central differences
      (``f_linear``, ``h_linear``; spread √c · √LIN_FLOOR, the sigma points' of the regression);
    * the Gauss–Newton step, the minimiser of (A) with F and h replaced by their
      linearisations, by the Riccati recursion of that linear-quadratic problem in the
      whitened noises δz (control dimension d = noisy components, d < n), backward
      from V_N = H_Nᵀ W_N H_N, v_N = H_Nᵀ W_N r_N (r = h(x̄) − μ, W = R⁻¹):

          Q_zz = I + Sᵀ V S,  Q_zx = Sᵀ V A,  Q_z = z̄ + Sᵀ v      (S = diag √q on the noisy components)
          K = −Q_zz⁻¹ Q_zx,  k = −Q_zz⁻¹ Q_z
          V ← Hᵀ W H + Aᵀ V A − Q_zxᵀ Q_zz⁻¹ Q_zx,  v ← Hᵀ W r + Aᵀ v + Q_zxᵀ k

      then forward δx_0 = 0, δz_k = k_k + K_k δx_k, δx_{k+1} = A_k δx_k + S δz_k.
      It is the same quadratic problem the linear RTS smoother of ``ipls_template``
      solves (so the same step and fixed point), at O(N (n² d + n · nnz(A))) instead of
      O(N n³): A = diag + a sparse remainder (each neighbour's rows depend on its own
      and the agent's components only);
    * W = 1 / max(R, R_FLOOR), the merit's weights, so the CUF terminal condition (57)
      is the merit's (a variance of R_FLOOR), not an exact constraint the merit cannot see.

    obstacles (K, 3), margin: the sensed obstacles and m_o of the obstacle model
    (docs/iterated.md, "Obstacles"; ``law_gauss_newton_obstacle``): x0 the augmented state
    (4M + 4,), rk (N+1, 3M + K(M + 1)) with the per-pair rows' noise; the paper's model
    (``law_gauss_newton``) ignores them (pass ``model.NO_OBSTACLES``, 0).

    ``f_linear`` (with its scratch ``f_work``), ``h_linear``, ``rollout`` (with its scratch ``r_work``)
    and ``_merit`` are globals bound per model.
    """
    n = x0.shape[0]
    p = rk.shape[1]
    steps = qk.shape[0]
    delta = delta.copy()
    params = params.copy()
    dt = params[5]
    mu = np.zeros(p)
    for j in range(m):
        mu[j] = delta[j]
    c = alpha * alpha * (n + kappa)
    hstep = np.sqrt(c * LIN_FLOOR)
    noisy = np.zeros(n, dtype=np.int64)
    d = 0
    for i in range(n):
        if qk[0, i] > 0.0:
            noisy[d] = i
            d += 1
    sc = np.zeros((steps, d))
    for k in range(steps):
        for a in range(d):
            sc[k, a] = np.sqrt(qk[k, noisy[a]])

    ml = np.zeros((steps + 1, n))
    trial = np.zeros((steps + 1, n))
    eps_old = np.zeros((steps, n))
    eps_t = np.zeros((steps, n))
    eps_new = np.zeros((steps, n))
    # Written before they are read (each pass's linearisation, each backward step): no zero fill of
    # about 1 MB per call.
    amats = np.empty((steps, n, n))
    nz_i = np.empty((steps, n * n), dtype=np.int64)
    nz_j = np.empty((steps, n * n), dtype=np.int64)
    nz_count = np.zeros(steps, dtype=np.int64)
    hmats = np.empty((steps + 1, p, n))
    resid = np.zeros((steps + 1, p))
    gains = np.empty((steps, d, n))
    ffs = np.empty((steps, d))
    fbar = np.empty(n)
    fwork = f_work(n, m)  # noqa: F821 (bound per model)
    hbar = np.empty(p)
    hpts = np.empty((2 * n + 1, n))
    hzs = np.empty((2 * n + 1, p))
    rwork = r_work(n, m)  # noqa: F821 (bound per model)
    hx = np.empty((steps + 1, p))
    vv = np.zeros((n, n))
    vn = np.zeros(n)
    va = np.zeros((n, n))
    vnew = np.zeros((n, n))
    yty = np.zeros((n, n))
    qzz = np.zeros((d, d))
    low = np.zeros((d, d))
    qzx = np.zeros((d, n))
    gk = np.zeros((d, n))
    qz = np.zeros((d, 1))
    tmpf = np.zeros((d, 1))
    dxv = np.zeros(n)
    dxn = np.zeros(n)
    wt = np.zeros((steps + 1, p))
    for k in range(1, steps + 1):
        for r in range(p):
            wt[k, r] = 1.0 / max(rk[k, r], R_FLOOR)
    residuals = np.full(max_iter, np.nan)
    firsts = np.full((max_iter, n), np.nan)

    # The prior's mean path x̄_{k+1} = F(x̄_k) (z = 0), or the warm start when more likely.
    for i in range(n):
        ml[0, i] = x0[i]
        trial[0, i] = x0[i]
    rollout(ml, eps_old, m, delta, params, rwork)  # noqa: F821 (bound per model)
    j_old = _merit(ml, eps_old, qk, rk, mu, m, hx, obstacles, margin)  # noqa: F821
    started = 0
    if eps0.shape[0] == steps:
        for k in range(steps):
            for i in range(n):
                eps_t[k, i] = eps0[k, i] if qk[k, i] > 0.0 else 0.0
        rollout(trial, eps_t, m, delta, params, rwork)  # noqa: F821
        j_w = _merit(trial, eps_t, qk, rk, mu, m, hx, obstacles, margin)  # noqa: F821
        if j_w < j_old:
            started = 1
            j_old = j_w
            for k in range(steps + 1):
                for i in range(n):
                    ml[k, i] = trial[k, i]
            for k in range(steps):
                for i in range(n):
                    eps_old[k, i] = eps_t[k, i]

    passes = 0
    status = 1
    for it in range(max_iter):
        passes = it + 1
        # --- Linearise about the roll-out ml -----------------------------------
        for k in range(steps + 1):
            if k < steps:
                f_linear(ml[k], m, delta, params, hstep, fbar, amats[k], fwork)  # noqa: F821
                cnt = 0
                for i in range(n):
                    for j in range(n):
                        if i != j and amats[k, i, j] != 0.0:
                            nz_i[k, cnt] = i
                            nz_j[k, cnt] = j
                            cnt += 1
                nz_count[k] = cnt
            if k >= 1:
                h_linear(ml[k], m, hstep, hpts, hzs, hbar, hmats[k], obstacles, margin)  # noqa: F821
                for r in range(p):
                    resid[k, r] = hbar[r] - mu[r]
        # --- Backward Riccati recursion -----------------------------------------
        for i in range(n):
            vn[i] = 0.0
            for j in range(n):
                vv[i, j] = 0.0
        k = steps
        for r in range(p):
            w = wt[k, r]
            for i in range(n):
                hri = hmats[k, r, i]
                if hri != 0.0:
                    vn[i] += hri * w * resid[k, r]
                    for j in range(n):
                        vv[i, j] += hri * w * hmats[k, r, j]
        ok = True
        for k in range(steps - 1, -1, -1):
            # va = V A (A = diag + sparse remainder)
            for i in range(n):
                for j in range(n):
                    va[i, j] = vv[i, j] * amats[k, j, j]
            for e in range(nz_count[k]):
                a_r = nz_i[k, e]
                a_c = nz_j[k, e]
                val = amats[k, a_r, a_c]
                for i in range(n):
                    va[i, a_c] += vv[i, a_r] * val
            for a in range(d):
                ia = noisy[a]
                for b in range(d):
                    qzz[a, b] = sc[k, a] * vv[ia, noisy[b]] * sc[k, b]
                qzz[a, a] += 1.0
                for j in range(n):
                    qzx[a, j] = sc[k, a] * va[ia, j]
                qz[a, 0] = eps_old[k, ia] / sc[k, a] + sc[k, a] * vn[ia]
            if not _cholesky(qzz, low):
                ok = False
                break
            # K = −Q_zz⁻¹ Q_zx, k = −Q_zz⁻¹ Q_z; Y = L⁻¹ Q_zx for the Schur term.
            _forward_solve(low, qzx)
            _forward_solve(low, qz)
            for a in range(d):
                for j in range(n):
                    gk[a, j] = -qzx[a, j]
                ffs[k, a] = -qz[a, 0]
            _backward_solve(low, gk)
            for a in range(d):
                for j in range(n):
                    gains[k, a, j] = gk[a, j]
            for a in range(d):
                tmpf[a, 0] = ffs[k, a]
            _backward_solve(low, tmpf)
            for a in range(d):
                ffs[k, a] = tmpf[a, 0]
            if k == 0:
                break
            # v ← Hᵀ W r + Aᵀ v − Yᵀ (L⁻¹ Q_z)
            for i in range(n):
                dxv[i] = amats[k, i, i] * vn[i]
            for e in range(nz_count[k]):
                dxv[nz_j[k, e]] += amats[k, nz_i[k, e], nz_j[k, e]] * vn[nz_i[k, e]]
            for j in range(n):
                acc = 0.0
                for a in range(d):
                    acc += qzx[a, j] * qz[a, 0]
                vn[j] = dxv[j] - acc
            # V ← Hᵀ W H + Aᵀ (V A) − Yᵀ Y
            for i in range(n):
                aii = amats[k, i, i]
                for j in range(n):
                    vnew[i, j] = aii * va[i, j]
            for e in range(nz_count[k]):
                a_r = nz_i[k, e]
                a_c = nz_j[k, e]
                val = amats[k, a_r, a_c]
                for j in range(n):
                    vnew[a_c, j] += val * va[a_r, j]
            # Yᵀ Y accumulated over a in order (the same sums as a dot product per entry), rows contiguous.
            for i in range(n):
                for j in range(n):
                    yty[i, j] = 0.0
            for a in range(d):             # whole rows (the lower half unused): they vectorise
                for i in range(n):
                    yai = qzx[a, i]
                    for j in range(n):
                        yty[i, j] += yai * qzx[a, j]
            for i in range(n):
                for j in range(i, n):
                    s_ij = 0.5 * (vnew[i, j] + vnew[j, i]) - yty[i, j]
                    vv[i, j] = s_ij
                    vv[j, i] = s_ij
            for r in range(p):
                w = wt[k, r]
                for i in range(n):
                    hri = hmats[k, r, i]
                    if hri != 0.0:
                        vn[i] += hri * w * resid[k, r]
                        for j in range(n):
                            vv[i, j] += hri * w * hmats[k, r, j]
        if not ok:
            status = 2
            break
        # --- Forward: the step's noises, δx_{k+1} = A δx_k + S δz_k -------------
        for i in range(n):
            dxv[i] = 0.0
        full = 0.0
        for k in range(steps):
            for i in range(n):
                eps_new[k, i] = 0.0
            for a in range(d):
                acc = ffs[k, a]
                for j in range(n):
                    acc += gains[k, a, j] * dxv[j]
                eps_new[k, noisy[a]] = eps_old[k, noisy[a]] + sc[k, a] * acc
            for i in range(n):
                dxn[i] = amats[k, i, i] * dxv[i]
            for e in range(nz_count[k]):
                dxn[nz_i[k, e]] += amats[k, nz_i[k, e], nz_j[k, e]] * dxv[nz_j[k, e]]
            for a in range(d):
                dxn[noisy[a]] += eps_new[k, noisy[a]] - eps_old[k, noisy[a]]
            for i in range(n):
                dxv[i] = dxn[i]
            if k == 0:
                for i in range(n):
                    full = max(full, abs(dxv[i]) / dt)
        finite = True
        for k in range(steps):
            for i in range(n):
                if not np.isfinite(eps_new[k, i]):
                    finite = False
        if not finite:
            status = 2
            break
        # --- Backtracking line search on (A) -------------------------------------
        step = 1.0
        accepted = False
        j_t = j_old
        for _ls in range(30):
            for k in range(steps):
                for i in range(n):
                    eps_t[k, i] = eps_old[k, i] + step * (eps_new[k, i] - eps_old[k, i])
            rollout(trial, eps_t, m, delta, params, rwork)  # noqa: F821
            j_t = _merit(trial, eps_t, qk, rk, mu, m, hx, obstacles, margin)  # noqa: F821
            if j_t < j_old:
                accepted = True
                break
            step *= 0.5
        if not accepted:
            status = 0 if full < tol else 3
            break
        res = 0.0
        for i in range(n):
            res = max(res, abs(trial[1, i] - ml[1, i]) / dt)
        residuals[it] = res
        for k in range(steps + 1):
            for i in range(n):
                ml[k, i] = trial[k, i]
        for k in range(steps):
            for i in range(n):
                eps_old[k, i] = eps_t[k, i]
        drop = j_old - j_t
        j_old = j_t
        for i in range(n):
            firsts[it, i] = ml[1, i]
        if res < tol or drop < cost_tol:
            status = 0
            break
    return ml, passes, status, residuals, firsts, eps_old, started


class WarmStart:
    """One agent's last Gauss–Newton paths, the next control step's start (held by ``agents.controller.Decider``).

    What is kept is the noises ε_0..ε_{N_i−1} of each horizon's returned path: on the
    controlled components (θ, v, θ_m, v_m) they are increments of headings and speeds,
    unchanged by the rotation and translation between the body frames of two steps
    (the relative state is frame-invariant, section 3), so the next step's roll-out
    from its own x̃_0 is the same physical plan, continued. The next step starts from
    them shifted by the steps elapsed (ε_k ← ε_{k+s}, zeros appended; s = 1 when the
    times are unknown), per horizon (CUF: each τ_i is its own receding problem).
    Valid only for the same mode, config and neighbour id set (the layout and the
    model); otherwise, or after a step that ran no smoother, the next step starts
    cold from the prior path. The kernel itself still picks the prior path when the
    warm path's cost (A) is higher (``ipls_template``'s eps0).

    counts: starts by kind, "warm" (kernel started from the kept path), "prior" (offered
    it, the prior path was more likely), "cold" (nothing valid to offer).
    """

    def __init__(self) -> None:
        self.key = None
        self.t: float | None = None
        self.noises: tuple = ()
        self.counts = {"warm": 0, "prior": 0, "cold": 0}

    def clear(self) -> None:
        """Forget the kept paths (the next step starts cold)."""
        self.key, self.t, self.noises = None, None, ()

    def initial(self, key, t: float | None, dt: float, steps: tuple[int, ...]) -> tuple:
        """Per horizon the (N_i, n) warm-start noises for ``key`` at time ``t`` (s), or () for a cold start."""
        if self.key is None or key != self.key or len(steps) != len(self.noises):
            return ()
        shift = 1 if t is None or self.t is None else int(round((t - self.t) / dt))
        out = []
        for n_i, eps in zip(steps, self.noises):
            if shift < 0 or shift >= n_i or eps.shape[0] != n_i:
                return ()
            e = np.zeros_like(eps)
            e[:n_i - shift] = eps[shift:]
            out.append(e)
        return tuple(out)

    def keep(self, key, t: float | None, noises: tuple, started: tuple[bool, ...], offered: bool) -> None:
        """Store this step's noises and count how it started."""
        kind = ("warm" if any(started) else "prior") if offered else "cold"
        self.counts[kind] += 1
        self.key, self.t, self.noises = key, t, tuple(np.array(e) for e in noises)


@functools.lru_cache(maxsize=None)
def law_kernel(spec: str):
    """``ipls_template`` compiled with the reference law ``spec`` (memoised compiled code)."""
    _, drift_cs, suffix = law_drift(spec)
    row = specialise(row_template, suffix, inline=True, drift_cs=drift_cs)
    prop = specialise(propagate_template, suffix, row=row)
    roll = specialise(rollout_template, suffix, options=NO_RC_HELPER, row=row)
    plain = specialise(measure_plain_template, suffix, measure_points=measure_points)
    merit = specialise(merit_rows_template, suffix, measure_rows=plain)
    return specialise(ipls_template, suffix, propagate=prop, measure_points=measure_points, _merit=merit,
                      rollout=roll, r_work=propagate_work)


@functools.lru_cache(maxsize=None)
def law_gauss_newton(spec: str):
    """``gauss_newton_template`` compiled with the reference law ``spec`` (memoised compiled code).

    Call it with ``model.NO_OBSTACLES, 0.0`` as the obstacle arguments (unused by this model)."""
    _, drift_cs, drift_rows, suffix = law_parts(spec)
    row = specialise(row_template, suffix, inline=True, drift_cs=drift_cs)
    roll = specialise(rollout_template, suffix, options=NO_RC_HELPER, row=row)
    plain = specialise(measure_plain_template, suffix, measure_points=measure_points)
    merit = specialise(merit_rows_template, suffix, measure_rows=plain)
    f_lin = specialise(f_linear_template, suffix, options=NO_RC_HELPER, drift_cs=drift_cs, drift_rows=drift_rows)
    return specialise(gauss_newton_template, suffix, rollout=roll, r_work=propagate_work, _merit=merit,
                      f_linear=f_lin, f_work=f_linear_work, h_linear=h_linear_paper)


@functools.lru_cache(maxsize=None)
def law_gauss_newton_obstacle(spec: str):
    """``gauss_newton_template`` on the obstacle model (docs/iterated.md, "Obstacles") with the law
    ``spec`` (memoised; compiled at its first call, so a run without obstacles never compiles it).

    Call it with the augmented x0 (``model.augmented``), the per-pair rows' schedules
    (``controller.iterated_horizons`` with k = K), the obstacles (K, 3) and the margin m_o."""
    _, drift_cs, drift_rows, suffix = law_parts(spec)
    paper = specialise(row_template, suffix, inline=True, drift_cs=drift_cs)
    row = specialise(row_obstacle_template, suffix, inline=True, row_paper=paper)
    roll = specialise(rollout_template, suffix, name="obstacle", options=NO_RC_HELPER, row=row)
    merit = specialise(merit_rows_template, suffix, name="obstacle", measure_rows=measure_obstacle_points)
    f_paper = specialise(f_linear_template, suffix, inline=True, drift_cs=drift_cs, drift_rows=drift_rows)
    f_lin = specialise(f_linear_obstacle_template, suffix, options=NO_RC_HELPER, f_linear_paper=f_paper)
    return specialise(gauss_newton_template, suffix, name="obstacle", rollout=roll, r_work=propagate_work,
                      _merit=merit, f_linear=f_lin, f_work=f_linear_obstacle_work, h_linear=h_linear_obstacle)


def model_kernel(propagate, measure_points, suffix: str):
    """``ipls_template`` with any model's F and h at sigma points (numba functions with the
    signatures of ``propagate_template`` and ``smoother.measure_points``): for tests on
    models other than (12)/(15), e.g. a linear-Gaussian one where one pass is exact."""
    plain = specialise(measure_plain_template, suffix, measure_points=measure_points)
    merit = specialise(merit_rows_template, suffix, measure_rows=plain)
    roll = specialise(rollout_points_template, suffix, propagate=propagate)
    return specialise(ipls_template, suffix, propagate=propagate, measure_points=measure_points, _merit=merit,
                      rollout=roll, r_work=points_work)


def model_gauss_newton(propagate, measure_points, suffix: str):
    """``gauss_newton_template`` with any model's F and h at points (as ``model_kernel``; obstacle
    arguments unused)."""
    plain = specialise(measure_plain_template, suffix, measure_points=measure_points)
    merit = specialise(merit_rows_template, suffix, measure_rows=plain)
    f_lin = specialise(f_linear_points_template, suffix, propagate=propagate)
    h_lin = specialise(h_linear_template, suffix, measure_points=measure_points)
    roll = specialise(rollout_points_template, suffix, propagate=propagate)
    return specialise(gauss_newton_template, suffix, rollout=roll, r_work=points_work, _merit=merit, f_linear=f_lin,
                      f_work=f_linear_points_work, h_linear=h_lin)


ipls = law_kernel(reference.DEFAULT_LAW)
"""``ipls_template`` with the default law."""
