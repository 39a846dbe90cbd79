"""Tempered sequential Monte Carlo estimate of the path-integral control (52), far from formation.

(52) needs E_P{x̃_1} under the path posterior (53) of the infinite-horizon
model (49)-(51): x̃_{k+1} = x̃_k + Δt f(x̃_k) + ε_k, ε_k ~ N(0, Δt Σ e^{βt_k}),
density ∝ N(ε) · exp(−S), S = Σ_{k=1}^{N} e^{−βt_k} Δt/(2λ) k(x̃_k) (the same
discretisation as the smoother and ``analysis.pi_montecarlo``). At λ = 1 and a
formation error of metres S is in the thousands on prior paths: plain Monte
Carlo (``pi_montecarlo``) has an ESS of 1 and the smoother-feedback proposal
(``pi_importance``) collapses too. This estimator is built to work there:

1. **Whitened path variables.** z (N, d) with ε_k = s_k ⊙ z_k on the d noisy
   components (s_k = √(Δt σ² e^{βt_k})); the target is
   log π(z) = −½|z|² − S(x(z)), x(z) the Euler roll-out (deterministic).
2. **Most likely path and its Laplace Gaussian.** Levenberg–Marquardt on the
   residual r(z) = (z, c_k ⊙ (h(x_k) − μ)), c_k² = e^{−βt_k} Δt q / λ, with
   the exact chain-rule Jacobian of the roll-out (∂f/∂x, ∂h/∂x by central
   differences, 1e-6); q(z) = N(z*, (JᵀJ)⁻¹) at the optimum z*.
3. **Tempering** π_t ∝ q^{1−t} π^t, t: 0 → 1, each increment chosen so that the
   incremental weights keep an ESS of half the particles (bisection),
   followed by systematic resampling and ``moves`` preconditioned
   Crank–Nicolson moves z' = z* + ρ (z − z*) + √(1−ρ²) ξ, ξ ~ q − z*, which are
   reversible with respect to q, accepted with probability
   min(1, exp(t (ℓ(z') − ℓ(z)))), ℓ = log π − log q: each move leaves π_t
   invariant (Cotter, Roberts, Stuart & White 2013; the SMC sampler of
   Del Moral, Doucet & Jasra 2006). ρ adapts to an acceptance near 0.3.
4. **Estimate** u = E_π[s_0 ⊙ z_0] / Δt on the controlled components (since
   x̃_1 = x + Δt f(x) + ε_0). Honest errors come from independent runs
   (different seeds): their standard error of the mean.

The Laplace Gaussian only makes the bridge short; the estimate is that of π
whatever q is (a poor q shows as many temperatures and a spread between runs).
Validated in ``validate`` against a linear-Gaussian closed form (the
Kalman smoother is then the exact posterior mean) and against plain Monte
Carlo near formation; ``python -m analysis.pi_smc --help`` runs the checks and
the far-state study (``analysis.far_states``).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

Rows = Callable[[np.ndarray], np.ndarray]     # (P, n) -> (P, n) or (P, p)


@dataclass(frozen=True)
class PathModel:
    """One fixed-interval path problem in the whitened variables (module docstring).

    x0 (n,); drift (P, n) → (P, n) f of (12); measure (P, n) → (P, p) h of (15);
    mu (p,), qdiag (p,) μ and the diagonal of Q; sigma2 (n,) the diagonal of Σ;
    controlled (nc,) indices of u's components; dt, steps, beta, lam.
    """

    x0: np.ndarray
    drift: Rows
    measure: Rows
    mu: np.ndarray
    qdiag: np.ndarray
    sigma2: np.ndarray
    controlled: np.ndarray
    dt: float
    steps: int
    beta: float
    lam: float

    @property
    def noisy(self) -> np.ndarray:
        return np.flatnonzero(self.sigma2 > 0)

    def scales(self) -> np.ndarray:
        """s (N, d): the standard deviations of ε_k on the noisy components, (49)."""
        t = np.arange(self.steps) * self.dt
        return np.sqrt(self.dt * self.sigma2[self.noisy][None, :] * np.exp(self.beta * t)[:, None])

    def weights(self) -> np.ndarray:
        """c² (N, p): e^{−βt_k} Δt q / λ for k = 1..N, the precision of (h − μ) in S."""
        t = np.arange(1, self.steps + 1) * self.dt
        return np.exp(-self.beta * t)[:, None] * self.dt * self.qdiag[None, :] / self.lam

    def rollout(self, z: np.ndarray) -> np.ndarray:
        """x (P, N+1, n) of whitened noises z (P, N, d)."""
        s = self.scales()
        noisy = self.noisy
        p = z.shape[0]
        x = np.empty((p, self.steps + 1, self.x0.size))
        x[:, 0] = self.x0
        for k in range(self.steps):
            nxt = x[:, k] + self.dt * self.drift(x[:, k])
            nxt[:, noisy] += s[k] * z[:, k]
            x[:, k + 1] = nxt
        return x

    def log_target(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(log π(z) (P,) up to a constant, x (P, N+1, n))."""
        x = self.rollout(z)
        p, n1, n = x.shape
        h = self.measure(x[:, 1:].reshape(-1, n)).reshape(p, n1 - 1, -1)
        cost = 0.5 * np.sum(self.weights()[None] * (h - self.mu) ** 2, axis=(1, 2))
        return -0.5 * np.sum(z * z, axis=(1, 2)) - cost, x


def _fd_jacobian(fn: Rows, x: np.ndarray, step: float = 1e-6) -> np.ndarray:
    """∂fn/∂x (K, m, n) at rows x (K, n) by central differences, one vectorised call."""
    k, n = x.shape
    eye = np.eye(n) * step
    plus = (x[:, None, :] + eye[None]).reshape(-1, n)
    minus = (x[:, None, :] - eye[None]).reshape(-1, n)
    both = fn(np.ascontiguousarray(np.concatenate([plus, minus])))
    fp, fm = both[:k * n].reshape(k, n, -1), both[k * n:].reshape(k, n, -1)
    return np.transpose((fp - fm) / (2 * step), (0, 2, 1))


def residual(model: PathModel, z: np.ndarray) -> np.ndarray:
    """r(z) (D + N p,) of the module docstring, z (N, d)."""
    x = model.rollout(z[None])[0]
    h = model.measure(np.ascontiguousarray(x[1:]))
    return np.concatenate([z.ravel(), (np.sqrt(model.weights()) * (h - model.mu)).ravel()])


def residual_and_jacobian(model: PathModel, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(r(z) (D + N p,), J_b (N p, D)) with J = ∂r/∂z = [I; J_b] (z (N, d), D = N d): the
    state-cost rows, chain rule through the roll-out (∂x_{k+1}/∂z = (I + Δt ∂f/∂x) ∂x_k/∂z + S_k)."""
    n_steps, d = z.shape
    x = model.rollout(z[None])[0]
    n = x.shape[1]
    s = model.scales()
    c = np.sqrt(model.weights())
    h = model.measure(np.ascontiguousarray(x[1:]))
    jf = _fd_jacobian(model.drift, np.ascontiguousarray(x[:-1]))           # (N, n, n)
    jh = _fd_jacobian(model.measure, np.ascontiguousarray(x[1:]))          # (N, p, n)
    p = h.shape[1]
    big = n_steps * d
    jb = np.zeros((n_steps * p, big))
    sens = np.zeros((n, big))                                               # ∂x_k/∂z
    noisy = model.noisy
    for k in range(n_steps):
        sens = sens + model.dt * (jf[k] @ sens)
        sens[noisy, k * d:(k + 1) * d] += np.diag(s[k])
        jb[k * p:(k + 1) * p, :(k + 1) * d] = c[k][:, None] * (jh[k] @ sens[:, :(k + 1) * d])
    r = np.concatenate([z.ravel(), (c * (h - model.mu)).ravel()])
    return r, jb


@dataclass(frozen=True)
class Laplace:
    """The most likely path z* (N, d), the Cholesky factor of JᵀJ there, LM iterations, cost ½|r|²."""

    z: np.ndarray
    chol: np.ndarray
    iters: int
    cost: float


def most_likely_path(model: PathModel, z0: np.ndarray | None = None, max_iter: int = 300,
                     rtol: float = 1e-11, factor: bool = True) -> Laplace:
    """Levenberg–Marquardt on ½|r(z)|² from z0 (default 0: the prior's mean path, independent
    of any smoother) (Nocedal & Wright 10.3), then the factor of the Gauss–Newton Hessian JᵀJ
    (factor False: chol None, for a caller that needs only the mode; near obstacles at λ = 1
    JᵀJ + I reaches 10²² and its factor fails in floating point)."""
    d = model.noisy.size
    z = np.zeros((model.steps, d)) if z0 is None else z0.copy()
    big = z.size
    r, jb = residual_and_jacobian(model, z)
    cost = 0.5 * r @ r
    nu = 1e-3
    it = 0
    for it in range(1, max_iter + 1):
        a = jb.T @ jb
        a[np.diag_indices(big)] += 1.0
        g = z.ravel() + jb.T @ r[big:]
        diag = np.diag(a).copy()
        accepted = False
        while nu <= 1e12:
            step = np.linalg.solve(a + nu * np.diag(diag), -g)
            zt = z + step.reshape(z.shape)
            rt = residual(model, zt)
            ct = 0.5 * rt @ rt
            if ct < cost:
                nu = max(nu / 5, 1e-12)
                accepted = True
                break
            nu *= 4
        if not accepted:
            break
        done = cost - ct < rtol * max(cost, 1.0)
        z, cost = zt, ct
        r, jb = residual_and_jacobian(model, z)
        if done:
            break
    if not factor:
        return Laplace(z=z, chol=None, iters=it, cost=float(cost))
    a = jb.T @ jb
    a[np.diag_indices(big)] += 1.0
    return Laplace(z=z, chol=np.linalg.cholesky(a), iters=it, cost=float(cost))


def _solve_upper(chol: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """L⁻ᵀ ξ for rows ξ (P, D): samples of N(0, (L Lᵀ)⁻¹)."""
    from scipy.linalg import solve_triangular
    return solve_triangular(chol, xi.T, lower=True, trans="T").T


def _systematic(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    p = w.size
    u = (rng.random() + np.arange(p)) / p
    return np.minimum(np.searchsorted(np.cumsum(w / w.sum()), u), p - 1)


@dataclass(frozen=True)
class SMCResult:
    """One SMC run: u (nc,) the estimate of (52); temperatures; mean acceptance; seconds."""

    u: np.ndarray
    temperatures: int
    acceptance: float
    final_ess: float
    seconds: float


def smc_run(model: PathModel, lap: Laplace, particles: int, moves: int, rng: np.random.Generator) -> SMCResult:
    """One tempered SMC run from q = N(z*, (JᵀJ)⁻¹) to π (module docstring, steps 3-4)."""
    t0 = time.perf_counter()
    shape = lap.z.shape
    big = lap.z.size
    zstar = lap.z.ravel()
    a = lap.chol @ lap.chol.T

    def ell(zf):
        lp, _ = model.log_target(zf.reshape((-1,) + shape))
        dz = zf - zstar
        return lp + 0.5 * np.einsum("pi,ij,pj->p", dz, a, dz)

    z = zstar + _solve_upper(lap.chol, rng.standard_normal((particles, big)))
    l_z = ell(z)
    temp, temps, acc_all, rho = 0.0, 0, [], 0.5
    while temp < 1.0:
        inc = l_z - l_z.max()

        def ess_at(dt_):
            w = np.exp(dt_ * inc)
            return w.sum() ** 2 / np.sum(w * w)
        hi = 1.0 - temp
        if ess_at(hi) >= 0.5 * particles:
            step = hi
        else:
            lo = 0.0
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                if ess_at(mid) >= 0.5 * particles:
                    lo = mid
                else:
                    hi = mid
            step = max(lo, 1e-12)
        temp = min(1.0, temp + step)
        temps += 1
        idx = _systematic(np.exp(step * inc), rng)
        z, l_z = z[idx], l_z[idx]
        for _ in range(moves):
            xi = _solve_upper(lap.chol, rng.standard_normal((particles, big)))
            zp = zstar + rho * (z - zstar) + math.sqrt(1 - rho * rho) * xi
            l_p = ell(zp)
            accept = np.log(rng.random(particles)) < temp * (l_p - l_z)
            z[accept], l_z[accept] = zp[accept], l_p[accept]
            rate = float(accept.mean())
            acc_all.append(rate)
            rho = min(0.999, max(0.0, rho + (0.1 if rate < 0.2 else (-0.1 if rate > 0.45 else 0.0))))
        if temps > 500:
            raise RuntimeError("pi_smc: more than 500 temperatures; the Laplace bridge is too long")
    s0 = model.scales()[0]
    eps0 = np.zeros((particles, model.x0.size))
    eps0[:, model.noisy] = z.reshape((-1,) + shape)[:, 0] * s0
    u = eps0[:, model.controlled].mean(axis=0) / model.dt
    return SMCResult(u=u, temperatures=temps, acceptance=float(np.mean(acc_all)) if acc_all else 1.0,
                     final_ess=float(particles), seconds=time.perf_counter() - t0)


@dataclass(frozen=True)
class SMCEstimate:
    """Independent SMC runs of one state: u (nc,) their mean, se (nc,) its standard error."""

    u: np.ndarray
    se: np.ndarray
    runs: list
    laplace_iters: int
    laplace_u: np.ndarray
    seconds: float


def estimate(model: PathModel, particles: int, moves: int, runs: int, seed) -> SMCEstimate:
    """``runs`` independent runs (seeds [seed, r]) sharing the Laplace Gaussian; mean and SE."""
    t0 = time.perf_counter()
    lap = most_likely_path(model)
    res = [smc_run(model, lap, particles, moves, np.random.default_rng([*np.atleast_1d(seed), r]))
           for r in range(runs)]
    us = np.array([r.u for r in res])
    s0 = model.scales()[0]
    e0 = np.zeros(model.x0.size)
    e0[model.noisy] = lap.z[0] * s0
    return SMCEstimate(u=us.mean(axis=0), se=us.std(axis=0, ddof=1) / math.sqrt(runs),
                       runs=[{"u": r.u.tolist(), "temperatures": r.temperatures, "acceptance": r.acceptance,
                              "seconds": r.seconds} for r in res],
                       laplace_iters=lap.iters, laplace_u=e0[model.controlled] / model.dt,
                       seconds=time.perf_counter() - t0)


# The formation problem -----------------------------------------------------------

def problem_model(problem, config) -> PathModel:
    """The agent's infinite-horizon problem (Algorithm 2's model) with the controller's own f, h."""
    from analysis import pi_montecarlo as pim
    m = problem.m
    delta, params, = problem.delta.copy(), problem.params.copy()
    return PathModel(x0=np.array(problem.x0), drift=lambda x: pim.drift_rows(np.ascontiguousarray(x), m, delta, params),
                     measure=lambda x: _measure_rows(np.ascontiguousarray(x), m),
                     mu=np.array(problem.mu), qdiag=np.array(problem.qdiag), sigma2=np.array(problem.sigma2),
                     controlled=np.arange(2 * m, 4 * m + 2), dt=config.dt, steps=config.horizon_steps,
                     beta=config.beta, lam=config.lam)


def _measure_rows(x: np.ndarray, m: int) -> np.ndarray:
    """h (15) of rows x (P, n)."""
    r = np.hypot(x[:, :m], x[:, m:2 * m])
    return np.concatenate([r, x[:, [2 * m]] - x[:, 2 * m + 2:3 * m + 2],
                           x[:, [2 * m + 1]] - x[:, 3 * m + 2:]], axis=1)


# Validation: a linear-Gaussian closed form -------------------------------------

def linear_model(seed: int = 0, steps: int = 30, lam: float = 1.0) -> tuple[PathModel, np.ndarray]:
    """A linear-Gaussian path problem shaped like the formation one (2 positions, 2 noisy
    states; h linear) and its exact u: the posterior mean by batch Gaussian conditioning."""
    rng = np.random.default_rng(seed)
    n = 4
    a = np.array([[0, 0, 1.0, 0], [0, 0, 0, 1.0], [0, 0, -0.5, 0.2], [0, 0, -0.1, -0.3]])
    a[2:, :2] = rng.normal(0, 0.3, (2, 2))
    b = rng.normal(0, 0.5, n)
    hm = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, -1.0]])
    x0 = np.array([6.0, -4.0, 1.0, 0.5])
    sigma2 = np.array([0, 0, 0.01, 0.01])
    model = PathModel(x0=x0, drift=lambda x: x @ a.T + b, measure=lambda x: x @ hm.T,
                      mu=np.array([2.0, 1.0, 0.0]), qdiag=np.full(3, 100.0), sigma2=sigma2,
                      controlled=np.array([2, 3]), dt=0.1, steps=steps, beta=0.5, lam=lam)
    # x_k = F x_{k−1} + g + ε: stack x_1..x_N, condition on h(x_k) = μ with Cov η_k = 1 / c_k².
    f = np.eye(n) + model.dt * a
    g = model.dt * b
    big = steps * n
    mean = np.zeros(big)
    cov = np.zeros((big, big))
    xk = x0.copy()
    s = model.scales()
    qs = [np.diag(np.r_[0, 0, s[k] ** 2]) if False else np.diag(np.concatenate([[0, 0], s[k] ** 2])) for k in range(steps)]
    for k in range(steps):
        xk = f @ xk + g
        mean[k * n:(k + 1) * n] = xk
    trans = [np.linalg.matrix_power(f, j) for j in range(steps + 1)]
    for i in range(steps):
        for j in range(steps):
            c = np.zeros((n, n))
            for l in range(min(i, j) + 1):
                c += trans[i - l] @ qs[l] @ trans[j - l].T
            cov[i * n:(i + 1) * n, j * n:(j + 1) * n] = c
    hb = np.kron(np.eye(steps), hm)
    rb = np.diag(1.0 / model.weights().ravel())
    gain = cov @ hb.T @ np.linalg.inv(hb @ cov @ hb.T + rb)
    post = mean + gain @ (np.tile(model.mu, steps) - hb @ mean)
    x1 = post[:n]
    u = (x1 - x0) / model.dt - (a @ x0 + b)
    return model, u[model.controlled]


def validate(particles: int, moves: int, runs: int, seed: int, near_states: int, mc_paths: int) -> dict:
    """The linear-Gaussian closed form, then near-formation states against plain Monte Carlo (λ = 100)."""
    from agents.config import ControllerConfig
    from agents.model import build_problem
    from analysis import pi_montecarlo as pim
    from analysis.closedloop import local_view
    out = {}
    lg = []
    for s in range(3):
        model, exact = linear_model(seed=s)
        est = estimate(model, particles, moves, runs, [seed, 900 + s])
        lg.append({"seed": s, "exact": exact.tolist(), "smc": est.u.tolist(), "se": est.se.tolist(),
                   "z": ((est.u - exact) / est.se).tolist(), "laplace": est.laplace_u.tolist()})
    out["linear_gaussian"] = lg
    config = ControllerConfig()
    rng = np.random.default_rng([seed, 1])
    near = []
    for idx, (tier, states, deltas) in enumerate(pim.pentagon_states(near_states, rng)):
        if tier != "near":
            continue
        problem = build_problem(local_view(states, 0, None, deltas), config)
        est = estimate(problem_model(problem, config), particles, moves, runs, [seed, 2, idx])
        mc = pim.estimate_problem(problem, config, mc_paths, np.random.default_rng([seed, 3, idx]))
        near.append({"index": idx, "smc": est.u.tolist(), "smc_se": est.se.tolist(), "mc": mc.u.tolist(),
                     "mc_se": mc.se.tolist(), "mc_ess": mc.ess,
                     "z": ((est.u - mc.u) / np.hypot(est.se, mc.se)).tolist()})
    out["near_vs_plain_mc"] = near
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.pi_smc", description=__doc__.split("\n\n")[0])
    p.add_argument("--particles", type=int, default=400, help="particles per SMC run (default 400)")
    p.add_argument("--moves", type=int, default=3, help="pCN moves per temperature (default 3)")
    p.add_argument("--runs", type=int, default=3, help="independent runs per state (default 3)")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--near", type=int, default=4, help="near-formation states for the plain-MC check (default 4)")
    p.add_argument("--mc-paths", type=int, default=100_000, help="plain MC paths near formation (default 100,000)")
    p.add_argument("--out", default="results/analysis/far_states/smc_validation.json", help="output JSON")
    args = p.parse_args(argv)
    res = validate(args.particles, args.moves, args.runs, args.seed, args.near, args.mc_paths)
    res["config"] = vars(args)
    from pathlib import Path
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
