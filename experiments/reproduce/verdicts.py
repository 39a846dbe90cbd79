"""The verdicts of RESULTS.md: the paper's claims, the thresholds fixed before looking at the
results, and the rules that turn a run's numbers into a verdict per claim at λ = 100 and λ = 1.

Data only in, data only out: every function takes the dicts the pipeline collected
(``Reproduction.data``) and returns ``(holds: bool | None, markdown cell)`` (None: not
measured); ``report`` puts the cells into the template. The wording of a verdict is
chosen by these rules, never written into the template.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

PAPER = {   # the paper's section 5: what each figure shows there
    "fig3": "MCA (3.7 h in Matlab) and smoother (37.26 s) maps look alike: little correction for r ≤ 5, "
            "larger as the agents separate",
    "fig45": "CUF: pentagon (F) reached at τ ≈ 16.1 s, no collision; the reference alone does not reach F "
             "within 60 s (oscillates)",
    "fig67": "infinite horizon: the pentagon is reached and held (run to 60.6 s); the reference alone oscillates",
    "fig8": "MPC (Euler, Δt = 0.5 s, 200 decision variables, IPOPT): a similar formation error at about 30 min "
            "per step; the smoother ≈ 1.7 s for all five agents' controls",
    "fig9": "after Fig. 6, δ_mn = 5|m − n| and no reference law: the robots form a line",
}


@dataclass(frozen=True)
class Rules:
    """The thresholds that turn numbers into verdicts (fixed before looking at the results)."""

    success_reproduces: float = 0.8   # share of seeds reaching F for "reproduces"
    nontrivial_cells: float = 0.05    # Fig. 3: share of slice cells with a nonzero MCA control for a non-trivial map
    alike_sign: float = 0.8           # Fig. 3: sign agreement for "alike"
    alike_corr: float = 0.8           # Fig. 3: continuous correlation for "alike"
    pi_within: float = 0.8            # PI check: share within 2 SE for "agrees"
    pi_corr: float = 0.9              # PI check: correlation for "agrees"
    similar_rel: float = 0.25         # Fig. 8: |error MPC − smoother| ≤ max(25 %, 0.5 m) is "similar"
    similar_abs: float = 0.5
    line_formed: float = 2.0          # Fig. 9: final line error (Σ over pairs) below this, m, is "a line"


RULES = Rules()

Verdict = tuple[bool | None, str]


def fmt(x, d=2) -> str:
    """A number to ``d`` decimals, "–" for a missing one."""
    return "–" if x is None else f"{x:.{d}f}"


def fmt_q(q, d=1, unit="") -> str:
    """Quartiles [q1, median, q3] as "median [q1, q3]", "–" for missing ones."""
    return "–" if not q else f"{q[1]:.{d}f}{unit} [{q[0]:.{d}f}, {q[2]:.{d}f}]"


def summary(data: dict, key: str, ctl: str) -> dict | None:
    """The batch ``key``'s summary row of controller ``ctl``, or None."""
    res = data.get(key)
    if not res:
        return None
    return next((s for s in res["summary"] if s["controller"] == ctl), None)


# ---- verdicts: (holds: bool | None, markdown cell)
def v_success(s: dict | None, ref: dict | None = None) -> tuple[bool | None, str]:
    if not s:
        return None, "not run"
    ok = s["success_rate"] >= RULES.success_reproduces and (ref is None or ref["success_rate"] < RULES.success_reproduces)
    word = "reproduces" if ok else ("partly" if s["successes"] else "does not reproduce")
    ttf = s["time_to_formation_q"]
    extra = f", time to F median {ttf[1]:.1f} s" if ttf else ""
    r = f"; reference alone {ref['successes']}/{ref['episodes']}" if ref else ""
    return ok, (f"**{word}**: F in {s['successes']}/{s['episodes']} seeds{extra}, final error median "
                f"{s['formation_error_final_q'][1]:.2f} m{r}")


def fig3_facts(f3: dict) -> dict:
    a = f3["agreement_slice"]["omega"]
    nonzero = max(a["all"]["nonzero_mca"] or 0.0, a["all"]["nonzero_rounded"] or 0.0)
    inside, outside = a["r_le_delta"], a["r_gt_delta"]
    shape = (outside["mean_abs_smoother"] or 0) > 1.5 * (inside["mean_abs_smoother"] or 0) and \
        (outside["mean_abs_mca"] or 0) > 1.5 * (inside["mean_abs_mca"] or 0)
    trivial = nonzero < RULES.nontrivial_cells
    alike = (not trivial and (a["all"]["sign_agreement"] or 0) >= RULES.alike_sign
             and (a["all"]["corr_gradient_raw"] or 0) >= RULES.alike_corr)
    return {"a": a, "nonzero": nonzero, "shape": shape, "trivial": trivial, "alike": alike,
            "picture": alike and shape}


def v_fig3(f3: dict | None) -> tuple[bool | None, str]:
    if not f3:
        return None, "not run"
    fa = fig3_facts(f3)
    a = fa["a"]["all"]
    if fa["trivial"]:
        return False, (f"**trivial on the control grid**: MCA and rounded smoother nonzero on "
                       f"{100 * fa['nonzero']:.0f} % of the slice; continuous corr {fmt(a['corr_gradient_raw'])}")
    word = "the paper's picture" if fa["picture"] else ("alike, shape differs" if fa["alike"] else "not alike")
    grid = "" if f3["grid"]["cells"] == 25600 else (f" (not the paper's grid: {f3['grid']['cells']} cells, control step "
                                                    f"{f3['grid']['ctrl_step']:g} rad/s)")
    return fa["picture"], (f"**{word}**{grid}: sign agreement {fmt(a['sign_agreement'])}, exact {fmt(a['exact_match'])}, "
                           f"continuous corr {fmt(a['corr_gradient_raw'])}; MCA nonzero on "
                           f"{100 * fa['nonzero']:.0f} % of the slice")


def v_pi(sm: dict | None, label: str) -> tuple[bool | None, str]:
    if not sm:
        return None, "not run"
    o = sm["omega"]
    corr = o["correlation"] or 0.0
    ok = o["within_2se"] >= RULES.pi_within and corr >= RULES.pi_corr
    word = "agrees" if ok else ("correlated, outside its SE" if corr >= RULES.pi_corr else "disagrees")
    return ok, (f"**{word}** ({label}, ω, {sm['states']} trusted states): median |z| {o['median_abs_z']:.2f}, "
                f"{100 * o['within_2se']:.0f} % within 2 SE, corr {corr:.3f}")


def v_mpc(mr: dict | None) -> tuple[bool | None, str]:
    if not mr:
        return None, "not run"
    em, es = mr["mpc"]["formation_error_final"], mr["infinite"]["formation_error_final"]
    ok = abs(em - es) <= max(RULES.similar_rel * es, RULES.similar_abs)
    word = "similar" if ok else ("different, MPC lower" if em < es else "different, smoother lower")
    return ok, (f"**{word}**: error after the run MPC {em:.2f} m, smoother {es:.2f} m; "
                f"compute {mr['mpc']['compute_ms_median']:.0f} against {mr['infinite']['compute_ms_median']:.1f} ms")


def v_morph(mo: dict | None) -> tuple[bool | None, str]:
    if not mo:
        return None, "not run"
    le = mo["line_error"]
    ok = le["line_final"] is not None and le["line_final"] < RULES.line_formed
    return ok, (f"**{'a line' if ok else 'no line'}**: from pentagon error {le['pentagon_before']:.2f} m to line "
                f"error {le['line_min']:.2f} m (min), {le['line_final']:.2f} m (end)")


def _lam_sweep_at(data: dict, lam: float) -> dict | None:
    ls = data.get("lam_sweep") or {}
    return {k: v for k, v in ls[lam].items() if k != "rows"} if lam in ls else None


def _pi_plain(data: dict) -> dict | None:
    pi = data.get("pi_check")
    return (pi["summary"].get("trusted") or pi["summary"]["overall"]) if pi else None


def _pi_importance(data: dict) -> dict | None:
    return ((data.get("is_check") or {}).get("summary", {})).get("lam1_is", {}).get("trusted")


def _ref(key: str) -> Callable[[dict], dict | None]:
    return lambda data: summary(data, key, "reference")


# The side-by-side table: (claim, verdict at the paper-literal λ = 100, verdict at λ = 1), each a
# function of the run's data.
CLAIMS: tuple[tuple[str, Callable[[dict], Verdict], Callable[[dict], Verdict]], ...] = (
    ("Figs. 4-5 — CUF reaches F within 60 s, the reference alone does not",
     lambda d: v_success(summary(d, "batch-pentagon-cuf", "cuf"), _ref("batch-pentagon-cuf")(d)),
     lambda d: v_success(summary(d, "batch-pentagon-cuf-lam1", "cuf"), _ref("batch-pentagon-cuf")(d))),
    ("Figs. 6-7 — the infinite horizon reaches and holds the pentagon",
     lambda d: v_success(summary(d, "batch-pentagon-infinite", "infinite"), _ref("batch-pentagon-infinite")(d)),
     lambda d: v_success(_lam_sweep_at(d, 1.0), _ref("batch-pentagon-infinite")(d))),
    ("Fig. 3 — MCA and smoother maps alike; little correction for r ≤ δ, more outside",
     lambda d: v_fig3(d.get("fig3")), lambda d: v_fig3(d.get("fig3_lam1"))),
    ("Path integral — the smoother computes the PI control (52)",
     lambda d: v_pi(_pi_plain(d), "plain MC"), lambda d: v_pi(_pi_importance(d), "importance sampling")),
    ("Fig. 8 — MPC gives a formation error close to the smoother's",
     lambda d: v_mpc(d.get("mpc_runtime")), lambda d: v_mpc(d.get("mpc_runtime_lam1"))),
    ("Fig. 9 — after the pentagon, the robots form a line",
     lambda d: v_morph((d.get("morph") or {}).get("paper")), lambda d: v_morph((d.get("morph") or {}).get("lam1"))),
)

# Which reading of the paper's λ the claims support: more hold at λ = 1, more at λ = 100, as many.
READINGS = {
    "none": "No figure was measured at both λ in this run.",
    "lead": "Of the {both} claims measured at both λ, {at1} hold at λ = 1 and {at100} at the paper-literal λ = 100. ",
    "lam1": ("The evidence supports the reading that the paper's experiments ran at the equivalent of λ = 1 "
             "here (Cov η = λΔtQ⁻¹ at λ = 100), not at (λ/Δt)Q⁻¹ with λ = 100 as written."),
    "lam100": "The evidence supports the paper-literal scaling.",
    "tie": "The evidence does not separate the two readings.",
}


def verdict_rows(data: dict) -> tuple[str, str]:
    """The side-by-side table (``CLAIMS``) and the sentence on which reading of the paper the evidence
    supports (``READINGS``)."""
    rows = [(name, at100(data), at1(data)) for name, at100, at1 in CLAIMS]
    table = "\n".join(f"| {name} | {a[1]} | {b[1]} |" for name, a, b in rows)
    both = [(a[0], b[0]) for _, a, b in rows if a[0] is not None and b[0] is not None]
    if not both:
        return table, READINGS["none"]
    at100, at1 = sum(a for a, _ in both), sum(b for _, b in both)
    lead = READINGS["lead"].format(both=len(both), at1=at1, at100=at100)
    return table, lead + READINGS["lam1" if at1 > at100 else "lam100" if at1 < at100 else "tie"]
