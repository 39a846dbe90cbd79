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

from . import smoother
from .config import CONTROLLERS, ConfigError, ControllerConfig
from .model import (Problem, build_problem, controlled_slice, drift_of, in_formation, model_constants,
                    noise_schedules)
from .reference import DEFAULT_LAW
from .view import ControlResult, ExpectedCorrection, LocalView, Neighbor, ViewError


@dataclass(frozen=True)
class Correction:
    """The full correction vector u = (ω, a, ω_1, a_1, …) of (12) and x̂_1.

    u   (2M + 2,) in the model's controlled layout (θ, v, θ_1..θ_M, v_1..v_M).
    x1  (n,) the smoothed (CUF: horizon-averaged) mean x̂_1.
    """

    u: np.ndarray
    x1: np.ndarray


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
def smoothing_constants(m: int, mode: str, config: ControllerConfig) -> tuple:
    """(qk, rk, is_end, ends, α, β_ut, κ) of a mode for M neighbours, read-only.

    Everything of the smoothing problem that depends on the config and M only
    (the noise schedules (56)-(59), the horizon ends, the UT parameters),
    built once (memoised: the same immutable arrays for every call).
    """
    n = 4 * m + 2
    steps, beta, ends = horizon_spec(mode, config)
    sigma2, qdiag, _ = model_constants(config, m)
    qk, rk = noise_schedules(sigma2, qdiag, config, steps, beta)
    is_end = np.zeros(steps + 1, dtype=np.int64)
    is_end[ends] = 1
    for a in (qk, rk, is_end, ends):
        a.setflags(write=False)
    return (qk, rk, is_end, ends) + ut_params(n, config)


def forward(problem: Problem, mode: str, config: ControllerConfig, reuse: bool = False):
    """The forward unscented filter of a mode (fast backend); see ``smoother.forward_template``.

    reuse: write into the thread's kept storage (``smoother.ForwardKernel``):
    the result is valid until the thread's next forward pass.
    """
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


def correction(problem: Problem, mode: str, config: ControllerConfig, f0: np.ndarray | None = None) -> Correction:
    """u_L of (41)/(52) for a problem (no formation-set test here); f0: f(x) if known."""
    x1 = smoothed_first_mean(problem, mode, config)
    u_full = (x1 - problem.x0) / config.dt - (drift_of(problem) if f0 is None else f0)
    return Correction(u=u_full[controlled_slice(problem.m)].copy(), x1=x1)


def compute_control(view: LocalView, mode: str, config: ControllerConfig, mpc_state=None) -> ControlResult:
    """The command of one agent for one control period.

    mode: "reference" (no correction), "cuf" (Algorithm 1; zero correction
    while x ∈ F (63)), "infinite" (Algorithm 2) or "mpc" (the Fig. 8 baseline).
    The expected neighbour corrections come in the view's order. Raises
    ``ViewError`` for a view the mode cannot use (e.g. no neighbour).
    mpc_state: an ``agents.mpc.MPCController`` held by the caller (mode "mpc"):
    each solve is warm-started from its previous solution, shifted; None solves
    cold. Mode "mpc" reports IPOPT's status and iterations in the result.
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
    if mode == "reference" or (mode == "cuf" and inside):
        u = np.zeros(2 * m + 2)
    elif mode == "mpc":
        if config.reference != DEFAULT_LAW:
            raise ConfigError(f"reference: the mpc baseline writes {DEFAULT_LAW} out symbolically "
                              f"(agents/mpc.py) and cannot use {config.reference}; choose cuf or infinite")
        from . import mpc   # imports casadi: only agents that run the baseline pay for it
        ctl = mpc_state if mpc_state is not None else mpc.MPCController(config)
        u = ctl.correction(problem, config)
        status, iters = ctl.last.status, ctl.last.iters
    else:
        u = correction(problem, mode, config, f0).u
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


def warm_up(mode: str, config: ControllerConfig, neighbors: int = 2) -> float:
    """Compute one control of ``mode`` on a dummy view outside F; wall seconds.

    The one warm-up (launcher, batch and agent process): the first smoother
    call compiles the numba kernels (cached on disk afterwards), and MPC builds
    one NLP per neighbour count, so the dummy view has ``neighbors`` neighbours.
    """
    start = time.perf_counter()
    view = LocalView(1.0, tuple(Neighbor(j + 1, (3.0 + 4.0 * j, 1.0 - 3.0 * j), 0.3, 1.2, 5.0)
                                for j in range(max(1, neighbors))))
    compute_control(view, mode, config)
    return time.perf_counter() - start



CONTROLLER_FAULTS = (ViewError, FloatingPointError, ValueError, ArithmeticError)
"""What a controller may raise on a view it cannot use (the agent never crashes on them)."""


@dataclass(frozen=True)
class Decision:
    """What one agent decided for one observation.

    result  the command's parts, or None when not even the reference law could use the view.
    fault   None, or why ``mode`` failed: then ``result`` is the reference part only
            (correction zero) and ``fell_back`` is True; with ``result`` None, why nothing
            could be computed.
    """

    result: ControlResult | None
    fault: str | None = None
    fell_back: bool = False


class Decider:
    """The one owner of "decide a command, falling back to the reference law".

    Used by the agent process (``agents.node``) and the in-process runner, so both
    answer the same observation with the same command. Holds what one agent keeps
    between steps: its config for each formation's ``use_reference`` (a copy, never
    recompiled) and the MPC baseline's warm start.
    """

    def __init__(self, mode: str, config: ControllerConfig) -> None:
        if mode not in CONTROLLERS:
            raise ConfigError(f"mode: expected one of {CONTROLLERS}, got {mode!r}")
        self.mode, self.config = mode, config
        self._configs = {config.use_reference: config}
        self._mpc = None

    def config_for(self, use_reference: bool) -> ControllerConfig:
        """The config with the formation's ``use_reference`` (Fig. 9 drops the law)."""
        c = self._configs.get(use_reference)
        if c is None:
            c = self._configs[use_reference] = self.config.replace(use_reference=use_reference)
        return c

    def __call__(self, view: LocalView, use_reference: bool = True) -> Decision:
        config = self.config_for(use_reference)
        try:
            if self.mode == "mpc" and self._mpc is None:
                from .mpc import MPCController
                self._mpc = MPCController(self.config)
            return Decision(compute_control(view, self.mode, config, self._mpc))
        except CONTROLLER_FAULTS as exc:
            fault = str(exc)
            if self.mode == "reference":
                return Decision(None, fault)
        try:
            return Decision(compute_control(view, "reference", config), fault, fell_back=True)
        except CONTROLLER_FAULTS as exc2:
            return Decision(None, f"{fault}; the reference law failed too ({exc2})")
