"""The compiled smoother against a plain numpy one: ``python -m experiments.bench.kernel_baseline``.

Times one correction's smoothing (``controller.smoothed_first_mean``, fast
backend: the compiled forward and backward kernels and the Python around them)
against :func:`numpy_first_mean`, a straightforward vectorised-numpy
implementation of the same smoother: the same problem (docs/controller.md §4),
sigma points, square root and terminal projection, written as a textbook
unscented filter and RTS smoother would be (all sigma points at once through
a vectorised drift of the default law, n × n covariance products, gains
G_k = D_{k+1} (P⁻_{k+1})⁻¹ by ``np.linalg.solve``). CUF runs Algorithm 1
literally, one smoother per horizon, where the kernel shares one forward pass
among the horizons; the CUF ratio includes that. The two agree to rounding
(``tests/experiments/test_kernel_baseline.py``: ~1e-8 and below).

Rounds alternate between the kernel and the baseline on the same random
states (``experiments.bench.kernel.scene_views``, the one-correction benchmark's draw), so the ratios are same-run ratios on
a shared, drifting machine; medians are printed. One core: BLAS threads are
limited to 1 before numpy loads.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from agents.config import ControllerConfig  # noqa: E402
from agents.controller import horizon_spec, smoothed_first_mean, smoothing_constants  # noqa: E402
from agents.model import Problem, build_problem  # noqa: E402
from agents.reference import DEFAULT_LAW  # noqa: E402
from agents.smoother import PIVOT_RTOL  # noqa: E402

from .kernel import scene_views  # noqa: E402  (the one draw of the kernel benchmarks)

MODES = ("infinite", "cuf")


# -- the numpy smoother ---------------------------------------------------------------------

def drift_points_np(x: np.ndarray, problem: Problem) -> np.ndarray:
    """f (12) of every row of x (npts, n) with the default law (``reference.flocking``), vectorised."""
    m = problem.m
    k_v, k_p, v_min, rho_min, use_ref, _, fixed = problem.params
    dx, dy = x[:, :m], x[:, m:2 * m]
    th, v = x[:, 2 * m], x[:, 2 * m + 1]
    thn, vn = x[:, 2 * m + 2:3 * m + 2], x[:, 3 * m + 2:]
    c, s = np.cos(th), np.sin(th)
    cn, sn = np.cos(thn), np.sin(thn)
    f = np.zeros_like(x)
    f[:, :m] = v[:, None] * c[:, None] - vn * cn
    f[:, m:2 * m] = v[:, None] * s[:, None] - vn * sn
    if use_ref > 0.5:
        delta2 = problem.delta ** 2
        rho2 = np.maximum(dx * dx + dy * dy, rho_min * rho_min)
        g = 2.0 * (rho2 - delta2) / (rho2 * rho2)
        # the agent: all neighbours
        wx = -(k_v * (v[:, None] * c[:, None] - vn * cn) + k_p * g * dx).sum(axis=1)
        wy = -(k_v * (v[:, None] * s[:, None] - vn * sn) + k_p * g * dy).sum(axis=1)
        f[:, 2 * m + 1] = c * wx + s * wy
        f[:, 2 * m] = (-s * wx + c * wy) / np.maximum(v, v_min)
        # each neighbour, the agent its only neighbour (same ρ: |p_j − p_i| = |p_i − p_j|)
        wxj = -(k_v * (vn * cn - v[:, None] * c[:, None]) - k_p * g * dx)
        wyj = -(k_v * (vn * sn - v[:, None] * s[:, None]) - k_p * g * dy)
        f[:, 3 * m + 2:] = cn * wxj + sn * wyj
        f[:, 2 * m + 2:3 * m + 2] = (-sn * wxj + cn * wyj) / np.maximum(vn, v_min)
    if fixed > 0.5:
        f[:, 2 * m + 1] = 0.0
        f[:, 3 * m + 2:] = 0.0
    return f


def measure_points_np(x: np.ndarray, m: int) -> np.ndarray:
    """h (15) of every row of x (npts, n)."""
    return np.hstack([np.hypot(x[:, :m], x[:, m:2 * m]),
                      x[:, 2 * m, None] - x[:, 2 * m + 2:3 * m + 2],
                      x[:, 2 * m + 1, None] - x[:, 3 * m + 2:]])


class PsdFactor:
    """``smoother.psd_cholesky``'s square root and inverse of a, in numpy.

    Positive definite: ``np.linalg.cholesky`` and ``np.linalg.solve``. Else
    the toolbox's ``schol`` (zero pivots within ±1e-12 · max diag) and the
    pseudo-inverse; indefinite: the projection onto the PSD cone with the
    kernel's eigenvalue cut, its factor and pseudo-inverse.
    """

    def __init__(self, a: np.ndarray) -> None:
        self.a = a
        self.pinv = None
        try:
            self.lower = np.linalg.cholesky(a)
            return
        except np.linalg.LinAlgError:
            pass
        tol = PIVOT_RTOL * np.abs(np.diag(a)).max()
        lower = _schol(a, tol)
        if lower is not None:
            self.lower, self.pinv = lower, np.linalg.pinv(a)
            return
        w, v = np.linalg.eigh(0.5 * (a + a.T))
        cut = max(PIVOT_RTOL * max(w[-1], 0.0), -w[0])
        w = np.where(w > cut, w, 0.0)
        scale = np.divide(1.0, np.sqrt(w), out=np.zeros_like(w), where=w > 0.0)
        wmat = v * scale
        projected = (v * w) @ v.T
        self.lower = _schol(projected, tol)
        if self.lower is None:                  # rounding of the product: PSD by construction
            self.lower = _schol(projected, tol, clamp=True)
        self.pinv = wmat @ wmat.T

    def solve(self, b: np.ndarray) -> np.ndarray:
        return np.linalg.solve(self.a, b) if self.pinv is None else self.pinv @ b


def _schol(a: np.ndarray, tol: float, clamp: bool = False) -> np.ndarray | None:
    """The toolbox's ``schol``: None if indefinite; clamp: a pivot ≤ tol, negative ones included,
    is a zero pivot (for a matrix PSD up to rounding, as the kernel's ``_cholesky_semidefinite`` with floor = ∞)."""
    n = a.shape[0]
    lower = np.zeros_like(a)
    for j in range(n):
        d = a[j, j] - lower[j, :j] @ lower[j, :j]
        if d < -tol and not clamp:
            return None
        if d <= tol:
            continue
        lower[j, j] = np.sqrt(d)
        lower[j + 1:, j] = (a[j + 1:, j] - lower[j + 1:, :j] @ lower[j, :j]) / lower[j, j]
    return lower


def _measure_jacobian_np(x: np.ndarray, m: int) -> np.ndarray:
    n = x.shape[0]
    jac = np.zeros((3 * m, n))
    r = np.hypot(x[:m], x[m:2 * m])
    ok = r > 0.0
    idx = np.arange(m)
    jac[idx, idx] = np.where(ok, x[:m] / np.where(ok, r, 1.0), 0.0)
    jac[idx, m + idx] = np.where(ok, x[m:2 * m] / np.where(ok, r, 1.0), 0.0)
    jac[m + idx, 2 * m] = 1.0
    jac[m + idx, 2 * m + 2 + idx] = -1.0
    jac[2 * m + idx, 2 * m + 1] = 1.0
    jac[2 * m + idx, 3 * m + 2 + idx] = -1.0
    return jac


def _projection_np(start: np.ndarray, lower: np.ndarray, m: int, mu: np.ndarray, iters: int) -> np.ndarray:
    """``smoother.terminal_projection`` in numpy (Newton steps onto h(x) = μ, backtracking)."""
    def res2(x):
        e = measure_points_np(x[None, :], m)[0] - mu
        return float(e @ e), e
    x = start.copy()
    best, _ = res2(x)
    for _ in range(iters):
        if best < 1e-20:
            break
        _, e = res2(x)
        lt_ht = lower.T @ _measure_jacobian_np(x, m).T
        step_full = lower @ (lt_ht @ PsdFactor(lt_ht.T @ lt_ht).solve(-e))
        step, improved = 1.0, False
        for _ls in range(30):
            trial = x + step * step_full
            r, _ = res2(trial)
            if r < best:
                improved = True
                break
            step *= 0.5
        if not improved:
            break
        x, best = trial, r
    return x


def numpy_horizon(problem: Problem, config: ControllerConfig, qk: np.ndarray, rk: np.ndarray,
                  steps: int, terminal: bool, alpha: float, beta: float, kappa: float) -> np.ndarray:
    """x̂_1 of one horizon of ``steps`` steps: the unscented filter, then the RTS mean recursion."""
    n, m = problem.n, problem.m
    mu = problem.mu
    c = alpha * alpha * (n + kappa)
    wm = np.full(2 * n + 1, 0.5 / c)
    wm[0] = (c - n) / c
    wc = wm.copy()
    wc[0] += 1.0 - alpha * alpha + beta
    sc = np.sqrt(c)
    dt = config.dt
    mean, cov = problem.x0.copy(), np.zeros((n, n))
    m_pred, m_filt, cross, pred = [None] * (steps + 1), [mean] * (steps + 1), [None] * (steps + 1), [None] * (steps + 1)
    for k in range(1, steps + 1):
        lower = PsdFactor(cov).lower
        x = np.vstack([mean, mean + sc * lower.T, mean - sc * lower.T])
        y = x + dt * drift_points_np(x, problem)
        mp = wm @ y
        dy = y - mp
        pp = (dy.T * wc) @ dy + np.diag(qk[k - 1])
        cross[k] = ((x - mean).T * wc) @ dy                       # D_k = C[x_{k−1}, x_k]
        fac = PsdFactor(pp)
        m_pred[k], pred[k] = mp, fac
        x2 = np.vstack([mp, mp + sc * fac.lower.T, mp - sc * fac.lower.T])
        z = measure_points_np(x2, m)
        zb = wm @ z
        dz = z - zb
        s0 = (dz.T * wc) @ dz
        cxz = ((x2 - mp).T * wc) @ dz
        if terminal and k == steps:
            end = mp + cxz @ PsdFactor(s0).solve(mu - zb)
            if config.terminal_iters > 0:
                end = _projection_np(end, fac.lower, m, mu, config.terminal_iters)
        s = s0 + np.diag(rk[k])
        gain = np.linalg.solve(s, cxz.T).T
        mean = mp + gain @ (mu - zb)
        cov = pp - gain @ s @ gain.T
        m_filt[k] = mean
    ms = end if terminal else m_filt[steps]
    for k in range(steps - 1, 0, -1):
        g = pred[k + 1].solve(cross[k + 1].T).T                   # G_k = D_{k+1} (P⁻_{k+1})⁻¹
        ms = m_filt[k] + g @ (ms - m_pred[k + 1])
    return ms


def numpy_first_mean(problem: Problem, mode: str, config: ControllerConfig) -> np.ndarray:
    """x̂_1 (infinite) or its average over the CUF horizons (Algorithm 1: one smoother each)."""
    if problem.law != DEFAULT_LAW:
        raise ValueError("the numpy baseline writes the default law out (vectorised); got " + problem.law)
    qk, rk, _, ends, alpha, beta, kappa = smoothing_constants(problem.m, mode, config)
    if mode == "infinite":
        return numpy_horizon(problem, config, qk, rk, qk.shape[0], False, alpha, beta, kappa)
    return np.mean([numpy_horizon(problem, config, qk[:e], rk[:e + 1], int(e), True, alpha, beta, kappa)
                    for e in ends], axis=0)


# -- the benchmark --------------------------------------------------------------------------

def _time(fn, problems, mode, config) -> list[float]:
    out = []
    for p in problems:
        t0 = time.perf_counter()
        fn(p, mode, config)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def headline(states: int = 5, rounds: int = 10) -> dict:
    """The figures of ``python -m experiments.bench --headline``: M = 4 in both modes against the
    numpy baseline (interleaved rounds, medians, ratios) and M = 16's worst mode (kernel alone), ms."""
    config = ControllerConfig()
    out: dict = {"m4": {}}
    problems = [build_problem(v, config) for v in scene_views(4, states, seed=4)]
    for mode in MODES:
        smoothed_first_mean(problems[0], mode, config)
        numpy_first_mean(problems[0], mode, config)
        fast, slow = [], []
        for _ in range(rounds):
            fast += _time(smoothed_first_mean, problems, mode, config)
            slow += _time(numpy_first_mean, problems[:2], mode, config)
        k, b = statistics.median(fast), statistics.median(slow)
        out["m4"][mode] = {"kernel_ms": k, "numpy_ms": b, "ratio": b / k}
    problems = [build_problem(v, config) for v in scene_views(16, max(2, states // 2), seed=16)]
    m16 = {}
    for mode in MODES:
        smoothed_first_mean(problems[0], mode, config)
        m16[mode] = statistics.median([t for _ in range(max(2, rounds // 3))
                                       for t in _time(smoothed_first_mean, problems, mode, config)])
    out["m16"] = m16
    out["m16_ms"] = max(m16.values())
    out["m4_run"] = run_views()
    return out


def run_views(scenario: str = "pentagon-infinite", duration: float = 20.0, every: int = 4) -> dict:
    """The kernel on the M = 4 views a run asks for (no target; docs/benchmarks.md §2.8): every
    ``every``-th step of an in-process episode of ``scenario``, each robot's view; the median ms of
    ``smoothed_first_mean`` and the share of corrections that project a covariance (P⁻) at some step,
    which the random scene views above never do at M = 4."""
    from agents.controller import forward
    from analysis.closedloop import local_view, run_recorded
    from launch import catalog

    plan = catalog.plan(scenario, duration=duration)
    _, rec = run_recorded(plan.scenario, plan.config)
    mode, config = plan.scenario.controller, plan.config
    problems = [build_problem(local_view(rec.states[k], i, None, rec.deltas[k]), config)
                for k in range(0, rec.completed_steps, every) for i in range(rec.states.shape[1])]
    projected = [bool(forward(p, mode, config)[0][6][1:].any()) for p in problems]
    times = _time(smoothed_first_mean, problems, mode, config) + _time(smoothed_first_mean, problems, mode, config)
    return {"scenario": scenario, "mode": mode, "views": len(problems), "kernel_ms": statistics.median(times),
            "projected_share": float(np.mean(projected))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m experiments.bench.kernel_baseline", description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="2,4,8,16", help="neighbour counts M for the kernel (default 2,4,8,16)")
    parser.add_argument("--baseline-sizes", default="4", help="M at which the numpy baseline runs too (default 4)")
    parser.add_argument("--states", type=int, default=5, help="random states per size (default 5)")
    parser.add_argument("--rounds", type=int, default=10, help="rounds over the states (default 10; M >= 8: a third)")
    args = parser.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    with_np = {int(s) for s in args.baseline_sizes.split(",") if s}
    config = ControllerConfig()
    print(f"{'M':>3} {'n':>4} {'mode':>8}  {'kernel ms':>9}  {'numpy ms':>9}  {'ratio':>7}")
    medians: dict[str, list[float]] = {mode: [] for mode in MODES}
    for m in sizes:
        problems = [build_problem(v, config) for v in scene_views(m, args.states, seed=m)]
        rounds = args.rounds if m <= 4 else max(2, args.rounds // 3)
        for mode in MODES:
            horizon_spec(mode, config)
            smoothed_first_mean(problems[0], mode, config)        # compile / load the kernels
            fast, slow = [], []
            for _ in range(rounds):
                fast += _time(smoothed_first_mean, problems, mode, config)
                if m in with_np:
                    slow += _time(numpy_first_mean, problems[:2], mode, config)
            row = f"{m:>3} {4 * m + 2:>4} {mode:>8}  {statistics.median(fast):9.3f}"
            if slow:
                row += f"  {statistics.median(slow):9.2f}  {statistics.median(slow) / statistics.median(fast):6.1f}x"
            medians[mode].append(statistics.median(fast))
            print(row, flush=True)
    if len(sizes) >= 2:
        for mode in MODES:
            slope = np.polyfit(np.log(sizes), np.log(medians[mode]), 1)[0]
            print(f"growth ({mode}, M = {','.join(map(str, sizes))}): time ~ M^{slope:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
