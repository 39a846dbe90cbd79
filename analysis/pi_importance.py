"""The path-integral check where the correction is large: importance sampling.

At λ = 1 plain Monte Carlo of (52) (``analysis.pi_montecarlo``: paths of the
uncontrolled dynamics (49) weighted by e^{−S}) degenerates: the cost term
Δt k(x)/(2λ) of (51) is 100 times larger than at λ = 100, and a handful of
paths carry all the weight. Here the paths come from a **controlled proposal**
and are reweighted with the discrete Girsanov factor
(``pi_montecarlo.estimate_pi(proposal=...)``; Kappen 2005, Theodorou, Buchli &
Schaal 2010, Thijssen & Kappen 2015): the estimator is the same E_P{x̃_1} of
(52) whatever the proposal, only its variance changes.

The proposal is the **smoother's own state feedback**, linearised along its
own closed loop (built once per state, ``smoother_feedback``):

    x̄_0 = x,  ū_k = u_S(x̄_k),  x̄_{k+1} = x̄_k + Δt (f(x̄_k) + B ū_k)
    u_k(x) = ū_k + J_k (x − x̄_k),   J_k = ∂u_S/∂x at x̄_k (forward differences,
                                     at every ``knot_every``-th step, held between)

u_S the infinite-horizon smoother correction (Algorithm 2) treated as a
stationary feedback (the paper's receding-horizon reading, section 3.2); the
proposal control is clipped to ±``U_CLIP`` so that a linearisation far from its
point cannot blow up a path (any deterministic function of (k, x) is a valid
proposal). If the smoother were the exact PI control, the weights would be
near-uniform; where it is not, the weights correct it and the ESS says how
far the proposal was from the optimal one.

States (``states_from_runs``): taken from real runtime records
(``pentagon-infinite-lam1``, λ = 1, seeds 1..3, world and agents over Zenoh),
at evenly spaced times, one robot per time in turn, each robot's view of all
four others (M = 4). Each state is labelled by its formation error
Σ_m |r_m − δ_m| (near < 1 m ≤ mid < 5 m ≤ far) and its closest neighbour.

For each state: the smoother at λ = 1, 10, 100 (same state) against the IS
estimate; at λ = 100 also plain MC (the two estimators should agree there); at
λ = 1 plain MC too on every fourth state, to show its ESS. Results per state go to a JSON Lines file
as they are computed (resumable); ``run_is_check`` summarises and plots.
``python -m analysis.pi_importance [--quick] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from agents.config import ControllerConfig
from agents.controller import correction
from agents.model import Problem, build_problem, controlled_slice, drift_of, measure_of
from analysis import pi_montecarlo as pim
from analysis.closedloop import local_view
from analysis.resume import appended

U_CLIP = 20.0          # rad/s or m/s², bound of the proposal control (not of the estimate)
LAMS = (1.0, 10.0, 100.0)
NEAR, FAR = 1.0, 5.0   # m: formation-error tiers of a state (Σ_m |r_m − δ_m| of the agent's view)


def smoother_feedback(problem: Problem, config: ControllerConfig, knot_every: int = 10,
                      fd_step: float = 1e-4) -> tuple[pim.Proposal, dict]:
    """The linearised smoother feedback of the module docstring as a proposal; (proposal, info).

    info: the nominal corrections ū_k (N, nc) and the wall time of building it.
    """
    def u_s(x: np.ndarray) -> np.ndarray:
        return correction(dataclasses.replace(problem, x0=np.ascontiguousarray(x)), "infinite", config).u

    return linearised_feedback(u_s, lambda x: drift_of(problem, x), problem.x0, controlled_slice(problem.m),
                               config.dt, config.horizon_steps, knot_every, fd_step)


def linearised_feedback(u_s, drift, x0: np.ndarray, cs: slice, dt: float, steps: int, knot_every: int = 10,
                        fd_step: float = 1e-4) -> tuple[pim.Proposal, dict]:
    """A state feedback u_s(x) (nc,) linearised along its own Euler closed loop from x0
    (drift f(x) (n,), control on the components ``cs``), as a proposal; (proposal, info)."""
    t0 = time.perf_counter()
    n = x0.size
    xbar = np.empty((steps + 1, n))
    ubar = np.empty((steps, cs.stop - cs.start))
    xbar[0] = x0
    for k in range(steps):
        ubar[k] = u_s(xbar[k])
        push = np.zeros(n)
        push[cs] = ubar[k]
        xbar[k + 1] = xbar[k] + dt * (drift(xbar[k]) + push)
    knots = list(range(0, steps, knot_every))
    jac = {}
    for k in knots:
        j = np.empty((ubar.shape[1], n))
        for c in range(n):
            x = xbar[k].copy()
            h = fd_step * max(1.0, abs(x[c]))
            x[c] += h
            j[:, c] = (u_s(x) - ubar[k]) / h
        jac[k] = j
    if not (np.all(np.isfinite(ubar)) and all(np.all(np.isfinite(j)) for j in jac.values())):
        raise FloatingPointError("smoother feedback: non-finite correction along the nominal path")

    def proposal(k: int, x: np.ndarray) -> np.ndarray:
        j = jac[(k // knot_every) * knot_every]
        return np.clip(ubar[k] + (x - xbar[k]) @ j.T, -U_CLIP, U_CLIP)

    return proposal, {"u_nominal_first": ubar[0].tolist(), "build_s": time.perf_counter() - t0}


def states_from_runs(run_dirs: list[Path], per_run: int) -> list[dict]:
    """[{run, step, robot, states (R, 4), deltas (R, R)}, ...]: ``per_run`` evenly spaced
    steps of each record (excluding the final state), robot = step index mod R."""
    from world.record import read_record
    out = []
    for rd in run_dirs:
        rec = read_record(rd)
        k_max = len(rec.steps) - 1
        ks = np.linspace(0, k_max - 1, per_run).round().astype(int)
        for j, k in enumerate(ks):
            r = rec.states.shape[1]
            out.append({"run": str(rd), "step": int(rec.steps[k]), "robot": int(j % r),
                        "states": rec.states[k], "deltas": rec.deltas[k]})
    return out


def tier_of(err: float) -> str:
    return "near" if err < NEAR else ("mid" if err < FAR else "far")


def check_state(idx: int, st: dict, paths: int, seed: int, lams=LAMS, plain_lams=None,
                base: ControllerConfig | None = None) -> dict:
    """One state: the smoother and the estimators at every λ; a JSON-able record.

    plain_lams: the λ at which plain MC runs too (default: 100 always, 1 on every
    fourth state, to show its ESS there without doubling the cost)."""
    if plain_lams is None:
        plain_lams = (100.0, 1.0) if idx % 4 == 0 else (100.0,)
    base = base or ControllerConfig()
    view = local_view(st["states"], st["robot"], None, st["deltas"])
    problem = build_problem(view, base)
    h = measure_of(problem)
    err = float(np.sum(np.abs(h[:problem.m] - problem.delta)))
    rec = {"index": idx, "run": st["run"], "step": st["step"], "robot": st["robot"],
           "formation_error": err, "tier": tier_of(err),
           "min_distance": float(np.min(h[:problem.m])), "by_lam": {}}
    for lam in lams:
        config = base.replace(lam=lam)
        problem = build_problem(view, config)
        u_s = correction(problem, "infinite", config).u
        prop, info = smoother_feedback(problem, config)
        res = {"u_smoother": u_s.tolist(), "proposal_build_s": info["build_s"]}
        for name, proposal in (("is", prop), ("plain", None)):
            if name == "plain" and lam not in plain_lams:
                continue
            est = pim.estimate_problem(problem, config, paths,
                                       np.random.default_rng([seed, idx, int(lam * 1000)]), proposal=proposal)
            res[name] = {"u": est.u.tolist(), "se": est.se.tolist(), "se_batch": est.se_batch.tolist(),
                         "ess": est.ess, "paths": est.paths, "seconds": est.seconds,
                         "z": ((u_s - est.u) / est.se).tolist()}
        rec["by_lam"][f"{lam:g}"] = res
    return rec


def records_for(records: list[dict], lam: float, estimator: str) -> list[dict]:
    """The per-state records of one (λ, estimator) in ``pi_montecarlo.summarise``'s shape."""
    out = []
    for r in records:
        b = r["by_lam"].get(f"{lam:g}", {})
        if estimator not in b:
            continue
        e = b[estimator]
        out.append({"index": r["index"], "tier": r["tier"], "u_smoother": b["u_smoother"], "u_mc": e["u"],
                    "se": e["se"], "ess": e["ess"], "formation_error": r["formation_error"],
                    "min_distance": r["min_distance"]})
    return out


def disagreement(recs: list[dict]) -> dict:
    """Where the smoother and the estimate differ: |Δω| (rad/s) and |Δa| against the state's
    formation error and closest neighbour, trusted states only."""
    recs = [r for r in recs if r["ess"] >= pim.MIN_ESS]
    if len(recs) < 3:
        return {}
    d = np.array([np.abs(np.array(r["u_smoother"][:2]) - np.array(r["u_mc"][:2])) for r in recs])
    z = np.array([np.abs((np.array(r["u_smoother"][:2]) - np.array(r["u_mc"][:2])) / np.array(r["se"][:2]))
                  for r in recs])
    fe = np.array([r["formation_error"] for r in recs])
    md = np.array([r["min_distance"] for r in recs])
    worst = int(np.argmax(d[:, 0]))

    def rank_corr(a, b):
        if np.std(a) == 0 or np.std(b) == 0:
            return None
        ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
        return float(np.corrcoef(ra, rb)[0, 1])
    return {"median_abs_diff_omega": float(np.median(d[:, 0])), "max_abs_diff_omega": float(d[worst, 0]),
            "worst_state": {"index": recs[worst]["index"], "tier": recs[worst]["tier"],
                            "formation_error": float(fe[worst]), "min_distance": float(md[worst]),
                            "abs_z_omega": float(z[worst, 0])},
            "spearman_absdiff_omega_vs_formation_error": rank_corr(d[:, 0], fe),
            "spearman_absz_omega_vs_formation_error": rank_corr(z[:, 0], fe),
            "spearman_absdiff_omega_vs_min_distance": rank_corr(d[:, 0], md),
            "median_abs_diff_omega_by_tier": {t: float(np.median(d[[r["tier"] == t for r in recs], 0]))
                                              for t in ("near", "mid", "far")
                                              if any(r["tier"] == t for r in recs)}}


def summarise_all(records: list[dict], lams=LAMS) -> dict:
    out = {}
    for lam in lams:
        for est in ("is", "plain"):
            recs = records_for(records, lam, est)
            if recs:
                key = f"lam{lam:g}_{est}"
                out[key] = pim.summarise(recs)
                out[key]["ess_quartiles"] = [float(q) for q in np.percentile([r["ess"] for r in recs], [25, 50, 75])]
                out[key]["disagreement"] = disagreement(recs)
    # λ = 100: the two estimators against each other (same states), in units of their joint SE
    both = [(r["by_lam"]["100"]["is"], r["by_lam"]["100"]["plain"]) for r in records
            if "100" in r["by_lam"] and "plain" in r["by_lam"]["100"]]
    if both:
        z = np.array([(np.array(a["u"]) - np.array(b["u"])) / np.hypot(a["se"], b["se"]) for a, b in both])
        ua = np.array([a["u"][0] for a, _ in both])
        ub = np.array([b["u"][0] for _, b in both])
        out["lam100_is_vs_plain"] = {"states": len(both), "median_abs_z_all": float(np.median(np.abs(z))),
                                     "within_2se_all": float(np.mean(np.abs(z) <= 2)),
                                     "corr_omega": float(np.corrcoef(ua, ub)[0, 1]) if len(both) > 2 else None}
    return out


def plot(records: list[dict], path: Path, lams=LAMS) -> None:
    """Smoother ω against the IS estimate (±2 SE) at each λ; marker colour = tier."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    colours = {"near": "tab:blue", "mid": "tab:orange", "far": "tab:red"}
    fig, axes = plt.subplots(1, len(lams) + 1, figsize=(4.2 * (len(lams) + 1), 4.3))
    for ax, lam in zip(axes, lams):
        recs = records_for(records, lam, "is")
        lo, hi = np.inf, -np.inf
        for tier, c in colours.items():
            rs = [r for r in recs if r["tier"] == tier and r["ess"] >= pim.MIN_ESS]
            if rs:
                mc = np.array([r["u_mc"][0] for r in rs])
                sm = np.array([r["u_smoother"][0] for r in rs])
                ax.errorbar(mc, sm, xerr=2 * np.array([r["se"][0] for r in rs]), fmt="o", ms=3.5, color=c,
                            alpha=0.8, capsize=2, label=f"{tier} ({len(rs)})")
                lo, hi = min(lo, mc.min(), sm.min()), max(hi, mc.max(), sm.max())
        if np.isfinite(lo):
            ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        low = sum(r["ess"] < pim.MIN_ESS for r in recs)
        ax.set_title(f"λ = {lam:g}: ω, IS (ESS < {pim.MIN_ESS:g}: {low} left out)", fontsize=9)
        ax.set_xlabel("importance-sampled PI ω (rad/s), ±2 SE")
        ax.set_ylabel("smoother ω (rad/s)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    bx = axes[-1]
    for lam, mk in zip(lams, "os^"):
        for est, fill in (("is", True), ("plain", False)):
            recs = records_for(records, lam, est)
            if recs:
                bx.scatter([r["formation_error"] for r in recs], [max(r["ess"], 1.0) for r in recs], s=12,
                           marker=mk, facecolors=None if fill else "none",
                           edgecolors=None if fill else "k", label=f"λ = {lam:g}, {est}")
    bx.set_xscale("log")
    bx.set_yscale("log")
    bx.set_xlabel("formation error of the state, m")
    bx.set_ylabel("effective sample size")
    bx.legend(fontsize=7)
    bx.grid(alpha=0.3, which="both")
    fig.suptitle("Path-integral control (52) by importance sampling (smoother-feedback proposal) "
                 "against the smoother, pentagon states from runtime records")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_is_check(out_dir, run_dirs: list[Path], per_run: int, paths: int, seed: int = 0,
                 progress: bool = False, part: tuple[int, int] = (0, 1), compute: bool = True) -> dict:
    """Every state of ``states_from_runs`` through ``check_state``; resumable through
    ``is_states*.jsonl``; writes ``is_check.json`` and ``is_check.png``.

    part (i, n): compute only the states with index ≡ i (mod n), into ``is_states.part<i>.jsonl``
    (n worker processes side by side); the summary reads every part."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    states = states_from_runs(run_dirs, per_run)
    log = out / ("is_states.jsonl" if part == (0, 1) else f"is_states.part{part[0]}.jsonl")
    done = {}
    for f in sorted(out.glob("is_states*.jsonl")):
        for line in f.read_text(encoding="utf-8").splitlines():
            try:
                r = json.loads(line)
            except ValueError:
                continue
            if r.get("paths") == paths and r["index"] < len(states):
                done[r["index"]] = r
    todo = [i for i in range(len(states)) if i not in done and i % part[1] == part[0]] if compute else []
    for i, rec in appended(log, todo, lambda i: check_state(i, states[i], paths, seed) | {"paths": paths},
                           progress=progress, desc="IS path-integral check", unit="state", total=len(states),
                           initial=len(states) - len(todo), mininterval=1.0):
        done[i] = rec
    records = [done[i] for i in sorted(done)]
    result = {"config": {"lams": list(LAMS), "paths": paths, "states": len(records), "seed": seed,
                         "runs": [str(r) for r in run_dirs], "per_run": per_run, "proposal":
                         "linearised smoother feedback (knots every 10 steps), clipped to ±%g" % U_CLIP,
                         "min_ess": pim.MIN_ESS},
              "summary": summarise_all(records), "states": records}
    (out / "is_check.json").write_text(json.dumps(result, indent=1), encoding="utf-8")
    plot(records, out / "is_check.png")
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.pi_importance",
                                description="Importance-sampled path-integral check of the smoother at "
                                            "λ = 1, 10, 100 on pentagon states from runtime records "
                                            "(resumable; writes is_check.json / .png).")
    p.add_argument("runs", nargs="+", type=Path, help="run directories (records) to take states from")
    p.add_argument("--per-run", type=int, default=20, help="states per run (default 20)")
    p.add_argument("--paths", type=int, default=10_000, help="paths per estimate (default 10,000)")
    p.add_argument("--out", type=Path, default=Path("results/analysis/is_check"), help="output folder")
    p.add_argument("--seed", type=int, default=0, help="seed of the Monte-Carlo noise (default 0)")
    p.add_argument("--part", default="0/1", metavar="I/N",
                   help="compute only the states with index ≡ I (mod N): N workers side by side")
    args = p.parse_args(argv)
    i, n = (int(v) for v in args.part.split("/"))
    res = run_is_check(args.out, args.runs, args.per_run, args.paths, args.seed, progress=sys.stderr.isatty(),
                       part=(i, n))
    print(json.dumps({k: {kk: vv for kk, vv in v.items() if kk in ("overall", "trusted", "ess_quartiles",
                                                                     "excluded_low_ess", "disagreement")}
                      if isinstance(v, dict) else v for k, v in res["summary"].items()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
