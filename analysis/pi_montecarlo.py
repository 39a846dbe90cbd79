"""Monte-Carlo path-integral estimate of the optimal correction, against the smoother.

The paper's central claim (sections 3.2 and 4): the correction (52)

    u(x) = (E_P{x̃_1} − x) / Δt − f(x),   P(x̃^N | x̃_0) ∝ e^{−S(x̃^N | x̃_0)}   (52)-(53)

is what an unscented RTS smoother computes from the hidden model (54)-(55),
(58)-(59). This module estimates the same E_P{x̃_1} independently, by sampling:

* paths of the **uncontrolled** dynamics (49), Euler step Δt as (54),
  x̃_0 = x, x̃_{k+1} = x̃_k + Δt f(x̃_k) + ε_k, ε_k ~ N(0, Δt Σ e^{β t_k});
* weighted by exp(−S_k) with only the **state-cost part** of (51),
  S_k = Σ_{k=1}^{N} e^{−β t_k} Δt/(2λ) k(x̃_k): the second sum of (51) is the
  log-density of these very paths, so sampling from it accounts for it;
* E_P{x̃_1} ≈ Σ w_i x̃_1^i / Σ w_i (self-normalised importance weights).

Since x̃_1 = x + Δt f(x) + ε_0, the correction is u = E_w[ε_0] / Δt on the
controlled components (θ, v, θ_m, v_m). Uncertainty: the delta-method standard
error of the ratio estimator, SE² = Σ w_i² (z_i − û)² / (Σ w_i)² with
z_i = ε_0^i/Δt, cross-checked by batch means over independent batches, and
Kish's effective sample size ESS = (Σ w)² / Σ w². The estimator is exact for
the discretised problem as the number of paths grows; the smoother is exact
only for a linear-Gaussian model. Both see the same discretisation (Δt of the
controller), so a difference is the smoother's approximation (or Monte-Carlo
error, which the SE quantifies — a trustworthy SE needs an ESS of hundreds).

``run_pi_check(out_dir, quick)`` compares the two at pentagon states (M = 4,
infinite horizon) and writes ``pi_check.json`` and ``pi_check.png``;
``python -m analysis.pi_montecarlo [--quick] [--out DIR]`` does the same.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numba
import numpy as np

from agents.config import ControllerConfig
from agents.controller import correction
from agents.model import Problem, build_problem, drift, measure
from analysis.closedloop import local_view
from world import formation

DriftFn = Callable[[np.ndarray], np.ndarray]      # (P, n) -> (P, n)
CostFn = Callable[[np.ndarray], np.ndarray]       # (P, n) -> (P,), k(x) of (14)


@dataclass(frozen=True)
class PIEstimate:
    """A Monte-Carlo estimate of (52) on the controlled components.

    u         (nc,) the correction (E_w[x̃_1] − x)/Δt − f(x), controlled layout.
    se        (nc,) delta-method standard error of u.
    se_batch  (nc,) batch-means standard error of u (independent batches).
    ess       Kish effective sample size of the weights.
    paths     number of sampled paths.
    x1        (n,) E_w[x̃_1].
    seconds   wall time of the estimate.
    """

    u: np.ndarray
    se: np.ndarray
    se_batch: np.ndarray
    ess: float
    paths: int
    x1: np.ndarray
    seconds: float


Proposal = Callable[[int, np.ndarray], np.ndarray]   # (k, X (P, n)) -> (P, nc) control u_k(X)


def estimate_pi(x0: np.ndarray, drift_fn: DriftFn, cost_fn: CostFn, sigma2: np.ndarray,
                controlled: np.ndarray, dt: float, steps: int, beta: float, lam: float,
                paths: int, rng: np.random.Generator, chunk: int = 5000, batches: int = 20,
                proposal: Proposal | None = None) -> PIEstimate:
    """Self-normalised importance-sampling estimate of (52) for any drift and cost.

    x0 (n,) the state x; sigma2 (n,) the diagonal of Σ (0 on uncontrolled
    components); controlled (nc,) indices of the controlled components; dt, steps
    the Euler step and N; beta β of (49)/(51); lam λ. Paths are simulated in
    chunks of ``chunk`` (vectorised over paths), the noise drawn from ``rng``.

    proposal  None: sample the uncontrolled dynamics (49) (plain Monte Carlo).
              Otherwise a state-feedback control u_k(x) (P, nc) on the
              controlled components: paths are sampled from the *controlled*
              Euler chain x̃_{k+1} = x̃_k + Δt (f(x̃_k) + B u_k(x̃_k)) + ξ_k,
              ξ_k ~ N(0, Δt Σ e^{β t_k}), and reweighted by the discrete
              Girsanov factor (Kappen 2005; Theodorou, Buchli & Schaal 2010;
              Thijssen & Kappen 2015) of the uncontrolled against the
              controlled transition densities, exact for the discretised problem:

                  log dP₀/dQ = Σ_k [ −ξ_kᵀ Σ_k⁻¹ u_k − ½ Δt u_kᵀ Σ_k⁻¹ u_k ]

              and ε_0 = Δt u_0(x) + ξ_0, so the estimate is u_0(x) + E_w[ξ_0]/Δt.
              The estimator is the same for every proposal; a proposal near
              the optimal control only lowers its variance (with the optimal
              one the weights are constant as Δt → 0). Components with σ² = 0
              get no proposal control (it would make P₀ and Q singular).
    """
    start = time.perf_counter()
    x0 = np.asarray(x0, dtype=float)
    n = x0.size
    controlled = np.asarray(controlled)
    sd = np.sqrt(np.asarray(sigma2, dtype=float))
    noisy = np.flatnonzero(sd > 0)
    live = sd[controlled] > 0                       # controlled components that carry noise
    log_w = np.empty(paths)
    eps0 = np.empty((paths, n))
    for lo in range(0, paths, chunk):
        p = min(chunk, paths - lo)
        x = np.repeat(x0[None, :], p, axis=0)
        s = np.zeros(p)
        for k in range(steps):
            grow = math.exp(beta * k * dt)
            noise = np.zeros((p, n))
            noise[:, noisy] = rng.standard_normal((p, noisy.size)) * (
                sd[noisy] * math.sqrt(dt * grow))                        # e^{βt/2} Γ dW of (49)
            push = np.zeros((p, n))
            if proposal is not None:
                u = np.where(live[None, :], np.asarray(proposal(k, x), dtype=float), 0.0)
                push[:, controlled] = dt * u
                inv = np.where(live, 1.0 / np.where(live, sd[controlled] ** 2 * grow, 1.0), 0.0)
                xi = noise[:, controlled]
                s += np.sum(xi * u * inv, axis=1) + 0.5 * dt * np.sum(u * u * inv, axis=1)   # Girsanov
            if k == 0:
                eps0[lo:lo + p] = noise + push
            x = x + dt * drift_fn(x) + push + noise                      # (54), controlled proposal
            s += math.exp(-beta * (k + 1) * dt) * dt / (2.0 * lam) * cost_fn(x)   # state part of (51)
        log_w[lo:lo + p] = -s
    z = eps0[:, controlled] / dt
    w = np.exp(log_w - log_w.max())
    u, se, ess = _ratio(w, z)
    batch_u = np.array([_ratio(wb, zb)[0] for wb, zb in zip(np.array_split(w, batches),
                                                           np.array_split(z, batches))])
    se_batch = batch_u.std(axis=0, ddof=1) / math.sqrt(batches)
    x1 = x0 + dt * drift_fn(x0[None, :])[0] + (w @ eps0) / w.sum()
    return PIEstimate(u=u, se=se, se_batch=se_batch, ess=ess, paths=paths, x1=x1,
                      seconds=time.perf_counter() - start)


def _ratio(w: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(Σ w z / Σ w, its delta-method SE, ESS) for weights w (P,) and values z (P, d)."""
    sw = w.sum()
    mean = (w @ z) / sw
    se = np.sqrt((w ** 2) @ ((z - mean) ** 2)) / sw
    return mean, se, float(sw ** 2 / np.sum(w ** 2))


# The formation problem, through the controller's own kernels ------------------
# Not cached on disk: numba keys a cache by this file alone, and these inline
# agents.model's kernels, so an edit there would load a stale compiled copy
# (agents.jitcache guards only the controller's own kernels). Compiling costs ~1 s.

@numba.njit(cache=False)
def drift_rows(x, m, delta, params):
    out = np.empty_like(x)
    trig = np.empty((2, m + 1))
    for i in range(x.shape[0]):
        drift(x[i], m, delta, params, out[i], trig)
    return out


@numba.njit(cache=False)
def cost_rows(x, m, mu, qdiag):
    out = np.empty(x.shape[0])
    h = np.empty(3 * m)
    for i in range(x.shape[0]):
        measure(x[i], m, h)
        acc = 0.0
        for j in range(3 * m):
            e = h[j] - mu[j]
            acc += qdiag[j] * e * e
        out[i] = acc
    return out


def estimate_problem(problem: Problem, config: ControllerConfig, paths: int,
                     rng: np.random.Generator, **kw) -> PIEstimate:
    """:func:`estimate_pi` for an agent's problem, infinite horizon (Algorithm 2's model):
    f and h are ``agents.model.drift`` and ``measure``, the same code the smoother runs.
    ``proposal=`` (in kw) samples from a controlled proposal (``analysis.pi_importance``)."""
    m = problem.m
    return estimate_pi(problem.x0,
                       lambda x: drift_rows(np.ascontiguousarray(x), m, problem.delta, problem.params),
                       lambda x: cost_rows(np.ascontiguousarray(x), m, problem.mu, problem.qdiag),
                       problem.sigma2, np.arange(2 * m, 4 * m + 2), config.dt, config.horizon_steps,
                       config.beta, config.lam, paths, rng, **kw)


# Pentagon states ---------------------------------------------------------------

PENTAGON = formation.vertex_deltas("polygon", 5, side=5.0)
TIERS = {   # name: (position std m, heading std rad, speed std m/s) about a pentagon; None: a random start
    "near": (0.2, 0.05, 0.05),
    "mid": (1.0, 0.3, 0.2),
    "far": None,
}


def pentagon_states(count_per_tier: int, rng: np.random.Generator) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """[(tier, states (5, 4), robot deltas (5, 5)), ...] at common speed 1 m/s (Figs. 6-7).

    near/mid: a regular pentagon (side 5) at a random place and heading, every
    robot perturbed; far: docs/controller.md §5's random start (box ±10 m,
    pairs ≥ 2 m apart, headings in ±π/3) with slots assigned.
    """
    radius = 5.0 / (2 * math.sin(math.pi / 5))
    out = []
    for tier, spread in TIERS.items():
        for _ in range(count_per_tier):
            if spread is None:
                while True:
                    p = rng.uniform(-10, 10, size=(5, 2))
                    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
                    if d[np.triu_indices(5, 1)].min() >= 2.0:
                        break
                th = rng.uniform(-math.pi / 3, math.pi / 3, 5)
                v = np.ones(5)
                deltas = formation.robot_deltas(PENTAGON, formation.assign_slots(p, PENTAGON))
            else:
                ps, ts, vs = spread
                a = 2 * np.pi * np.arange(5) / 5 + rng.uniform(0, 2 * np.pi)
                p = radius * np.column_stack([np.cos(a), np.sin(a)]) + rng.uniform(-10, 10, 2)
                p = p + rng.normal(0, ps, (5, 2))
                th = rng.uniform(-np.pi, np.pi) + rng.normal(0, ts, 5)
                v = 1.0 + rng.normal(0, vs, 5)
                deltas = PENTAGON
            out.append((tier, np.column_stack([p, th, v]), deltas))
    return out


# The check ---------------------------------------------------------------------

def run_pi_check(out_dir, quick: bool, paths: int | None = None, seed: int = 0,
                 config: ControllerConfig | None = None) -> dict:
    """Smoother against Monte Carlo at pentagon states; writes pi_check.json and .png.

    quick: 3 states per tier and 4,000 paths (CI); else 20 per tier (60 states)
    and 100,000 paths. Returns the JSON's content: per-state records and a summary.
    """
    config = config or ControllerConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    per_tier = 3 if quick else 20
    paths = paths or (4_000 if quick else 100_000)
    rng = np.random.default_rng(seed)
    records = []
    for idx, (tier, states, deltas) in enumerate(pentagon_states(per_tier, rng)):
        problem = build_problem(local_view(states, 0, None, deltas), config)
        t0 = time.perf_counter()
        u_s = correction(problem, "infinite", config).u
        smoother_ms = (time.perf_counter() - t0) * 1e3
        est = estimate_problem(problem, config, paths, np.random.default_rng([seed, idx]))
        z = (u_s - est.u) / est.se
        records.append({
            "index": idx, "tier": tier, "formation_error": float(_formation_error(problem)),
            "u_smoother": u_s.tolist(), "u_mc": est.u.tolist(), "se": est.se.tolist(),
            "se_batch": est.se_batch.tolist(), "z": z.tolist(), "ess": est.ess,
            "paths": est.paths, "mc_seconds": est.seconds, "smoother_ms": smoother_ms,
        })
    summary = summarise(records)
    result = {"config": {"lam": config.lam, "beta": config.beta, "dt": config.dt,
                         "horizon_T": config.horizon_T, "paths": paths, "states": len(records),
                         "seed": seed, "quick": quick},
              "summary": summary, "states": records}
    (out / "pi_check.json").write_text(json.dumps(result, indent=1))
    plot(records, out / "pi_check.png")
    return result


def _formation_error(problem: Problem) -> float:
    """Σ_m |r_m − δ_m| of the agent's view, m."""
    from agents.model import measure_of
    return float(np.sum(np.abs(measure_of(problem)[:problem.m] - problem.delta)))


# Below this Kish ESS the weights are degenerate (a handful of paths carry them) and
# neither the estimate nor its SE can be trusted; fixed before looking at results.
MIN_ESS = 100.0


def summarise(records: list[dict]) -> dict:
    """Median |z|, share within 2 SE, mean z², correlation and relative error, for the own
    components ω, a and for all 2M + 2 components: over all states ("overall"), over
    the states with ESS ≥ MIN_ESS ("trusted", indices of the others in
    "excluded_low_ess") and per tier (trusted states). If the smoother were the PI
    control exactly, z ~ N(0, 1): median |z| ≈ 0.67, 95 % within 2 SE, mean z² ≈ 1."""
    def block(recs):
        us = np.array([r["u_smoother"] for r in recs])
        um = np.array([r["u_mc"] for r in recs])
        se = np.array([r["se"] for r in recs])
        z = np.abs((us - um) / se)
        res = {"states": len(recs), "median_ess": float(np.median([r["ess"] for r in recs])),
               "min_ess": float(np.min([r["ess"] for r in recs]))}
        for name, cols in (("omega", [0]), ("accel", [1]), ("all", slice(None))):
            zs, a, b = z[:, cols].ravel(), us[:, cols].ravel(), um[:, cols].ravel()
            res[name] = {
                "median_abs_z": float(np.median(zs)),
                "within_2se": float(np.mean(zs <= 2.0)),
                "mean_z2": float(np.mean(zs ** 2)),
                "correlation": float(np.corrcoef(a, b)[0, 1]) if len(a) > 2 and np.std(a) > 0 and np.std(b) > 0 else None,
                "median_abs_diff": float(np.median(np.abs(a - b))),
                "median_abs_mc": float(np.median(np.abs(b))),
                "median_rel_diff": float(np.median(np.abs(a - b) / np.maximum(np.abs(b), 1e-12))),
                "slope_smoother_on_mc": float(np.dot(a, b) / np.dot(b, b)) if np.dot(b, b) > 0 else None,
            }
        return res
    out = {"overall": block(records)}
    trusted = [r for r in records if r["ess"] >= MIN_ESS]
    out["excluded_low_ess"] = [r["index"] for r in records if r["ess"] < MIN_ESS]
    if len(trusted) > 2:
        out["trusted"] = block(trusted)
    for tier in TIERS:
        recs = [r for r in trusted if r["tier"] == tier]
        if recs:
            out[tier] = block(recs)
    return out


def plot(records: list[dict], path: Path) -> None:
    """Scatter of the smoother's ω and a against Monte Carlo, ±2 SE error bars."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"near": "tab:blue", "mid": "tab:orange", "far": "tab:red"}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    for ax, col, label in ((axes[0], 0, "ω (rad/s)"), (axes[1], 1, "a (m/s²)")):
        lo, hi = np.inf, -np.inf
        for tier, c in colours.items():
            recs = [r for r in records if r["tier"] == tier and r["ess"] >= MIN_ESS]
            if not recs:
                continue
            mc = np.array([r["u_mc"][col] for r in recs])
            sm = np.array([r["u_smoother"][col] for r in recs])
            se = np.array([r["se"][col] for r in recs])
            ax.errorbar(mc, sm, xerr=2 * se, fmt="o", ms=4, color=c, ecolor=c, alpha=0.8,
                        capsize=2, label=f"{tier} ({len(recs)})")
            lo, hi = min(lo, mc.min(), sm.min()), max(hi, mc.max(), sm.max())
        low = [r for r in records if r["ess"] < MIN_ESS]
        if low:   # degenerate weights: shown at the edge of the axes, not trusted, not scaled to
            ax.plot([], [], "x", color="0.4", label=f"ESS < {MIN_ESS:g}: {len(low)} state(s), "
                                                    "off the axes (MC degenerate)")
        if not np.isfinite(lo):
            lo, hi = -1.0, 1.0
        pad = 0.05 * (hi - lo + 1e-12)
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], "k--", lw=0.8, label="equal")
        ax.set_xlabel(f"Monte-Carlo path integral {label}, ±2 SE")
        ax.set_ylabel(f"unscented RTS smoother {label}")
        ax.set_title(f"own correction {label.split()[0]}")
        ax.legend(fontsize=8, loc="lower right")
        ax.grid(alpha=0.3)
    fig.suptitle("Smoother vs Monte-Carlo estimate of the PI control (52), pentagon, M = 4")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.pi_montecarlo",
                                description="Compare the Kalman-smoother correction with a Monte-Carlo "
                                            "path-integral estimate (52) at pentagon states (M = 4, "
                                            "infinite horizon); writes pi_check.json and pi_check.png.")
    p.add_argument("--quick", action="store_true", help="9 states and 4,000 paths (CI); default 60 and 100,000")
    p.add_argument("--out", default="results/pi_check", help="output folder (default results/pi_check)")
    p.add_argument("--paths", type=int, help="paths per state (overrides the default)")
    p.add_argument("--seed", type=int, default=0, help="seed of the states and the noise (default 0)")
    p.add_argument("--lam", type=float, help="λ of (23)-(24) (default: the paper's 100); a "
                                             "sensitivity check, labelled in the JSON")
    args = p.parse_args(argv)
    config = ControllerConfig() if args.lam is None else ControllerConfig().replace(lam=args.lam)
    res = run_pi_check(args.out, args.quick, paths=args.paths, seed=args.seed, config=config)
    print(json.dumps(res["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
