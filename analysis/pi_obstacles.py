"""The path-integral check near obstacles: does the smoother's correction still equal (52)?

docs/controller.md §11 adds an obstacle clearance cost k_o to the state cost (14)
and lets it enter the smoother as pseudo-measurements, over a state augmented
with the agent's own displacement p. Whether the unscented smoother then still
computes the path-integral control (52) is a question for an estimator that
knows nothing of pseudo-measurements: the Monte-Carlo estimator of
``analysis.pi_montecarlo`` (paths of the uncontrolled dynamics (49) weighted by
e^{−S}, S the state-cost part of (51)), given the obstacle cost directly.

This module writes that cost and the displacement's dynamics **independently
of the controller's code** (numpy over the sampled paths):

    state      x̄ = (x, p_x, p_y): x the paper's state (agents.model layout), p the agent's
               displacement from its t₀ position in its t₀ body frame, p(0) = 0
    dp         = v e(θ) dt                                 (own θ, v of x; no noise)
    p_j        = p (the agent), p − (Δx_m, Δy_m) (neighbour m)
    d_jo       = |p_j − c_o| − r_o − r_robot               surface clearance to obstacle o
    k(x̄)       = k_formation(x) + w_o Σ_j Σ_o max(0, m_o − d_jo)²

with w_o, m_o, r_robot the controller config's ``obstacle_weight``,
``obstacle_margin`` and ``robot_radius``. The formation part k_formation and
the paper's drift f are ``agents.model``'s (the same code the plain check uses):
what is checked here is the obstacle cost's path through the smoother.

States (``obstacle_states``): a pentagon (side 5 m) at a random place and
heading, its robots perturbed as the "near" and "mid" tiers of
``pi_montecarlo.pentagon_states``; robot 0 is the agent (M = 4). One to three
discs (radius 0.5-2 m) are placed at a clearance of 0.2-3 m from robot 0, in
front of it (bearing within ±75° of its heading), none touching another robot.
The agent's view comes from the world's sensing (``analysis.closedloop.local_view``).

For each state: the smoother's infinite-horizon correction (Algorithm 2, the
config's λ) against the estimate, z = (u_S − u_MC)/SE per component, ESS,
the share within 2 SE and the correlation, overall and by clearance (< 1 m,
≥ 1 m); states with ESS < ``pi_montecarlo.MIN_ESS`` are reported but not
trusted. ``python -m analysis.pi_obstacles [--states N] [--paths P] [--lam L]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from agents.config import ControllerConfig
from agents.controller import correction
from agents.model import build_problem, controlled_slice, drift_of
from analysis import pi_importance, pi_smc
from analysis import pi_montecarlo as pim
from analysis.closedloop import local_view
from world import formation

OUT = Path(__file__).resolve().parents[1] / "results" / "analysis" / "pi_obstacles"
FIGURE = OUT.parents[1] / "figures" / "pi_obstacles.png"   # the committed copy (results/figures)
CLOSE = 1.0   # m: the "close" tier of clearances (< 1 m) against "mid" (1-3 m)


def obstacle_states(count: int, rng: np.random.Generator, robot_radius: float = 0.2
                    ) -> list[dict]:
    """``count`` states of the module docstring: dicts with states (5, 4), deltas (5, 5),
    obstacles (K, 3) world frame, the tier of the pentagon and robot 0's closest clearance."""
    radius = 5.0 / (2 * math.sin(math.pi / 5))
    deltas = formation.vertex_deltas("polygon", 5, side=5.0)
    out = []
    while len(out) < count:
        tier = ("near", "mid")[len(out) % 2]
        ps, ts, vs = pim.TIERS[tier]
        a = 2 * np.pi * np.arange(5) / 5 + rng.uniform(0, 2 * np.pi)
        p = radius * np.column_stack([np.cos(a), np.sin(a)]) + rng.normal(0, ps, (5, 2))
        th = rng.uniform(-np.pi, np.pi) + rng.normal(0, ts, 5)
        v = 1.0 + rng.normal(0, vs, 5)
        states = np.column_stack([p, th, v])
        obstacles = []
        for _ in range(int(rng.integers(1, 4))):
            for _attempt in range(50):
                r = rng.uniform(0.5, 2.0)
                gap = rng.uniform(0.2, 3.0)
                bearing = th[0] + rng.uniform(-np.radians(75), np.radians(75))
                c = p[0] + (gap + r + robot_radius) * np.array([np.cos(bearing), np.sin(bearing)])
                clear = np.linalg.norm(p - c, axis=1) - r - robot_radius
                if clear[1:].min() > 0.2 and clear[0] >= 0.2:
                    obstacles.append((c[0], c[1], r))
                    break
        if not obstacles:
            continue
        obs = np.array(obstacles)
        clear0 = float(np.min(np.linalg.norm(obs[:, :2] - p[0], axis=1) - obs[:, 2] - robot_radius))
        out.append({"tier": tier, "states": states, "deltas": deltas, "obstacles": obs,
                    "clearance": clear0})
    return out


def augmented_model(problem, obstacles_body: np.ndarray, config: ControllerConfig):
    """(x̄_0, drift, cost, σ², controlled) of the module docstring for a problem (paper layout)
    and the obstacles in the agent's body frame (K, 3) = (x, y, r_o)."""
    m, n0 = problem.m, problem.n
    c = np.asarray(obstacles_body[:, :2], dtype=float)
    reach = np.asarray(obstacles_body[:, 2], dtype=float) + config.robot_radius
    w, margin = config.obstacle_weight, config.obstacle_margin

    def drift(x):
        out = np.empty_like(x)
        out[:, :n0] = pim.drift_rows(np.ascontiguousarray(x[:, :n0]), m, problem.delta, problem.params)
        th, v = x[:, 2 * m], x[:, 2 * m + 1]
        out[:, n0] = v * np.cos(th)
        out[:, n0 + 1] = v * np.sin(th)
        return out

    def cost(x):
        k = pim.cost_rows(np.ascontiguousarray(x[:, :n0]), m, problem.mu, problem.qdiag)
        p = x[:, n0:n0 + 2]
        robots = [p] + [p - np.column_stack([x[:, j], x[:, m + j]]) for j in range(m)]
        for pj in robots:                                          # (P, 2) each
            d = np.linalg.norm(pj[:, None, :] - c[None, :, :], axis=-1) - reach[None, :]
            k = k + w * np.sum(np.maximum(0.0, margin - d) ** 2, axis=1)
        return k

    x0 = np.concatenate([problem.x0, [0.0, 0.0]])
    sigma2 = np.concatenate([problem.sigma2, [0.0, 0.0]])
    return x0, drift, cost, sigma2, np.arange(2 * m, 4 * m + 2)


def obstacle_feedback(problem, config: ControllerConfig):
    """The smoother's own correction as a state feedback on the augmented state (x, p): at
    (x, p) the obstacles sit at c_o − p relative to the agent (the t₀ frame; x carries the
    heading in that frame), linearised along its closed loop (``pi_importance``)."""
    m, n0 = problem.m, problem.n
    base = np.array(problem.obstacles)

    def u_s(xa: np.ndarray) -> np.ndarray:
        obs = base.copy()
        obs[:, :2] -= xa[n0:n0 + 2]
        moved = dataclasses.replace(problem, x0=np.ascontiguousarray(xa[:n0]), obstacles=obs)
        return correction(moved, "infinite", config).u

    def drift(xa: np.ndarray) -> np.ndarray:
        return np.concatenate([drift_of(problem, xa[:n0]),
                               [xa[2 * m + 1] * np.cos(xa[2 * m]), xa[2 * m + 1] * np.sin(xa[2 * m])]])

    x0 = np.concatenate([problem.x0, [0.0, 0.0]])
    return pi_importance.linearised_feedback(u_s, drift, x0, controlled_slice(m), config.dt,
                                             config.horizon_steps)


def check_state(idx: int, st: dict, config: ControllerConfig, paths: int, seed: int,
                smc: tuple[int, int, int] | None = None) -> dict:
    """One state: the smoother (infinite horizon, with obstacles) against the importance-sampled
    estimate (proposal: the smoother's own feedback), plain Monte Carlo's ESS, and, with
    ``smc`` = (particles, moves, runs), the tempered SMC estimate of ``analysis.pi_smc``."""
    view = local_view(st["states"], 0, None, st["deltas"], obstacles=st["obstacles"])
    problem = build_problem(view, config)
    plain = build_problem(dataclasses.replace(view, obstacles=()), config)
    body = np.array([(*ob.rel_pos, ob.radius) for ob in view.obstacles])
    t0 = time.perf_counter()
    u_s = correction(problem, "infinite", config).u
    smoother_ms = (time.perf_counter() - t0) * 1e3
    u_plain = correction(plain, "infinite", config).u
    x0, drift, cost, sigma2, controlled = augmented_model(plain, body, config)
    rng = np.random.default_rng([seed, idx])
    mc = pim.estimate_pi(x0, drift, cost, sigma2, controlled, config.dt, config.horizon_steps,
                         config.beta, config.lam, min(paths, 5000), rng)
    proposal, info = obstacle_feedback(problem, config)
    est = pim.estimate_pi(x0, drift, cost, sigma2, controlled, config.dt, config.horizon_steps,
                          config.beta, config.lam, paths, rng, proposal=proposal)
    rec = {"index": idx, "tier": st["tier"], "clearance": st["clearance"],
           "obstacles": len(body), "u_smoother": u_s.tolist(), "u_no_obstacles": u_plain.tolist(),
           "u_mc": est.u.tolist(), "se": est.se.tolist(), "se_batch": est.se_batch.tolist(),
           "z": ((u_s - est.u) / np.maximum(est.se, 1e-12)).tolist(), "ess": est.ess, "paths": est.paths,
           "is_seconds": est.seconds + info["build_s"], "plain_ess": mc.ess, "plain_paths": mc.paths,
           "smoother_ms": smoother_ms}
    if smc is not None:
        s = pi_smc.estimate(smc_model(plain, body, config), *smc, [seed, idx])
        rec["smc"] = {"u": s.u.tolist(), "se": s.se.tolist(), "seconds": s.seconds,
                      "z": ((u_s - s.u) / np.maximum(s.se, 1e-12)).tolist(),
                      "particles": smc[0], "moves": smc[1], "runs": smc[2]}
    return rec


def smc_model(problem, obstacles_body: np.ndarray, config: ControllerConfig) -> pi_smc.PathModel:
    """``analysis.pi_smc``'s path model with the obstacle cost as K (M + 1) extra rows
    φ(d_jo) (target 0, weight w_o): the same k as ``augmented_model``, row by row."""
    base = pi_smc.problem_model(problem, config)
    m, n0 = problem.m, problem.n
    c = np.asarray(obstacles_body[:, :2], dtype=float)
    reach = np.asarray(obstacles_body[:, 2], dtype=float) + config.robot_radius
    rows = (m + 1) * len(c)

    def drift(x):
        out = np.empty_like(x)
        out[:, :n0] = base.drift(np.ascontiguousarray(x[:, :n0]))
        out[:, n0] = x[:, 2 * m + 1] * np.cos(x[:, 2 * m])
        out[:, n0 + 1] = x[:, 2 * m + 1] * np.sin(x[:, 2 * m])
        return out

    def measure(x):
        p = x[:, n0:n0 + 2]
        robots = [p] + [p - np.column_stack([x[:, j], x[:, m + j]]) for j in range(m)]
        phis = [np.maximum(0.0, config.obstacle_margin
                           - (np.linalg.norm(pj[:, None, :] - c[None], axis=-1) - reach[None])) for pj in robots]
        return np.concatenate([base.measure(np.ascontiguousarray(x[:, :n0]))] + phis, axis=1)

    return pi_smc.PathModel(x0=np.concatenate([base.x0, [0.0, 0.0]]), drift=drift, measure=measure,
                            mu=np.concatenate([base.mu, np.zeros(rows)]),
                            qdiag=np.concatenate([base.qdiag, np.full(rows, config.obstacle_weight)]),
                            sigma2=np.concatenate([base.sigma2, [0.0, 0.0]]), controlled=base.controlled,
                            dt=base.dt, steps=base.steps, beta=base.beta, lam=base.lam)


def summarise(records: list[dict]) -> dict:
    """``pi_montecarlo.summarise``'s blocks, overall and by clearance, and how much the
    obstacles moved the correction (so that agreement is not agreement on a zero effect)."""
    trusted = [r for r in records if r["ess"] >= pim.MIN_ESS]
    out = {"all": pim.summarise(records)["overall"], "excluded_low_ess": [r["index"] for r in records
                                                                          if r["ess"] < pim.MIN_ESS]}
    for name, sel in (("trusted", trusted),
                      ("close", [r for r in trusted if r["clearance"] < CLOSE]),
                      ("mid", [r for r in trusted if r["clearance"] >= CLOSE])):
        if len(sel) > 2:
            out[name] = pim.summarise(sel)["overall"]
    eff = [abs(r["u_smoother"][0] - r["u_no_obstacles"][0]) for r in records]
    out["obstacle_effect_omega_median"] = float(np.median(eff)) if eff else None
    with_smc = [r for r in records if "smc" in r]
    if len(with_smc) > 2:
        us = np.array([r["u_smoother"][:2] for r in with_smc])
        sm = np.array([r["smc"]["u"][:2] for r in with_smc])
        se = np.maximum(np.array([r["smc"]["se"][:2] for r in with_smc]), 1e-12)
        z = np.abs(us - sm) / se
        out["smc"] = {"states": len(with_smc),
                      "median_abs_diff_omega": float(np.median(np.abs(us[:, 0] - sm[:, 0]))),
                      "median_abs_diff_accel": float(np.median(np.abs(us[:, 1] - sm[:, 1]))),
                      "corr_omega": float(np.corrcoef(us[:, 0], sm[:, 0])[0, 1]),
                      "corr_accel": float(np.corrcoef(us[:, 1], sm[:, 1])[0, 1]),
                      "median_abs_z_omega": float(np.median(z[:, 0])),
                      "within_2se_omega": float(np.mean(z[:, 0] <= 2.0)),
                      "median_accel_bias": float(np.median(us[:, 1] - sm[:, 1])),
                      "median_se": [float(np.median(se[:, 0])), float(np.median(se[:, 1]))]}
        for name, sel in (("smc_close", [r for r in with_smc if r["clearance"] < CLOSE]),
                          ("smc_mid", [r for r in with_smc if r["clearance"] >= CLOSE])):
            if len(sel) > 2:
                a = np.array([r["u_smoother"][:2] for r in sel]) - np.array([r["smc"]["u"][:2] for r in sel])
                out[name] = {"states": len(sel), "median_abs_diff_omega": float(np.median(np.abs(a[:, 0]))),
                             "median_abs_diff_accel": float(np.median(np.abs(a[:, 1])))}
    return out


def add_iterated(out_dir: Path) -> dict:
    """Add the iterated smoother's correction (``smoother = "iterated"``, the mode's first
    step, docs/iterated.md) to a saved check's states (the same states, redrawn from its
    seed) and its agreement with the SMC estimate to the summary; rewrites the JSON."""
    path = out_dir / "pi_obstacles.json"
    result = json.loads(path.read_text(encoding="utf-8"))
    cfg = result["config"]
    config = ControllerConfig(lam=cfg["lam"], obstacle_weight=cfg["obstacle_weight"],
                              obstacle_margin=cfg["obstacle_margin"], robot_radius=cfg["robot_radius"])
    it = config.replace(smoother="iterated")
    sts = obstacle_states(cfg["states"], np.random.default_rng(cfg["seed"]), config.robot_radius)
    for st, rec in zip(sts, result["states"]):
        view = local_view(st["states"], 0, None, st["deltas"], obstacles=st["obstacles"])
        c = correction(build_problem(view, it), "infinite", it)
        rec["u_iterated"], rec["iterated_status"], rec["iterated_passes"] = c.u.tolist(), c.status, c.iters
    recs = [r for r in result["states"] if "smc" in r]
    ui = np.array([r["u_iterated"][:2] for r in recs])
    sm = np.array([r["smc"]["u"][:2] for r in recs])
    result["summary"]["smc_iterated"] = {
        "states": len(recs), "median_abs_diff_omega": float(np.median(np.abs(ui[:, 0] - sm[:, 0]))),
        "median_abs_diff_accel": float(np.median(np.abs(ui[:, 1] - sm[:, 1]))),
        "corr_omega": float(np.corrcoef(ui[:, 0], sm[:, 0])[0, 1]),
        "corr_accel": float(np.corrcoef(ui[:, 1], sm[:, 1])[0, 1]),
        "median_accel_bias": float(np.median(ui[:, 1] - sm[:, 1])),
        "converged": sum(r["iterated_status"] == "converged" for r in recs)}
    path.write_text(json.dumps(result, indent=1), encoding="utf-8")
    plot(result["states"], out_dir / "pi_obstacles.png")
    if out_dir.resolve() == OUT.resolve():
        plot(result["states"], FIGURE)
    return result


def plot(records: list[dict], path: Path) -> None:
    """ω and a of the smoothers against the path-integral estimate (the SMC one where the
    check ran it, else importance sampling; ±2 SE), the unscented smoother coloured by
    clearance, the iterated smoother (where added) as crosses."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    clear = np.array([r["clearance"] for r in records])
    smc = all("smc" in r for r in records)
    for ax, col, name in zip(axes, (0, 1), ("ω (rad/s)", "a (m/s²)")):
        est = np.array([(r["smc"]["u"] if smc else r["u_mc"])[col] for r in records])
        se = np.array([(r["smc"]["se"] if smc else r["se"])[col] for r in records])
        sm = np.array([r["u_smoother"][col] for r in records])
        ax.errorbar(est, sm, xerr=2 * se, fmt="none", ecolor="0.7", zorder=1)
        sc = ax.scatter(est, sm, c=clear, cmap="viridis", s=22, zorder=2, label="unscented (default)")
        ys = [sm]
        if all("u_iterated" in r for r in records):
            it = np.array([r["u_iterated"][col] for r in records])
            ax.scatter(est, it, marker="x", c="k", s=22, zorder=3, label="iterated")
            ys.append(it)
        lo, hi = min(est.min(), *(y.min() for y in ys)), max(est.max(), *(y.max() for y in ys))
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlabel(f"path integral ({'SMC' if smc else 'importance sampling'}) {name}")
        ax.set_ylabel(f"smoother {name}")
        ax.legend(fontsize=8)
    fig.colorbar(sc, ax=axes, label="robot 0's clearance to the nearest obstacle (m)")
    fig.suptitle("Obstacle cost: the smoothers' correction against the path-integral control (52)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(out_dir: Path, states: int, paths: int, config: ControllerConfig, seed: int = 0,
        progress: bool = False, smc: tuple[int, int, int] | None = (300, 3, 3)) -> dict:
    """Check ``states`` states; writes pi_obstacles.json and pi_obstacles.png in out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    sts = obstacle_states(states, np.random.default_rng(seed), config.robot_radius)
    records = []
    for idx, st in enumerate(sts):
        records.append(check_state(idx, st, config, paths, seed, smc))
        if progress:
            r = records[-1]
            extra = "" if "smc" not in r else f"  SMC {r['smc']['u'][0]:+.3f} ± {r['smc']['se'][0]:.3f}"
            print(f"state {idx + 1}/{len(sts)}: clearance {r['clearance']:.2f} m  "
                  f"ω {r['u_smoother'][0]:+.3f} vs IS {r['u_mc'][0]:+.3f} ± {r['se'][0]:.3f} "
                  f"(ESS {r['ess']:.0f}, plain {r['plain_ess']:.0f}){extra}", flush=True)
    result = {"config": {"lam": config.lam, "beta": config.beta, "dt": config.dt,
                         "horizon_T": config.horizon_T, "obstacle_weight": config.obstacle_weight,
                         "obstacle_margin": config.obstacle_margin, "robot_radius": config.robot_radius,
                         "paths": paths, "states": len(records), "seed": seed},
              "summary": summarise(records), "states": records}
    (out_dir / "pi_obstacles.json").write_text(json.dumps(result, indent=1), encoding="utf-8")
    plot(records, out_dir / "pi_obstacles.png")
    if out_dir.resolve() == OUT.resolve():
        plot(records, FIGURE)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.pi_obstacles", description=__doc__.split("\n\n")[0])
    ap.add_argument("--states", type=int, default=30, help="states near obstacles (default 30)")
    ap.add_argument("--paths", type=int, default=40_000, help="Monte-Carlo paths per state (default 40,000)")
    ap.add_argument("--lam", type=float, default=100.0, help="λ (default 100, pentagon-obstacles')")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="another controller config value (e.g. obstacle_weight=500); repeatable")
    ap.add_argument("--out", type=Path, default=OUT, help=f"output directory (default {OUT})")
    ap.add_argument("--add-iterated", action="store_true",
                    help="add the iterated smoother's corrections to the saved check in --out and stop")
    args = ap.parse_args(argv)
    if args.add_iterated:
        s = add_iterated(args.out)["summary"]["smc_iterated"]
        print(f"iterated against SMC on {s['states']} states: median |Δω| {s['median_abs_diff_omega']:.3f} rad/s, "
              f"|Δa| {s['median_abs_diff_accel']:.3f} m/s², corr ω {s['corr_omega']:.3f}, "
              f"{s['converged']} converged")
        return 0
    from protocol.scenario import parse_param
    params = dict(parse_param(p) for p in args.param)
    config = ControllerConfig(lam=args.lam, **params)
    result = run(args.out, args.states, args.paths, config, args.seed, progress=True)
    s = result["summary"]
    t = s.get("trusted", s["all"])
    print(f"{result['config']['states']} states, λ = {config.lam:g}: ω median |z| {t['omega']['median_abs_z']:.2f}, "
          f"within 2 SE {t['omega']['within_2se']:.0%}, correlation {t['omega']['correlation']:.3f}; "
          f"{len(s['excluded_low_ess'])} states below ESS {pim.MIN_ESS:.0f}")
    print(f"wrote {args.out / 'pi_obstacles.json'} and {args.out / 'pi_obstacles.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
