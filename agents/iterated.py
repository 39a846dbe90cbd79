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
from .jitcache import JIT_OPTIONS, specialise
from .model import drift_scratch, law_drift
from .smoother import (measure_points, plus_minus, sigma_points, weighted_cov, weighted_mean,
                       psd_cholesky, psd_solve, psd_whiten, ut_weights)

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


def propagate_template(points, out, m, delta, params):
    """out (npts, n) = points + Δt f(points) row by row: F of (54), f the model (12).

    ``drift_cs`` is bound per reference law (``law_kernel``).
    """
    dt = params[5]
    n = points.shape[1]
    xq = np.empty(n)
    fx = np.empty(n)
    cq = np.empty(m)
    sq = np.empty(m)
    dx, dy, vnb, pdx, pdy, pc, ps, pv, pd = drift_scratch(m)
    for q in range(points.shape[0]):
        for i in range(n):
            xq[i] = points[q, i]
        for a in range(m):
            cq[a] = np.cos(xq[2 * m + 2 + a])
            sq[a] = np.sin(xq[2 * m + 2 + a])
        drift_cs(xq, m, delta, params, np.cos(xq[2 * m]), np.sin(xq[2 * m]), cq, sq, fx,  # noqa: F821
                 dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)
        for i in range(n):
            out[q, i] = xq[i] + dt * fx[i]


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


def merit_template(path, eps, qk, rk, mu, m, one, hz):
    """The negative log path density (53) of a roll-out (``_path_cost``), h by ``measure_points``."""
    hx = np.zeros((path.shape[0], mu.shape[0]))
    for k in range(1, path.shape[0]):
        for i in range(path.shape[1]):
            one[0, i] = path[k, i]
        measure_points(one, m, hz)  # noqa: F821 (bound per model)
        for j in range(mu.shape[0]):
            hx[k, j] = hz[0, j]
    return _path_cost(path, eps, qk, rk, mu, hx)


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
    ``propagate`` (F at sigma points) and ``measure_points`` (h) are globals
    bound per model (``law_kernel``).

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
    one = np.empty((1, n))
    img = np.empty((1, n))
    hz = np.empty((1, p))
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
        for k in range(steps):
            for i in range(n):
                one[0, i] = ml[k, i]
            propagate(one, img, m, delta, params)  # noqa: F821
            for i in range(n):
                ml[k + 1, i] = img[0, i]
    first = 1 if linearise == 1 else 0
    j_old = 0.0
    started = 0
    if linearise == 1:
        j_old = _merit(ml, eps_old, qk, rk, mu, m, one, hz)
        if eps0.shape[0] == steps:
            # Warm start: the previous step's path, shifted, unless the prior path is more
            # likely (the guard against starting in a worse local mode of (53)).
            for i in range(n):
                trial[0, i] = x0[i]
            for k in range(steps):
                for i in range(n):
                    eps_t[k, i] = eps0[k, i] if qk[k, i] > 0.0 else 0.0
                    one[0, i] = trial[k, i]
                propagate(one, img, m, delta, params)  # noqa: F821
                for i in range(n):
                    trial[k + 1, i] = img[0, i] + eps_t[k, i]
            j_w = _merit(trial, eps_t, qk, rk, mu, m, one, hz)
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
                for k in range(steps):
                    for i in range(n):
                        one[0, i] = trial[k, i]
                    propagate(one, img, m, delta, params)  # noqa: F821
                    for i in range(n):
                        trial[k + 1, i] = img[0, i] + eps_t[k, i]
                j_t = _merit(trial, eps_t, qk, rk, mu, m, one, hz)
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
    prop = specialise(propagate_template, suffix, drift_cs=drift_cs)
    merit = specialise(merit_template, suffix, measure_points=measure_points)
    return specialise(ipls_template, suffix, propagate=prop, measure_points=measure_points, _merit=merit)


def model_kernel(propagate, measure_points, suffix: str):
    """``ipls_template`` with any model's F and h at sigma points (numba functions with the
    signatures of ``propagate_template`` and ``smoother.measure_points``): for tests on
    models other than (12)/(15), e.g. a linear-Gaussian one where one pass is exact."""
    merit = specialise(merit_template, suffix, measure_points=measure_points)
    return specialise(ipls_template, suffix, propagate=propagate, measure_points=measure_points, _merit=merit)


ipls = law_kernel(reference.DEFAULT_LAW)
"""``ipls_template`` with the default law."""
