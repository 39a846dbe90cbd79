"""The agent's stochastic model (6)-(12) and cost (14)-(16), seen from agent i.

State layout of this package (docs/controller.md §3 leaves the order free):

    x = (Δx_1..Δx_M, Δy_1..Δy_M, θ, v, θ_1..θ_M, v_1..v_M),   n = 4M + 2
    Δx_m = x − x_m, Δy_m = y − y_m   (own position minus the neighbour's)

Measurement (15): h(x) = (r_1..r_M, θ − θ_1..θ − θ_M, v − v_1..v − v_M), and
μ (16) = (δ_1..δ_M, 0.., 0..). Controlled components (B's columns): θ, v, θ_m,
v_m; Σ = λ B R⁻¹ Bᵀ (23)-(24) is diagonal with σ² there and 0 on Δx, Δy.

With sensed obstacles (docs/controller.md §11) the smoother's state is augmented
with the agent's displacement p = (p_x, p_y) from its t₀ position, in its t₀ body
frame, appended: x = (paper's x, p_x, p_y), n = 4M + 4, dp = v e(θ) dt, and h
gains M + 1 obstacle rows (``obstacle_rows``), target 0. ``Problem.x0`` stays
the paper's state; ``augmented`` appends p(0) = 0.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numba
import numpy as np

from . import reference
from .config import ControllerConfig
from .jitcache import INLINE, JIT_OPTIONS, install, law_suffix, specialise
from .view import LocalView

install()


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
    law      the reference law, "module:function" (``ControllerConfig.reference``).
    obstacles (K, 3) the sensed obstacles, nearest first: (c_x, c_y, r_o + r_robot), centre in
             the t₀ body frame (the frame of x0), the radius grown by ``robot_radius``;
             K = 0 (the paper's setting) selects the paper's kernels.
    """

    x0: np.ndarray
    delta: np.ndarray
    mu: np.ndarray
    sigma2: np.ndarray
    qdiag: np.ndarray
    params: np.ndarray
    ids: tuple[int, ...]
    law: str = reference.DEFAULT_LAW
    obstacles: np.ndarray = field(default_factory=lambda: NO_OBSTACLES)

    @property
    def m(self) -> int:
        return self.delta.shape[0]

    @property
    def k(self) -> int:
        """K, the number of sensed obstacles."""
        return self.obstacles.shape[0]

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
    x0 = np.empty(4 * m + 2)
    mu = np.zeros(3 * m)
    for j, nb in enumerate(nbs):
        x0[j] = -nb.rel_pos[0]
        x0[m + j] = -nb.rel_pos[1]
        x0[2 * m + 2 + j] = frame_rotation + nb.rel_heading
        x0[3 * m + 2 + j] = nb.speed
        mu[j] = nb.delta
    if frame_rotation:
        c, s = np.cos(frame_rotation), np.sin(frame_rotation)
        rx, ry = -x0[:m].copy(), -x0[m:2 * m].copy()
        x0[:m] = -(rx * c - ry * s)
        x0[m:2 * m] = -(rx * s + ry * c)
    x0[2 * m] = frame_rotation
    x0[2 * m + 1] = view.own_speed
    delta = mu[:m].copy()
    obstacles = NO_OBSTACLES
    if view.obstacles:
        obstacles = np.array([(ob.rel_pos[0], ob.rel_pos[1], ob.radius + config.robot_radius)
                              for ob in view.obstacles])
        if frame_rotation:
            c, s = np.cos(frame_rotation), np.sin(frame_rotation)
            ox, oy = obstacles[:, 0].copy(), obstacles[:, 1].copy()
            obstacles[:, 0] = ox * c - oy * s
            obstacles[:, 1] = ox * s + oy * c
    for a in (x0, delta, mu, obstacles):
        a.setflags(write=False)
    sigma2, qdiag, params = model_constants(config, m)
    return Problem(x0, delta, mu, sigma2, qdiag, params, tuple(nb.id for nb in nbs), config.reference,
                   obstacles)


NO_OBSTACLES = np.zeros((0, 3))
NO_OBSTACLES.setflags(write=False)


@functools.lru_cache(maxsize=64)
def model_constants(config: ControllerConfig, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sigma2 (n,), qdiag (3M,), params (7,)) of a config and M, read-only.

    They depend on nothing else, so they are built once per (config, M)
    (memoised: the same immutable arrays for every call).
    """
    speed_noise = 0.0 if config.fixed_speed else 1.0
    sigma2 = np.concatenate([np.zeros(2 * m),
                             [config.sigma_theta ** 2, speed_noise * config.sigma_v ** 2],
                             np.full(m, config.sigma_theta_nb ** 2),
                             np.full(m, speed_noise * config.sigma_v_nb ** 2)])
    qdiag = np.concatenate([np.full(m, config.q_r), np.full(m, config.q_theta), np.full(m, config.q_v)])
    params = model_params(config)
    for a in (sigma2, qdiag, params):
        a.setflags(write=False)
    return sigma2, qdiag, params


def model_params(config: ControllerConfig) -> np.ndarray:
    """(k_v, k_p, v_min, rho_min, use_reference, dt, fixed_speed) packed for the kernels."""
    return np.array([config.k_v, config.k_p, config.v_min, config.rho_min,
                     1.0 if config.use_reference else 0.0, config.dt,
                     1.0 if config.fixed_speed else 0.0])


def drift_cs_template(x, m, delta, params, c, s, cnb, snb, out, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd):
    """f(x) of (12) for one state x (n,) into out (n,), with the headings' cos/sin given.

    c, s: cos θ, sin θ; cnb, snb (M,): cos θ_m, sin θ_m. dx, dy, vnb (M,)
    and pdx..pd (six (1,) arrays, :func:`drift_scratch`) are scratch for the
    law's array arguments: the agent's call and each neighbour's
    one-neighbour call. Whole arrays, never slices of x: every array view
    costs an atomic reference-count increment and decrement, which was 40 %
    of the smoother's time when the drift sliced x (perf, M = 4).
    ``drift_rows`` (every row: ``only`` = −1) is bound per law (:func:`law_drift`).
    """
    drift_rows(x, m, delta, params, c, s, cnb, snb, out, -1, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)  # noqa: F821


def drift_rows_template(x, m, delta, params, c, s, cnb, snb, out, only, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd):
    """The rows of f(x) (12) that depend on neighbour ``only``'s components, or every row (``only`` < 0).

    The model's structure (Fig. 1): neighbour j's rows (10)-(11) are its reference with the
    agent as its only neighbour, so Δx_j, Δy_j, θ_j, v_j enter the kinematic rows (6)-(7) of j,
    the agent's (8)-(9) and j's own (10)-(11), nothing else. ``only`` = j writes those rows
    (the other rows of out are left as they were): the same arithmetic as the whole drift, so
    a finite difference in a neighbour's component costs the agent's law and one
    one-neighbour law instead of M + 1 laws (the iterated smoother's Jacobians,
    ``iterated.f_linear_template``). Arguments otherwise as ``drift_cs_template``;
    ``reference_law`` is a global bound per law (:func:`law_drift`).
    """
    k_v, k_p, v_min, rho_min = params[0], params[1], params[2], params[3]
    v = x[2 * m + 1]
    for j in range(m):
        if only < 0 or j == only:
            vj = x[3 * m + 2 + j]
            out[j] = v * c - vj * cnb[j]                  # (6)
            out[m + j] = v * s - vj * snb[j]              # (7)
    if params[4] > 0.5:
        for j in range(m):
            dx[j] = x[j]
            dy[j] = x[m + j]
            vnb[j] = x[3 * m + 2 + j]
        w, a = reference_law(c, s, v, dx, dy, cnb, snb, vnb, delta,  # noqa: F821 (bound per law)
                             k_v, k_p, v_min, rho_min)
        out[2 * m] = w                                # (8)
        out[2 * m + 1] = a                            # (9)
        # Each neighbour's reference with the agent as its only neighbour (Fig. 1).
        pc[0] = c
        ps[0] = s
        pv[0] = v
        for j in range(m):
            if only >= 0 and j != only:
                continue
            pdx[0] = -x[j]                            # p_j − p_i
            pdy[0] = -x[m + j]
            pd[0] = delta[j]
            wj, aj = reference_law(cnb[j], snb[j], x[3 * m + 2 + j], pdx, pdy, pc, ps, pv, pd,  # noqa: F821
                                   k_v, k_p, v_min, rho_min)
            out[2 * m + 2 + j] = wj                   # (10)
            out[3 * m + 2 + j] = aj                   # (11)
    else:
        out[2 * m] = 0.0
        out[2 * m + 1] = 0.0
        for j in range(m):
            if only < 0 or j == only:
                out[2 * m + 2 + j] = 0.0
                out[3 * m + 2 + j] = 0.0
    if params[6] > 0.5:                               # fixed speeds: dv = dv_m = 0
        out[2 * m + 1] = 0.0
        for j in range(m):
            if only < 0 or j == only:
                out[3 * m + 2 + j] = 0.0


@numba.njit(**INLINE)
def drift_scratch(m):
    """The nine separate scratch arrays of ``drift_cs``: dx, dy, vnb (M,), pdx..pd (1,)."""
    return (np.empty(m), np.empty(m), np.empty(m), np.empty(1), np.empty(1), np.empty(1),
            np.empty(1), np.empty(1), np.empty(1))


def drift_template(x, m, delta, params, out, trig):
    """f(x) of (12) for one state x (n,), written into out (n,).

    trig (2, M + 1) is scratch for cos/sin of θ_1..θ_M, θ (computed once here).
    """
    # Scratch as rows of two blocks: two allocations and eleven views per call
    # (the public, one-point path; the smoother's kernel allocates once per call).
    block = np.empty((5, m))
    one = np.empty((6, 1))
    cnb, snb, dx, dy, vnb = block[0], block[1], block[2], block[3], block[4]
    pdx, pdy, pc, ps, pv, pd = one[0], one[1], one[2], one[3], one[4], one[5]
    for j in range(m):
        cnb[j] = np.cos(x[2 * m + 2 + j])
        snb[j] = np.sin(x[2 * m + 2 + j])
        trig[0, j] = cnb[j]
        trig[1, j] = snb[j]
    c, s = np.cos(x[2 * m]), np.sin(x[2 * m])
    trig[0, m] = c
    trig[1, m] = s
    drift_cs(x, m, delta, params, c, s, cnb, snb, out, dx, dy, vnb,  # noqa: F821 (bound per law)
             pdx, pdy, pc, ps, pv, pd)


def law_drift(spec: str):
    """(drift, drift_cs, suffix) compiled with the reference law ``spec`` inlined (``law_parts``)."""
    drift, drift_cs, _, suffix = law_parts(spec)
    return drift, drift_cs, suffix


@functools.lru_cache(maxsize=None)
def law_parts(spec: str):
    """(drift, drift_cs, drift_rows, suffix) compiled with the reference law ``spec`` inlined.

    The law is recompiled without numba's reference-counting runtime
    (``_nrt=False``): its nine array arguments then cost no atomic reference
    counts per call ((M + 1) calls per drift; perf: the share of
    ``NRT_incref``/``NRT_decref`` fell from 42 % to 29 % of the samples, M = 4). The same parts
    for the same name: memoised, the dispatchers are compiled code, not state. suffix names the law's
    compiled kernels on disk (``jitcache.law_suffix``). Raises ``reference.LawError``
    for a bad name.
    """
    law = resolved_law(spec)
    suffix = law_suffix(spec, law)
    inlined = numba.njit(_nrt=False, error_model="numpy", no_cpython_wrapper=True)(law.py_func)
    rows = specialise(drift_rows_template, suffix, inline=True, reference_law=inlined)
    drift_cs = specialise(drift_cs_template, suffix, inline=True, drift_rows=rows)
    return specialise(drift_template, suffix, drift_cs=drift_cs), drift_cs, rows, suffix


@functools.lru_cache(maxsize=None)
def resolved_law(spec: str):
    """The compiled law ``spec`` (``reference.resolve``, checked once per process; the default as is)."""
    return reference.resolve(spec) if spec != reference.DEFAULT_LAW else reference.flocking


def drift_points_template(sig, same, m, delta, params, tc, ts, oc, os_, dt, prop,
                          xq, cq, sq, fx, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd, soa):
    """prop[q] = X_q + Δt f(X_q) for every sigma point X_q = sig[q] (npts, n), one point at a time:
    the path of a law without a points form (``reference.points_form``).

    tc, ts (npts, M), oc, os_ (npts,): the points' headings' cos/sin; same[q]:
    X_q is the centre (its image is copied). One call per step, compiled
    without numba's reference-counting runtime (``_nrt=False``): the inlined
    drift and the law's calls then cost no atomic reference counts (they were
    a third of the drift's time), and it allocates nothing. xq, cq, sq, fx
    and the nine ``drift_scratch`` arrays are scratch (fx ends as f at the last
    point: ``drift_of``'s one point); soa (``points_rows``, npts) is the points
    form's scratch, unused here. ``drift_cs`` is bound per law (``law_points``).
    """
    n = sig.shape[1]
    for q in range(sig.shape[0]):
        if same[q]:                             # the centre's image, exactly
            for i in range(n):
                prop[q, i] = prop[0, i]
            continue
        for i in range(n):
            xq[i] = sig[q, i]
        for a in range(m):
            cq[a] = tc[q, a]
            sq[a] = ts[q, a]
        drift_cs(xq, m, delta, params, oc[q], os_[q], cq, sq, fx,  # noqa: F821 (bound per law)
                 dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)
        for i in range(n):
            prop[q, i] = xq[i] + dt * fx[i]


@numba.njit(**INLINE)
def points_rows(m, n):
    """Rows of ``drift_points_soa_template``'s scratch (its columns: the points)."""
    return 7 + 7 * m + n


def drift_points_soa_template(sig, same, m, delta, params, tc, ts, oc, os_, dt, prop,
                              xq, cq, sq, fx, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd, soa):
    """``drift_points_template`` through the law's points form (``reference.points_form``):
    structure of arrays, every row of soa (``points_rows``, npts) one quantity at all points,
    so the loops over points carry no dependence and the compiler vectorises them.

    The same arithmetic as ``drift_rows_template`` at each point, so the same bits (tested):
    the kinematic rows (6)-(7), the agent's law (8)-(9) over its M neighbours, each
    neighbour's law (10)-(11) with the agent as its only neighbour, Δt f added to X_q.
    Points with same[q] are computed with whatever their trig rows hold and then replaced
    by the centre's image, as the per-point path does. fx ends as f at point 0 (``drift_of``).
    ``law_at_points`` is bound per law (``law_points``); the drift_scratch arrays but pd
    are unused.
    """
    npts = sig.shape[0]
    n = sig.shape[1]
    k_v, k_p, v_min, rho_min = params[0], params[1], params[2], params[3]
    r_dx, r_dy, r_vn, r_cn, r_sn, r_ndx, r_ndy = 7, 7 + m, 7 + 2 * m, 7 + 3 * m, 7 + 4 * m, 7 + 5 * m, 7 + 6 * m
    r_f = 7 + 7 * m
    for q in range(npts):          # rows 0-2: the agent's v, cos θ, sin θ
        soa[0, q] = sig[q, 2 * m + 1]
        soa[1, q] = oc[q]
        soa[2, q] = os_[q]
    for j in range(m):
        for q in range(npts):
            soa[r_dx + j, q] = sig[q, j]
            soa[r_dy + j, q] = sig[q, m + j]
            soa[r_vn + j, q] = sig[q, 3 * m + 2 + j]
            soa[r_cn + j, q] = tc[q, j]
            soa[r_sn + j, q] = ts[q, j]
            soa[r_ndx + j, q] = -sig[q, j]                   # p_j − p_i
            soa[r_ndy + j, q] = -sig[q, m + j]
    for j in range(m):
        for q in range(npts):
            v = soa[0, q]
            vj = soa[r_vn + j, q]
            soa[r_f + j, q] = v * soa[1, q] - vj * soa[r_cn + j, q]          # (6)
            soa[r_f + m + j, q] = v * soa[2, q] - vj * soa[r_sn + j, q]      # (7)
    if params[4] > 0.5:             # the laws write their rows of f: (8)-(9), then (10)-(11) per neighbour
        law_at_points(soa[1], soa[2], soa[0], soa[r_dx:r_dx + m], soa[r_dy:r_dy + m],  # noqa: F821 (bound per law)
                      soa[r_cn:r_cn + m], soa[r_sn:r_sn + m], soa[r_vn:r_vn + m], delta,
                      k_v, k_p, v_min, rho_min, soa[r_f + 2 * m], soa[r_f + 2 * m + 1])
        for j in range(m):
            pd[0] = delta[j]
            law_at_points(soa[r_cn + j], soa[r_sn + j], soa[r_vn + j], soa[r_ndx + j:r_ndx + j + 1],  # noqa: F821
                          soa[r_ndy + j:r_ndy + j + 1], soa[1:2], soa[2:3], soa[0:1], pd,
                          k_v, k_p, v_min, rho_min, soa[r_f + 2 * m + 2 + j], soa[r_f + 3 * m + 2 + j])
    else:
        for i in range(2 * m, n):
            for q in range(npts):
                soa[r_f + i, q] = 0.0
    if params[6] > 0.5:                                      # fixed speeds: dv = dv_m = 0
        for q in range(npts):
            soa[r_f + 2 * m + 1, q] = 0.0
        for j in range(m):
            for q in range(npts):
                soa[r_f + 3 * m + 2 + j, q] = 0.0
    for i in range(n):              # rows outside: the loop over points reads soa contiguously
        for q in range(npts):
            prop[q, i] = sig[q, i] + dt * soa[r_f + i, q]
    for q in range(1, npts):
        if same[q]:                                          # the centre's image, exactly
            for i in range(n):
                prop[q, i] = prop[0, i]
    for i in range(n):
        fx[i] = soa[r_f + i, 0]


NO_RC = dict(JIT_OPTIONS, _nrt=False)
"""Options of the kernels that must not count references (nor allocate): ``drift_points``."""


@functools.lru_cache(maxsize=None)
def law_points(spec: str):
    """The drift at the sigma points with the reference law ``spec`` (memoised): through the
    law's points form where it has one (``drift_points_soa_template``), else point by point
    (``drift_points_template``). Both take the same arguments and give the same bits."""
    _, drift_cs, suffix = law_drift(spec)
    points = reference.points_form_of(resolved_law(spec))
    if points is None:
        return specialise(drift_points_template, suffix, options=NO_RC, drift_cs=drift_cs)
    at_points = numba.njit(_nrt=False, error_model="numpy", no_cpython_wrapper=True)(points.py_func)
    return specialise(drift_points_soa_template, suffix, options=NO_RC, law_at_points=at_points)


drift = law_drift(reference.DEFAULT_LAW)[0]
"""f(x) of (12) with the default law: ``drift(x, m, delta, params, out, trig)``,
trig (2, M + 1) scratch (``drift_template``)."""


@numba.njit(**JIT_OPTIONS)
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
    # Writable copies: the kernels are compiled for writable arrays only (one
    # specialisation instead of one per read-only flag).
    x = np.array(problem.x0 if x is None else x, dtype=np.float64)
    m, n = problem.m, problem.n
    # The smoother's own compiled drift at one point (no second compiled copy of
    # the drift and the law): its arguments built here, math.cos/sin being the
    # C library's functions the kernels call. The scratch arrays are shared: the
    # compiled call holds the GIL, and they carry nothing between calls.
    heads = x[2 * m:].tolist()
    tc = np.array([[math.cos(t) for t in heads[2:]]])
    ts = np.array([[math.sin(t) for t in heads[2:]]])
    oc, os_ = np.array([math.cos(heads[0])]), np.array([math.sin(heads[0])])
    out = np.empty(n)
    prop, xq, cq, sq, soa = _scratch(m, n)
    law_points(problem.law)(x.reshape(1, n), _NOT_SAME, m, problem.delta.copy(), problem.params.copy(),
                            tc, ts, oc, os_, 0.0, prop, xq, cq, sq, out, *_scratch_law(m), soa)
    return out


_NOT_SAME = np.zeros(1, dtype=np.bool_)


@functools.lru_cache(maxsize=64)
def _scratch(m: int, n: int) -> tuple:
    """drift_points' scratch prop (1, n), xq (n,), cq, sq (M,), soa (``points_rows``, 1) for ``drift_of``."""
    return np.empty((1, n)), np.empty(n), np.empty(m), np.empty(m), np.empty((points_rows(m, n), 1))


@functools.lru_cache(maxsize=64)
def _scratch_law(m: int) -> tuple:
    """``drift_scratch`` in numpy (its compiled form would be one more kernel to build)."""
    return (np.empty(m), np.empty(m), np.empty(m)) + tuple(np.empty(1) for _ in range(6))


def measure_of(problem: Problem, x: np.ndarray | None = None) -> np.ndarray:
    """h(x) as a new array (x defaults to the problem's x0)."""
    x = np.array(problem.x0 if x is None else x, dtype=np.float64)
    out = np.empty(3 * problem.m)
    measure(x, problem.m, out)
    return out


def in_formation(problem: Problem, config: ControllerConfig) -> bool:
    """x0 ∈ F of (63): every distance, relative heading and speed within tolerance.

    Plain Python on floats (once per command; no array temporaries): the same
    IEEE operations as ``measure``, so the same decision.
    """
    x = problem.x0.tolist()
    mu = problem.mu.tolist()
    m = problem.m
    th, v = x[2 * m], x[2 * m + 1]
    for j in range(m):
        if not (abs(math.sqrt(x[j] * x[j] + x[m + j] * x[m + j]) - mu[j]) <= config.eps_r
                and abs((th - x[2 * m + 2 + j]) - mu[m + j]) <= config.eps_theta
                and abs((v - x[3 * m + 2 + j]) - mu[2 * m + j]) <= config.eps_v):
            return False
    return True


def controlled_slice(m: int) -> slice:
    """Indices of the controlled components (θ, v, θ_m, v_m) in the layout."""
    return slice(2 * m, 4 * m + 2)


def noise_schedules(sigma2: np.ndarray, qdiag: np.ndarray, config: ControllerConfig, steps: int,
                    beta: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-step covariance diagonals of the smoothing problem (56)-(59).

    sigma2 (n,) the diagonal of Σ, qdiag (3M,) of Q (``Problem.sigma2``, ``.qdiag``).
    Returns (qk (steps, n), rk (steps + 1, 3M)): qk[k] = Δt Σ e^{β t_k} for
    k = 0..N−1 (Cov ε_k), rk[k] = (λ/Δt) Q⁻¹ e^{β t_k} for k = 1..N (Cov η_k;
    row 0 is unused). β = 0 gives the CUF schedule before its terminal step.
    """
    dt = config.dt
    t = np.arange(steps + 1) * dt
    grow = np.exp(beta * t)
    qk = dt * sigma2[None, :] * grow[:steps, None]
    rk = (config.lam / dt) / qdiag[None, :] * grow[:, None]
    return qk, rk


# ---------- Obstacles (docs/controller.md §11): the augmented state and the clearance rows

def augmented(problem: Problem) -> np.ndarray:
    """x̃_0 of the obstacle model (n + 2,): the paper's x0 and p(0) = (0, 0), exactly."""
    return np.concatenate([problem.x0, [0.0, 0.0]])


@functools.lru_cache(maxsize=64)
def obstacle_constants(config: ControllerConfig, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(sigma2 (4M + 4,), qdiag (4M + 1,)) of the obstacle model, read-only.

    Σ gains two zeros (dp = v e(θ) dt has no noise); Q gains w_o on each of the
    M + 1 obstacle rows, so Cov η of a row is (λ/Δt)/w_o (× e^{βt_k}), (57)/(59).
    """
    sigma2, qdiag, _ = model_constants(config, m)
    sigma2 = np.concatenate([sigma2, [0.0, 0.0]])
    qdiag = np.concatenate([qdiag, np.full(m + 1, config.obstacle_weight)])
    for a in (sigma2, qdiag):
        a.setflags(write=False)
    return sigma2, qdiag


@numba.njit(**JIT_OPTIONS)
def obstacle_rows(x, m, obstacles, margin, out):
    """The obstacle rows of h for one augmented state x (4M + 4,), into out (M + 1,).

    out[0] is the agent's, out[1 + j] neighbour j's (layout order):
    h_j = sqrt(Σ_o φ(d_jo)²), φ(d) = max(0, m_o − d), d_jo = |p_j − c_o| − R_o,
    with p_0 = p, p_{1+j} = p − Δ_j, obstacles (K, 3) rows (c_x, c_y, R_o = r_o + r_robot).
    """
    px = x[4 * m + 2]
    py = x[4 * m + 3]
    for j in range(m + 1):
        qx, qy = px, py
        if j > 0:
            qx = px - x[j - 1]
            qy = py - x[m + j - 1]
        acc = 0.0
        for o in range(obstacles.shape[0]):
            ex = qx - obstacles[o, 0]
            ey = qy - obstacles[o, 1]
            phi = margin - (np.sqrt(ex * ex + ey * ey) - obstacles[o, 2])
            if phi > 0.0:
                acc += phi * phi
        out[j] = np.sqrt(acc)


@numba.njit(cache=True, error_model="numpy")
def obstacle_pair_rows(x, m, obstacles, margin, out):
    """The per-pair obstacle rows for one augmented state x (4M + 4,), into out (K (M + 1),).

    out[j K + o] = φ(d_jo) = max(0, m_o − d_jo), robot j = 0 the agent, 1 + j neighbour j
    (layout order), d_jo as ``obstacle_rows``: Σ_o out[j K + o]² = ``obstacle_rows``' h_j², so
    the cost w_o Σ out² is k_obs (O2) row by row. The iterated smoother's rows (docs/iterated.md).
    """
    kk = obstacles.shape[0]
    px = x[4 * m + 2]
    py = x[4 * m + 3]
    for j in range(m + 1):
        qx, qy = px, py
        if j > 0:
            qx = px - x[j - 1]
            qy = py - x[m + j - 1]
        for o in range(kk):
            ex = qx - obstacles[o, 0]
            ey = qy - obstacles[o, 1]
            out[j * kk + o] = max(0.0, margin - (np.sqrt(ex * ex + ey * ey) - obstacles[o, 2]))


@numba.njit(cache=True, error_model="numpy")
def obstacle_pair_rows_jacobian(x, m, obstacles, margin, out):
    """∂/∂x (K (M + 1), 4M + 4) of ``obstacle_pair_rows`` at x: for φ_jo > 0,
    ∂φ_jo/∂p = −(p_j − c_o)/|p_j − c_o| and, for a neighbour row, ∂φ_jo/∂(Δx_j, Δy_j) its
    negative (p_j = p − Δ_j); zero rows where φ_jo = 0 (the one-sided derivative outside the margin)."""
    for i in range(out.shape[0]):
        for l in range(out.shape[1]):
            out[i, l] = 0.0
    kk = obstacles.shape[0]
    px = x[4 * m + 2]
    py = x[4 * m + 3]
    for j in range(m + 1):
        qx, qy = px, py
        if j > 0:
            qx = px - x[j - 1]
            qy = py - x[m + j - 1]
        for o in range(kk):
            ex = qx - obstacles[o, 0]
            ey = qy - obstacles[o, 1]
            r = np.sqrt(ex * ex + ey * ey)
            if margin - (r - obstacles[o, 2]) > 0.0 and r > 0.0:
                row = j * kk + o
                out[row, 4 * m + 2] = -ex / r
                out[row, 4 * m + 3] = -ey / r
                if j > 0:
                    out[row, j - 1] = ex / r
                    out[row, m + j - 1] = ey / r


def drift_points_obstacle_template(sig, same, m, delta, params, tc, ts, oc, os_, dt, prop,
                                   xq, cq, sq, fx, dx, dy, vnb, pdx, pdy, pc, ps, pv, pd):
    """``drift_points_template`` for the augmented state (npts, 4M + 4): the paper's drift,
    then dp = v e(θ) (the displacement rows). fx, xq (4M + 4,)."""
    n = sig.shape[1]
    for q in range(sig.shape[0]):
        if same[q]:
            for i in range(n):
                prop[q, i] = prop[0, i]
            continue
        for i in range(n):
            xq[i] = sig[q, i]
        for a in range(m):
            cq[a] = tc[q, a]
            sq[a] = ts[q, a]
        drift_cs(xq, m, delta, params, oc[q], os_[q], cq, sq, fx,  # noqa: F821 (bound per law)
                 dx, dy, vnb, pdx, pdy, pc, ps, pv, pd)
        v = xq[2 * m + 1]
        fx[n - 2] = v * oc[q]
        fx[n - 1] = v * os_[q]
        for i in range(n):
            prop[q, i] = xq[i] + dt * fx[i]


@functools.lru_cache(maxsize=None)
def law_points_obstacle(spec: str):
    """``drift_points_obstacle_template`` compiled with the law ``spec`` (memoised; compiled at
    its first call, so a run without obstacles never compiles it)."""
    _, drift_cs, suffix = law_drift(spec)
    return specialise(drift_points_obstacle_template, suffix, options=NO_RC, drift_cs=drift_cs)


def obstacle_ahead(problem: Problem, config: ControllerConfig) -> bool:
    """Whether a sensed obstacle is within reach: CUF's target set is F ∩ {not this} (§11).

    True iff some modelled robot j (the agent and each neighbour), moving straight
    at its current velocity for the longest horizon τ_Nτ, comes within the margin
    m_o of a sensed obstacle: min over the segment p_j + s v_j e(θ_j), 0 ≤ s ≤ τ_Nτ,
    of d_jo < m_o (s = 0 included: k_obs > 0 now). A formed team moves as one body
    at a common velocity, so this is where the reference law takes it.
    """
    if problem.k == 0:
        return False
    x = problem.x0.tolist()
    m = problem.m
    reach = config.taus[-1]
    robots = [(0.0, 0.0, x[2 * m], x[2 * m + 1])]
    robots += [(-x[j], -x[m + j], x[2 * m + 2 + j], x[3 * m + 2 + j]) for j in range(m)]
    for px, py, th, v in robots:
        ux, uy = v * reach * math.cos(th), v * reach * math.sin(th)
        seg2 = ux * ux + uy * uy
        for cx, cy, rad in problem.obstacles.tolist():
            s = 0.0 if seg2 == 0.0 else min(1.0, max(0.0, ((cx - px) * ux + (cy - py) * uy) / seg2))
            if math.hypot(px + s * ux - cx, py + s * uy - cy) - rad < config.obstacle_margin:
                return True
    return False
