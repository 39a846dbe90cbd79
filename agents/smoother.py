"""Unscented Kalman filter and mean-only unscented RTS smoother (fast backend).

The smoothing problem is CONTROL.md section 4 (the paper's (54)-(59)):

    x̃_{k+1} = x̃_k + Δt f(x̃_k) + ε_k,    y_k = h(x̃_k) + η_k = μ,    x̃_0 = x, P_0 = 0

solved with the additive-noise unscented filter and the unscented RTS smoother
of Särkkä (2008), "Unscented Rauch–Tung–Striebel smoother", IEEE TAC 53(3)
(equation numbers "S(n)" below are that paper's; the toolbox's urts_smooth1).

What is special here, and why it is correct:

* Only the smoothed mean x̂_1 is needed for the control (42)/(52), and the RTS
  mean recursion m^s_k = m_k + G_k (m^s_{k+1} − m⁻_{k+1}) does not involve the
  smoothed covariances, so they are never formed.
* The backward pass of Särkkä's smoother re-forms the sigma points of the
  filtered (m_k, P_k) and propagates them: exactly what the forward prediction
  did. The forward pass therefore stores the cross-covariance D_{k+1} and the
  factor of P⁻_{k+1}, and G_k = D_{k+1} (P⁻_{k+1})⁻¹ is applied as two
  triangular solves and a product: no second unscented transform, no n×n inverse.
* CUF horizons τ_1 < … < τ_Nτ share β = 0 and the same noise, so their forward
  passes coincide up to each horizon's end N_i, where only the terminal update
  differs (zero measurement noise, (57)). One forward pass serves all horizons;
  at each N_i the exact terminal update gives m^T_{N_i}. Writing
  g_k = m^s_k − m⁻_k, the recursion is linear, g_k = Δ_k + G_k g_{k+1} with
  Δ_k = m_k − m⁻_k, so the sum over horizons obeys one backward recursion
      S_k = [k = N_i] (m^T_k − m⁻_k) + #{i: N_i > k} Δ_k + G_k S_{k+1},
  and the uniform average of Algorithm 1 is x̂_1 = m⁻_1 + S_1 / Nτ.

Square root (``psd_cholesky``): the Cholesky factorisation of the EKF/UKF
toolbox's ``schol`` (a pivot within ±1e-12 of the largest diagonal entry counts
as zero and leaves a zero column), exact for positive semi-definite matrices
of any rank (P_0 = 0; Σ singular on Δx, Δy). With the toolbox's κ = 3 − n the
centre weight is negative (−5 for M = 4) and, near a neighbour, the steep
potential makes unscented covariances indefinite, by a lot (eigenvalues of
−0.34 beside +10.8 measured on a random M = 4 state). ``schol`` then divides
by tiny pivots and flings sigma points far out. Here a negative pivot triggers
the projection onto the PSD cone (eigenvalues clipped at 0) and a second
factorisation, and the gains use the projection's pseudo-inverse, so the
clipped directions are dropped rather than amplified; only such steps pay for
an eigen-decomposition. Projection happens only inside the square root and
the inverses: the covariances themselves are propagated as the formulas give
them (as filterpy does). The same routine gives the generalised inverse of the
CUF terminal update with zero measurement noise, which needs no jitter.
"""

from __future__ import annotations

import numba
import numpy as np

from .model import drift, measure

PIVOT_RTOL = 1e-12
LAPACK_MIN_N = 48   # below this size the loop Cholesky beats a LAPACK call (1.5 vs 1.9 µs at n = 18)


@numba.njit(cache=True, error_model="numpy")
def _cholesky_semidefinite(a, out, tol):
    """Cholesky with zero pivots (the EKF/UKF toolbox's ``schol``); False if indefinite."""
    n = a.shape[0]
    for j in range(n):
        for i in range(n):
            out[i, j] = 0.0
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= out[j, k] * out[j, k]
        if d < -tol:
            return False
        if d <= tol:
            continue
        ljj = np.sqrt(d)
        out[j, j] = ljj
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= out[i, k] * out[j, k]
            out[i, j] = s / ljj
    return True


@numba.njit(cache=True, error_model="numpy")
def _cholesky_lapack(a, out, tol):
    """LAPACK's Cholesky when a is clearly positive definite (every pivot > tol)."""
    try:
        lower = np.linalg.cholesky(a)
    except Exception:  # not positive definite: the semi-definite path decides
        return False
    for j in range(a.shape[0]):
        if lower[j, j] * lower[j, j] <= tol:
            return False
    out[:, :] = lower
    return True


@numba.njit(cache=True, error_model="numpy")
def psd_cholesky(a, out, pinv_w):
    """Square root of a PSD-or-nearly-PSD a (n, n): L (out) with L Lᵀ = a⁺.

    a⁺ is a itself when a is positive semi-definite: a pivot within ±tol
    (tol = 1e-12 · the largest diagonal entry) counts as zero and leaves a zero
    column, exact for any rank. A pivot below −tol means a is indefinite (the
    negative centre weight can do that); a⁺ is then V Λ_+ Vᵀ with Λ_+ the
    eigenvalues above max(1e-12 λ_max, |λ_min|) (the nearest PSD matrix, also
    rid of the eigenvalues that are smaller than the estimate's own error),
    L its factor, and pinv_w (n, n) receives W = V_+ Λ_+^{-1/2} so that the
    pseudo-inverse a⁺⁺ = W Wᵀ is applied by ``psd_solve``; dropped eigenvalues
    have zero columns in W (dropped directions, not amplified ones).
    Returns True iff a was projected.
    """
    n = a.shape[0]
    dmax = 0.0
    for i in range(n):
        if abs(a[i, i]) > dmax:
            dmax = abs(a[i, i])
    tol = PIVOT_RTOL * dmax
    if (n > LAPACK_MIN_N and _cholesky_lapack(a, out, tol)) or _cholesky_semidefinite(a, out, tol):
        return False
    sym = 0.5 * (a + a.T)
    w, v = np.linalg.eigh(sym)
    # The most negative eigenvalue measures how wrong the unscented estimate is:
    # positive eigenvalues below its magnitude are within that error, carry no
    # information, and would only amplify rounding in the gains; drop them too.
    cut = max(PIVOT_RTOL * max(w[n - 1], 0.0), -w[0])
    for j in range(n):
        lam = w[j] if w[j] > cut else 0.0
        w[j] = lam
        scale = 1.0 / np.sqrt(lam) if lam > 0.0 else 0.0
        for i in range(n):
            pinv_w[i, j] = v[i, j] * scale
    proj = (v * w) @ v.T
    _cholesky_semidefinite(proj, out, tol)
    return True


@numba.njit(cache=True, error_model="numpy")
def psd_whiten(lower, pinv_w, projected, b):
    """F b in place of b (d, k), where a⁺ = Fᵀ F for a factored by ``psd_cholesky``.

    Not projected: F = L⁻¹ by forward substitution, a zero pivot giving a zero
    row (the zero column's index is skipped). Projected: F = Wᵀ.
    """
    if projected:
        b[:, :] = pinv_w.T @ b
        return
    d = lower.shape[0]
    k = b.shape[1]
    for i in range(d):
        lii = lower[i, i]
        if lii == 0.0:
            for c in range(k):
                b[i, c] = 0.0
            continue
        for j in range(i):
            lij = lower[i, j]
            if lij != 0.0:
                for c in range(k):
                    b[i, c] -= lij * b[j, c]
        inv = 1.0 / lii
        for c in range(k):
            b[i, c] *= inv


@numba.njit(cache=True, error_model="numpy")
def psd_solve(lower, pinv_w, projected, b):
    """x = a⁺ b = Fᵀ F b in place of b (d, k) for a factored by ``psd_cholesky``.

    Not projected, this is a generalised inverse (the pseudo-inverse when the
    zero pivots are coordinate-aligned, as Σ's are); projected, the
    pseudo-inverse of the PSD projection.
    """
    psd_whiten(lower, pinv_w, projected, b)
    if projected:
        b[:, :] = pinv_w @ b
        return
    d = lower.shape[0]
    k = b.shape[1]
    for i in range(d - 1, -1, -1):               # Lᵀ x = y, zero pivots give 0
        lii = lower[i, i]
        if lii == 0.0:
            for c in range(k):
                b[i, c] = 0.0
            continue
        for j in range(i + 1, d):
            lji = lower[j, i]
            if lji != 0.0:
                for c in range(k):
                    b[i, c] -= lji * b[j, c]
        inv = 1.0 / lii
        for c in range(k):
            b[i, c] *= inv


@numba.njit(cache=True, error_model="numpy")
def ut_weights(n, alpha, beta, kappa):
    """Scaled-UT weights (Wm (2n+1,), Wc (2n+1,), c = α²(n+κ)) (Särkkä S(9)-(10))."""
    c = alpha * alpha * (n + kappa)
    lam = c - n
    wm = np.full(2 * n + 1, 0.5 / c)
    wc = wm.copy()
    wm[0] = lam / c
    wc[0] = lam / c + (1.0 - alpha * alpha + beta)
    return wm, wc, c


@numba.njit(cache=True, error_model="numpy")
def _sigma_points(mean, lower, sqrt_c, out):
    n = mean.shape[0]
    for i in range(n):
        out[0, i] = mean[i]
    for j in range(n):
        for i in range(n):
            d = sqrt_c * lower[i, j]
            out[1 + j, i] = mean[i] + d
            out[1 + n + j, i] = mean[i] - d


@numba.njit(cache=True, error_model="numpy")
def _weighted_mean(points, wm, out):
    for i in range(points.shape[1]):
        acc = 0.0
        for q in range(points.shape[0]):
            acc += wm[q] * points[q, i]
        out[i] = acc


@numba.njit(cache=True, error_model="numpy")
def _weighted_cov(points, mean, wc, dev, wdev):
    """Σ_q Wc_q (points_q − mean)(points_q − mean)ᵀ using scratch dev, wdev (npts, d)."""
    for q in range(points.shape[0]):
        for i in range(points.shape[1]):
            d = points[q, i] - mean[i]
            dev[q, i] = d
            wdev[q, i] = wc[q] * d
    return dev.T @ wdev


@numba.njit(cache=True, error_model="numpy")
def _plus_minus(points, n, out):
    """out[j] = points[1 + j] − points[1 + n + j]: the symmetric sigma-point differences."""
    for j in range(n):
        for i in range(points.shape[1]):
            out[j, i] = points[1 + j, i] - points[1 + n + j, i]


@numba.njit(cache=True, error_model="numpy")
def _measure_jacobian(x, m, out):
    """∂h/∂x (3M, n) of (15) at x."""
    out[:, :] = 0.0
    for j in range(m):
        r = np.sqrt(x[j] * x[j] + x[m + j] * x[m + j])
        if r > 0.0:
            out[j, j] = x[j] / r
            out[j, m + j] = x[m + j] / r
        out[m + j, 2 * m] = 1.0
        out[m + j, 2 * m + 2 + j] = -1.0
        out[2 * m + j, 2 * m + 1] = 1.0
        out[2 * m + j, 3 * m + 2 + j] = -1.0


@numba.njit(cache=True, error_model="numpy")
def terminal_projection(start, lower, m, mu, iters):
    """The unscented terminal mean moved onto {x : h(x) = μ}, the formation (CUF's end).

    The terminal density of (35) is the indicator of h(x̃_N) = μ. The unscented
    update with zero noise conditions on a statistical linearisation of h over
    the wide predicted spread, so h of its mean misses μ in the distances
    (0.5-2 m measured at 1-10 s horizons from random starts; headings and speeds
    are linear in x and hit μ exactly). Newton steps for h(x) = μ with the
    least change in the metric of the predicted covariance P⁻ = L Lᵀ,
        x ← x + P⁻Hᵀ (H P⁻ Hᵀ)⁻¹ (μ − h(x)),   H = ∂h/∂x at x,
    move it onto F (the smallest move the prior finds likely; quadratic
    convergence). Each step backtracks (halving) until |h(x) − μ|² decreases;
    stops when |h(x) − μ| < 1e-10 or it cannot decrease.
    """
    n = start.shape[0]
    p = 3 * m
    x = start.copy()
    best = x.copy()
    hx = np.zeros(p)
    jac = np.zeros((p, n))
    ls = np.zeros((p, p))
    ws = np.zeros((p, p))
    measure(x, m, hx)
    best_res = np.sum((hx - mu) ** 2)
    for _ in range(iters):
        if best_res < 1e-20:
            break
        _measure_jacobian(x, m, jac)
        lt_ht = lower.T @ jac.T                   # Lᵀ Hᵀ (n, p)
        s = lt_ht.T @ lt_ht                       # H P⁻ Hᵀ
        rhs = np.zeros((p, 1))
        for j in range(p):
            rhs[j, 0] = mu[j] - hx[j]
        pr = psd_cholesky(s, ls, ws)
        psd_solve(ls, ws, pr, rhs)
        full = x + (lower @ (lt_ht @ rhs))[:, 0]
        # Backtracking on the residual: far from F the linearisation overshoots.
        step = 1.0
        improved = False
        for _ls in range(30):
            trial = x + step * (full - x)
            measure(trial, m, hx)
            res = np.sum((hx - mu) ** 2)
            if res < best_res:
                improved = True
                break
            step *= 0.5
        if not improved:
            break
        x = trial
        best_res = res
        best[:] = x
    measure(best, m, hx)
    return best


@numba.njit(cache=True, error_model="numpy")
def forward_pass(x0, m, delta, params, qk, rk, is_end, alpha, beta, kappa, terminal_iters):
    """Unscented filter over k = 1..N storing what the mean-only smoother needs.

    x0 (n,), delta (M,), params (6,) as in ``model.build_problem``;
    qk (N, n) diagonals of Cov ε_k, k = 0..N−1; rk (N+1, 3M) diagonals of
    Cov η_k, k = 1..N; is_end (N+1,) 1 where a CUF horizon ends (terminal
    update with Cov η = 0, (57)), all 0 for the infinite horizon;
    terminal_iters: at most this many Newton steps of ``terminal_projection`` after each
    terminal unscented update (0: the unscented update alone).

    Cross-covariances come from the sigma points' symmetry: with
    X_{±j} = m ± √c L_j, every Wc of a non-centre point is 1/(2c) and the
    centre deviation is 0, so C[X, Y] = (√c / 2c) L ΔY with ΔY_j = Y_{+j} − Y_{−j}:
    one triangular n×n product instead of a (2n+1)-point sum, and the RTS
    cross-covariance D_k = C[x_{k−1}, x_k] is never formed, only applied.

    Returns a tuple ``passes`` for the backward functions: m_pred (N+1, n),
    m_filt (N+1, n), lfilt (N+1, n, n) (lfilt[k] = factor of P_{k−1}),
    dprop (N+1, n, n) (ΔY of the prediction to k), lpred, wpred (N+1, n, n)
    and proj (N+1,) the ``psd_cholesky`` outputs for P⁻_k, m_end (N+1, n)
    terminal-updated means where is_end, and the scale √c/(2c).
    """
    n = x0.shape[0]
    p = 3 * m
    steps = qk.shape[0]
    dt = params[5]
    mu = np.zeros(p)
    for j in range(m):
        mu[j] = delta[j]
    wm, wc, c = ut_weights(n, alpha, beta, kappa)
    sqrt_c = np.sqrt(c)
    half = sqrt_c * wm[1]                       # √c/(2c): cross-covariance scale
    npts = 2 * n + 1

    m_pred = np.zeros((steps + 1, n))
    m_filt = np.zeros((steps + 1, n))
    lfilt = np.zeros((steps + 1, n, n))
    dprop = np.zeros((steps + 1, n, n))
    lpred = np.zeros((steps + 1, n, n))
    wpred = np.zeros((steps + 1, n, n))
    proj = np.zeros(steps + 1, dtype=np.bool_)
    m_end = np.zeros((steps + 1, n))

    mean = x0.copy()
    cov = np.zeros((n, n))
    m_filt[0] = mean
    lower = np.zeros((n, n))
    wtmp = np.zeros((n, n))
    ls = np.zeros((p, p))
    ws = np.zeros((p, p))
    sig = np.zeros((npts, n))
    prop = np.zeros((npts, n))
    dev = np.zeros((npts, n))
    wdev = np.zeros((npts, n))
    zdev = np.zeros((npts, p))
    wzdev = np.zeros((npts, p))
    dz = np.zeros((n, p))
    fx = np.zeros(n)
    trig = np.zeros((2, m + 1))
    zs = np.zeros((npts, p))
    mp = np.zeros(n)
    zbar = np.zeros(p)
    innov = np.zeros((p, 1))

    for k in range(1, steps + 1):
        # Predict (Särkkä S(16)-(18)): sigma points of (m_{k−1}, P_{k−1}) through F(x) = x + Δt f(x).
        psd_cholesky(cov, lower, wtmp)
        lfilt[k] = lower
        _sigma_points(mean, lower, sqrt_c, sig)
        for q in range(npts):
            drift(sig[q], m, delta, params, fx, trig)
            for i in range(n):
                prop[q, i] = sig[q, i] + dt * fx[i]
        _weighted_mean(prop, wm, mp)
        pp = _weighted_cov(prop, mp, wc, dev, wdev)
        for i in range(n):
            pp[i, i] += qk[k - 1, i]
        _plus_minus(prop, n, dprop[k])          # D_k = half · L_{k−1} ΔY, applied backward
        m_pred[k] = mp

        # Update (S(19)-(24)): sigma points of (m⁻_k, P⁻_k) through h.
        proj[k] = psd_cholesky(pp, lower, wtmp)
        lpred[k] = lower
        if proj[k]:
            wpred[k] = wtmp
        _sigma_points(mp, lower, sqrt_c, sig)
        for q in range(npts):
            measure(sig[q], m, zs[q])
        _weighted_mean(zs, wm, zbar)
        s0 = _weighted_cov(zs, zbar, wc, zdev, wzdev)
        _plus_minus(zs, n, dz)
        cxz = half * (lower @ dz)               # C[x_k, z_k], (n, p)
        for j in range(p):
            innov[j, 0] = mu[j] - zbar[j]

        if is_end[k] != 0:
            # Terminal update with Cov η = 0 (57): the unscented update, then
            # (terminal_iters > 0) its refinement onto h(x) = μ.
            pr = psd_cholesky(s0, ls, ws)
            v = innov.copy()
            psd_solve(ls, ws, pr, v)
            m_end[k] = mp + (cxz @ v)[:, 0]
            if terminal_iters > 0:
                m_end[k] = terminal_projection(m_end[k], lower, m, mu, terminal_iters)

        for j in range(p):
            s0[j, j] += rk[k, j]
        pr = psd_cholesky(s0, ls, ws)
        # With S⁺ = Fᵀ F and T = F C_xzᵀ: m = m⁻ + Tᵀ F (μ − z̄), P = P⁻ − Tᵀ T (S(22)-(24)).
        tw = cxz.T.copy()
        psd_whiten(ls, ws, pr, tw)
        v = innov.copy()
        psd_whiten(ls, ws, pr, v)
        mean = mp + (tw.T @ v)[:, 0]
        cov = pp - tw.T @ tw
        m_filt[k] = mean
    return m_pred, m_filt, lfilt, dprop, lpred, wpred, proj, m_end, half


@numba.njit(cache=True, error_model="numpy")
def _gain_times(k, lfilt, dprop, lpred, wpred, proj, half, vec):
    """G_k vec = D_{k+1} (P⁻_{k+1})⁻¹ vec (Särkkä S(27)) from the stored factors."""
    b = np.empty((vec.shape[0], 1))
    b[:, 0] = vec
    psd_solve(lpred[k + 1], wpred[k + 1], proj[k + 1], b)
    return half * (lfilt[k + 1] @ (dprop[k + 1] @ b))[:, 0]


@numba.njit(cache=True, error_model="numpy")
def backward_first_mean(m_pred, m_filt, lfilt, dprop, lpred, wpred, proj, m_end, half, ends):
    """Uniform average over horizons of the smoothed mean x̂_1 (Algorithm 1).

    The first nine arguments are ``forward_pass``'s result; ends (Nτ,) sorted
    horizon ends N_i, or empty for one regular horizon of N = len(m_pred) − 1
    steps ending with an ordinary update (Algorithm 2).
    """
    steps = m_pred.shape[0] - 1
    n = m_pred.shape[1]
    acc = np.zeros(n)
    if ends.shape[0] == 0:
        nh = 1
        top = steps
        acc[:] = m_filt[top] - m_pred[top]      # g_N = m_N − m⁻_N
        pos = -1
    else:
        nh = ends.shape[0]
        top = ends[nh - 1]
        acc[:] = m_end[top] - m_pred[top]
        pos = nh - 2
    count_after = 1
    for k in range(top - 1, 0, -1):
        acc = _gain_times(k, lfilt, dprop, lpred, wpred, proj, half, acc)
        for i in range(n):
            acc[i] += count_after * (m_filt[k, i] - m_pred[k, i])
        if pos >= 0 and ends[pos] == k:
            for i in range(n):
                acc[i] += m_end[k, i] - m_pred[k, i]
            count_after += 1
            pos -= 1
    return m_pred[1] + acc / nh


def backward_trajectories(passes, ends) -> np.ndarray:
    """Smoothed means x̂_0..x̂_{N_i} of every horizon, (Nτ, N+1, n), NaN past each end.

    The plain per-horizon RTS mean recursion (Särkkä S(26)-(27)) over the
    output of ``forward_pass``, for tests and plots; the controller uses
    :func:`backward_first_mean`.
    """
    m_pred, m_filt, lfilt, dprop, lpred, wpred, proj, m_end, half = passes
    steps = m_pred.shape[0] - 1
    horizons = list(ends) if len(ends) else [steps]
    out = np.full((len(horizons), steps + 1, m_pred.shape[1]), np.nan)
    for h, end in enumerate(horizons):
        ms = m_end[end] if len(ends) else m_filt[end]
        out[h, end] = ms
        for k in range(end - 1, -1, -1):
            if k == 0:
                ms = m_filt[0]
            else:
                ms = m_filt[k] + _gain_times(k, lfilt, dprop, lpred, wpred, proj, half, ms - m_pred[k + 1])
            out[h, k] = ms
    return out
