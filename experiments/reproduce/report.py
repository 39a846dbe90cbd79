"""RESULTS.md: ``experiments/results_template.md`` with its ``$placeholders`` filled from a run's data.

The prose lives in the template; every number, table and verdict that fills it is
computed here from what the pipeline collected (``Reproduction.data``, ``.figures``,
``.reused``, ``.pending``, ``.errors``), with the verdicts' rules in ``verdicts``.
Nothing is run here: ``--report-only`` writes RESULTS.md from the data a previous run
left in the results folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.config import ControllerConfig
from experiments import batch

from .verdicts import PAPER, RULES, fig3_facts, fmt, fmt_q, summary, v_mpc, verdict_rows

TEMPLATE = Path(__file__).resolve().parents[1] / "results_template.md"


def _img(r, key: str) -> str:
    p = r.figures.get(key)
    return f"![{key}](figures/{p.name})" if p else f"*(figure {key} not produced in this run)*"


def _ctl_sentence(s: dict | None, name: str) -> str:
    if s is None:
        return f"{name}: not run."
    ttf = s["time_to_formation_q"]
    reached = (f"reached F in {s['successes']}/{s['episodes']} seeds"
               + (f" (time to F median {ttf[1]:.1f} s, quartiles {ttf[0]:.1f}-{ttf[2]:.1f} s)" if ttf else ""))
    fe = s["formation_error_final_q"]
    return (f"{name} {reached}; final formation error median {fe[1]:.2f} m; "
            f"{s['collisions_total']} collisions; min distance {s['min_distance_min']:.2f} m.")


def fig3_section(r) -> tuple[str, str]:
    head = ("| λ | component | region | cells | sign | exact | nonzero (MCA) | mean abs MCA (rad/s) | "
            "mean abs smoother (rad/s) | corr |\n|---|---|---|---|---|---|---|---|---|---|")
    lines, sentences = [head], []
    for key in ("fig3_lam1", "fig3"):
        f3 = r.data.get(key)
        if not f3:
            continue
        lam = f3["config"]["lam"]
        for comp in ("omega", "omega_1"):
            for reg, a in f3["agreement_slice"][comp].items():
                lines.append(f"| {lam:g} | {comp} | {reg} | {a['cells']} | {fmt(a['sign_agreement'])} | "
                             f"{fmt(a['exact_match'])} | {fmt(a['nonzero_mca'])} | {fmt(a['mean_abs_mca'])} | "
                             f"{fmt(a['mean_abs_smoother'])} | {fmt(a['corr_gradient_raw'])} |")
        fa = fig3_facts(f3)
        a = fa["a"]
        g = f3["grid"]
        reduced = ("" if g["cells"] == 25600 else
                   f", **not the paper's grid**: {g['n_pos']} × {g['n_pos']} × {g['n_ang']} × {g['n_ang']} points, "
                   f"steps {g['pos_step']:g} m, {g['ang_step']:g} rad, {g['n_ctrl']} controls of step "
                   f"{g['ctrl_step']:g} rad/s, MCA value error bound {f3['mca']['error_bound']:.2g}")
        sentences.append(
            f"- **λ = {lam:g}** ({g['cells']} cells{reduced}; MCA {f3['mca']['wall_s']:.0f} s, smoother "
            f"{f3['smoother']['wall_s']:.0f} s; paper 3.7 h and 37.26 s): the MCA policy ω is nonzero on "
            f"{100 * (a['all']['nonzero_mca'] or 0):.0f} % of the slice and the rounded smoother on "
            f"{100 * (a['all']['nonzero_rounded'] or 0):.0f} %; they are equal on "
            f"{100 * (a['all']['exact_match'] or 0):.0f} % of the cells and agree in sign on "
            f"{100 * (a['all']['sign_agreement'] or 0):.0f} % (on the "
            f"{a['all']['nonzero_cells_both']} cells where both are nonzero: "
            f"{fmt(a['all']['sign_agreement_nonzero'])}); r ≤ δ: exact {fmt(a['r_le_delta']['exact_match'])}, "
            f"r > δ: exact {fmt(a['r_gt_delta']['exact_match'])}. The raw smoother correlates with the MCA's "
            f"continuous control at {fmt(a['all']['corr_gradient_raw'])} (r ≤ δ {fmt(a['r_le_delta']['corr_gradient_raw'])}, "
            f"r > δ {fmt(a['r_gt_delta']['corr_gradient_raw'])}). Mean |ω| inside / outside δ: MCA "
            f"{fmt(a['r_le_delta']['mean_abs_mca'])} / {fmt(a['r_gt_delta']['mean_abs_mca'])}, smoother "
            f"{fmt(a['r_le_delta']['mean_abs_smoother'])} / {fmt(a['r_gt_delta']['mean_abs_smoother'])} rad/s. "
            + ("**The paper's Fig. 3 picture appears**: non-trivial maps on the control grid that agree, "
               "small inside δ and larger outside." if fa["picture"] else
               "**The paper's Fig. 3 picture does not appear**: "
               + ("both maps are 0 on the control grid almost everywhere." if fa["trivial"] else
                  ("the maps agree but the correction is not larger outside δ." if fa["alike"] else
                   "the maps are non-trivial but do not agree by the rule above (sign ≥ "
                   f"{RULES.alike_sign}, corr ≥ {RULES.alike_corr})."))))
    return "\n".join(lines), "\n".join(sentences)


def pi_table(pi: dict | None) -> str:
    if not pi:
        return "*(not run)*"
    sm = pi["summary"].get("trusted", pi["summary"]["overall"])
    cfg = pi["config"]
    out = [f"{cfg['states']} pentagon states (M = 4, infinite horizon, λ = {cfg['lam']:g}), {cfg['paths']} paths "
           f"each; states with ESS ≥ 100: {sm['states']} (excluded: {len(pi['summary'].get('excluded_low_ess', []))}).\n",
           "| component | median abs z | within 2 SE | mean z² | correlation | median abs diff | median abs MC |",
           "|---|---|---|---|---|---|---|"]
    for comp in ("omega", "accel", "all"):
        a = sm[comp]
        out.append(f"| {comp} | {a['median_abs_z']:.2f} | {a['within_2se']:.2f} | {a['mean_z2']:.2f} | "
                   f"{fmt(a['correlation'], 3)} | {a['median_abs_diff']:.3g} | {a['median_abs_mc']:.3g} |")
    return "\n".join(out)


def is_section(res: dict | None) -> tuple[str, str, str]:
    if not res:
        return "", "*(not run)*", ""
    cfg, summ = res["config"], res["summary"]
    runs = sorted({Path(r["run"]).name for r in res["states"]})
    tiers = {t: sum(r["tier"] == t for r in res["states"]) for t in ("near", "mid", "far")}
    setup = (f"States: {cfg['states']} from the runtime records of `pentagon-infinite-lam1` ({', '.join(runs)}), "
             f"{cfg['per_run']} per run at evenly spaced times (near / mid / far from the formation: "
             f"{tiers['near']} / {tiers['mid']} / {tiers['far']}, formation error < 1 m, < 5 m, ≥ 5 m); "
             f"{cfg['paths']} paths per estimate; proposal: {cfg['proposal']}. Trusted: ESS ≥ {cfg['min_ess']:g}.")
    lines = ["| λ | estimator | states (trusted) | ESS: median [q1, q3] | median abs z (ω) | within 2 SE (ω) | "
             "mean z² (ω) | corr (ω) | median abs diff ω, rad/s | median abs PI ω, rad/s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    sentences = []
    for lam in cfg["lams"]:
        for est in ("is", "plain"):
            key = f"lam{lam:g}_{est}"
            if key not in summ:
                continue
            sm = summ[key]
            t = sm.get("trusted")
            e = sm["ess_quartiles"]
            name = "importance sampling" if est == "is" else "plain MC"
            if t:
                o = t["omega"]
                lines.append(f"| {lam:g} | {name} | {sm['overall']['states']} ({t['states']}) | {e[1]:.0f} "
                             f"[{e[0]:.0f}, {e[2]:.0f}] | {o['median_abs_z']:.2f} | {o['within_2se']:.2f} | "
                             f"{o['mean_z2']:.2f} | {fmt(o['correlation'], 3)} | {o['median_abs_diff']:.3g} | "
                             f"{o['median_abs_mc']:.3g} |")
            else:
                lines.append(f"| {lam:g} | {name} | {sm['overall']['states']} (0) | {e[1]:.0f} [{e[0]:.0f}, "
                             f"{e[2]:.0f}] | – | – | – | – | – | – |")
            d = sm.get("disagreement") or {}
            if est == "is" and d:
                lab = f"{lam:g}"
                low = [st for st in res["states"] if lab in st["by_lam"]
                       and st["by_lam"][lab]["is"]["ess"] < cfg["min_ess"]]
                ok = [st for st in res["states"] if lab in st["by_lam"]
                      and st["by_lam"][lab]["is"]["ess"] >= cfg["min_ess"]]
                low_t = {t: sum(st["tier"] == t for st in low) for t in ("near", "mid", "far")}
                big_ok = max((abs(st["by_lam"][lab]["u_smoother"][0]) for st in ok), default=0.0)
                big_low = max((abs(st["by_lam"][lab]["u_smoother"][0]) for st in low), default=0.0)
                sentences.append(
                    f"- λ = {lam:g}, where the estimator works: the states with ESS < {cfg['min_ess']:g} are "
                    f"{low_t['near']} near / {low_t['mid']} mid / {low_t['far']} far (formation error up to "
                    f"{max((st['formation_error'] for st in low), default=0.0):.1f} m; smoother |ω| there up to "
                    f"{big_low:.2f} rad/s); the trusted states have smoother |ω| up to {big_ok:.2f} rad/s.")
                w = d["worst_state"]
                bt = ", ".join(f"{k} {v:.3g}" for k, v in d["median_abs_diff_omega_by_tier"].items())
                sentences.append(
                    f"- λ = {lam:g}: {sm['overall']['states'] - (t['states'] if t else 0)} of "
                    f"{sm['overall']['states']} states have ESS < {cfg['min_ess']:g} (by tier among the "
                    f"trusted: median |Δω| {bt} rad/s). Median |Δω| {d['median_abs_diff_omega']:.3g} rad/s; the largest, "
                    f"{d['max_abs_diff_omega']:.3g} rad/s ({w['abs_z_omega']:.1f} SE), at a {w['tier']} state "
                    f"(formation error {w['formation_error']:.1f} m, closest neighbour {w['min_distance']:.1f} m). "
                    f"Rank correlation of |Δω| with the formation error "
                    f"{fmt(d['spearman_absdiff_omega_vs_formation_error'])}, with the closest distance "
                    f"{fmt(d['spearman_absdiff_omega_vs_min_distance'])}.")
    both = summ.get("lam100_is_vs_plain")
    if both:
        sentences.append(f"- λ = 100, the two estimators on the same {both['states']} states: median |z| "
                         f"{both['median_abs_z_all']:.2f} in their joint SE, {100 * both['within_2se_all']:.0f} % "
                         f"within 2 SE, correlation of ω {fmt(both['corr_omega'], 3)}.")
    return setup, "\n".join(lines), "\n".join(sentences)


def mpc_runtime_section(r) -> tuple[str, str]:
    lines = ["| λ | controller | compute per agent per step, ms: median (p99) | formation error at the end, m | "
             "missed steps | IPOPT converged / solves | IPOPT iterations: median (max; first step) |",
             "|---|---|---|---|---|---|---|"]
    sentences = []
    for key, lam in (("mpc_runtime_lam1", 1), ("mpc_runtime", 100)):
        mr = r.data.get(key)
        if not mr:
            lines.append(f"| {lam} | – | not run | | | | |")
            continue
        sv = mr.get("solver") or {}
        for c in ("infinite", "mpc"):
            m = mr[c]
            ip = (f"{sv.get('converged')} / {sv.get('solves')} | {fmt(sv.get('iters_median'), 0)} "
                  f"({sv.get('iters_max')}; {fmt(sv.get('iters_first_step_median'), 0)})") \
                if c == "mpc" and sv.get("solves") else "– | –"
            lines.append(f"| {lam} | {c} | {m['compute_ms_median']:.1f} ({m['compute_ms_p99']:.1f}) | "
                         f"{m['formation_error_final']:.2f} | {m['missed_steps']} | {ip} |")
        if mr.get("source"):
            sentences.append(f"- λ = {lam}: {mr['source']}.")
        if sv.get("status_counts"):
            sentences.append(f"- λ = {lam}: IPOPT statuses {sv['status_counts']}.")
        elif sv:
            sentences.append(f"- λ = {lam}: this record carries no IPOPT status (run before the wire field existed).")
        v = v_mpc(mr)[1]
        sentences.append(f"- λ = {lam}: {v}.")
    return "\n".join(lines), "\n".join(sentences)


def mpc_compare_section(r) -> tuple[str, str]:
    lines = ["| λ | smoother ms (median) | MPC cold ms (median) | MPC converged (timing states) | closed loop: "
             "length, s | final error: reference / smoother / MPC, m | MPC solves converged | MPC iterations: "
             "median (max) |", "|---|---|---|---|---|---|---|---|"]
    sentences = []
    for key in ("mpc_compare_lam1", "mpc_compare"):
        mc = r.data.get(key)
        if not mc:
            continue
        lam = mc.get("lam", 100.0)
        tm, cl = mc["timing"], mc["closed_loop"]
        m = cl["mpc"]
        lines.append(f"| {lam:g} | {tm['median_smoother_ms']:.1f} | {tm['median_mpc_ms']:.0f} | "
                     f"{tm['mpc_converged']}/{tm['count']} | {cl['duration']:g} | "
                     f"{cl['reference']['formation_error'][-1]:.2f} / {cl['infinite']['formation_error'][-1]:.2f} / "
                     f"{m['formation_error'][-1]:.2f} | {m.get('mpc_converged', '–')}/{m.get('mpc_solves', '–')} | "
                     f"{fmt(m.get('mpc_iters_median'), 0)} ({m.get('mpc_iters_max', '–')}) |")
        if "literal_euler" in mc:
            le = mc["literal_euler"]
            sentences.append(f"- λ = {lam:g}: with the paper-literal one Euler step per 0.5 s IPOPT converged on "
                             f"{le['mpc_converged']}/{le['count']} states (agents/mpc.py predicts with 5 sub-steps "
                             "per 0.5 s: the reference law's consensus gain k_v·M = 4 puts Euler at 0.5 s on its "
                             "stability edge).")
    return "\n".join(lines), "\n".join(sentences)


def morph_table(mo: dict | None) -> str:
    if not mo:
        return "*(not run)*"
    out = ["| run | formation error just before the switch (pentagon δ), m | after: min / at end (line δ), m |",
           "|---|---|---|"]
    for label, v in mo.items():
        le = v["line_error"]
        name = "λ = 100 (paper)" if label == "paper" else "λ = 1 (re-parameterised)"
        out.append(f"| {name} | {le['pentagon_before']:.2f} | {le['line_min']:.2f} / {le['line_final']:.2f} |")
    return "\n".join(out)


def lam_table(r) -> str:
    if "lam_sweep" not in r.data:
        return "*(not run)*"
    out = ["| λ | seeds | F reached (≤ 60 s) | time to F, s | error at 20 s, m (median) | "
           "final error, m: median [q1, q3] | min distance, m | collisions |", "|---|---|---|---|---|---|---|---|"]
    for lam, sm in r.data["lam_sweep"].items():
        out.append(f"| {lam:g}{' (paper)' if lam == 100.0 else ''} | {sm['episodes']} | "
                   f"{sm['successes']}/{sm['episodes']} | {fmt_q(sm['time_to_formation_q'])} | "
                   f"{(sm['error_20s_q'] or [0, float('nan')])[1]:.2f} | {fmt_q(sm['formation_error_final_q'], 2)} | "
                   f"{sm['min_distance_min']:.2f} | {sm['collisions_total']} |")
    return "\n".join(out)


def axes_section(r) -> str:
    if "axes" not in r.data:
        return ""
    out = ["Other axes, one change at a time at the paper's λ = 100 (a Q sweep is not needed: Q acts only "
           "through λQ⁻¹, see above):\n",
           "| setting | F reached (≤ 60 s) | error at 20 s, m (median) | final error, m: median [q1, q3] |",
           "|---|---|---|---|"]
    for label, sm in r.data["axes"].items():
        out.append(f"| {label} | {sm['successes']}/{sm['episodes']} | "
                   f"{(sm['error_20s_q'] or [0, float('nan')])[1]:.2f} | {fmt_q(sm['formation_error_final_q'], 2)} |")
    return "\n".join(out) + "\n\n" + _img(r, "axes_sweep")


def terminal_section(t: dict | None) -> tuple[str, str]:
    if not t:
        return "*(not run)*", ""
    lines = ["| seed | time to F, s: default | time to F, s: `terminal_iters = 0` |", "|---|---|---|"]
    for seed, v in sorted(t["by_seed"].items(), key=lambda kv: int(kv[0])):
        lines.append(f"| {seed} | {fmt(v.get('default'), 1)} | {fmt(v.get('plain'), 1)} |")
    s = (f"Over {t['seeds']} seeds: F reached {t['reached_default']} times with the Newton steps and "
         f"{t['reached_plain']} times without; median time to F {fmt(t['median_default'], 1)} s against "
         f"{fmt(t['median_plain'], 1)} s (where both reached F: the Newton steps faster on {t['default_faster']} "
         f"seeds, equal on {t['equal']}, slower on {t['plain_faster']}).")
    return "\n".join(lines), s


def sweep_section(r, sw: dict | None) -> tuple[str, str, str]:
    """(status, body, headline) of the enhancement sweep, every statement from its cells; the body
    has one part per reference law (findings, heat map, table)."""
    if not sw:
        return "*(not run)*", "", ""
    cfg, cells = sw["config"], sw["cells"]
    from analysis import sweep as sweep_mod
    laws = list(cfg.get("laws") or {"flocking": sweep_mod.LAWS["flocking"]})
    seeds = [c["seeds"] for c in cells]
    settings = cfg["episodes_planned"] // max(1, cfg["seeds_planned"] * len(sweep_mod.CONTROLLERS) * len(laws))
    status = (f"**Ran {cfg['episodes_done']} of the {cfg['episodes_planned']} planned episodes** "
              f"({cfg['seeds_planned']} seeds × {settings} settings × {len(sweep_mod.CONTROLLERS)} controllers × "
              f"{len(laws)} reference laws; seeds per cell now {min(seeds) if seeds else 0}-"
              f"{max(seeds) if seeds else 0}). The sweep resumes where it stopped at the next `python -m launch "
              "reproduce`." if cfg["episodes_done"] < cfg["episodes_planned"] else
              f"All {cfg['episodes_planned']} planned episodes ran.")
    status += (f" The tables and findings below use the {cfg.get('episodes_paired', cfg['episodes_done'])} episodes "
               "whose law, setting and seed ran under all three controllers (common random numbers).")
    body, heads, facts = [], [], {}
    for law in laws:
        mine = [c for c in cells if c.get("law", "flocking") == law]
        lines, head, facts[law] = _law_findings(mine, sweep_mod)
        key = Path(sweep_mod.figure_name(law)).stem
        body.append(f"### Reference law `{law}` (`{sweep_mod.LAWS[law]}`)"
                    + (" — the paper's" if law == "flocking" else "") + "\n\n"
                    + ("\n".join(lines) if mine else "*(no paired episodes yet)*") + "\n\n"
                    + _img(r, key) + "\n\n" + (sweep_mod.markdown_table(mine) if mine else ""))
        if head:
            heads.append(f"{law} law: {head}")
    done = (f"all {cfg['episodes_planned']} episodes" if cfg["episodes_done"] >= cfg["episodes_planned"] else
            f"{cfg['episodes_done']} of {cfg['episodes_planned']} episodes so far")
    headline = (f"**The sweep's main finding** ({done}): " + "; ".join(heads) + ".") if heads else ""
    return status, "\n\n".join(body + [_sweep_reading(facts, sweep_mod)]), headline


def _sweep_reading(facts: dict[str, dict], sweep_mod) -> str:
    """The paragraph of what the sweep shows, from each law's facts (``_law_findings``)."""
    parts = []
    for law, f in facts.items():
        r = f["rate"]
        if any(r.get(m) is None for m in ("reference", "infinite", "cuf")):
            continue
        by_sigma, by_size = f["by"]["infinite"]["sigma"], f["by"]["infinite"]["size"]
        peak = max(by_sigma, key=by_sigma.get)
        sizes = [by_size[sz] for sz in sweep_mod.SIZES if sz in by_size]
        falling = all(a >= b for a, b in zip(sizes, sizes[1:]))
        parts.append(
            f"With the {law} law the reference alone reaches F in {100 * r['reference']:.0f} % of the episodes, "
            f"the infinite horizon in {100 * r['infinite']:.0f} % and CUF in {100 * r['cuf']:.0f} %; "
            f"{f['worse'] or 'no'} controller-setting pair{'' if f['worse'] == 1 else 's'} "
            f"did worse than the reference. The infinite horizon's success peaks at σ = {peak:g} "
            f"({', '.join(f'σ = {sg:g}: {100 * v:.0f} %' for sg, v in by_sigma.items())}) and "
            + ("falls with the team size" if falling else "varies with the team size")
            + f" ({', '.join(f'R = {sz}: {100 * v:.0f} %' for sz, v in by_size.items())}).")
    if not parts:
        return ""
    err_worse = sum(f["err_worse"] for f in facts.values())
    lowest = min(sweep_mod.SIGMAS)
    weakest_low = all(lowest in (bs := f["by"]["infinite"]["sigma"]) and bs[lowest] == min(bs.values())
                      for f in facts.values())
    tail = (" In no setting does a smoother-based controller end with a larger median final error than the "
            "reference alone." if not err_worse else
            f" In {err_worse} controller-setting pairs a smoother-based controller ends with a larger median "
            "final error than the reference alone (see the tables).")
    return ("**What the sweep shows.** " + " ".join(parts) + tail
            + (f" The infinite horizon helps least at the smallest noise, σ = {lowest:g}." if weakest_low else "")
            + " Likely causes, from the method rather than the code (not measured separately here): (23)-(24) tie "
            "the control cost to the noise, R = λ diag(σ⁻²), so a small σ makes control expensive and the "
            "correction small, while a large σ keeps pushing pairs out of the band of the test (63); and a larger "
            "team has more pairs that must all be in the band at once, each agent seeing the others only through "
            "its own view.")


def _law_findings(cells: list[dict], sweep_mod) -> tuple[list[str], str, dict]:
    """The findings of one law's cells, the one-sentence headline, and the facts behind them
    (success rates pooled and by axis, how many settings did worse) for ``_sweep_reading``."""
    by = {}
    for c in cells:
        by.setdefault((c["sigma"], c["size"], c["speed"]), {})[c["mode"]] = c
    pooled = {}
    for c in cells:
        p = pooled.setdefault(c["mode"], [0, 0])
        p[0] += c["successes"]
        p[1] += c["seeds"]
    rate = {m: (p[0] / p[1] if p[1] else None, p[0], p[1]) for m, p in pooled.items()}
    better, worse, err_worse = {"infinite": [], "cuf": []}, {"infinite": [], "cuf": []}, {"infinite": [], "cuf": []}
    for key, g in sorted(by.items()):
        ref = g.get("reference")
        for m in ("infinite", "cuf"):
            c = g.get(m)
            if not c or not ref or c["seeds"] != ref["seeds"]:
                continue
            label = f"R = {key[1]}, σ = {key[0]:g}, v₀ = {key[2]:g}"
            if c["success_rate"] > ref["success_rate"]:
                better[m].append(label)
            elif c["success_rate"] < ref["success_rate"]:
                worse[m].append(label)
            fe, fr = c["formation_error_final_median"], ref["formation_error_final_median"]
            if fe is not None and fr is not None and fe > fr:
                err_worse[m].append(f"{label} ({fe:.1f} against {fr:.1f} m)")
    compared = len([1 for g in by.values() if "reference" in g])
    out = []
    for m, name in (("reference", "the reference law alone"), ("infinite", "the infinite horizon (λ = 1)"),
                    ("cuf", "CUF (λ = 100)")):
        if m in rate and rate[m][0] is not None:
            out.append(f"{name} {rate[m][1]}/{rate[m][2]} ({100 * rate[m][0]:.0f} %)")
    lines = [f"- Pooled over the settings, F within 60 s: {'; '.join(out)}."]
    for m, name in (("infinite", "The infinite horizon"), ("cuf", "CUF")):
        lines.append(f"- {name} beats the reference's success rate in {len(better[m])} of {compared} settings, "
                     f"matches it in {compared - len(better[m]) - len(worse[m])}, and is **worse** in "
                     f"{len(worse[m])}" + (f": {'; '.join(worse[m])}." if worse[m] else "."))
        if err_worse[m]:
            lines.append(f"- {name} ends with a larger median final error than the reference alone in: "
                         f"{'; '.join(err_worse[m])}.")

    def by_axis(mode, axis, values) -> dict:
        out = {}
        for v in values:
            cs = [c for c in cells if c["mode"] == mode and c[axis] == v]
            n = sum(c["seeds"] for c in cs)
            if n:
                out[v] = sum(c["successes"] for c in cs) / n
        return out
    axes = (("sigma", sweep_mod.SIGMAS), ("size", sweep_mod.SIZES), ("speed", sweep_mod.SPEEDS))
    by = {m: {axis: by_axis(m, axis, values) for axis, values in axes} for m in ("infinite", "cuf", "reference")}

    def trend(mode, axis):
        return ", ".join(f"{v:g}: {100 * x:.0f} %" for v, x in by[mode][axis].items())
    for mode, name in (("infinite", "infinite horizon"), ("cuf", "CUF"), ("reference", "reference")):
        lines.append(f"- Success of the {name} by σ ({trend(mode, 'sigma')}), by team size "
                     f"({trend(mode, 'size')}), by initial speed ({trend(mode, 'speed')}).")
    comp = {}
    for c in cells:
        if c["compute_ms_median"] is not None and c["mode"] != "reference":
            comp.setdefault(c["size"], []).append(c["compute_ms_median"])
    if comp:
        lines.append("- Controller time per call (median over settings): "
                     + ", ".join(f"R = {k}: {np.median(v):.1f} ms" for k, v in sorted(comp.items())) + ".")
    coll = {m: sum(c["collisions"] for c in cells if c["mode"] == m) for m in rate}
    lines.append("- Collisions (distance < 0.2 m): " + ", ".join(f"{m} {n}" for m, n in coll.items()) + ".")
    head = ""
    if all(m in rate and rate[m][0] is not None for m in ("infinite", "reference", "cuf")):
        head = (f"F within 60 s in {100 * rate['infinite'][0]:.0f} % of the infinite-horizon (λ = 1) episodes, "
                f"{100 * rate['cuf'][0]:.0f} % of CUF's and {100 * rate['reference'][0]:.0f} % of the reference "
                f"law's; the infinite horizon is worse than the reference in {len(worse['infinite'])} of "
                f"{compared} settings, CUF in {len(worse['cuf'])}")
    facts = {"rate": {m: v[0] for m, v in rate.items()}, "by": by,
             "worse": len(worse["infinite"]) + len(worse["cuf"]),
             "err_worse": len(err_worse["infinite"]) + len(err_worse["cuf"])}
    return lines, head, facts


def compute_budget(r) -> str:
    """The wall time of the work this results folder holds, summed from its own records."""
    total, parts = 0.0, {}
    for key, res in r.data.items():
        if isinstance(res, dict) and "episodes" in res:
            w = sum(e.get("batch_wall_s") or 0.0 for e in res["episodes"])
            parts["runtime episodes"] = parts.get("runtime episodes", 0.0) + w
    f3 = [r.data.get(k) for k in ("fig3", "fig3_lam1") if r.data.get(k)]
    parts["Fig. 3"] = sum(f["mca"]["wall_s"] + f["smoother"]["wall_s"] for f in f3)
    if r.data.get("is_check"):
        parts["importance sampling"] = sum(b["proposal_build_s"] + sum(v["seconds"] for v in b.values()
                                                                       if isinstance(v, dict))
                                           for st in r.data["is_check"]["states"] for b in st["by_lam"].values())
    remaining = []
    isc = r.data.get("is_check")
    if isc and isc["states"]:
        per_state = np.median([sum(b["proposal_build_s"] + sum(v["seconds"] for v in b.values() if isinstance(v, dict))
                                   for b in st["by_lam"].values()) for st in isc["states"]])
        left = 60 - len(isc["states"])
        if left > 0:
            remaining.append(f"the importance-sampled check's other {left} states ≈ {left * per_state / 3600:.1f} h")
    sw = r.data.get("sweep")
    if sw:
        from analysis import sweep as sweep_mod
        log = r.ana_dir / "sweep" / ("sweep_quick.jsonl" if r.s.quick else "sweep_episodes.jsonl")
        eps = list(sweep_mod.load_results(log).values())
        parts["sweep"] = sum(e["wall_s"] for e in eps)
        per = {}
        for e in eps:
            per.setdefault((e.get("law", "flocking"), e["size"], e["mode"]), []).append(e["wall_s"])
        done = {e["key"] for e in eps}
        todo = [c for c in sweep_mod.cells(sw["config"]["seeds_planned"], r.s.quick) if c.key not in done]
        est = [np.median(per[(c.law, c.size, c.mode)]) for c in todo if (c.law, c.size, c.mode) in per]
        if todo:
            remaining.append(f"the sweep's other {len(todo)} episodes ≈ {sum(est) / 3600:.1f} h"
                             + (f" (+ {len(todo) - len(est)} of a law/size/controller not timed yet)"
                                if len(est) < len(todo) else ""))
    total = sum(parts.values())
    return (f"The work held in this results folder took {total / 3600:.1f} h of wall time to compute on this "
            f"machine (2 vCPUs, shared with other work), summed from its records: "
            + ", ".join(f"{k} {v / 60:.0f} min" for k, v in parts.items() if v) + "."
            + (" Still to run, at the pace measured here: " + "; ".join(remaining) + "." if remaining else ""))


FAR_STATES_NAMES = {"unscented": "unscented RTS (the paper's, default)", "iterated": "iterated (Gauss–Newton)",
                    "iterated-posterior": "iterated posterior linearisation"}


def far_states_section(summary_path: Path) -> str:
    """The far-state section: the smoothers against the SMC estimate of (52), from
    ``analysis.far_states``' summary (``python -m analysis.far_states_report``); empty without it."""
    if not summary_path.exists():
        return ""
    import json

    far = json.loads(summary_path.read_text(encoding="utf-8"))["far_lam1"]
    lo, hi = far["formation_error_range"]
    rows = "\n".join(f"| {FAR_STATES_NAMES.get(name, name)} | {b['median_abs_diff_omega']:.3f} | "
                     f"{b['median_abs_diff_accel']:.3f} | {b['corr_omega']:.3f} |"
                     for name, b in far["by_smoother"].items())
    from analysis import far_states as fs
    from analysis import far_states_report as fr
    base = summary_path.parent
    all_sets = json.loads(summary_path.read_text(encoding="utf-8"))
    fresh = [(tag, all_sets[tag]["by_smoother"], all_sets[tag]["states"]) for tag in sorted(all_sets)
             if fs.fresh_draw(tag)]
    if fresh:
        def figures(b: dict) -> str:
            return (f"median |Δω| {b['median_abs_diff_omega']:.3f} rad/s, |Δa| {b['median_abs_diff_accel']:.3f} m/s², "
                    f"corr ω {b['corr_omega']:.3f}")
        rows += ("\n\nOn draws with other seeds (`python -m analysis.far_states run --seed S`), states the defaults "
                 "were not chosen on: " + "; ".join(f"{tag} ({count} states), the iterated smoother {figures(by['iterated'])} "
                                           f"(the unscented: {figures(by['unscented'])})"
                                           for tag, by, count in fresh) + ".")
    cost = ""
    bench = [r for name in ("bench_m4.json", "bench_m16.json") if (base / name).exists()
             for r in json.loads((base / name).read_text(encoding="utf-8"))]
    if bench:
        cost = ("\n\nCost per correction, λ = 1, random far starts, cold, against the default in the same run: " + "; ".join(
            f"M = {r['m']} {r['mode']} {r['median_ms']:.0f} ms against {r['default_median_ms']:.1f} ms "
            f"({r['ratio_of_medians']:.0f}×, median {r['median_passes']:.0f} passes, {r.get('date', 'undated')})"
            for r in sorted(bench, key=lambda r: (r["m"], r["mode"] != "infinite"))) + ".")
    warm = base / "closed_loop_cost.json"
    if warm.exists():
        rows_w = json.loads(warm.read_text(encoding="utf-8"))
        inf = [r for r in rows_w if r["mode"] == "infinite"]
        verdict = ("met" if all(r["ratio_warm"] <= 5 and r["ratio_mean_warm"] <= 5 for r in inf) else
                   "met on the median, not on the mean" if all(r["ratio_warm"] <= 5 for r in inf) else "not met")
        cost += (" On the views of an iterated episode's first 6 s (M = 4), warm-started as the agent runs it: "
                 + "; ".join(
                     f"{r['scenario']}{' ' + ' '.join(r['params']) if r['params'] else ''} {r['warm_median_ms']:.1f} ms "
                     f"against {r['default_median_ms']:.2f} ms ({r['ratio_warm']:.1f}× the median, "
                     f"{r['ratio_mean_warm']:.1f}× the mean; cold {r['ratio_cold']:.1f}×; {r.get('date', 'undated')})"
                     for r in rows_w)
                 + f" (target ≤ 5× at M = 4: {verdict} for the infinite horizon).")
    loop = ""
    closed = base / "closed_loop.json"
    if closed.exists():
        loop = ("\n\nClosed loop at λ = 1 (`python -m experiments.far_closed_loop`; success: F within the run; compute "
                "per correction from each run's record, not a same-run ratio):\n\n"
                + fr.closed_text(json.loads(closed.read_text(encoding="utf-8")), per_seed=False))
    mpc_res = base.parent / "mpc_compare_lam1" / "mpc_compare.json"
    if mpc_res.exists():
        res = json.loads(mpc_res.read_text(encoding="utf-8"))
        if "iterated" in res:
            loop += "\n\nFig. 8 at λ = 1 with the iterated smoother as a third controller:\n\n" + fr.mpc_text(res)
    sweep_res = base.parent / "sweep" / "smoother.json"
    if sweep_res.exists():
        loop += ("\n\nThe sweep's λ = 1 cells (σ = 0.1), default against iterated:\n\n"
                 + fr.sweep_text(json.loads(sweep_res.read_text(encoding="utf-8"))))
    return ("## Far from formation: the smoother against the path integral\n\n"
            f"{far['states']} states at λ = 1, M = 4, formation error {lo:.1f}-{hi:.1f} m, each robot's correction "
            "against a tempered SMC estimate of the path-integral control (52) (`analysis.pi_smc`, independent "
            f"runs, median SE {far['smc_median_se'][0]:.3f} rad/s and {far['smc_median_se'][1]:.3f} m/s²). Targets of the iterated smoother: median |Δω| ≤ 0.05 rad/s, "
            "median |Δa| ≤ 0.1 m/s², correlation of ω ≥ 0.99.\n\n"
            "| smoother | median abs Δω (rad/s) | median abs Δa (m/s²) | corr ω |\n"
            "|---|---|---|---|\n" + rows + cost + loop + "\n\nThe method, the SMC validation, the cost and the closed loop: "
            "[FAR_STATES.md](FAR_STATES.md) (`python -m analysis.far_states_report`).\n")


def obstacles_section(analysis_dir: Path) -> str:
    """The obstacle section: the study (``python -m analysis.obstacle_study``) and the
    path-integral check near obstacles (``python -m analysis.pi_obstacles``), from their JSON;
    empty without the study."""
    import json

    study_path = analysis_dir / "obstacles" / "study.json"
    if not study_path.exists():
        return ""
    from analysis import obstacle_study

    study = json.loads(study_path.read_text(encoding="utf-8"))
    cfg, summ = study["config"], study["summary"]
    look = {(c["density"], c["mode"]): c for c in summ}
    fields = list(dict.fromkeys(c["density"] for c in summ))
    smoothers = [c for c in summ if c["mode"] != "reference"]
    clean = [c for c in smoothers if c["seeds_with_contact"] == 0]
    ref_hit = [c for c in summ if c["mode"] == "reference" and c["seeds_with_contact"] > 0]
    lines = [
        "## Obstacles: the correction avoids them, from local sensing",
        "",
        f"`pentagon-obstacles` (CUF, λ = {cfg['lam']:g}, the paper's law with cruise control, obstacle weight and "
        "margin the controller's defaults, docs/controller.md §11) and the same start among fields drawn per seed on "
        f"the team's path: {', '.join(f'{k} ({v} discs)' for k, v in cfg['densities'].items())} in the corridor "
        f"x ∈ [{cfg['corridor'][0]:g}, {cfg['corridor'][1]:g}] m, |y| ≤ {cfg['corridor'][3]:g} m, at least "
        f"{cfg['gap']:g} m apart; {cfg['seeds']} seeds each, {cfg['duration']:g} s, the same field, start and "
        "noise for every controller (`python -m analysis.obstacle_study`, the runtime's own loop in process). "
        "A contact is a robot-step with the robot's disc overlapping an obstacle.",
        "",
        obstacle_study.markdown_table(summ),
        "",
        f"- The smoothers had no contact in {len(clean)} of {len(smoothers)} (field, controller) cells"
        + ("." if len(clean) == len(smoothers) else ": " + "; ".join(
            f"{c['density']} {c['mode']}: {c['seeds_with_contact']}/{c['seeds']} seeds, {c['contacts']} contacts, "
            f"closest {c['min_clearance']:.2f} m" for c in smoothers if c["seeds_with_contact"]) + "."),
        f"- The reference law touched obstacles in {len(ref_hit)} of {len([c for c in summ if c['mode'] == 'reference'])} "
        "fields (" + ", ".join(f"{c['density']}: {c['seeds_with_contact']}/{c['seeds']} seeds"
                              for c in summ if c["mode"] == "reference") + ").",
    ]
    for f in fields:
        c = look.get((f, "cuf"))
        if c:
            lines.append(f"- CUF on the {f} field reached F in {c['reached_f']}/{c['seeds']} seeds"
                         + ("" if c["time_to_formation_median"] is None else
                            f" (median {c['time_to_formation_median']:.1f} s)") + ".")
    lines.append("- Where a smoother touches and why (the blind reference law's pull against the "
                 "correction), and the paper's law without cruise control: docs/controller.md §11.6-§11.7.")
    lines += ["", "![obstacle study](figures/obstacle_study.png)", ""]
    gif = analysis_dir.parent / "figures" / "pentagon-obstacles.gif"
    if gif.exists():
        lines += ["CUF on the shipped field, seed 1 (`python -m launch animate RUN_DIR`): the discs in grey.", "",
                  "![pentagon-obstacles](figures/pentagon-obstacles.gif)", ""]
    pi_path = analysis_dir / "pi_obstacles" / "pi_obstacles.json"
    if pi_path.exists():
        pi = json.loads(pi_path.read_text(encoding="utf-8"))
        pc, ps = pi["config"], pi["summary"]
        lines += ["### Near obstacles: the smoother against the path integral", "",
                  f"{pc['states']} states (a pentagon near formation, robot 0 at a clearance of 0.2-3 m to one to "
                  f"three discs ahead), λ = {pc['lam']:g}, obstacle weight {pc['obstacle_weight']:g}, margin "
                  f"{pc['obstacle_margin']:g} m, the infinite horizon; the obstacle cost written independently of "
                  "the controller (`python -m analysis.pi_obstacles`)."]
        ess = [st["ess"] for st in pi["states"]]
        plain = [st["plain_ess"] for st in pi["states"]]
        lines.append(f"- Importance sampling with the smoother's own feedback as the proposal: median ESS "
                     f"{float(np.median(ess)):.0f} of {pi['states'][0]['paths']} paths (plain Monte Carlo: median "
                     f"{float(np.median(plain)):.0f} of {pi['states'][0]['plain_paths']}); {len(ps['excluded_low_ess'])} "
                     f"of {pc['states']} states below ESS {pim_min_ess()}: there it degenerates.")
        if "smc" in ps:
            b = ps["smc"]
            lines.append(f"- Against the tempered SMC estimate (`analysis.pi_smc`, independent runs): median |Δω| "
                         f"{b['median_abs_diff_omega']:.3f} rad/s, median |Δa| {b['median_abs_diff_accel']:.3f} m/s², "
                         f"correlation of ω {b['corr_omega']:.3f}, of a {b['corr_accel']:.3f}; median |z| of ω "
                         f"{b['median_abs_z_omega']:.2f}, within 2 SE {b['within_2se_omega']:.0%}; the smoother's a "
                         f"minus the SMC's: median {b['median_accel_bias']:+.3f} m/s².")
        if "smc_iterated" in ps:
            b = ps["smc_iterated"]
            lines.append(f"- The iterated smoother (`smoother = \"iterated\"`, the mode's first step) on the same states "
                         f"against the same SMC estimates: median |Δω| {b['median_abs_diff_omega']:.3f} rad/s, median "
                         f"|Δa| {b['median_abs_diff_accel']:.3f} m/s², correlation of ω {b['corr_omega']:.3f}, of a "
                         f"{b['corr_accel']:.3f} ({b['converged']}/{b['states']} converged).")
        if "trusted" in ps:
            t = ps["trusted"]["omega"]
            lines.append(f"- Against importance sampling where its ESS ≥ {pim_min_ess()}: median |z| of ω "
                         f"{t['median_abs_z']:.2f}, within 2 SE {t['within_2se']:.0%}, correlation "
                         f"{t['correlation']:.3f}.")
        lines += ["", "![pi near obstacles](figures/pi_obstacles.png)", ""]
    return "\n".join(lines) + "\n"


def pim_min_ess() -> str:
    from analysis.pi_montecarlo import MIN_ESS
    return f"{MIN_ESS:.0f}"


def write_results(r, wall_s: float) -> Path:
    from string import Template
    s = r.s
    v: dict[str, str] = {}
    v["invocation"] = f"python -m experiments.reproduce{' --quick' if s.quick else ''}"
    v["mode"] = (f"QUICK (CI smoke run: short episodes, {s.seeds} seed(s), coarse grids; the numbers are not the "
                 "paper's experiment)" if s.quick else f"full: {s.seeds} seeds per controller, the scenarios' durations")
    v["wall_min"] = f"{wall_s / 60:.1f}"
    v["time_budget"] = compute_budget(r)
    v["reduced"] = ("\n**Reduced run:** the path-integral checks and `analysis.mpc_compare` used their *quick* "
                    "settings (`--quick-analyses`); the runtime experiments and Fig. 3 are full.\n"
                    if s.quick_analyses and not s.quick else "")
    v["reduced"] += ("\n**Reused from the previous full run** (`--reuse`: their run directories are not on the "
                     "machine that wrote this file; the numbers and figures are those of that run): "
                     + ", ".join(f"`{x}`" for x in r.reused) + ".\n" if r.reused else "")
    v["reduced"] += ("\n**Not finished when this file was written** (`--report-only`; they resume at the next "
                     "`python -m experiments.reproduce`): " + "; ".join(r.pending) + ".\n" if r.pending else "")
    v["failures"] = ("\n**Steps that failed in this run** (their figures are missing):\n\n"
                     + "\n".join(f"- {e}" for e in r.errors) + "\n" if r.errors else "")
    v["verdict_rows"], v["reading"] = verdict_rows(r.data)
    for k in ("fig45", "fig67", "fig3", "fig8", "fig9"):
        v[f"paper_{k}"] = PAPER[k]
    v["fig45_table"] = (batch.markdown_table(r.data["batch-pentagon-cuf"]["summary"])
                        if "batch-pentagon-cuf" in r.data else "*(not run)*")
    cs, rs = summary(r.data, "batch-pentagon-cuf", "cuf"), summary(r.data, "batch-pentagon-cuf", "reference")
    sent = [f"- {_ctl_sentence(cs, 'CUF')}", f"- {_ctl_sentence(rs, 'The reference alone')}"]
    if cs and cs["time_to_formation_q"]:
        q = cs["time_to_formation_q"]
        sent.append(f"- Paper: 16.1 s for its one (unstated) initial condition; ours: median {q[1]:.1f} s over "
                    f"seeds, so the paper's value is {'inside' if q[0] <= 16.1 <= q[2] else 'outside'} our quartile "
                    "range. Without the paper's initial positions a single time cannot be matched.")
    v["fig45_sentences"] = "\n".join(sent)
    v["fig45_lam1_table"] = (batch.markdown_table(r.data["batch-pentagon-cuf-lam1"]["summary"])
                             if "batch-pentagon-cuf-lam1" in r.data else "*(not run)*")
    v["terminal_default"] = str(ControllerConfig().terminal_iters)
    v["terminal_table"], v["terminal_sentence"] = terminal_section(r.data.get("terminal"))
    v["fig67_table"] = (batch.markdown_table(r.data["batch-pentagon-infinite"]["summary"])
                        if "batch-pentagon-infinite" in r.data else "*(not run)*")
    v["fig67_sentences"] = "\n".join([
        f"- {_ctl_sentence(summary(r.data, 'batch-pentagon-infinite', 'infinite'), 'Infinite horizon (λ = 100, paper)')}",
        f"- {_ctl_sentence(summary(r.data, 'batch-pentagon-infinite', 'reference'), 'The reference alone')}"])
    v["lam_table"] = lam_table(r)
    v["axes_section"] = axes_section(r)
    v["fig3_table"], v["fig3_sentences"] = fig3_section(r)
    v["pi_table"] = pi_table(r.data.get("pi_check"))
    v["is_setup"], v["is_table"], v["is_sentences"] = is_section(r.data.get("is_check"))
    v["mpc_runtime_table"], v["mpc_runtime_sentences"] = mpc_runtime_section(r)
    v["mpc_compare_table"], v["mpc_compare_sentences"] = mpc_compare_section(r)
    v["morph_at"] = f"{s.morph_at:g}"
    v["morph_table"] = morph_table(r.data.get("morph"))
    anims = [k for k in ("anim_pentagon-cuf", "anim_pentagon-to-line") if k in r.figures]
    v["animations_section"] = ("## Animations\n\n`python -m launch animate RUN_DIR` of the CUF pentagon (seed 1, "
                               "Figs. 4-5) and of the pentagon-to-line morph (Fig. 9): formation edges coloured by "
                               "|r − δ|, the formation in force top right.\n\n" + "\n".join(_img(r, k) for k in anims)
                               if anims else "")
    swarm = r.out / "tables" / "swarm-100.md"  # python -m experiments.swarm_results --section
    v["swarm_section"] = swarm.read_text(encoding="utf-8") if swarm.exists() else ""
    v["far_states_section"] = far_states_section(r.out / "analysis" / "far_states" / "summary.json")
    v["obstacles_section"] = obstacles_section(r.out / "analysis")
    term = r.data.get("terminal") or {}
    t1 = (term.get("by_seed") or {}).get(1) or (term.get("by_seed") or {}).get("1") or {}
    v["sweep_check"] = (f"25.2 s in the runtime record, {t1['default']:.1f} s here" if t1.get("default") is not None
                        else "not checked in this run")
    v["sweep_status"], v["sweep_body"], v["sweep_headline"] = sweep_section(r, r.data.get("sweep"))
    for key in ("fig4_cuf_trajectories", "fig5_cuf_distances", "fig5_cuf_formation_error",
                "fig4_reference_trajectories", "fig5_reference_distances", "batch_pentagon-cuf",
                "fig6_infinite_trajectories", "fig7_infinite_distances", "fig7_infinite_formation_error",
                "fig6_reference_trajectories", "fig7_reference_distances", "batch_pentagon-infinite",
                "lam_sweep", "fig3", "fig3_lam1", "fig3_continuous", "fig3_continuous_lam1", "pi_check", "is_check",
                "fig8b_runtime", "fig8b_runtime_lam1", "fig8_mpc_compare", "fig8_mpc_compare_lam1",
                "fig9_trajectories", "fig9_distances", "fig9_formation_error", "fig9_trajectories_lam1",
                "fig9_formation_error_lam1"):
        v["img_" + key.replace("-", "_")] = _img(r, key)
    text = Template(TEMPLATE.read_text(encoding="utf-8")).substitute(v)
    path = r.out / "RESULTS.md"
    path.write_text(text.rstrip() + "\n", encoding="utf-8")
    return path


