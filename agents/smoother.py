"""Unscented Kalman filter and mean-only unscented RTS smoother (fast backend).

The smoothing problem is docs/controller.md §4 (the paper's (54)-(59)):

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

Design for speed (the measurements behind it: docs/benchmarks.md; perf
sampling and same-run A/B against the previous kernel):

* The drift runs at all 2n + 1 sigma points. Its headings' trigonometry is
  shared within each pair X_{±j} = x̄ ± √c L_j (``_shift``): one sin/cos of
  x̄'s angles per step and of each non-zero offset per column, instead of
  one per point ((M + 1)(n + 1) against (M + 1)(2n + 1) evaluations, fewer
  where L_j is zero on the angle rows). This reassociates: corrections move
  by ≤ 2e-12 (rad/s, m/s²) on well-conditioned states.
* Every numba array view (a slice, a row ``a[q]``, a tuple of arrays) and
  every array passed to a call is an atomic reference-count increment and
  decrement. The drift at the sigma points is one call per step to
  ``model.law_points`` (per law), compiled without numba's
  reference-counting runtime and allocating nothing. For a law with a points
  form (``reference.points_form``: the shipped laws) it is structure of
  arrays (``model.drift_points_soa_template``): each row of a scratch holds one
  quantity at all points, and the law's loops over points vectorise. That is
  bit-identical to the per-point path and 6-8 % faster per correction at
  M = 4, about 5 % at M = 16 (docs/benchmarks.md §2.10). For a law without one it loops over the
  points calling the inlined drift, which calls the law
  (``model.drift_points_template``: the per-point contract of
  ``agents.reference`` is unchanged, at the speed it had). ``model.drift_of``
  calls the same compiled function, so the drift and the law are compiled once.
* h's heading and speed rows are linear: their unscented moments are exact
  functions of (m⁻, L) (``forward_template``), so only the M distances go
  through the 2n + 1 points and the weighted sums.
* Linear algebra: the general products stay BLAS, called directly (``_mm``:
  the dgemm/dgemv/ddot calls numba's ``np.dot`` makes, so the same bits, but
  one compiled function for every layout); from n = ``SYRK_MIN_D`` on, the
  symmetric ones (the weighted covariances as Wc_1 DᵀD + Wc_0 d_0 d_0ᵀ, the
  innovation's linear block, P⁻ − TᵀT) are dsyrk on one triangle, mirrored
  (half the work; below that size the calls' overhead outweighs it). Hand
  loops were slower than BLAS here up to n = 66. Cholesky factors and
  triangular solves are loops for small sizes and LAPACK dpotrf / BLAS dtrsm
  from ``LAPACK_MIN_N`` / ``TRSM_MIN_D`` on, the projection's eigenvectors
  LAPACK dsyevd (``_eigh``, as numba's eigh calls it) (scipy's routines bound
  by symbol name, so the kernels stay cacheable; the loop still decides zero
  pivots and indefiniteness).
* Memory: the forward kernel writes into per-step storage it is given
  (``ForwardKernel``); the controller reuses one per thread and size, so a
  correction touches no fresh pages (at M = 16 they are 14 MB, and their page
  faults were a fifth of the time). No allocation per step.
* Compilation: one kernel per law and per mode (``law_forward(spec,
  terminal)``): the infinite horizon's has no CUF terminal update and Newton
  projection; no ``np.linalg.cholesky`` and no array slice assignment in the
  kernels (numba compiles a formatted shape-error path for each); no ``np.dot``
  and no ``np.linalg.eigh`` either (their copies, checks and per-layout
  variants), and the small helpers are inlined by numba (``INLINE``: no
  library of their own to optimise and to emit); the BLAS/LAPACK scalars go by reference to
  stack slots (``_i32``, ``_f64``, ``_chr``), not as slices of small arrays. The code is
  compiled for a fixed CPU (numba's generic x86-64) and cached by a hash of
  the kernel sources (``agents.jitcache``): faster than host-tuned code here,
  and the cache is independent of the host, of file times and of the path.
* Rounding: LAPACK and the exact linear rows sum in other orders than the
  earlier loops and sigma-point sums, so corrections move at rounding level
  times the problem's conditioning (docs/benchmarks.md gives the figures).

Ill-conditioned states (projected covariances, fixed speeds, CUF's
backtracking Newton steps) amplify any rounding change: there the corrections
differ from the earlier kernel's by as much as the earlier kernel's own
answers differ under a 1e-15 relative perturbation of x (measured: up to
0.06-0.3 rad/s at fixed speed, 1e-3 at M = 16 CUF, 1e-8 at M = 4 infinite).
"""

from __future__ import annotations

import functools
import threading

import numba
import numpy as np

from . import reference
from .jitcache import HELPER, INLINE, JIT_OPTIONS, install, specialise
from .model import drift_scratch, law_drift, law_points, law_points_obstacle, measure, obstacle_rows, points_rows

install()

PIVOT_RTOL = 1e-12
LAPACK_MIN_N = 50
"""From this n on, ``psd_cholesky`` tries LAPACK's dpotrf first (faster than the loop there)."""
TRSM_MIN_D = 24
SYRK_MIN_D = 30
"""From this size on, the symmetric products (covariances, Gram matrices) are BLAS's dsyrk on one
triangle, mirrored; below, one general product (docs/benchmarks.md §2)."""
"""From this size on (and 8 or more right-hand sides), ``psd_whiten`` calls BLAS's dtrsm."""


def _bind_scipy(module: str, name: str, nargs: int, returns: str = "void"):
    """scipy's LAPACK/BLAS routine ``name`` as a numba external function (all arguments
    pointers; the result a numba type name, "void" or "float64"). Bound by symbol name
    (registered with LLVM here), so the kernels that call it stay cacheable; numba's own
    linear algebra goes the same way to scipy."""
    import llvmlite.binding as ll
    from numba import types
    from numba.extending import get_cython_function_address

    symbol = f"agents_{name}"
    ll.add_symbol(symbol, get_cython_function_address(module, name))
    return types.ExternalFunction(symbol, getattr(types, returns)(*([types.voidptr] * nargs)))


_dpotrf = _bind_scipy("scipy.linalg.cython_lapack", "dpotrf", 5)
_dtrsm = _bind_scipy("scipy.linalg.cython_blas", "dtrsm", 11)
_dgemm = _bind_scipy("scipy.linalg.cython_blas", "dgemm", 13)
_dgemv = _bind_scipy("scipy.linalg.cython_blas", "dgemv", 11)
_ddot = _bind_scipy("scipy.linalg.cython_blas", "ddot", 5, "float64")
_dsyrk = _bind_scipy("scipy.linalg.cython_blas", "dsyrk", 10)
_dsyevd = _bind_scipy("scipy.linalg.cython_lapack", "dsyevd", 11)


def _by_reference(kind: str):
    """An intrinsic ``f(value)`` → a pointer (voidptr) to a stack copy of value as ``kind``
    (int32, float64 or uint8: Fortran's INTEGER, DOUBLE PRECISION and CHARACTER*1 arguments).

    The slot is an alloca of the calling function's entry block, valid until it returns: the
    BLAS/LAPACK calls take their scalar arguments this way instead of as slices of small
    arrays (``ints[2:].ctypes``): each slice and its ``ctypes`` was a few hundred lines of
    LLVM IR to build, optimise and emit in every module that links the caller (first-run
    compile time). The values passed are the same, so are the results.
    """
    from llvmlite import ir
    from numba.core import cgutils, types
    from numba.extending import intrinsic

    target = getattr(types, kind)

    @intrinsic
    def by_reference(typingctx, value):
        def codegen(context, builder, signature, args):
            slot = cgutils.alloca_once(builder, context.get_value_type(target))
            builder.store(context.cast(builder, args[0], signature.args[0], target), slot)
            return builder.bitcast(slot, ir.IntType(8).as_pointer())
        return types.voidptr(value), codegen

    return by_reference


_i32 = _by_reference("int32")
_f64 = _by_reference("float64")
_chr = _by_reference("uint8")
_U, _L, _N, _R, _T, _V = (ord(c) for c in "ULNRTV")    # Fortran flags: uplo, side, trans, diag, jobz


@numba.njit("void(float64[:, ::1], boolean, float64[:, ::1], boolean, float64[:, ::1])", **HELPER)
def _mm(a, ta, b, tb, out):
    """out (r, s) = op(a) op(b), op(x) = xᵀ if its flag (ta, tb) is set, for C-contiguous 2-D arrays.

    The BLAS call numba's ``np.dot(x, y, out)`` makes for these operands (dgemm; dgemv for
    a one-column or one-row result, ddot for 1 × 1), bound directly: the same bits, but one compiled
    function for every layout instead of one ``np.dot`` variant per layout, each with
    its own shape checks and error messages (first-run compile time). Its signature is
    declared: else numba would compile one variant per literal (ta, tb) of the callers.
    """
    rows, cols = out.shape[0], out.shape[1]
    inner = a.shape[0] if ta else a.shape[1]
    if inner == 0:
        for i in range(rows):
            for c in range(cols):
                out[i, c] = 0.0
        return
    if cols == 1 and rows == 1:                 # vector · vector: ddot
        out[0, 0] = _ddot(_i32(inner), a.ctypes, _i32(1), b.ctypes, _i32(1))
        return
    if cols == 1:                               # matrix · vector: gemv on a (row-major a is aᵀ)
        _dgemv(_chr(_N if ta else _T), _i32(a.shape[1]), _i32(a.shape[0]), _f64(1.0), a.ctypes,
               _i32(a.shape[1]), b.ctypes, _i32(1), _f64(0.0), out.ctypes, _i32(1))
        return
    if rows == 1:                               # vector · matrix: gemv on b
        _dgemv(_chr(_T if tb else _N), _i32(b.shape[1]), _i32(b.shape[0]), _f64(1.0), b.ctypes,
               _i32(b.shape[1]), a.ctypes, _i32(1), _f64(0.0), out.ctypes, _i32(1))
        return
    # Row-major C = op(a) op(b) is column-major Cᵀ = op(b)ᵀ op(a)ᵀ.
    _dgemm(_chr(_T if tb else _N), _chr(_T if ta else _N), _i32(cols), _i32(rows), _i32(inner), _f64(1.0),
           b.ctypes, _i32(b.shape[1]), a.ctypes, _i32(a.shape[1]), _f64(0.0), out.ctypes, _i32(cols))


@numba.njit(**HELPER)
def _cholesky_semidefinite(a, out, tol, floor):
    """Cholesky with zero pivots (the EKF/UKF toolbox's ``schol``); False if indefinite.

    A pivot within ±tol is zero (a zero column); one below −floor means indefinite (stop,
    False). floor = tol is ``schol``; floor = ∞ factors a matrix that is positive
    semi-definite up to rounding, its negative pivots zero ones (``psd_cholesky``'s
    projection).

    The row form (dot products over k): measured faster here than a
    column-oriented form with vectorised row updates, and than LAPACK up to
    n = 66 (docs/benchmarks.md §2).
    """
    n = a.shape[0]
    for j in range(n):
        for i in range(n):
            out[i, j] = 0.0
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= out[j, k] * out[j, k]
        if d < -floor:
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


@numba.njit(**HELPER)
def _cholesky_lapack(a, out, tol):
    """``_cholesky_semidefinite`` by LAPACK's dpotrf when every pivot exceeds tol; else the loop.

    Row-major lower L is column-major upper Lᵀ: dpotrf with uplo = 'U' factors the
    copied lower triangle in place. A pivot ≤ tol (or a failed factorisation) hands
    over to the loop, which decides as before (zero pivots, indefiniteness).
    """
    n = a.shape[0]
    for i in range(n):
        for l in range(i + 1):
            out[i, l] = a[i, l]
        for l in range(i + 1, n):
            out[i, l] = 0.0
    info = np.empty(1, dtype=np.int32)
    _dpotrf(_chr(_U), _i32(n), out.ctypes, _i32(n), info.ctypes)
    ok = info[0] == 0
    if ok:
        for j in range(n):
            if out[j, j] * out[j, j] <= tol:
                ok = False
                break
    if ok:
        return True
    return _cholesky_semidefinite(a, out, tol, tol)


@numba.njit(**HELPER)
def _syrk(a, alpha, beta, out):
    """out ← α Aᵀ A + β out for A = a (k, d) C-contiguous, out (d, d), on the lower
    triangle only: BLAS's dsyrk (half a product's work; ``_mirror`` fills the upper).
    The callers pass a row slice, not a start index: a literal index would compile one
    variant per value (first-run compile time)."""
    d = out.shape[0]
    k = a.shape[0]
    if k > 0:     # row-major AᵀA is column-major A' A'ᵀ (A' = Aᵀ, lda = d); 'U' there is our lower
        _dsyrk(_chr(_U), _chr(_N), _i32(d), _i32(k), _f64(alpha), a.ctypes, _i32(d), _f64(beta), out.ctypes,
               _i32(d))
    elif beta == 0.0:
        for i in range(d):
            for j in range(i + 1):
                out[i, j] = 0.0


@numba.njit(**INLINE)
def _mirror(out):
    """The upper triangle of out (d, d) from its lower one (after ``_syrk``)."""
    for i in range(out.shape[0]):
        for j in range(i + 1, out.shape[0]):
            out[i, j] = out[j, i]


@numba.njit(**INLINE)
def weighted_cov_sym(points, mean, wc, dev, wdev, out):
    """``weighted_cov`` for the UT's weights (every Wc_q equal for q ≥ 1); dev, wdev (npts, d) scratch.

    From d = ``SYRK_MIN_D`` on: Wc_1 DᵀD over the non-centre deviations plus Wc_0 d_0 d_0ᵀ
    (the centre weight may be negative), each a symmetric rank-k product (``_syrk``, half
    the work of the general product). Below, ``weighted_cov``'s one general product
    (the BLAS calls' overhead outweighs the work saved there).
    """
    d = points.shape[1]
    if d < SYRK_MIN_D:
        weighted_cov(points, mean, wc, dev, wdev, out)
        return
    for q in range(points.shape[0]):
        for i in range(d):
            dev[q, i] = points[q, i] - mean[i]
    _syrk(dev[1:], wc[1], 0.0, out)
    _syrk(dev[0:1], wc[0], 1.0, out)
    _mirror(out)


@numba.njit(**INLINE)
def _gram_into(a, out):
    """out (d, d) = aᵀ a for a (k, d): ``_syrk`` from d = ``SYRK_MIN_D`` on, else one general product."""
    if out.shape[0] < SYRK_MIN_D:
        _mm(a, True, a, False, out)
        return
    _syrk(a, 1.0, 0.0, out)
    _mirror(out)


@numba.njit(**INLINE)
def _downdate(pp, tw, gram, cov):
    """cov = P⁻ − TᵀT for pp = P⁻ (n, n), tw = T (p, n); gram (n, n) scratch (``_syrk`` from
    n = ``SYRK_MIN_D`` on, fused: cov ← P⁻, then cov ← cov − TᵀT)."""
    n = pp.shape[0]
    if n < SYRK_MIN_D:
        _mm(tw, True, tw, False, gram)
        for i in range(n):
            for l in range(n):
                cov[i, l] = pp[i, l] - gram[i, l]
        return
    for i in range(n):
        for l in range(i + 1):
            cov[i, l] = pp[i, l]
    _syrk(tw, -1.0, 1.0, cov)
    _mirror(cov)


@numba.njit(**HELPER)
def _eigh(sym, w, vt):
    """Eigenvalues w (n,) ascending and eigenvectors, vt[j] that of w[j], of a symmetric sym (n, n).

    LAPACK's dsyevd as numba's ``np.linalg.eigh`` calls it (jobz 'V', uplo 'L', the
    optimal workspace from a query): the same bits. sym is symmetric, so its row-major
    copy is its column-major one, and the column-major eigenvectors are the rows of vt.
    Bound directly: numba's eigh compiles its copies, checks and error messages (about
    a second of first-run compilation). A failed decomposition (or a non-finite sym)
    leaves NaN in w, so the correction is not finite and the agent falls back (``Decider``).
    """
    n = sym.shape[0]
    for i in range(n):
        for j in range(n):
            vt[i, j] = sym[i, j]
    iquery = np.empty(1, dtype=np.int32)
    info = np.empty(1, dtype=np.int32)
    query = np.empty(1)
    _dsyevd(_chr(_V), _chr(_L), _i32(n), vt.ctypes, _i32(n), w.ctypes, query.ctypes, _i32(-1), iquery.ctypes,
            _i32(-1), info.ctypes)
    lwork = np.int32(query[0])
    liwork = iquery[0]
    work = np.empty(lwork if lwork > 1 else 1)            # max(1, ·) as a branch: no ``max``
    iwork = np.empty(liwork if liwork > 1 else 1, dtype=np.int32)   # overload to compile
    _dsyevd(_chr(_V), _chr(_L), _i32(n), vt.ctypes, _i32(n), w.ctypes, work.ctypes, _i32(lwork), iwork.ctypes,
            _i32(liwork), info.ctypes)
    if info[0] != 0:
        for j in range(n):
            w[j] = np.nan


@numba.njit(**JIT_OPTIONS)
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
    if n >= LAPACK_MIN_N:
        if _cholesky_lapack(a, out, tol):
            return False
    elif _cholesky_semidefinite(a, out, tol, tol):
        return False
    sym = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            sym[i, j] = 0.5 * (a[i, j] + a[j, i])
    w = np.empty(n)
    vt = np.empty((n, n))                       # Vᵀ: row j the eigenvector of w[j]
    _eigh(sym, w, vt)
    # The most negative eigenvalue measures how wrong the unscented estimate is:
    # positive eigenvalues below its magnitude are within that error, carry no
    # information, and would only amplify rounding in the gains; drop them too.
    cut = max(PIVOT_RTOL * max(w[n - 1], 0.0), -w[0])
    for j in range(n):
        lam = w[j] if w[j] > cut else 0.0
        w[j] = lam
        scale = 1.0 / np.sqrt(lam) if lam > 0.0 else 0.0
        for i in range(n):
            pinv_w[i, j] = vt[j, i] * scale
    vw = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            vw[i, j] = vt[j, i] * w[j]
    _mm(vw, False, vt, False, sym)              # the projection V Λ_+ Vᵀ, into sym
    # V Λ_+ Vᵀ is positive semi-definite by construction: a pivot below −tol is the rounding of
    # the product (3.5 % of the projections on pentagon-infinite's closed-loop states), a zero
    # pivot, not a stop that would leave every later column zero.
    _cholesky_semidefinite(sym, out, tol, np.inf)
    return True


@numba.njit(**INLINE)
def _copy2(src, dst):
    """dst[:, :] = src for (d, k) arrays, as a loop (numba's slice assignment
    compiles a formatted shape-mismatch error: seconds of compile time)."""
    for i in range(src.shape[0]):
        for c in range(src.shape[1]):
            dst[i, c] = src[i, c]


@numba.njit(**HELPER)
def _times(w, transpose, b):
    """b ← W b, or Wᵀ b, in place of b (d, k) for W (d, d): the projected steps' products
    as a loop (rare; an allocating ``np.dot`` here cost a second of first-run compilation)."""
    d, k = b.shape[0], b.shape[1]
    tmp = np.empty((d, k))
    for i in range(d):
        for c in range(k):
            tmp[i, c] = 0.0
        for j in range(d):
            wij = w[j, i] if transpose else w[i, j]
            if wij != 0.0:
                for c in range(k):
                    tmp[i, c] += wij * b[j, c]
    _copy2(tmp, b)


@numba.njit(**JIT_OPTIONS)
def psd_whiten(lower, pinv_w, projected, b):
    """F b in place of b (d, k), where a⁺ = Fᵀ F for a factored by ``psd_cholesky``.

    Not projected: F = L⁻¹ by forward substitution, a zero pivot giving a zero
    row (the zero column's index is skipped). Projected: F = Wᵀ.
    """
    if projected:
        _times(pinv_w, projected, b)        # (projected is True: Wᵀ b; a variable, not a literal,
        return                              #  so that one compiled variant serves both calls)
    d = lower.shape[0]
    k = b.shape[1]
    if d >= TRSM_MIN_D and k >= 8:
        full = True
        for i in range(d):
            if lower[i, i] == 0.0:
                full = False
                break
        if full:    # b row-major is Bᵀ column-major: Bᵀ ← Bᵀ (Lᵀ)⁻¹, Lᵀ upper (side 'R')
            _dtrsm(_chr(_R), _chr(_U), _chr(_N), _chr(_N), _i32(k), _i32(d), _f64(1.0), lower.ctypes, _i32(d),
                   b.ctypes, _i32(k))
            return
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


@numba.njit(**JIT_OPTIONS)
def psd_solve(lower, pinv_w, projected, b):
    """x = a⁺ b = Fᵀ F b in place of b (d, k) for a factored by ``psd_cholesky``.

    Not projected, this is a generalised inverse (the pseudo-inverse when the
    zero pivots are coordinate-aligned, as Σ's are); projected, the
    pseudo-inverse of the PSD projection.
    """
    psd_whiten(lower, pinv_w, projected, b)
    if projected:
        _times(pinv_w, not projected, b)    # W b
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


@numba.njit(**INLINE)
def ut_weights(n, alpha, beta, kappa):
    """Scaled-UT weights (Wm (2n+1,), Wc (2n+1,), c = α²(n+κ)) (Särkkä S(9)-(10))."""
    c = alpha * alpha * (n + kappa)
    lam = c - n
    wm = np.empty(2 * n + 1)
    wc = np.empty(2 * n + 1)
    for q in range(1, 2 * n + 1):
        wm[q] = 0.5 / c
        wc[q] = 0.5 / c
    wm[0] = lam / c
    wc[0] = lam / c + (1.0 - alpha * alpha + beta)
    return wm, wc, c


@numba.njit(**INLINE)
def sigma_points(mean, lower, sqrt_c, out):
    n = mean.shape[0]
    for i in range(n):
        out[0, i] = mean[i]
    for j in range(n):
        for i in range(n):
            d = sqrt_c * lower[i, j]
            out[1 + j, i] = mean[i] + d
            out[1 + n + j, i] = mean[i] - d


@numba.njit(**INLINE)
def weighted_mean(points, wm, out):
    for i in range(points.shape[1]):
        acc = 0.0
        for q in range(points.shape[0]):
            acc += wm[q] * points[q, i]
        out[i] = acc


@numba.njit(**INLINE)
def weighted_cov(points, mean, wc, dev, wdev, out):
    """out (d, d) = Σ_q Wc_q (points_q − mean)(points_q − mean)ᵀ; dev, wdev (npts, d) scratch."""
    for q in range(points.shape[0]):
        for i in range(points.shape[1]):
            d = points[q, i] - mean[i]
            dev[q, i] = d
            wdev[q, i] = wc[q] * d
    _mm(dev, True, wdev, False, out)


@numba.njit(**INLINE)
def plus_minus(points, n, out):
    """out[j] = points[1 + j] − points[1 + n + j]: the symmetric sigma-point differences."""
    for j in range(n):
        for i in range(points.shape[1]):
            out[j, i] = points[1 + j, i] - points[1 + n + j, i]


@numba.njit(**INLINE)
def _measure_jacobian(x, m, out):
    """∂h/∂x (3M, n) of (15) at x."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = 0.0
    for j in range(m):
        r = np.sqrt(x[j] * x[j] + x[m + j] * x[m + j])
        if r > 0.0:
            out[j, j] = x[j] / r
            out[j, m + j] = x[m + j] / r
        out[m + j, 2 * m] = 1.0
        out[m + j, 2 * m + 2 + j] = -1.0
        out[2 * m + j, 2 * m + 1] = 1.0
        out[2 * m + j, 3 * m + 2 + j] = -1.0


@numba.njit(**INLINE)
def _residual2(x, m, mu, hx):
    """|h(x) − μ|², h(x) left in hx."""
    measure(x, m, hx)
    acc = 0.0
    for j in range(hx.shape[0]):
        e = hx[j] - mu[j]
        acc += e * e
    return acc


@numba.njit(**INLINE)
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
    best = start.copy()
    trial = np.empty(n)
    full = np.empty(n)
    hx = np.empty(p)
    jac = np.empty((p, n))
    lt_ht = np.empty((n, p))
    g2 = np.empty((n, 1))
    step_full = np.empty((n, 1))
    s = np.empty((p, p))
    ls = np.empty((p, p))
    ws = np.empty((p, p))
    rhs = np.empty((p, 1))
    best_res = _residual2(x, m, mu, hx)
    for _ in range(iters):
        if best_res < 1e-20:
            break
        _measure_jacobian(x, m, jac)
        _mm(lower, True, jac, True, lt_ht)        # Lᵀ Hᵀ (n, p)
        _mm(lt_ht, True, lt_ht, False, s)         # H P⁻ Hᵀ
        for j in range(p):
            rhs[j, 0] = mu[j] - hx[j]
        pr = psd_cholesky(s, ls, ws)
        psd_solve(ls, ws, pr, rhs)
        _mm(lt_ht, False, rhs, False, g2)         # full = x + L (Lᵀ Hᵀ rhs)
        _mm(lower, False, g2, False, step_full)
        for i in range(n):
            full[i] = x[i] + step_full[i, 0]
        # Backtracking on the residual: far from F the linearisation overshoots.
        step = 1.0
        improved = False
        res = best_res
        for _ls in range(30):
            for i in range(n):
                trial[i] = x[i] + step * (full[i] - x[i])
            res = _residual2(trial, m, mu, hx)
            if res < best_res:
                improved = True
                break
            step *= 0.5
        if not improved:
            break
        for i in range(n):
            x[i] = trial[i]
            best[i] = trial[i]
        best_res = res
    return best


@numba.njit(**INLINE)
def _shift(ca, sa, d):
    """(cos(a + d), sin(a + d), cos(a − d), sin(a − d)) from cos a, sin a."""
    if d == 0.0:
        return ca, sa, ca, sa
    cd = np.cos(d)
    sd = np.sin(d)
    return ca * cd - sa * sd, sa * cd + ca * sd, ca * cd + sa * sd, sa * cd - ca * sd


@numba.njit(**INLINE)
def _pair_trig(mean, lower, m, n, sqrt_c, tc, ts, oc, os_, same):
    """The headings' cos/sin at every sigma point X_0 = x̄, X_{±j} = x̄ ± √c L_j into tc, ts
    (neighbours') and oc, os_ (own): one sin/cos of x̄'s angles and of each non-zero offset
    per pair (``_shift``); same[q]: X_q = x̄ (a zero column of L). Shared by the forward
    kernels (paper and obstacle models: the headings sit at the same rows of both)."""
    for a in range(m):
        tc[0, a] = np.cos(mean[2 * m + 2 + a])
        ts[0, a] = np.sin(mean[2 * m + 2 + a])
    oc[0] = np.cos(mean[2 * m])
    os_[0] = np.sin(mean[2 * m])
    for j in range(n):
        zero = True
        for i in range(j, n):
            if lower[i, j] != 0.0:
                zero = False
                break
        same[1 + j] = zero
        same[1 + n + j] = zero
        if zero:
            continue
        for a in range(m):
            tc[1 + j, a], ts[1 + j, a], tc[1 + n + j, a], ts[1 + n + j, a] = _shift(
                tc[0, a], ts[0, a], sqrt_c * lower[2 * m + 2 + a, j])
        oc[1 + j], os_[1 + j], oc[1 + n + j], os_[1 + n + j] = _shift(oc[0], os_[0], sqrt_c * lower[2 * m, j])


@numba.njit(**JIT_OPTIONS)
def measure_points(points, m, out):
    """h (15) of every row of points (npts, n) into out (npts, 3M) (no row views)."""
    for q in range(points.shape[0]):
        th = points[q, 2 * m]
        v = points[q, 2 * m + 1]
        for j in range(m):
            out[q, j] = np.sqrt(points[q, j] * points[q, j] + points[q, m + j] * points[q, m + j])
            out[q, m + j] = th - points[q, 2 * m + 2 + j]
            out[q, 2 * m + j] = v - points[q, 3 * m + 2 + j]


@numba.njit(**HELPER)
def _filter_update(mp, pp, tw, v, mean, cov, tv, gram):
    """mean = m⁻ + Tᵀ v, cov = P⁻ − Tᵀ T for T = tw (p, n), v (p, 1); tv (n, 1), gram (n, n) scratch."""
    _mm(tw, True, v, False, tv)
    _mm(tw, True, tw, False, gram)
    n = mp.shape[0]
    for i in range(n):
        mean[i] = mp[i] + tv[i, 0]
        for l in range(n):
            cov[i, l] = pp[i, l] - gram[i, l]


@numba.njit(**INLINE)
def terminal_update(k, s0, innov, cxz, mp, lower, m, mu, terminal_iters, m_end, ls, ws, v, tv):
    """m_end[k]: the terminal update with Cov η = 0 (57), then (terminal_iters > 0)
    its refinement onto h(x) = μ (``terminal_projection``). s0 the innovation
    covariance without noise; ls, ws, v, tv scratch."""
    p = s0.shape[0]
    n = mp.shape[0]
    pr = psd_cholesky(s0, ls, ws)
    for j in range(p):
        v[j, 0] = innov[j, 0]
    psd_solve(ls, ws, pr, v)
    _mm(cxz, False, v, False, tv)
    for i in range(n):
        m_end[k, i] = mp[i] + tv[i, 0]
    if terminal_iters > 0:
        moved = terminal_projection(m_end[k], lower, m, mu, terminal_iters)
        for i in range(n):
            m_end[k, i] = moved[i]


@numba.njit(**INLINE)
def no_terminal_update(k, s0, innov, cxz, mp, lower, m, mu, terminal_iters, m_end, ls, ws, v, tv):
    """The infinite horizon's stand-in for ``terminal_update`` (never called: no ends)."""
    return


def forward_template(x0, m, delta, params, qk, rk, is_end, alpha, beta, kappa, terminal_iters,
                     m_pred, m_filt, lfilt, dprop, lpred, wpred, proj, m_end):
    """Unscented filter over k = 1..N storing what the mean-only smoother needs.

    x0 (n,), delta (M,), params (7,) as in ``model.build_problem``;
    qk (N, n) diagonals of Cov ε_k, k = 0..N−1; rk (N+1, 3M) diagonals of
    Cov η_k, k = 1..N; is_end (N+1,) 1 where a CUF horizon ends (terminal
    update with Cov η = 0, (57)), all 0 for the infinite horizon;
    terminal_iters: at most this many Newton steps of ``terminal_projection`` after each
    terminal unscented update (0: the unscented update alone). Compiled
    per reference law and per mode (``law_forward``: the globals
    ``drift_points`` and ``terminal_update`` are bound to the law's drift and
    to the terminal code, or its stub for the infinite horizon).

    Sigma points X_{±j} = m ± √c L_j come in pairs that share their heading
    trigonometry (``_shift``). Cross-covariances come from the same
    symmetry: every Wc of a non-centre point is 1/(2c) and the centre deviation
    is 0, so C[X, Y] = (√c / 2c) L ΔY with ΔY_j = Y_{+j} − Y_{−j}: one
    triangular n×n product instead of a (2n+1)-point sum, and the RTS
    cross-covariance D_k = C[x_{k−1}, x_k] is never formed, only applied.
    h's heading and speed rows are linear, z_lin = A x: the unscented
    transform is exact for them, z̄_lin = A m⁻, C[x, z_lin] = L (A L)ᵀ,
    C[z_lin, z_lin] = (A L)(A L)ᵀ and C[r, z_lin] = (√c/2c) Δrᵀ (A L)ᵀ, so only
    the M distances r go through the sigma points.

    Writes the per-step storage given as the last eight arguments (any
    contents; ``ForwardKernel`` allocates or reuses it) and returns the scale
    √c/(2c); with it they are the tuple ``passes`` of the backward functions:
    m_pred (N+1, n), m_filt (N+1, n), lfilt (N+1, n, n) (lfilt[k] = factor
    of P_{k−1}), dprop (N+1, n, n) (ΔY of the prediction to k), lpred, wpred
    (N+1, n, n) and proj (N+1,) the ``psd_cholesky`` outputs for P⁻_k
    (wpred[k] only where proj[k]; index 0 of the (N+1, n, n) arrays is
    unused), m_end (N+1, n) terminal-updated means where is_end.
    """
    n = x0.shape[0]
    p = 3 * m
    steps = qk.shape[0]
    delta = delta.copy()        # writable copies: one compiled variant of the law's code
    params = params.copy()
    dt = params[5]
    mu = np.empty(p)             # np.empty and loops, not np.zeros: fewer numba internals to compile
    for j in range(p):
        mu[j] = 0.0
    for j in range(m):
        mu[j] = delta[j]
    wm, wc, c = ut_weights(n, alpha, beta, kappa)
    sqrt_c = np.sqrt(c)
    half = sqrt_c * wm[1]                       # √c/(2c): cross-covariance scale
    npts = 2 * n + 1

    proj[0] = False
    for i in range(n):
        m_pred[0, i] = 0.0

    mean = x0.copy()
    cov = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            cov[i, j] = 0.0
    for i in range(n):
        m_filt[0, i] = mean[i]
    wtmp = np.empty((n, n))
    pp = np.empty((n, n))
    gram = np.empty((n, n))
    tv = np.empty((n, 1))
    ls = np.empty((p, p))
    ws = np.empty((p, p))
    s0 = np.empty((p, p))
    sig = np.empty((npts, n))
    prop = np.empty((npts, n))
    dev = np.empty((npts, n))
    wdev = np.empty((npts, n))
    rs = np.empty((npts, m))                    # the distances r_a at the update's sigma points
    rdev = np.empty((npts, m))
    wrdev = np.empty((npts, m))
    rbar = np.empty(m)
    srr = np.empty((m, m))
    ycol = np.empty((n, p))                     # [(√c/2c) Δr | (A L)ᵀ]
    cxz = np.empty((n, p))
    tw = np.empty((p, n))
    fx = np.empty(n)
    mp = np.empty(n)
    innov = np.empty((p, 1))
    v = np.empty((p, 1))
    xq = np.empty(n)                            # one sigma point, and its headings' cos/sin:
    cq, sq = np.empty(m), np.empty(m)           # whole arrays for the drift (no row views)
    tc, ts = np.empty((npts, m)), np.empty((npts, m))
    oc, os_ = np.empty(npts), np.empty(npts)
    same = np.empty(npts, dtype=np.bool_)       # X_q = x̄ (a zero column of L)
    for q in range(npts):
        same[q] = False
    dx, dy, vnb, pdx, pdy, pc, ps, pv, pd = drift_scratch(m)
    soa = np.empty((points_rows(m, n), npts))   # the drift's structure of arrays (a law's points form)

    for k in range(1, steps + 1):
        # Predict (Särkkä S(16)-(18)): sigma points of (m_{k−1}, P_{k−1}) through F(x) = x + Δt f(x).
        lower = lfilt[k]
        psd_cholesky(cov, lower, wtmp)
        sigma_points(mean, lower, sqrt_c, sig)
        # Headings' cos/sin at every point: the pair X_{±j} = x̄ ± √c L_j shares
        # one sin/cos of each offset d (cos(a ± d) = cos a cos d ∓ sin a sin d, …).
        _pair_trig(mean, lower, m, n, sqrt_c, tc, ts, oc, os_, same)
        drift_points(sig, same, m, delta, params, tc, ts, oc, os_, dt, prop,  # noqa: F821 (bound per law)
                     xq, cq, sq, fx, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd, soa)
        weighted_mean(prop, wm, mp)
        weighted_cov_sym(prop, mp, wc, dev, wdev, pp)
        for i in range(n):
            pp[i, i] += qk[k - 1, i]
            m_pred[k, i] = mp[i]
        plus_minus(prop, n, dprop[k])          # D_k = half · L_{k−1} ΔY, applied backward

        # Update (S(19)-(24)). The distances through the sigma points of (m⁻_k, P⁻_k);
        # headings and speeds exactly (linear rows of h, see above).
        lower = lpred[k]
        proj[k] = psd_cholesky(pp, lower, wpred[k])
        for q in range(npts):
            for a in range(m):
                rs[q, a] = 0.0
        for a in range(m):
            rs[0, a] = np.sqrt(mp[a] * mp[a] + mp[m + a] * mp[m + a])
        for j in range(n):
            for a in range(m):
                ex = sqrt_c * lower[a, j]
                ey = sqrt_c * lower[m + a, j]
                if ex == 0.0 and ey == 0.0:
                    rs[1 + j, a] = rs[0, a]
                    rs[1 + n + j, a] = rs[0, a]
                else:
                    xp, yp = mp[a] + ex, mp[m + a] + ey
                    xm, ym = mp[a] - ex, mp[m + a] - ey
                    rs[1 + j, a] = np.sqrt(xp * xp + yp * yp)
                    rs[1 + n + j, a] = np.sqrt(xm * xm + ym * ym)
        weighted_mean(rs, wm, rbar)
        weighted_cov_sym(rs, rbar, wc, rdev, wrdev, srr)
        for j in range(n):
            for a in range(m):
                ycol[j, a] = half * (rs[1 + j, a] - rs[1 + n + j, a])
                ycol[j, m + a] = lower[2 * m, j] - lower[2 * m + 2 + a, j]
                ycol[j, 2 * m + a] = lower[2 * m + 1, j] - lower[3 * m + 2 + a, j]
        _mm(lower, False, ycol, False, cxz)     # C[x_k, z_k] = L [half Δr | (A L)ᵀ]
        _gram_into(ycol, s0)                       # (AL)(AL)ᵀ and C[r, z_lin]; C[r, r] below
        for a in range(m):
            for b in range(m):
                s0[a, b] = srr[a, b]
        for a in range(m):
            innov[a, 0] = mu[a] - rbar[a]
            innov[m + a, 0] = mu[m + a] - (mp[2 * m] - mp[2 * m + 2 + a])
            innov[2 * m + a, 0] = mu[2 * m + a] - (mp[2 * m + 1] - mp[3 * m + 2 + a])

        if is_end[k] != 0:
            terminal_update(k, s0, innov, cxz, mp, lower, m, mu, terminal_iters,  # noqa: F821 (bound per mode)
                            m_end, ls, ws, v, tv)

        for j in range(p):
            s0[j, j] += rk[k, j]
        pr = psd_cholesky(s0, ls, ws)
        # With S⁺ = Fᵀ F and T = F C_xzᵀ: m = m⁻ + Tᵀ F (μ − z̄), P = P⁻ − Tᵀ T (S(22)-(24)).
        for j in range(p):
            v[j, 0] = innov[j, 0]
            for i in range(n):
                tw[j, i] = cxz[i, j]
        psd_whiten(ls, ws, pr, tw)
        psd_whiten(ls, ws, pr, v)
        _mm(tw, True, v, False, tv)
        for i in range(n):
            mean[i] = mp[i] + tv[i, 0]
        _downdate(pp, tw, gram, cov)               # P = P⁻ − TᵀT
        for i in range(n):
            m_filt[k, i] = mean[i]
    return half


class ForwardKernel:
    """A compiled ``forward_template`` called with the old signature; returns ``passes``.

    ``kernel(x0, m, delta, params, qk, rk, is_end, alpha, beta, kappa,
    terminal_iters)`` allocates new per-step storage; with ``reuse=True`` it
    writes into this thread's storage for (N, n), kept between calls, and the
    result is only valid until the thread's next such call (the controller's
    path: no megabytes of fresh pages, and their page faults, per correction).
    """

    def __init__(self, kernel) -> None:
        self.kernel = kernel
        self._local = threading.local()

    @staticmethod
    def storage(steps: int, n: int) -> tuple:
        """New per-step storage (m_pred, m_filt, lfilt, dprop, lpred, wpred, proj, m_end)."""
        return (np.empty((steps + 1, n)), np.empty((steps + 1, n)), np.empty((steps + 1, n, n)),
                np.empty((steps + 1, n, n)), np.empty((steps + 1, n, n)), np.empty((steps + 1, n, n)),
                np.empty(steps + 1, dtype=np.bool_), np.empty((steps + 1, n)))

    def __call__(self, x0, m, delta, params, qk, rk, is_end, alpha, beta, kappa, terminal_iters, *extra,
                 reuse: bool = False) -> tuple:
        """extra: the kernel's arguments after terminal_iters (the obstacle kernel's obstacles, margin)."""
        steps, n = qk.shape[0], x0.shape[0]
        if reuse:
            kept = getattr(self._local, "store", {})
            self._local.store = kept
            store = kept.get((steps, n))
            if store is None:
                kept.clear()                   # one size kept per thread
                store = kept[(steps, n)] = self.storage(steps, n)
        else:
            store = self.storage(steps, n)
        half = self.kernel(x0, m, delta, params, qk, rk, is_end, alpha, beta, kappa, terminal_iters, *extra,
                           *store)
        return store + (half,)


@functools.lru_cache(maxsize=None)
def law_forward(spec: str, terminal: bool = True) -> ForwardKernel:
    """``forward_template`` compiled with the reference law ``spec`` (memoised compiled code).

    terminal=False: the infinite horizon's kernel, without the CUF terminal
    update and its Newton projection (not compiled; is_end must be all 0).
    """
    points = law_points(spec)
    if terminal:
        return ForwardKernel(specialise(forward_template, spec_suffix(spec), drift_points=points,
                                        terminal_update=terminal_update))
    return ForwardKernel(specialise(forward_template, spec_suffix(spec), name="noterminal",
                                    drift_points=points, terminal_update=no_terminal_update))


def forward_obstacle_template(x0, m, delta, params, qk, rk, is_end, alpha, beta, kappa, terminal_iters,
                              obstacles, margin, m_pred, m_filt, lfilt, dprop, lpred, wpred, proj, m_end):
    """``forward_template`` for the obstacle model (docs/controller.md §11), the same storage out.

    x0 (4M + 4,) the augmented state (``model.augmented``: p(0) = 0); qk (N, 4M + 4);
    rk (N+1, 4M + 1) the diagonals of Cov η for h = (formation rows (15), obstacle
    rows ``model.obstacle_rows``), the obstacle rows' (λ/Δt)/w_o (× e^{βt_k});
    obstacles (K, 3) (c_x, c_y, r_o + r_robot) in the t₀ body frame; margin m_o.
    Used only for views with K ≥ 1 (compiled at its first call, per law and mode).

    The prediction is the paper kernel's, with the displacement rows dp = v e(θ)
    (``model.law_points_obstacle``). The update sends the 2M + 1 nonlinear rows (the
    distances and the obstacle rows) through the sigma points of (m⁻_k, P⁻_k), the
    linear heading and speed rows exactly, as ``forward_template`` does. The CUF
    terminal update (57) sets only the formation rows' noise to zero: the obstacle
    rows keep theirs (a cost, not a constraint: "hit F with zero clearance cost"
    has no solution when F itself is within the margin), and the Newton projection
    moves the mean onto the formation rows' h(x) = μ alone (``terminal_projection``).
    """
    n = x0.shape[0]
    pf = 3 * m                                  # formation rows (15)
    nz = 2 * m + 1                              # nonlinear rows: r_1..r_M, then the M + 1 obstacle rows
    p = pf + m + 1
    steps = qk.shape[0]
    delta = delta.copy()        # writable copies: one compiled variant of the law's code
    params = params.copy()
    obstacles = obstacles.copy()
    dt = params[5]
    mu = np.empty(p)             # np.empty and loops, not np.zeros: fewer numba internals to compile
    for j in range(p):
        mu[j] = 0.0
    for j in range(m):
        mu[j] = delta[j]
    wm, wc, c = ut_weights(n, alpha, beta, kappa)
    sqrt_c = np.sqrt(c)
    half = sqrt_c * wm[1]
    npts = 2 * n + 1

    proj[0] = False
    for i in range(n):
        m_pred[0, i] = 0.0
    mean = x0.copy()
    cov = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            cov[i, j] = 0.0
    for i in range(n):
        m_filt[0, i] = mean[i]
    wtmp = np.empty((n, n))
    pp = np.empty((n, n))
    gram = np.empty((n, n))
    tv = np.empty((n, 1))
    ls = np.empty((p, p))
    ws = np.empty((p, p))
    s0 = np.empty((p, p))
    sig = np.empty((npts, n))
    prop = np.empty((npts, n))
    dev = np.empty((npts, n))
    wdev = np.empty((npts, n))
    zs = np.empty((npts, nz))                   # the nonlinear rows at the update's sigma points
    zdev = np.empty((npts, nz))
    wzdev = np.empty((npts, nz))
    zbar = np.empty(nz)
    szz = np.empty((nz, nz))
    hob = np.empty(m + 1)
    ycol = np.empty((n, p))                     # [(√c/2c) Δr | (A L)ᵀ | (√c/2c) Δh_obs]
    cxz = np.empty((n, p))
    tw = np.empty((p, n))
    fx = np.empty(n)
    mp = np.empty(n)
    innov = np.empty((p, 1))
    v = np.empty((p, 1))
    xq = np.empty(n)
    cq, sq = np.empty(m), np.empty(m)
    tc, ts = np.empty((npts, m)), np.empty((npts, m))
    oc, os_ = np.empty(npts), np.empty(npts)
    same = np.empty(npts, dtype=np.bool_)
    for q in range(npts):
        same[q] = False
    dx, dy, vnb, pdx, pdy, pc, ps, pv, pd = drift_scratch(m)

    for k in range(1, steps + 1):
        # Predict (S(16)-(18)), as forward_template.
        lower = lfilt[k]
        psd_cholesky(cov, lower, wtmp)
        sigma_points(mean, lower, sqrt_c, sig)
        _pair_trig(mean, lower, m, n, sqrt_c, tc, ts, oc, os_, same)
        drift_points(sig, same, m, delta, params, tc, ts, oc, os_, dt, prop,  # noqa: F821 (bound per law)
                     xq, cq, sq, fx, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)
        weighted_mean(prop, wm, mp)
        weighted_cov_sym(prop, mp, wc, dev, wdev, pp)
        for i in range(n):
            pp[i, i] += qk[k - 1, i]
            m_pred[k, i] = mp[i]
        plus_minus(prop, n, dprop[k])

        # Update (S(19)-(24)): the nonlinear rows through the sigma points, the linear ones exactly.
        lower = lpred[k]
        proj[k] = psd_cholesky(pp, lower, wpred[k])
        sigma_points(mp, lower, sqrt_c, sig)
        for q in range(npts):
            for i in range(n):
                xq[i] = sig[q, i]
            for a in range(m):
                zs[q, a] = np.sqrt(xq[a] * xq[a] + xq[m + a] * xq[m + a])
            obstacle_rows(xq, m, obstacles, margin, hob)
            for b in range(m + 1):
                zs[q, m + b] = hob[b]
        weighted_mean(zs, wm, zbar)
        weighted_cov_sym(zs, zbar, wc, zdev, wzdev, szz)
        for j in range(n):
            for a in range(m):
                ycol[j, a] = half * (zs[1 + j, a] - zs[1 + n + j, a])
                ycol[j, m + a] = lower[2 * m, j] - lower[2 * m + 2 + a, j]
                ycol[j, 2 * m + a] = lower[2 * m + 1, j] - lower[3 * m + 2 + a, j]
            for b in range(m + 1):
                ycol[j, pf + b] = half * (zs[1 + j, m + b] - zs[1 + n + j, m + b])
        _mm(lower, False, ycol, False, cxz)
        _gram_into(ycol, s0)                       # exact for the linear rows and their cross terms
        for a in range(nz):                        # the nonlinear block: the full unscented covariance
            ra = a if a < m else pf + a - m
            for b in range(nz):
                rb = b if b < m else pf + b - m
                s0[ra, rb] = szz[a, b]
        for a in range(m):
            innov[a, 0] = mu[a] - zbar[a]
            innov[m + a, 0] = mu[m + a] - (mp[2 * m] - mp[2 * m + 2 + a])
            innov[2 * m + a, 0] = mu[2 * m + a] - (mp[2 * m + 1] - mp[3 * m + 2 + a])
        for b in range(m + 1):
            innov[pf + b, 0] = -zbar[m + b]

        for j in range(pf, p):                     # the obstacle rows keep their noise, also at the end
            s0[j, j] += rk[k, j]
        if is_end[k] != 0:
            terminal_update(k, s0, innov, cxz, mp, lower, m, mu, terminal_iters,  # noqa: F821 (bound per mode)
                            m_end, ls, ws, v, tv)
        for j in range(pf):
            s0[j, j] += rk[k, j]
        pr = psd_cholesky(s0, ls, ws)
        for j in range(p):
            v[j, 0] = innov[j, 0]
            for i in range(n):
                tw[j, i] = cxz[i, j]
        psd_whiten(ls, ws, pr, tw)
        psd_whiten(ls, ws, pr, v)
        _mm(tw, True, v, False, tv)
        for i in range(n):
            mean[i] = mp[i] + tv[i, 0]
        _downdate(pp, tw, gram, cov)               # P = P⁻ − TᵀT
        for i in range(n):
            m_filt[k, i] = mean[i]
    return half


@functools.lru_cache(maxsize=None)
def law_forward_obstacle(spec: str, terminal: bool = True) -> ForwardKernel:
    """``forward_obstacle_template`` compiled with the law ``spec`` (memoised), as ``law_forward``.

    Call it with ``*extra = (obstacles (K, 3), margin)``. Compiled at the first call:
    a run whose views never hold an obstacle never compiles it.
    """
    points = law_points_obstacle(spec)
    if terminal:
        return ForwardKernel(specialise(forward_obstacle_template, spec_suffix(spec), drift_points=points,
                                        terminal_update=terminal_update))
    return ForwardKernel(specialise(forward_obstacle_template, spec_suffix(spec), name="noterminal",
                                    drift_points=points, terminal_update=no_terminal_update))


def spec_suffix(spec: str) -> str:
    """The on-disk name suffix of a law's kernels (``jitcache.law_suffix``)."""
    return law_drift(spec)[2]


def forward_pass(*args):
    """``forward_template`` with the default law (CUF-capable kernel)."""
    return law_forward(reference.DEFAULT_LAW)(*args)


@numba.njit(**INLINE)
def _gain_times(k, lfilt, dprop, lpred, wpred, proj, half, vec, b, t, out):
    """out = G_k vec = D_{k+1} (P⁻_{k+1})⁻¹ vec (Särkkä S(27)) from the stored factors.

    b, t (n, 1) scratch; out (n,) may not be vec.
    """
    n = vec.shape[0]
    j1 = k + 1
    for i in range(n):
        b[i, 0] = vec[i]
    if proj[j1]:
        psd_solve(lpred[j1], wpred[j1], proj[j1], b)
    else:
        # psd_solve's substitutions on lpred[k + 1] indexed in place (no views:
        # each costs reference counts): L y = b, then Lᵀ x = y, zero pivots give 0.
        for i in range(n):
            lii = lpred[j1, i, i]
            if lii == 0.0:
                b[i, 0] = 0.0
                continue
            acc = b[i, 0]
            for j in range(i):
                acc -= lpred[j1, i, j] * b[j, 0]
            b[i, 0] = acc / lii
        for i in range(n - 1, -1, -1):
            lii = lpred[j1, i, i]
            if lii == 0.0:
                b[i, 0] = 0.0
                continue
            acc = b[i, 0]
            for j in range(i + 1, n):
                acc -= lpred[j1, j, i] * b[j, 0]
            b[i, 0] = acc / lii
    for j in range(n):                          # t = ΔY b
        acc = 0.0
        for i in range(n):
            acc += dprop[j1, j, i] * b[i, 0]
        t[j, 0] = acc
    for i in range(n):                          # out = half · L t, L lower triangular
        acc = 0.0
        for j in range(i + 1):
            acc += lfilt[j1, i, j] * t[j, 0]
        out[i] = half * acc


@numba.njit(**JIT_OPTIONS)
def backward_first_mean(m_pred, m_filt, lfilt, dprop, lpred, wpred, proj, m_end, half, ends):
    """Uniform average over horizons of the smoothed mean x̂_1 (Algorithm 1).

    The first nine arguments are ``forward_pass``'s result; ends (Nτ,) sorted
    horizon ends N_i, or empty for one regular horizon of N = len(m_pred) − 1
    steps ending with an ordinary update (Algorithm 2).
    """
    steps = m_pred.shape[0] - 1
    n = m_pred.shape[1]
    acc = np.empty(n)
    nxt = np.empty(n)
    b = np.empty((n, 1))
    t = np.empty((n, 1))
    if ends.shape[0] == 0:
        nh = 1
        top = steps
        for i in range(n):
            acc[i] = m_filt[top, i] - m_pred[top, i]      # g_N = m_N − m⁻_N
        pos = -1
    else:
        nh = ends.shape[0]
        top = ends[nh - 1]
        for i in range(n):
            acc[i] = m_end[top, i] - m_pred[top, i]
        pos = nh - 2
    count_after = 1
    for k in range(top - 1, 0, -1):
        _gain_times(k, lfilt, dprop, lpred, wpred, proj, half, acc, b, t, nxt)
        for i in range(n):
            acc[i] = nxt[i] + count_after * (m_filt[k, i] - m_pred[k, i])
        if pos >= 0 and ends[pos] == k:
            for i in range(n):
                acc[i] += m_end[k, i] - m_pred[k, i]
            count_after += 1
            pos -= 1
    out = np.empty(n)
    for i in range(n):
        out[i] = m_pred[1, i] + acc[i] / nh
    return out


def backward_trajectories(passes, ends) -> np.ndarray:
    """Smoothed means x̂_0..x̂_{N_i} of every horizon, (Nτ, N+1, n), NaN past each end.

    The plain per-horizon RTS mean recursion (Särkkä S(26)-(27)) over the
    output of ``forward_pass``, for tests and plots; the controller uses
    :func:`backward_first_mean`.
    """
    m_pred, m_filt, lfilt, dprop, lpred, wpred, proj, m_end, half = passes
    steps, n = m_pred.shape[0] - 1, m_pred.shape[1]
    horizons = list(ends) if len(ends) else [steps]
    out = np.full((len(horizons), steps + 1, n), np.nan)
    b, t, gain = np.empty((n, 1)), np.empty((n, 1)), np.empty(n)
    for h, end in enumerate(horizons):
        ms = m_end[end] if len(ends) else m_filt[end]
        out[h, end] = ms
        for k in range(end - 1, -1, -1):
            if k == 0:
                ms = m_filt[0]
            else:
                _gain_times(k, lfilt, dprop, lpred, wpred, proj, half, ms - m_pred[k + 1], b, t, gain)
                ms = m_filt[k] + gain
            out[h, k] = ms
    return out
