"""Corrections: `reference`, `cuf` (Algorithm 1) and `infinite` (Algorithm 2).

``compute_control(view, mode, config)`` is the controller's one entry point,
used by the agent process, the probe, the benchmark and every experiment.

From the smoothed mean x̂_1 the correction is (41)/(42)/(52)

    u_L = (x̂_1 − x) / Δt − f(x),   keep the controlled components (θ, v, θ_m, v_m)

(the matrix factor R⁻¹Bᵀ(BR⁻¹Bᵀ)⁻¹ of (42)/(52) is the selection of those
components, footnote 4). CUF averages x̂_1 uniformly over its horizons, which
averages u_L since u_L is affine in x̂_1.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np

from . import iterated, smoother
from .config import CONTROLLERS, ConfigError, ControllerConfig
from .envelope import Envelope, finite
from .model import (Problem, augmented, build_problem, controlled_slice, drift_of, in_formation, model_constants,
                    noise_schedules, obstacle_ahead, obstacle_constants)
from .reference import DEFAULT_LAW

LINEARISE = {"iterated": 1, "iterated-posterior": 0}   # config.smoother → iterated.ipls_template's linearise
from .view import ControlResult, ExpectedCorrection, LocalView, Neighbor, ViewError


@dataclass(frozen=True)
class Correction:
    """The full correction vector u = (ω, a, ω_1, a_1, …) of (12) and x̂_1.

    u       (2M + 2,) in the model's controlled layout (θ, v, θ_1..θ_M, v_1..v_M).
    x1      (n,) the smoothed (CUF: horizon-averaged) mean x̂_1; (n + 2,) with obstacles
            (the displacement p appended, docs/controller.md §11).
    status  iterated smoothers: "converged", "max_iter", "stalled" or "diverged" (CUF: the
            worst over its horizons); "" for the one-pass unscented smoother.
    iters   iterated smoothers: smoothing passes run (CUF: the most over its
            horizons); -1 for the one-pass smoother.
    noises  "iterated": per horizon the (N_i, n) noises of the returned path (the next
            step's warm start, ``iterated.WarmStart``); () otherwise.
    started "iterated": per horizon whether Gauss–Newton started from the offered warm path.
    """

    u: np.ndarray
    x1: np.ndarray
    status: str = ""
    iters: int = -1
    noises: tuple = ()
    started: tuple = ()


def horizon_spec(mode: str, config: ControllerConfig) -> tuple[int, float, np.ndarray]:
    """(N steps, β, horizon ends) of the smoothing problem of a mode.

    infinite: N = T/Δt with β (58)-(59), no terminal step;
    cuf: N = max τ_i/Δt with β = 0 (56)-(57) and the ends N_i.
    """
    if mode == "infinite":
        return config.horizon_steps, config.beta, np.zeros(0, dtype=np.int64)
    if mode == "cuf":
        ends = np.array(config.tau_steps, dtype=np.int64)
        return int(ends[-1]), 0.0, ends
    raise ValueError(f"mode: no smoother for {mode!r}")


def ut_params(n: int, config: ControllerConfig) -> tuple[float, float, float]:
    """(α, β_ut, κ) for state dimension n; c = α²(n + κ) must be positive."""
    kappa = config.kappa_for(n)
    if config.ut_alpha ** 2 * (n + kappa) <= 0:
        raise ConfigError(f"ut_kappa: α²(n + κ) must be > 0 for n = {n}, got κ = {kappa}")
    return config.ut_alpha, config.ut_beta, kappa


@functools.lru_cache(maxsize=64)
def smoothing_constants(m: int, mode: str, config: ControllerConfig, obstacles: bool = False) -> tuple:
    """(qk, rk, is_end, ends, α, β_ut, κ) of a mode for M neighbours, read-only; obstacles:
    of the obstacle model (n = 4M + 4, 4M + 1 rows; docs/controller.md §11).

    Everything of the smoothing problem that depends on the config and M only
    (the noise schedules (56)-(59), the horizon ends, the UT parameters),
    built once (memoised: the same immutable arrays for every call).
    """
    n = 4 * m + (4 if obstacles else 2)
    steps, beta, ends = horizon_spec(mode, config)
    sigma2, qdiag = obstacle_constants(config, m) if obstacles else model_constants(config, m)[:2]
    qk, rk = noise_schedules(sigma2, qdiag, config, steps, beta)
    is_end = np.zeros(steps + 1, dtype=np.int64)
    is_end[ends] = 1
    for a in (qk, rk, is_end, ends):
        a.setflags(write=False)
    return (qk, rk, is_end, ends) + ut_params(n, config)


def forward(problem: Problem, mode: str, config: ControllerConfig, reuse: bool = False):
    """The forward unscented filter of a mode (fast backend); see ``smoother.forward_template``
    (with obstacles, ``smoother.forward_obstacle_template`` on the augmented state).

    reuse: write into the thread's kept storage (``smoother.ForwardKernel``):
    the result is valid until the thread's next forward pass.
    """
    if problem.k:
        qk, rk, is_end, ends, alpha, ut_beta, kappa = smoothing_constants(problem.m, mode, config, obstacles=True)
        kernel = smoother.law_forward_obstacle(problem.law, terminal=ends.shape[0] > 0)
        return kernel(augmented(problem), problem.m, problem.delta, problem.params, qk, rk, is_end, alpha,
                      ut_beta, kappa, config.terminal_iters, problem.obstacles.copy(), config.obstacle_margin,
                      reuse=reuse), ends
    qk, rk, is_end, ends, alpha, ut_beta, kappa = smoothing_constants(problem.m, mode, config)
    kernel = smoother.law_forward(problem.law, terminal=ends.shape[0] > 0)
    return kernel(problem.x0, problem.m, problem.delta, problem.params, qk, rk,
                  is_end, alpha, ut_beta, kappa, config.terminal_iters, reuse=reuse), ends


def smoothed_first_mean(problem: Problem, mode: str, config: ControllerConfig) -> np.ndarray:
    """x̂_1 = E[x̃_1 | y_1..y_N] (infinite) or its uniform average over horizons (CUF)."""
    if config.backend == "filterpy":
        from .filterpy_backend import smoothed_first_mean as slow
        return slow(problem, mode, config)
    passes, ends = forward(problem, mode, config, reuse=True)
    return smoother.backward_first_mean(*passes, ends)


@functools.lru_cache(maxsize=64)
def iterated_horizons(m: int, mode: str, config: ControllerConfig, k: int = 0) -> tuple:
    """((qk, rk) per horizon, α, β_ut, κ) of the iterated smoother, read-only.

    infinite: one horizon, the schedules (58)-(59); cuf: one per τ_i, N_i
    steps, Cov η_{N_i} = 0 (57) on the formation rows (each horizon is its own
    smoothing problem).

    k > 0: the obstacle model (n = 4M + 4) with K sensed obstacles. The rows are the
    formation rows (15) and K (M + 1) per-pair obstacle rows φ(d_jo)
    (``model.obstacle_pair_rows``), each with the noise (O5) of §11's aggregate rows,
    (λ/Δt)/w_o (× e^{βt_k}): the same cost k_obs. CUF: only the formation rows get the
    terminal zero (57); the obstacle rows keep their noise (docs/controller.md §11.3).
    """
    qk, rk, _, ends, alpha, ut_beta, kappa = smoothing_constants(m, mode, config, obstacles=k > 0)
    if k:
        rk = np.concatenate([rk[:, :3 * m], np.repeat(rk[:, 3 * m:3 * m + 1], k * (m + 1), axis=1)], axis=1)
    if mode == "infinite":
        horizons = ((qk, rk),)
    else:
        horizons = []
        for end in ends:
            q_i = qk[:end].copy()
            r_i = rk[:end + 1].copy()
            r_i[end, :3 * m] = 0.0
            horizons.append((q_i, r_i))
        horizons = tuple(horizons)
    for q_i, r_i in horizons:
        q_i.setflags(write=False)
        r_i.setflags(write=False)
    return horizons, alpha, ut_beta, kappa


def _warm_width(eps: np.ndarray, n: int) -> np.ndarray:
    """A warm start's noises (N_i, n') for a state of n components: the displacement p of the
    obstacle model (the last two) has no noise, so a start kept with or without obstacles fits
    the other by dropping or appending two zero columns."""
    if eps.shape[1] == n:
        return eps
    if eps.shape[1] > n:
        return np.ascontiguousarray(eps[:, :n])
    return np.concatenate([eps, np.zeros((eps.shape[0], n - eps.shape[1]))], axis=1)


def iterated_paths(problem: Problem, mode: str, config: ControllerConfig, warm: tuple = ()) -> list[tuple]:
    """[(path (N_i+1, n), passes, status, residuals, firsts, noises, started), ...] of the iterated
    smoother, one per horizon (``iterated.ipls_template``); warm: per horizon the (N_i, n) noises
    Gauss–Newton may start from (``iterated.WarmStart.initial``), () for the prior path.
    With sensed obstacles ("iterated" only) n = 4M + 4, the augmented state of
    docs/controller.md §11 (``iterated.law_gauss_newton_obstacle``)."""
    if problem.k and config.smoother == "iterated":
        horizons, alpha, ut_beta, kappa = iterated_horizons(problem.m, mode, config, problem.k)
        kernel = iterated.law_gauss_newton_obstacle(problem.law)
        x0, n = augmented(problem), problem.n + 2
        none = np.zeros((0, n))
        obstacles = problem.obstacles.copy()
        return [kernel(x0, problem.m, problem.delta, problem.params, q_i, r_i, alpha, ut_beta, kappa,
                       config.smoother_iters, config.smoother_tol, config.smoother_cost_tol,
                       _warm_width(warm[i], n) if warm else none,
                       obstacles, config.obstacle_margin)
                for i, (q_i, r_i) in enumerate(horizons)]
    horizons, alpha, ut_beta, kappa = iterated_horizons(problem.m, mode, config)
    none = np.zeros((0, problem.n))
    if config.smoother == "iterated":
        kernel = iterated.law_gauss_newton(problem.law)
        return [kernel(problem.x0, problem.m, problem.delta, problem.params, q_i, r_i, alpha, ut_beta, kappa,
                       config.smoother_iters, config.smoother_tol, config.smoother_cost_tol,
                       _warm_width(warm[i], problem.n) if warm else none, np.zeros((0, 3)), 0.0)
                for i, (q_i, r_i) in enumerate(horizons)]
    kernel = iterated.law_kernel(problem.law)
    return [kernel(problem.x0, problem.m, problem.delta, problem.params, q_i, r_i, alpha, ut_beta, kappa,
                   config.smoother_iters, config.smoother_tol, LINEARISE[config.smoother], none)
            for q_i, r_i in horizons]


def iterated_steps(m: int, mode: str, config: ControllerConfig) -> tuple[int, ...]:
    """N_i of each of the iterated smoother's horizons (the shapes of a warm start)."""
    return tuple(q_i.shape[0] for q_i, _ in iterated_horizons(m, mode, config)[0])


def correction(problem: Problem, mode: str, config: ControllerConfig, f0: np.ndarray | None = None,
               warm: tuple = ()) -> Correction:
    """u_L of (41)/(52) for a problem (no formation-set test here); f0: f(x) if known;
    warm: the iterated smoother's warm start (``iterated_paths``)."""
    status, iters, noises, started = "", -1, (), ()
    if config.smoother in LINEARISE:
        if problem.k and config.smoother != "iterated":
            raise ConfigError(f"smoother: smoother={config.smoother} does not take obstacles; "
                              "use smoother=iterated or smoother=unscented")
        runs = iterated_paths(problem, mode, config, warm)
        x1 = np.mean([r[0][1] for r in runs], axis=0)     # Algorithm 1's uniform average
        iters = max(int(r[1]) for r in runs)
        status = iterated.STATUS[max(int(r[2]) for r in runs)]
        noises = tuple(r[5] for r in runs)
        started = tuple(bool(r[6]) for r in runs)
    else:
        x1 = smoothed_first_mean(problem, mode, config)
    u_full = (x1[:problem.n] - problem.x0) / config.dt - (drift_of(problem) if f0 is None else f0)
    return Correction(u=u_full[controlled_slice(problem.m)].copy(), x1=x1, status=status, iters=iters,
                      noises=noises, started=started)


def compute_control(view: LocalView, mode: str, config: ControllerConfig, mpc_state=None,
                    warm: iterated.WarmStart | None = None, t: float | None = None) -> ControlResult:
    """The command of one agent for one control period.

    mode: "reference" (no correction), "cuf" (Algorithm 1; zero correction
    while x ∈ F (63) and no sensed obstacle is within
    reach, docs/controller.md §11), "infinite" (Algorithm 2) or "mpc" (the Fig. 8 baseline).
    The expected neighbour corrections come in the view's order. Raises
    ``ViewError`` for a view the mode cannot use (e.g. no neighbour).
    mpc_state: an ``agents.mpc.MPCController`` held by the caller (mode "mpc"):
    each solve is warm-started from its previous solution, shifted; None solves
    cold. Mode "mpc" reports IPOPT's status and iterations in the result.
    warm: an ``iterated.WarmStart`` held by the caller (``smoother = "iterated"``), t the
    view's time, s: Gauss–Newton starts from the previous step's path, shifted (None: cold).
    """
    start = time.perf_counter()
    if mode not in CONTROLLERS:
        raise ConfigError(f"mode: expected one of {CONTROLLERS}, got {mode!r}")
    if not view.neighbors:
        if mode != "reference":
            raise ViewError(f"neighbors: mode {mode!r} needs at least one observed neighbour")
        return ControlResult(0.0, 0.0, 0.0, 0.0, (), False, (time.perf_counter() - start) * 1e3)
    problem = build_problem(view, config)
    m = problem.m
    f0 = drift_of(problem)
    omega_ref, accel_ref = float(f0[2 * m]), float(f0[2 * m + 1])
    inside = in_formation(problem, config)
    status, iters = "", -1
    if mode == "reference" or (mode == "cuf" and inside and not obstacle_ahead(problem, config)):
        u = np.zeros(2 * m + 2)     # CUF's target set: F, and no sensed obstacle within reach (§11)
        if warm is not None:
            warm.clear()                # no path this step: the next one starts cold
    elif mode == "mpc":
        if problem.k:
            raise ConfigError("mode: the mpc baseline (agents/mpc.py) does not model obstacles; "
                              "choose cuf or infinite")
        if config.reference != DEFAULT_LAW:
            raise ConfigError(f"reference: the mpc baseline writes {DEFAULT_LAW} out symbolically "
                              f"(agents/mpc.py) and cannot use {config.reference}; choose cuf or infinite")
        from . import mpc   # imports casadi: only agents that run the baseline pay for it
        ctl = mpc_state if mpc_state is not None else mpc.MPCController(config)
        u = ctl.correction(problem, config)
        status, iters = ctl.last.status, ctl.last.iters
    else:
        key = (mode, config, problem.ids)
        offer = () if warm is None else warm.initial(key, t, config.dt, iterated_steps(m, mode, config))
        corr = correction(problem, mode, config, f0, offer)
        u, status, iters = corr.u, corr.status, corr.iters
        if warm is not None and corr.noises:
            warm.keep(key, t, corr.noises, corr.started, bool(offer))
        if not np.all(np.isfinite(u)):
            raise FloatingPointError(f"smoother returned a non-finite correction for mode {mode!r}")
        if config.fixed_speed:      # speeds carry no noise and no control (rounding aside)
            u[1] = 0.0
            u[2 + m:] = 0.0
    slot = {nid: j for j, nid in enumerate(problem.ids)}   # the model's (sorted) order
    neighbors = tuple(ExpectedCorrection(nb.id, float(u[2 + slot[nb.id]]), float(u[2 + m + slot[nb.id]]))
                      for nb in view.neighbors)
    return ControlResult(omega_ref, accel_ref, float(u[0]), float(u[1]), neighbors, inside,
                         (time.perf_counter() - start) * 1e3, status, iters)


def warm_up(mode: str, config: ControllerConfig, neighbors: int = 2, mpc=None) -> float:
    """Compute one control of ``mode`` on a dummy view outside F; wall seconds.

    The one warm-up (launcher, batch and agent process): the first smoother
    call compiles the numba kernels (cached on disk afterwards), and MPC builds
    one NLP per neighbour count, so the dummy view has ``neighbors`` neighbours.
    mpc: the ``agents.mpc.MPCConfig`` of mode "mpc" (None: the baseline's default).
    """
    start = time.perf_counter()
    view = LocalView(1.0, tuple(Neighbor(j + 1, (3.0 + 4.0 * j, 1.0 - 3.0 * j), 0.3, 1.2, 5.0)
                                for j in range(max(1, neighbors))))
    state = None
    if mode == "mpc" and mpc is not None:
        from .mpc import MPCController
        state = MPCController(config, mpc)
    compute_control(view, mode, config, state)
    return time.perf_counter() - start



CONTROLLER_FAULTS = (ViewError, FloatingPointError, ValueError, ArithmeticError)
"""What a controller may raise on a view it cannot use (the agent never crashes on them)."""


@dataclass(frozen=True)
class Decision:
    """What one agent decided for one observation.

    result  the command's parts, or None when not even the reference law could use the view;
            its totals always inside the config's actuation limits (``agents.envelope``).
    fault   None, or why ``mode`` failed (it raised, or returned a non-finite number): then
            ``result`` is the reference part only (correction zero) and ``fell_back`` is
            True; with ``result`` None, why nothing could be computed.
    clamped ids of the neighbours observed outside the physical envelope (clamped for the model).
    clipped the totals were clipped to the limits.
    """

    result: ControlResult | None
    fault: str | None = None
    fell_back: bool = False
    clamped: tuple[int, ...] = ()
    clipped: bool = False


class Decider:
    """The one owner of "decide a command, falling back to the reference law".

    Used by the agent process (``agents.process``) and the in-process runner, so both
    answer the same observation with the same command. Holds what one agent keeps
    between steps: its config for each formation's ``use_reference`` (a copy, never
    recompiled), the MPC baseline's warm start (``mpc``: its ``agents.mpc.MPCConfig``,
    None for the baseline's default), the iterated smoother's (``warm``, an
    ``iterated.WarmStart``; None for the other smoothers), and its ``agents.envelope.Envelope`` (the
    neighbours' history): every view passes the envelope before the controller, every
    result is checked finite (else the reference law) and bounded after it.
    """

    def __init__(self, mode: str, config: ControllerConfig, mpc=None) -> None:
        if mode not in CONTROLLERS:
            raise ConfigError(f"mode: expected one of {CONTROLLERS}, got {mode!r}")
        self.mode, self.config = mode, config
        self._configs = {config.use_reference: config}
        self._mpc = None
        self.envelope = Envelope(config)
        self._mpc_config = mpc
        self.warm = iterated.WarmStart() if config.smoother == "iterated" else None

    def config_for(self, use_reference: bool) -> ControllerConfig:
        """The config with the formation's ``use_reference`` (Fig. 9 drops the law)."""
        c = self._configs.get(use_reference)
        if c is None:
            c = self._configs[use_reference] = self.config.replace(use_reference=use_reference)
        return c

    def __call__(self, view: LocalView, use_reference: bool = True, t: float | None = None) -> Decision:
        """Decide for ``view`` (observed at time ``t``, s: the envelope's history; None: none)."""
        config = self.config_for(use_reference)
        view, clamped = self.envelope.admit(view, t)
        try:
            if self.mode == "mpc" and self._mpc is None:
                from .mpc import MPCController
                self._mpc = (MPCController(self.config) if self._mpc_config is None
                             else MPCController(self.config, self._mpc_config))
            result = compute_control(view, self.mode, config, self._mpc, self.warm, t)
            if finite(result):
                return self._bounded(result, view, clamped)
            raise FloatingPointError(f"mode {self.mode!r} returned a non-finite command")
        except CONTROLLER_FAULTS as exc:
            fault = str(exc)
            if self.mode == "reference":
                return Decision(None, fault, clamped=clamped)
        try:
            result = compute_control(view, "reference", config)
        except CONTROLLER_FAULTS as exc2:
            return Decision(None, f"{fault}; the reference law failed too ({exc2})", clamped=clamped)
        if not finite(result):
            return Decision(None, f"{fault}; the reference law returned a non-finite command", clamped=clamped)
        return self._bounded(result, view, clamped, fault)

    def _bounded(self, result: ControlResult, view: LocalView, clamped: tuple[int, ...],
                 fault: str | None = None) -> Decision:
        result, clipped = self.envelope.bound(result, view.own_speed)
        return Decision(result, fault, fell_back=fault is not None, clamped=clamped, clipped=clipped)
