"""Far from formation: the smoothers against a tempered-SMC estimate of the PI control (52).

States: robot ``index mod 5``'s view of a random pentagon start (docs/controller.md §5
section 5's scenario default: box ±10 m, pairs ≥ 2 m apart, headings in
±π/3, speed 1 m/s; slots assigned), drawn from ``default_rng([seed, tier
code])`` and kept in the order drawn if the view's formation error
Σ_m |r_m − δ_m| lies in the tier's range (far: 5-25 m; near: ≤ 1 m, from the
perturbed-pentagon tier of ``analysis.pi_montecarlo``). No state is chosen by
hand. At each state: the paper's unscented smoother, the iterated smoothers
(``agents.iterated``) and ``analysis.pi_smc`` (independent runs → SE).

``python -m analysis.far_states run --count 30 [--part I/N]`` appends to
``results/analysis/far_states/<tag>.jsonl`` (resumable, N workers side by
side; <tag> is ``far_lam1``, or ``far_lam1_seedS`` with ``--seed S``: a fresh draw); ``python -m analysis.far_states_report`` writes the summary JSON, the
CSV, the figure and ``results/FAR_STATES.md`` from them.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import time
from pathlib import Path

import numpy as np

from agents.config import ControllerConfig
from agents.controller import correction
from agents.model import build_problem, measure_of
from analysis import pi_montecarlo as pim
from analysis.closedloop import local_view
from analysis import pi_smc
from analysis.resume import appended

OUT = Path("results/analysis/far_states")
SMOOTHERS = ("unscented", "iterated", "iterated-posterior")
TIERS = {"far": ("far", 5.0, 25.0), "near": ("near", 0.0, 1.0)}


def draw_states(tier: str, count: int, seed: int) -> list[dict]:
    """The first ``count`` states of the tier's range, in the order drawn (module docstring)."""
    source, lo, hi = TIERS[tier]
    rng = np.random.default_rng([seed, 1 if tier == "far" else 2])
    out = []
    config = ControllerConfig()
    draws = 0
    while len(out) < count:
        for t, states, deltas in pim.pentagon_states(1, rng):
            if t != source:
                continue
            robot = draws % 5
            draws += 1
            problem = build_problem(local_view(states, robot, None, deltas), config)
            fe = float(np.sum(np.abs(measure_of(problem)[:problem.m] - problem.delta)))
            if lo <= fe <= hi:
                out.append({"states": states, "deltas": deltas, "robot": robot, "formation_error": fe})
    return out[:count]


def check(idx: int, st: dict, lam: float, particles: int, moves: int, runs: int, seed: int) -> dict:
    config = ControllerConfig(lam=lam)
    problem = build_problem(local_view(st["states"], st["robot"], None, st["deltas"]), config)
    rec = {"index": idx, "seed": seed, "robot": st["robot"], "formation_error": st["formation_error"], "lam": lam,
           "min_distance": float(np.min(measure_of(problem)[:problem.m]))}
    for name in SMOOTHERS:
        cfg = config.replace(smoother=name)
        correction(problem, "infinite", cfg)                      # compiled and warm
        t0 = time.perf_counter()
        c = correction(problem, "infinite", cfg)
        rec[name] = {"u": c.u.tolist(), "status": c.status, "iters": c.iters,
                     "ms": (time.perf_counter() - t0) * 1e3}
    est = pi_smc.estimate(pi_smc.problem_model(problem, config), particles, moves, runs, [seed, idx, int(lam)])
    rec["smc"] = {"u": est.u.tolist(), "se": est.se.tolist(), "runs": est.runs, "laplace_u": est.laplace_u.tolist(),
                  "laplace_iters": est.laplace_iters, "seconds": est.seconds, "particles": particles,
                  "moves": moves}
    return rec


def _files(tag: str) -> list[Path]:
    """The record files of one tag (``far_lam1`` must not pick up ``far_lam100``'s)."""
    return sorted([*OUT.glob(f"{tag}.jsonl"), *OUT.glob(f"{tag}.part*.jsonl")])


def set_tag(tier: str, lam: float, seed: int) -> str:
    """The records' name: ``far_lam1`` for seed 0 (the shipped set), ``far_lam1_seed7`` for another
    draw (states no earlier run has seen)."""
    return f"{tier}_lam{lam:g}" + (f"_seed{seed}" if seed else "")


def fresh_draw(tag: str) -> bool:
    """Whether ``tag`` names a far λ = 1 set drawn with another seed than the shipped set's
    (``set_tag("far", 1, S)``, S > 0)."""
    return re.fullmatch(r"far_lam1_seed[1-9][0-9]*", tag) is not None


def run(tier: str, count: int, lam: float, particles: int, moves: int, runs: int, seed: int,
        part: tuple[int, int]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    tag = set_tag(tier, lam, seed)
    log = OUT / (f"{tag}.jsonl" if part == (0, 1) else f"{tag}.part{part[0]}.jsonl")
    done = {json.loads(line)["index"] for f in _files(tag) for line in f.read_text().splitlines()
            if line.strip()}
    states = draw_states(tier, count, seed)
    todo = [i for i in range(len(states)) if i not in done and i % part[1] == part[0]]
    for i, rec in appended(log, todo, lambda i: check(i, states[i], lam, particles, moves, runs, seed)):
        print(f"{tag} {i}: fe {rec['formation_error']:.1f} smc {np.round(rec['smc']['u'][:2], 3)} "
              + " ".join(f"{n} {np.round(rec[n]['u'][:2], 3)}" for n in SMOOTHERS), flush=True)


def resmooth(tag: str) -> None:
    """Recompute every record's smoother fields with the current code (the SMC estimate kept):
    the smoothers are cheap, the estimate is not, and the record must describe the code shipped."""
    states = {}
    for f in _files(tag):
        recs = [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
        for r in recs:
            tier = tag.split("_")[0]
            if tier not in states:
                states[tier] = draw_states(tier, 1 + max(x["index"] for x in load(tag)), r.get("seed", 0))
            st = states[tier][r["index"]]
            config = ControllerConfig(lam=r["lam"])
            problem = build_problem(local_view(st["states"], st["robot"], None, st["deltas"]), config)
            for name in SMOOTHERS:
                cfg = config.replace(smoother=name)
                correction(problem, "infinite", cfg)
                t0 = time.perf_counter()
                c = correction(problem, "infinite", cfg)
                r[name] = {"u": c.u.tolist(), "status": c.status, "iters": c.iters,
                           "ms": (time.perf_counter() - t0) * 1e3}
        f.write_text("".join(json.dumps(r) + "\n" for r in recs))


def tradeoff(tag: str, caps=(3, 5, 10, 20, 50), tols=(1e-3, 3e-3, 1e-2, 3e-2),
             cost_tols=(0.01, 0.1, 1.0)) -> list[dict]:
    """Accuracy against the saved SMC estimates when the iterated smoother stops after ``caps``
    passes (cost ∝ passes; tolerance the default), then at the default cap with the other
    ``tols`` (rad/s, m/s²; the default's row is not repeated), then with the defaults and each
    ``smoother_cost_tol`` of ``cost_tols`` (nats): written to ``<tag>_tradeoff.json``."""
    recs = load(tag)
    states = draw_states(tag.split("_")[0], 1 + max(r["index"] for r in recs), recs[0].get("seed", 0))
    rows = []
    default = ControllerConfig()
    runs = [(c, default.smoother_tol, default.smoother_cost_tol) for c in caps]
    runs += [(default.smoother_iters, t, default.smoother_cost_tol) for t in tols
             if (default.smoother_iters, t, default.smoother_cost_tol) not in runs]
    runs += [(default.smoother_iters, default.smoother_tol, c) for c in cost_tols
             if (default.smoother_iters, default.smoother_tol, c) not in runs]
    for cap, tol, cost_tol in runs:
        us, ms, passes = [], [], []
        for r in recs:
            st = states[r["index"]]
            config = ControllerConfig(lam=r["lam"], smoother="iterated", smoother_iters=cap, smoother_tol=tol,
                                      smoother_cost_tol=cost_tol)
            problem = build_problem(local_view(st["states"], st["robot"], None, st["deltas"]), config)
            t0 = time.perf_counter()
            c = correction(problem, "infinite", config)
            ms.append((time.perf_counter() - t0) * 1e3)
            us.append(c.u[:2])
            passes.append(c.iters)
        d = np.abs(np.array(us) - np.array([r["smc"]["u"][:2] for r in recs]))
        um = np.array([r["smc"]["u"][0] for r in recs])
        rows.append({"passes_cap": cap, "tol": tol, "cost_tol": cost_tol, "mean_passes": float(np.mean(passes)),
                     "median_abs_diff_omega": float(np.median(d[:, 0])),
                     "median_abs_diff_accel": float(np.median(d[:, 1])),
                     "corr_omega": float(np.corrcoef(np.array(us)[:, 0], um)[0, 1]), "median_ms": float(np.median(ms))})
    (OUT / f"{tag}_tradeoff.json").write_text(json.dumps(rows, indent=1))
    return rows


def load(tag: str) -> list[dict]:
    recs = {}
    for f in _files(tag):
        for line in f.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                recs[r["index"]] = r
    return [recs[i] for i in sorted(recs)]


def stats(recs: list[dict], name: str) -> dict:
    """|Δω|, |Δa| against the SMC estimate (medians, maxima), correlation of ω and of a, z-scores."""
    us = np.array([r[name]["u"][:2] for r in recs])
    um = np.array([r["smc"]["u"][:2] for r in recs])
    se = np.array([r["smc"]["se"][:2] for r in recs])
    d = np.abs(us - um)
    out = {"states": len(recs),
           "median_abs_diff_omega": float(np.median(d[:, 0])), "median_abs_diff_accel": float(np.median(d[:, 1])),
           "max_abs_diff_omega": float(d[:, 0].max()), "max_abs_diff_accel": float(d[:, 1].max()),
           "corr_omega": float(np.corrcoef(us[:, 0], um[:, 0])[0, 1]),
           "corr_accel": float(np.corrcoef(us[:, 1], um[:, 1])[0, 1]),
           "median_abs_z_omega": float(np.median(d[:, 0] / se[:, 0])),
           "median_abs_z_accel": float(np.median(d[:, 1] / se[:, 1])),
           "median_ms": float(np.median([r[name]["ms"] for r in recs]))}
    if name != "unscented":
        out["converged"] = int(sum(r[name]["status"] == "converged" for r in recs))
        out["median_iters"] = float(np.median([r[name]["iters"] for r in recs]))
    return out


def summary(recs: list[dict]) -> dict:
    se = np.array([r["smc"]["se"][:2] for r in recs])
    lap = np.array([r["smc"]["laplace_u"][:2] for r in recs])
    um = np.array([r["smc"]["u"][:2] for r in recs])
    return {"states": len(recs),
            "formation_error_range": [float(min(r["formation_error"] for r in recs)),
                                      float(max(r["formation_error"] for r in recs))],
            "smc_median_se": np.median(se, axis=0).tolist(),
            "smc_max_se": se.max(axis=0).tolist(),
            "smc_median_seconds": float(np.median([r["smc"]["seconds"] for r in recs])),
            "smc_median_temperatures": float(np.median([t["temperatures"] for r in recs for t in r["smc"]["runs"]])),
            "laplace_vs_smc_median_abs_diff": np.median(np.abs(lap - um), axis=0).tolist(),
            "by_smoother": {n: stats(recs, n) for n in SMOOTHERS}}


def write_csv(recs: list[dict], path: Path) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "lam", "robot", "formation_error", "smc_omega", "smc_accel", "se_omega", "se_accel"]
                   + [f"{n}_{q}" for n in SMOOTHERS for q in ("omega", "accel", "status", "iters", "ms")])
        for r in recs:
            w.writerow([r["index"], r["lam"], r["robot"], f"{r['formation_error']:.4f}", *r["smc"]["u"][:2],
                        *r["smc"]["se"][:2]]
                       + [v for n in SMOOTHERS for v in (*r[n]["u"][:2], r[n]["status"], r[n]["iters"],
                                                         f"{r[n]['ms']:.3f}")])


def plot(groups: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    colours = {"unscented": "tab:red", "iterated": "tab:blue", "iterated-posterior": "tab:green"}
    recs = groups["far_lam1"]
    for ax, comp, unit in ((axes[0], 0, "ω (rad/s)"), (axes[1], 1, "a (m/s²)")):
        um = np.array([r["smc"]["u"][comp] for r in recs])
        se = np.array([r["smc"]["se"][comp] for r in recs])
        for n in SMOOTHERS:
            ax.errorbar(um, [r[n]["u"][comp] for r in recs], xerr=2 * se, fmt="o", ms=3.5, alpha=0.75,
                        color=colours[n], label=n, capsize=1.5)
        lo, hi = um.min(), um.max()
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_xlabel(f"tempered-SMC PI control {unit}, ±2 SE")
        ax.set_ylabel(f"smoother {unit}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Far from formation (5-25 m), λ = 1, M = 4, infinite horizon: {len(recs)} states")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.far_states", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="compute states (resumable)")
    r.add_argument("--tier", choices=sorted(TIERS), default="far")
    r.add_argument("--count", type=int, default=30)
    r.add_argument("--lam", type=float, default=1.0)
    r.add_argument("--particles", type=int, default=300)
    r.add_argument("--moves", type=int, default=3)
    r.add_argument("--runs", type=int, default=3)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--part", default="0/1", metavar="I/N")
    rs = sub.add_parser("resmooth", help="recompute the smoothers' fields of saved records with this code")
    rs.add_argument("tag", help="e.g. far_lam1")
    tr = sub.add_parser("tradeoff", help="accuracy against the saved SMC estimates per cap on the passes, "
                        "tolerance and cost tolerance")
    tr.add_argument("tag", help="e.g. far_lam1")
    args = p.parse_args(argv)
    if args.cmd == "run":
        i, n = (int(v) for v in args.part.split("/"))
        run(args.tier, args.count, args.lam, args.particles, args.moves, args.runs, args.seed, (i, n))
        return 0
    if args.cmd == "tradeoff":
        print(json.dumps(tradeoff(args.tag), indent=1))
        return 0
    resmooth(args.tag)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
