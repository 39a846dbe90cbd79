"""``results/FAR_STATES.md`` and the far-state figure, generated from the saved data.

Reads ``results/analysis/far_states/`` (the state records of ``analysis.far_states``,
``smc_validation.json`` of ``analysis.pi_smc``, ``bench.json`` of
``python -m experiments.bench.kernel --smoother iterated --json``, ``closed_loop.json`` of
``experiments.far_closed_loop``), Fig. 8 at λ = 1 with the iterated smoother
(``results/analysis/mpc_compare_lam1``) and the sweep's λ = 1 cells
(``results/analysis/sweep/smoother.json``), and fills
``analysis/templates/far_states.md``: the prose lives in the template, every number
comes from the data.
"""

from __future__ import annotations

import json
from pathlib import Path
from string import Template

import numpy as np

from analysis import far_states as fs
from protocol.messages import CONVERGED_STATUSES

TEMPLATE = Path(__file__).parent / "templates" / "far_states.md"
REPORT = Path("results/FAR_STATES.md")
FIGURE = Path("results/figures/far_states.png")
MPC_LAM1 = Path("results/analysis/mpc_compare_lam1/mpc_compare.json")
SWEEP = Path("results/analysis/sweep/smoother.json")


def _f(x, d=3):
    return "n/a" if x is None else f"{x:.{d}f}"


def _row(name, s):
    conv = f"{s['converged']}/{s['states']}" if "converged" in s else "one pass"
    return (f"| {name} | {_f(s['median_abs_diff_omega'])} | {_f(s['max_abs_diff_omega'])} | "
            f"{_f(s['median_abs_diff_accel'])} | {_f(s['max_abs_diff_accel'])} | {_f(s['corr_omega'], 4)} | "
            f"{_f(s['corr_accel'], 4)} | {_f(s['median_abs_z_omega'], 1)} | {conv} | "
            f"{_f(s.get('median_iters'), 0) if 'median_iters' in s else '1'} | {_f(s['median_ms'], 1)} |")


def table(summary: dict) -> str:
    head = ("| smoother | median abs dω | max abs dω | median abs da | max abs da | corr ω | corr a | "
            "median abs z_ω | converged | median passes | median ms |\n|---|---|---|---|---|---|---|---|---|---|---|")
    return head + "\n" + "\n".join(_row(n, summary["by_smoother"][n]) for n in fs.SMOOTHERS)


def state_table(recs: list[dict]) -> str:
    out = ["| # | robot | formation error m | SMC ω ± SE | SMC a ± SE | unscented ω, a | iterated ω, a | status, passes |",
           "|---|---|---|---|---|---|---|---|"]
    for r in recs:
        u, se = r["smc"]["u"], r["smc"]["se"]
        out.append(f"| {r['index']} | {r['robot']} | {r['formation_error']:.1f} | {u[0]:.3f} ± {se[0]:.3f} | "
                   f"{u[1]:.3f} ± {se[1]:.3f} | {r['unscented']['u'][0]:.3f}, {r['unscented']['u'][1]:.3f} | "
                   f"{r['iterated']['u'][0]:.3f}, {r['iterated']['u'][1]:.3f} | "
                   f"{r['iterated']['status']}, {r['iterated']['iters']} |")
    return "\n".join(out)


def validation_text(val: dict | None) -> str:
    if not val:
        return "(no validation data saved)"
    lines = ["| linear-Gaussian problem | exact u | SMC ± SE | z |", "|---|---|---|---|"]
    for r in val["linear_gaussian"]:
        for c in range(len(r["exact"])):
            lines.append(f"| seed {r['seed']}, component {c} | {r['exact'][c]:.4f} | {r['smc'][c]:.4f} ± "
                         f"{r['se'][c]:.4f} | {r['z'][c]:+.2f} |")
    near = val.get("near_vs_plain_mc", [])
    if near:
        z = np.abs(np.array([r["z"] for r in near]))
        d = np.abs(np.array([np.array(r["smc"]) - np.array(r["mc"]) for r in near]))
        lines.append("")
        lines.append(f"Near formation (λ = 100, {len(near)} states, all {z.shape[1]} components): SMC against plain "
                     f"Monte Carlo ({val['config']['mc_paths']} paths; ESS {min(r['mc_ess'] for r in near):.0f}-"
                     f"{max(r['mc_ess'] for r in near):.0f}) in units of their joint SE: median abs z "
                     f"{np.median(z):.2f}, {100 * np.mean(z <= 2):.0f} % within 2 (N(0, 1) would give 0.67 and 95 %); "
                     f"absolute differences: median {np.median(d):.4f}, largest {d.max():.4f} (rad/s, m/s²), "
                     f"against a median SMC SE of {np.median([r['smc_se'] for r in near]):.4f} and plain-MC SE "
                     f"of {np.median([r['mc_se'] for r in near]):.4f}. An SE from {val['config']['runs']} "
                     f"runs is itself uncertain (a t-distribution with runs − 1 degrees of freedom), and the runs "
                     f"share one Laplace start, so the SMC SE can understate its error: read the absolute "
                     f"differences as the floor near formation.")
    return "\n".join(lines)


def bench_text(rows: list | None) -> str:
    if not rows:
        return "(no benchmark saved)"
    out = ["| M | mode | default median ms | iterated median ms | ratio | median passes | measured |",
           "|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["m"], r["mode"] != "infinite")):
        out.append(f"| {r['m']} | {r['mode']} | {r['default_median_ms']:.1f} | {r['median_ms']:.1f} | "
                   f"{r['ratio_of_medians']:.1f}x | {r['median_passes']:g} | {r.get('date', 'undated')} |")
    return "\n".join(out)


def closed_summary(rows: list | None) -> list[dict]:
    """One row per (case, smoother) of ``closed_loop.json`` (``experiments.far_closed_loop``):
    runs, successes (F within the simulated time), time to F (median, range over the runs
    that reached it), final error (median), closest approach, compute per correction (the
    median over runs of each run's median and p90), status counts summed, non-converged share."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows or []:
        groups.setdefault((r.get("case", r.get("scenario", "pentagon-infinite-lam1")), r["smoother"]), []).append(r)
    out = []
    for (case, smoother), rs in groups.items():
        ttf = [r["time_to_formation"] for r in rs if r["time_to_formation"] is not None]
        statuses: dict[str, int] = {}
        for r in rs:
            for st, n in (r.get("status_counts") or {}).items():
                statuses[st] = statuses.get(st, 0) + n
        commands = sum(statuses.values())
        not_converged = sum(n for st, n in statuses.items() if st not in CONVERGED_STATUSES)
        med = (lambda key: float(np.median([r[key] for r in rs if r.get(key) is not None]))
               if any(r.get(key) is not None for r in rs) else None)
        hist: dict[int, int] = {}
        for r in rs:
            for k, c in (r.get("passes_histogram") or {}).items():
                hist[int(k)] = hist.get(int(k), 0) + c
        passes = np.repeat(np.array(list(hist), dtype=float), list(hist.values())) if hist else np.zeros(0)
        out.append({"case": case, "smoother": smoother, "runs": len(rs), "duration": rs[0]["duration"],
                    "passes_median": float(np.median(passes)) if passes.size else None,
                    "passes_mean": float(passes.mean()) if passes.size else None,
                    "passes_at_most_2": float(np.mean(passes <= 2)) if passes.size else None,
                    "successes": len(ttf), "ttf_median": float(np.median(ttf)) if ttf else None,
                    "ttf_min": min(ttf) if ttf else None, "ttf_max": max(ttf) if ttf else None,
                    "final_error_median": med("formation_error_final"),
                    "min_distance": min(r["min_distance"] for r in rs), "collisions": sum(r["collisions"] for r in rs),
                    "compute_median": med("compute_ms_median"), "compute_p90": med("compute_ms_p90"),
                    "status_counts": dict(sorted(statuses.items())),
                    "not_converged_share": not_converged / commands if commands else None})
    return out


def _pct(x):
    return "–" if x is None else f"{100 * x:.1f} %"


def closed_text(rows: list | None, per_seed: bool = True) -> str:
    """The closed-loop table of ``closed_summary`` and, with ``per_seed``, the times to F per seed."""
    if not rows:
        return "(no closed-loop runs saved)"
    out = ["| scenario | smoother | runs | F within the run | time to F s: median (range) | final error m (median) | "
           "min distance m | compute ms per correction: median, p90 | iterated status counts | not converged | "
           "passes: median, mean, share ≤ 2 |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in closed_summary(rows):
        rng = "" if c["ttf_min"] is None else f" ({c['ttf_min']:.1f}-{c['ttf_max']:.1f})"
        out.append(f"| {c['case']} | {c['smoother']} | {c['runs']} | {c['successes']}/{c['runs']} | "
                   f"{_f(c['ttf_median'], 1)}{rng} | {_f(c['final_error_median'], 2)} | {_f(c['min_distance'], 2)} | "
                   f"{_f(c['compute_median'], 1)}, {_f(c['compute_p90'], 1)} | {c['status_counts'] or '–'} | "
                   f"{_pct(c['not_converged_share'])} | "
                   + ("–" if c["passes_median"] is None else
                      f"{c['passes_median']:g}, {c['passes_mean']:.1f}, {_pct(c['passes_at_most_2'])}") + " |")
    if not per_seed:
        return "\n".join(out)
    by: dict[tuple, dict] = {}
    for r in rows:
        by.setdefault((r.get("case", r.get("scenario")), r["seed"]), {})[r["smoother"]] = r
    out += ["", "Time to F per seed, s (default → iterated; \"–\" not reached within the run, n/a not run):", "",
            "| scenario | " + " | ".join(f"seed {s}" for s in sorted({k[1] for k in by})) + " |",
            "|---|" + "---|" * len({k[1] for k in by})]
    for case in dict.fromkeys(k[0] for k in by):
        cells = []
        for seed in sorted({k[1] for k in by}):
            v = by.get((case, seed), {})
            ttf = [("n/a" if sm not in v else "–" if v[sm]["time_to_formation"] is None
                    else _f(v[sm]["time_to_formation"], 1)) for sm in ("unscented", "iterated")]
            cells.append(" → ".join(ttf) if v else "")
        out.append(f"| {case} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def mpc_text(res: dict | None) -> str:
    """Fig. 8 at λ = 1 with the iterated smoother (``analysis.mpc_compare --add-iterated``)."""
    if not res or "iterated" not in res:
        return "(not run: `python -m analysis.mpc_compare --lam 1 --add-iterated --out results/analysis/mpc_compare_lam1`)"
    tm, it, cl = res["timing"], res["iterated"], res["closed_loop"]
    t = np.array(cl["infinite"]["t"])
    marks = [x for x in (5.0, 10.0, 15.0) if x < cl["duration"]] + [cl["duration"]]
    names = (("reference", "reference law alone"), ("infinite", "default smoother"),
             ("iterated", "iterated smoother"), ("mpc", "MPC (IPOPT, warm-started)"))
    out = ["| controller | " + " | ".join(f"error at {x:g} s, m" for x in marks) +
           " | compute per step, all 5 robots, ms (median) | solver status counts |",
           "|---|" + "---|" * (len(marks) + 2)]
    for mode, label in names:
        loop = cl[mode]
        err = np.array(loop["formation_error"])
        vals = [err[int(np.argmin(np.abs(t - x)))] for x in marks]
        statuses = loop.get("status_counts") or loop.get("mpc_status_counts") or "–"
        out.append(f"| {label} | " + " | ".join(f"{v:.2f}" for v in vals) +
                   f" | {loop['median_step_ms_all_robots']:.1f} | {statuses} |")
    out += ["", f"Timing states ({it['count']}, M = 4, agent 0's view, seed {res.get('seed', 0)}): default smoother "
            f"{it['median_default_ms']:.1f} ms and iterated {it['median_iterated_ms']:.1f} ms per correction "
            f"(medians, alternating, same run; {it['converged']}/{it['count']} converged); MPC cold "
            f"{tm['median_mpc_ms']:.0f} ms (the saved run, {tm['mpc_converged']}/{tm['count']} converged). "
            f"Median |ω_iterated − ω_MPC| {np.median([abs(r['u_iterated'][0] - r['u_mpc'][0]) for r in it['states']]):.3f} rad/s, "
            f"|ω_default − ω_MPC| {np.median([abs(r['u_smoother'][0] - r['u_mpc'][0]) for r in it['states']]):.3f} rad/s."]
    return "\n".join(out)


def sweep_text(res: dict | None) -> str:
    """The sweep's λ = 1 cells, default against iterated (``analysis.sweep --smoothers``)."""
    if not res or not res.get("cells"):
        return "(not run: `python -m analysis.sweep --smoothers --seeds 5`)"
    cfg = res["config"]
    out = [f"{cfg['episodes_paired']} paired episodes of {cfg['duration']:g} s, seeds 1-{cfg['seeds']}, λ = "
           f"{cfg['lam']:g}, the paper's law.", "",
           "| R | σ | v₀ m/s | smoother | success | time to F s (median) | final error m (median) | "
           "state cost (median) | compute ms/call: median, p90 | not converged |", "|---|---|---|---|---|---|---|---|---|---|"]
    for c in sorted(res["cells"], key=lambda c: (c["size"], c["sigma"], c["speed"], c["smoother"] != "unscented")):
        out.append(f"| {c['size']} | {c['sigma']:g} | {c['speed']:g} | {c['smoother']} | {c['successes']}/{c['seeds']} | "
                   f"{_f(c['time_to_formation_median'], 1)} | {_f(c['formation_error_final_median'], 2)} | "
                   f"{_f(c['state_cost_median'], 0)} | {_f(c['compute_ms_median'], 2)}, "
                   f"{_f(c['compute_ms_p90_median'], 1)} | {_pct(c['not_converged_share'])} |")
    return "\n".join(out)


def tradeoff_text(rows: list | None) -> str:
    if not rows:
        return "(not run)"
    out = ["| at most passes | tolerance | cost tolerance (nats) | mean passes | median abs dω | median abs da | "
           "corr ω | median ms |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        passes = f"{r['mean_passes']:.1f}" if "mean_passes" in r else "–"
        out.append(f"| {r['passes_cap']} | {r.get('tol', 1e-3):g} | {r.get('cost_tol', 0.0):g} | {passes} | "
                   f"{r['median_abs_diff_omega']:.3f} | {r['median_abs_diff_accel']:.3f} | {r['corr_omega']:.4f} | "
                   f"{r['median_ms']:.0f} |")
    return "\n".join(out)


def cost_target(rows: list | None) -> str:
    r4 = [r for r in rows or [] if r["m"] == 4 and r["mode"] == "infinite"]
    if not r4:
        return ""
    ratio = r4[0]["ratio_of_medians"]
    return (f"Target ≤ 5× the default at M = 4: {'met' if ratio <= 5 else 'NOT met'} "
            f"({ratio:.0f}× for the infinite horizon, median {r4[0]['median_passes']:g} passes).")


def closed_loop_cost_text(rows: list | None) -> str:
    """The per-correction cost on an iterated episode's own views (``bench.kernel --closed-loop``)."""
    if not rows:
        return "(not run)"
    out = ["| scenario | mode | M | tolerance | corrections | default median ms | iterated cold ms (ratio, passes) | "
           "iterated warm ms (ratio, passes) | ratio of means cold, warm | starts | measured |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['scenario']} {' '.join(r['params'])} | {r['mode']} | {r['m']} | {r['tol']:g} | "
                   f"{r['corrections']} | {r['default_median_ms']:.2f} | {r['cold_median_ms']:.1f} "
                   f"({r['ratio_cold']:.1f}×, {r['median_passes_cold']:g}) | {r['warm_median_ms']:.1f} "
                   f"({r['ratio_warm']:.1f}×, {r['median_passes_warm']:g}) | {r['ratio_mean_cold']:.1f}×, "
                   f"{r['ratio_mean_warm']:.1f}× | {r['starts']} | {r.get('date', 'undated')} |")
    r4 = [r for r in rows if r["m"] == 4 and r["mode"] == "infinite"]
    if r4:
        ratio, mean = r4[0]["ratio_warm"], r4[0]["ratio_mean_warm"]
        verdict = ("met" if ratio <= 5 and mean <= 5 else "met on the median, NOT on the mean" if ratio <= 5
                   else "NOT met")
        out.append(f"\nTarget ≤ 5× the default at M = 4, in closed loop with the warm start: {verdict} "
                   f"(the infinite horizon: {ratio:.1f}× the median, {mean:.1f}× the mean, the default's median "
                   f"{r4[0]['default_median_ms']:.2f} ms in that run).")
    return "\n".join(out)


FRESH = "; another seed's draw (`python -m analysis.far_states run --seed S`), not the states the defaults were chosen on"


def fresh_tags() -> list[str]:
    """The far λ = 1 sets drawn with a seed other than the shipped set's
    (``python -m analysis.far_states run --seed S``: ``far_lam1_seedS``)."""
    return sorted({tag for f in fs.OUT.glob("*.jsonl") if fs.fresh_draw(tag := f.name.split(".")[0])})


def verdicts(summary: dict) -> str:
    """The iterated smoother's three accuracy targets (issue 21) on one set of states."""
    it = summary["by_smoother"]["iterated"]
    targets = [("median abs dω ≤ 0.05 rad/s", it["median_abs_diff_omega"] <= 0.05),
               ("median abs da ≤ 0.1 m/s²", it["median_abs_diff_accel"] <= 0.1),
               ("correlation of ω ≥ 0.99", it["corr_omega"] >= 0.99)]
    return "\n".join(f"- {t}: {'met' if ok else 'NOT met'}" for t, ok in targets)


def _load_json(path: Path):
    return json.loads(path.read_text()) if path.is_file() else None


def write() -> None:
    far = fs.load("far_lam1")
    summary = fs.summary(far)
    extra = {}
    fresh = set(fresh_tags())
    for tag in ("near_lam1", "far_lam100", *sorted(fresh)):
        recs = fs.load(tag)
        if recs:
            extra[tag] = fs.summary(recs)
    val = _load_json(fs.OUT / "smc_validation.json")
    bench = [r for f in sorted(fs.OUT.glob("bench*.json")) for r in json.loads(f.read_text())]
    closed = _load_json(fs.OUT / "closed_loop.json")
    (fs.OUT / "summary.json").write_text(json.dumps({"far_lam1": summary, **extra}, indent=1))
    fs.write_csv(far, fs.OUT / "far_lam1.csv")
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fs.plot({"far_lam1": far}, FIGURE)
    un = summary["by_smoother"]["unscented"]
    other = "\n\n".join(f"**{tag}** ({s['states']} states{FRESH if tag in fresh else ''}):\n\n{table(s)}"
                        + (f"\n\n{verdicts(s)}" if tag in fresh else "") for tag, s in extra.items()) \
        or "(not run)"
    text = Template(TEMPLATE.read_text()).substitute(
        states=summary["states"], fe_lo=_f(summary["formation_error_range"][0], 1),
        fe_hi=_f(summary["formation_error_range"][1], 1), table=table(summary),
        se_omega=_f(summary["smc_median_se"][0], 4), se_accel=_f(summary["smc_median_se"][1], 4),
        se_omega_max=_f(summary["smc_max_se"][0], 4), se_accel_max=_f(summary["smc_max_se"][1], 4),
        lap_omega=_f(summary["laplace_vs_smc_median_abs_diff"][0], 4),
        lap_accel=_f(summary["laplace_vs_smc_median_abs_diff"][1], 4),
        temps=_f(summary["smc_median_temperatures"], 0), smc_s=_f(summary["smc_median_seconds"], 0),
        runs=len(far[0]["smc"]["runs"]), particles=far[0]["smc"]["particles"], moves=far[0]["smc"]["moves"],
        targets=verdicts(summary),
        un_domega=_f(un["median_abs_diff_omega"]), un_daccel=_f(un["median_abs_diff_accel"]),
        cost_target=cost_target(bench),
        validation=validation_text(val), bench=bench_text(bench), closed=closed_text(closed),
        other=other, states_table=state_table(far),
        tradeoff=tradeoff_text(_load_json(fs.OUT / "far_lam1_tradeoff.json")),
        tradeoff_fresh="".join(f"\nThe same on {tag} (`python -m analysis.far_states tradeoff {tag}`):\n\n"
                               f"{tradeoff_text(rows)}\n" for tag in sorted(fresh)
                               if (rows := _load_json(fs.OUT / f"{tag}_tradeoff.json"))),
        closed_cost=closed_loop_cost_text(_load_json(fs.OUT / "closed_loop_cost.json")),
        mpc=mpc_text(_load_json(MPC_LAM1)), sweep=sweep_text(_load_json(SWEEP)))
    REPORT.write_text(text)


if __name__ == "__main__":
    write()
