"""MPC baseline of the paper's Fig. 8: each agent alone minimises the cost (43).

Noise-free model (12) (Γ = 0), Euler-discretised with step Δt_mpc (paper: 0.5 s,
"the same time step (0.1 s) … was computationally prohibitive"), horizon T
(paper: 10 s, so N = 20 steps). Decision variables: the agent's own and its
neighbours' corrections u_k = (ω, a, ω_1..ω_M, a_1..a_M) for k = 0..N−1, i.e.
2(M + 1)·N of them (200 for M = 4, the paper's number: single shooting). The
discounted finite-horizon cost (43), Q_t = e^{−βt} Q and R_t = e^{−βt} R with
R = λ diag(σ⁻²) of (24), is summed as

    J(u) = Σ_{k=0}^{N−1} ½ Δt e^{−β t_k} u_kᵀ R u_k  +  Σ_{k=1}^{N} ½ Δt e^{−β t_k} k(x_k)

(state cost as the right-hand Riemann sum of (51), control cost left-hand:
x_0 is given, u_N does not exist). Solved with IPOPT through casadi, exact
Hessian, no bounds (the paper states none). Receding horizon: the first own
control u_0 = (ω, a) is applied; :class:`MPCController` warm-starts the next
solve from the previous solution shifted by one control period.

The drift f of (12) with the reference law inside is written here once in casadi
symbols, formula for formula as ``agents.reference`` and ``agents.model.drift``
(tested against ``drift_of`` to 1e-12): casadi cannot trace numba kernels.

casadi is imported by this module only, so agents that never run MPC never
load it.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import casadi as cs
import numpy as np

from .config import ControllerConfig
from .model import Problem, controlled_slice


@dataclass(frozen=True)
class MPCConfig:
    """Parameters of the MPC baseline (paper, section 5, Fig. 8).

    dt         Euler step of the prediction model, s (paper: 0.5).
    horizon    T, s (paper: 10, as the infinite-horizon smoother).
    tol        IPOPT's convergence tolerance (its default, 1e-8).
    max_iter   IPOPT iteration limit (its default is 3000; a step that needs
               more than this is reported, not hidden: see ``MPCSolution.status``).
    substeps   Euler sub-steps per Δt_mpc in the prediction, the control held
               (zero-order hold, as the world does). 1 is the paper's literal
               Euler discretisation. It is an option because with M = 4 the
               reference law's velocity consensus has gain k_v·M = 4 and
               Euler at 0.5 s sits on its stability edge (1 − 0.5·4 = −1): the
               predicted headings spin up (tens of rad within 10 s from
               ordinary pentagon starts) and IPOPT does not converge.
               Sub-steps keep the 200 decision variables and Δt_mpc = 0.5 s;
               the default 5 predicts at the world's 0.1 s. Evidence and the
               literal variant's convergence: ``analysis.mpc_compare``.
    expand     expand the NLP into casadi SX before IPOPT: a solve for M = 4
               takes ~0.25 s instead of ~0.5 s (the dense 200 × 200 Hessian
               dominates), but building it takes ~15 s once per process and M.
    """

    dt: float = 0.5
    horizon: float = 10.0
    tol: float = 1e-8
    max_iter: int = 500
    substeps: int = 5
    expand: bool = True

    def __post_init__(self) -> None:
        if not (self.dt > 0 and self.horizon > 0):
            raise ValueError("MPCConfig: dt and horizon must be > 0")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError("MPCConfig.substeps: must be an integer >= 1")
        if abs(round(self.horizon / self.dt) * self.dt - self.horizon) > 1e-9 * self.horizon:
            raise ValueError(f"MPCConfig.horizon: {self.horizon} s is not a multiple of dt = {self.dt} s")

    @property
    def steps(self) -> int:
        """N = T / Δt_mpc."""
        return round(self.horizon / self.dt)


DEFAULT_MPC = MPCConfig()


# Symbolic model ---------------------------------------------------------------

def _pair_reference(c, s, v, dx, dy, c_nb, s_nb, v_nb, delta, k_v, k_p, v_min, rho_min):
    """(ω_R, a_R) from one neighbour, any casadi type or float (``reference.pair_reference_law_cs``)."""
    rho2 = cs.fmax(dx * dx + dy * dy, rho_min * rho_min)
    g = 2.0 * (rho2 - delta * delta) / (rho2 * rho2)
    wx = -(k_v * (v * c - v_nb * c_nb) + k_p * g * dx)
    wy = -(k_v * (v * s - v_nb * s_nb) + k_p * g * dy)
    return (-s * wx + c * wy) / cs.fmax(v, v_min), c * wx + s * wy


def drift_sym(x, m: int, delta, params):
    """f(x) of (12) in casadi symbols, same layout and formulas as ``model.drift``.

    x       (n,) casadi SX/MX/DM column, layout (Δx_1..Δx_M, Δy_1..Δy_M, θ, v, θ_1..θ_M, v_1..v_M).
    delta   (M,) nominal distances (numbers or symbols).
    params  ``Problem.params``: (k_v, k_p, v_min, rho_min, use_reference, dt[, fixed_speed]).
    Returns an (n,) column of the same casadi type.
    """
    k_v, k_p, v_min, rho_min, use_ref = (float(p) for p in params[:5])
    fixed_speed = len(params) > 6 and params[6] > 0.5
    dx, dy = [x[j] for j in range(m)], [x[m + j] for j in range(m)]
    th, v = x[2 * m], x[2 * m + 1]
    th_nb = [x[2 * m + 2 + j] for j in range(m)]
    v_nb = [x[3 * m + 2 + j] for j in range(m)]
    c, s = cs.cos(th), cs.sin(th)
    c_nb, s_nb = [cs.cos(t) for t in th_nb], [cs.sin(t) for t in th_nb]
    out_dx = [v * c - v_nb[j] * c_nb[j] for j in range(m)]            # (6)
    out_dy = [v * s - v_nb[j] * s_nb[j] for j in range(m)]            # (7)
    if use_ref > 0.5:
        # Own reference from all neighbours: w = −k_v Σ (q − q_j) − k_p Σ ∇V_j (reference_law_cs).
        wx, wy = 0.0, 0.0
        rho_min2 = rho_min * rho_min
        for j in range(m):
            rho2 = cs.fmax(dx[j] * dx[j] + dy[j] * dy[j], rho_min2)
            g = 2.0 * (rho2 - delta[j] * delta[j]) / (rho2 * rho2)
            wx = wx - (k_v * (v * c - v_nb[j] * c_nb[j]) + k_p * g * dx[j])
            wy = wy - (k_v * (v * s - v_nb[j] * s_nb[j]) + k_p * g * dy[j])
        out_th = [(-s * wx + c * wy) / cs.fmax(v, v_min)]             # (8)
        out_v = [c * wx + s * wy]                                     # (9)
        out_th_nb, out_v_nb = [], []
        for j in range(m):
            # The neighbour's reference with the agent as its only neighbour (Fig. 1).
            wj, aj = _pair_reference(c_nb[j], s_nb[j], v_nb[j], -dx[j], -dy[j], c, s, v,
                                     delta[j], k_v, k_p, v_min, rho_min)
            out_th_nb.append(wj)                                      # (10)
            out_v_nb.append(aj)                                       # (11)
    else:
        out_th, out_v, out_th_nb, out_v_nb = [0.0], [0.0], [0.0] * m, [0.0] * m
    if fixed_speed:
        out_v, out_v_nb = [0.0], [0.0] * m
    return cs.vertcat(*out_dx, *out_dy, *out_th, *out_v, *out_th_nb, *out_v_nb)


def measure_sym(x, m: int):
    """h(x) of (15) in casadi symbols (``model.measure``)."""
    th, v = x[2 * m], x[2 * m + 1]
    r = [cs.sqrt(x[j] * x[j] + x[m + j] * x[m + j]) for j in range(m)]
    return cs.vertcat(*r, *[th - x[2 * m + 2 + j] for j in range(m)],
                      *[v - x[3 * m + 2 + j] for j in range(m)])


# The NLP -----------------------------------------------------------------------

@dataclass(frozen=True)
class MPCSolution:
    """One solve of (43).

    u         (2M + 2, N) corrections over the horizon, rows in the controlled
              layout (ω, a, ω_1..ω_M, a_1..a_M); u[:, 0] is applied.
    x         (n, N + 1) the predicted noise-free trajectory, x[:, 0] = x0.
    cost      J(u) of the module docstring.
    status    IPOPT's return status (e.g. "Solve_Succeeded").
    success   casadi's success flag.
    iters     IPOPT iterations.
    solve_ms  wall time of the solve, ms (the NLP's construction is cached).
    """

    u: np.ndarray
    x: np.ndarray
    cost: float
    status: str
    success: bool
    iters: int
    solve_ms: float


@dataclass(frozen=True)
class _NLP:
    solver: cs.Function
    rollout: cs.Function      # (w, p) -> (cost, x trajectory)
    free: np.ndarray          # indices of controlled components that are decision variables
    nu: int                   # 2M + 2


@functools.lru_cache(maxsize=16)
def _build(m: int, params: tuple[float, ...], sigma2: tuple[float, ...], qdiag: tuple[float, ...],
           lam: float, beta: float, mpc: MPCConfig) -> _NLP:
    """The casadi NLP for M neighbours; x0 and δ are its parameters.

    One control interval (its Euler sub-steps and its discounted stage cost) is
    an SX function; the horizon calls it N times on MX symbols (built in ~2 s
    for M = 4; ``MPCConfig.expand`` then trades build time for solve time).
    Cached: building is a pure function of these arguments and costs more
    than a solve.
    """
    n, nu, steps, h = 4 * m + 2, 2 * m + 2, mpc.steps, mpc.dt
    sig_u = np.asarray(sigma2)[controlled_slice(m)]
    # A component with σ² = 0 (fixed speed) has R = ∞ in (24): its correction is 0.
    free = np.flatnonzero(sig_u > 0)
    r_diag = lam / sig_u[free]
    q = np.asarray(qdiag)

    xs, us = cs.SX.sym("x", n), cs.SX.sym("u", free.size)
    ds, ks = cs.SX.sym("delta", m), cs.SX.sym("k")
    delta = [ds[j] for j in range(m)]
    bu = cs.SX.zeros(n)
    for i, c in enumerate(free):
        bu[2 * m + int(c)] = us[i]
    x = xs
    for _ in range(mpc.substeps):                                     # Euler step(s) of (12), Γ = 0
        x = x + (h / mpc.substeps) * (drift_sym(x, m, delta, params) + bu)
    e = measure_sym(x, m) - cs.vertcat(ds, cs.DM.zeros(2 * m))
    # ½Δt e^{−βt_k} u_kᵀRu_k + ½Δt e^{−βt_{k+1}} k(x_{k+1}) of (43)
    stage = 0.5 * h * (cs.exp(-beta * ks * h) * cs.dot(us * r_diag, us)
                       + cs.exp(-beta * (ks + 1) * h) * cs.dot(e * q, e))
    step = cs.Function("mpc_step", [xs, us, ds, ks], [x, stage])

    w = cs.MX.sym("w", free.size, steps)
    p = cs.MX.sym("p", n + m)
    x, cost, traj = p[:n], 0, [p[:n]]
    for k in range(steps):
        x, stage_k = step(x, w[:, k], p[n:], k)
        cost += stage_k
        traj.append(x)
    wv = cs.vec(w)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": mpc.tol, "ipopt.max_iter": mpc.max_iter, "expand": mpc.expand}
    solver = cs.nlpsol("mpc", "ipopt", {"x": wv, "p": p, "f": cost}, opts)
    rollout = cs.Function("mpc_rollout", [wv, p], [cost, cs.horzcat(*traj)])
    return _NLP(solver, rollout, free, nu)


def nlp_for(problem: Problem, config: ControllerConfig, mpc: MPCConfig = DEFAULT_MPC) -> _NLP:
    """The (cached) NLP of a problem's size and constants."""
    return _build(problem.m, tuple(float(v) for v in problem.params),
                  tuple(float(v) for v in problem.sigma2), tuple(float(v) for v in problem.qdiag),
                  float(config.lam), float(config.beta), mpc)


def _param(problem: Problem) -> np.ndarray:
    return np.concatenate([problem.x0, problem.delta])


def solve(problem: Problem, config: ControllerConfig, mpc: MPCConfig = DEFAULT_MPC,
          warm: np.ndarray | None = None) -> MPCSolution:
    """Minimise (43) from the problem's x0; warm (2M + 2, N) is the initial guess (default 0)."""
    nlp = nlp_for(problem, config, mpc)
    steps = mpc.steps
    w0 = np.zeros((nlp.free.size, steps)) if warm is None else np.asarray(warm, dtype=float)[nlp.free]
    p = _param(problem)
    start = time.perf_counter()
    res = nlp.solver(x0=w0.reshape(-1, order="F"), p=p)
    solve_ms = (time.perf_counter() - start) * 1e3
    stats = nlp.solver.stats()
    wopt = np.array(res["x"]).ravel()
    cost, traj = nlp.rollout(wopt, p)
    u = np.zeros((nlp.nu, steps))
    u[nlp.free] = wopt.reshape(nlp.free.size, steps, order="F")
    return MPCSolution(u=u, x=np.array(traj), cost=float(cost), status=str(stats["return_status"]),
                       success=bool(stats["success"]), iters=int(stats["iter_count"]), solve_ms=solve_ms)


def optimality(problem: Problem, config: ControllerConfig, sol: MPCSolution,
               mpc: MPCConfig = DEFAULT_MPC) -> tuple[float, float]:
    """(‖∇J‖_∞, smallest Hessian eigenvalue) at a solution: first- and second-order KKT
    conditions of the unconstrained NLP (no constraints, no bounds)."""
    nlp = nlp_for(problem, config, mpc)
    w = sol.u[nlp.free].reshape(-1, order="F")
    p = _param(problem)
    ws, ps = cs.MX.sym("w", w.size), cs.MX.sym("p", p.size)
    cost = nlp.rollout(ws, ps)[0]
    hess, grad = cs.hessian(cost, ws)
    g, hmat = (np.array(v) for v in cs.Function("mpc_kkt", [ws, ps], [grad, hess])(w, p))
    g = g.ravel()
    return float(np.max(np.abs(g))), float(np.linalg.eigvalsh(0.5 * (hmat + hmat.T))[0])


def first_control(problem: Problem, config: ControllerConfig, mpc: MPCConfig = DEFAULT_MPC,
                  warm: np.ndarray | None = None) -> np.ndarray:
    """u_0 (2M + 2,) of a solve, the correction of mode "mpc" (cold start by default)."""
    return solve(problem, config, mpc, warm).u[:, 0].copy()


def shift(u: np.ndarray, period: float, mpc: MPCConfig = DEFAULT_MPC) -> np.ndarray:
    """A previous solution (2M + 2, N) moved on by one control period.

    The corrections are piecewise constant over Δt_mpc; moving the grid by a
    fraction s = period / Δt_mpc blends each interval with its successor
    (exact in the interval's mean), the last interval repeated. s = 1 is the
    classic shift by one step. (ω, a) are frame-invariant, so the change of the
    agent's body frame between two solves needs no transformation.
    """
    s = period / mpc.dt
    whole, frac = int(np.floor(s)), s - np.floor(s)
    ext = np.concatenate([u, np.repeat(u[:, -1:], whole + 2, axis=1)], axis=1)
    n = u.shape[1]
    return (1.0 - frac) * ext[:, whole:whole + n] + frac * ext[:, whole + 1:whole + 1 + n]


class MPCController:
    """Receding-horizon MPC of one agent, warm-started from its previous solution.

    The one stateful piece of the baseline, held by its caller (a closed loop or
    an experiment), never by the module. The warm start is dropped when the set
    of neighbours changes.
    """

    def __init__(self, config: ControllerConfig, mpc: MPCConfig = DEFAULT_MPC, period: float | None = None):
        self.config = config
        self.mpc = mpc
        self.period = config.dt if period is None else period
        self._prev: tuple[tuple[int, ...], np.ndarray] | None = None
        self.last: MPCSolution | None = None

    def correction(self, problem: Problem, config: ControllerConfig | None = None) -> np.ndarray:
        """u_0 (2M + 2,) for this problem; remembers the solution for the next call.
        config: this step's config (default the controller's own), e.g. after a
        formation update dropped the reference law."""
        warm = None
        if self._prev is not None and self._prev[0] == problem.ids:
            warm = shift(self._prev[1], self.period, self.mpc)
        sol = solve(problem, config or self.config, self.mpc, warm)
        self._prev = (problem.ids, sol.u)
        self.last = sol
        return sol.u[:, 0].copy()
