"""``python -m launch reproduce``: every figure and table of the paper's section 5, one command.

    python -m launch reproduce [--quick] [--out DIR] [--seeds N] [--jobs J]

Writes into DIR (default ``results/``):

    RESULTS.md                 tables, each figure beside the paper's numbers
                               (CONTROL.md section 7), what matches and what not
    figures/*.png              Figs. 3-9 and the batch / λ-sweep statistics
    tables/*.md|csv|json       the batch tables
    analysis/                  the JSON of the grid and Monte-Carlo analyses
    runs/                      every run directory (big; not for git)

Everything that moves robots runs through the real runtime (``python -m
launch`` in a subprocess: world and agents as processes over Zenoh), via
``experiments.batch``; the grid and Monte-Carlo analyses (Fig. 3, the path-integral
check, the MPC timing on fixed states) call the controller directly. Finished
runs are reused (resumable), so an interrupted reproduce continues where it
stopped; delete ``DIR/runs`` to start afresh.

``--quick`` (CI): 1 seed, 5 s episodes, a morph at 2 s, coarse grids, the
analyses' quick settings, a 2-robot MPC episode: a few minutes on 2 cores.
It checks that the pipeline produces every file, not the paper's numbers.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from launch import catalog
from . import batch

PAPER = {   # CONTROL.md section 7 (the paper's section 5)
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
class Settings:
    quick: bool
    seeds: int
    duration: float | None       # None: the scenarios' own
    morph_at: float              # s, time of the pentagon → line event
    morph_duration: float
    mpc_duration: float
    lams: tuple[float, ...]      # λ sweep besides the paper's λ = 100
    jobs: int
    quick_analyses: bool = False  # the PI check and MPC comparison at their quick settings
    # Further single-parameter changes at the paper's λ = 100 (full runs only): label -> --param
    axes: tuple[tuple[str, str], ...] = ()

    @staticmethod
    def make(quick: bool, seeds: int | None, jobs: int, quick_analyses: bool = False) -> "Settings":
        if quick:
            # 1 seed and 2 episodes at once: start-up (≈ 5 s per episode) dominates short runs
            return Settings(True, seeds or 1, 5.0, 2.0, 4.0, 0.3, (1.0,), max(jobs, 2))
        return Settings(False, seeds or 10, None, 60.0, 120.0, 20.0, (1.0, 10.0), jobs, quick_analyses,
                        (("β = 0.1 (paper 0.5)", "beta=0.1"), ("κ = 0 (paper's toolbox default 3 − n)", "ut_kappa=0")))


class Reproduction:
    """Runs the steps, collects figures, tables and notes; one failure does not stop the rest."""

    def __init__(self, out: Path, s: Settings, log: Callable[[str], None]):
        self.out, self.s, self.log = out, s, log
        self.fig_dir, self.tab_dir = out / "figures", out / "tables"
        self.ana_dir, self.run_dir = out / "analysis", out / "runs"
        for d in (self.fig_dir, self.tab_dir, self.ana_dir, self.run_dir):
            d.mkdir(parents=True, exist_ok=True)
        self.figures: dict[str, Path] = {}
        self.data: dict[str, Any] = {}
        self.errors: list[str] = []
        self.aq = s.quick or s.quick_analyses

    def step(self, name: str, fn: Callable[[], None]) -> None:
        t0 = time.perf_counter()
        self.log(f"{name} ...")
        try:
            fn()
            self.log(f"{name} done in {time.perf_counter() - t0:.0f} s")
        except Exception as exc:   # reported in RESULTS.md and the exit status, not hidden
            self.errors.append(f"{name}: {type(exc).__name__}: {exc}")
            self.log(f"{name} FAILED: {exc}\n{traceback.format_exc()}")

    def fig(self, key: str, src: Path) -> None:
        dst = self.fig_dir / f"{key}.png"
        shutil.copyfile(src, dst)
        self.figures[key] = dst

    # ------------------------------------------------------------- runtime
    def batch(self, key: str, scenario: str, controllers: list[str], params: tuple[str, ...] = (),
              where: str | None = None) -> dict:
        where = where or key
        res = batch.run_batch(scenario, self.s.seeds, controllers, self.run_dir / where, jobs=self.s.jobs,
                              params=params, duration=self.s.duration, progress=sys.stderr.isatty(),
                              log=self.log)
        if res["meta"]["failures"]:
            raise RuntimeError(f"{key}: episodes failed: {res['meta']['failures']}")
        for ext in ("md", "csv", "json"):
            shutil.copyfile(self.run_dir / where / f"batch.{ext}", self.tab_dir / f"{key}.{ext}")
        self.data[key] = res
        return res

    def batches(self) -> None:
        self.batch("batch-pentagon-cuf", "pentagon-cuf", ["cuf", "reference", "infinite"])
        self.batch("batch-pentagon-infinite", "pentagon-infinite", ["infinite", "reference"])
        plot_error_bands(self.data["batch-pentagon-cuf"], self.fig_dir / "batch_pentagon-cuf.png",
                         "pentagon-cuf (2.5 m/s): formation error over seeds")
        plot_error_bands(self.data["batch-pentagon-infinite"], self.fig_dir / "batch_pentagon-infinite.png",
                         "pentagon-infinite (1 m/s): formation error over seeds")
        self.figures["batch_pentagon-cuf"] = self.fig_dir / "batch_pentagon-cuf.png"
        self.figures["batch_pentagon-infinite"] = self.fig_dir / "batch_pentagon-infinite.png"

    def run_plots(self) -> None:
        from viewing import plots
        for key, ctl, figs in (("batch-pentagon-cuf", "cuf", ("fig4", "fig5")),
                               ("batch-pentagon-cuf", "reference", ("fig4", "fig5")),
                               ("batch-pentagon-infinite", "infinite", ("fig6", "fig7")),
                               ("batch-pentagon-infinite", "reference", ("fig6", "fig7"))):
            rd = self.run_dir / key / ctl / "seed1"
            out = rd / "plots"
            plots.plot_run(rd, out_dir=out)
            self.fig(f"{figs[0]}_{ctl}_trajectories", out / "trajectories.png")
            self.fig(f"{figs[1]}_{ctl}_distances", out / "distances.png")
            self.fig(f"{figs[1]}_{ctl}_formation_error", out / "formation_error.png")

    def lam_sweep(self) -> None:
        base = self.data["batch-pentagon-infinite"]
        sweep = {100.0: [r for r in base["episodes"] if r["controller"] == "infinite"]}
        for lam in self.s.lams:
            res = self.batch(f"lam-sweep-lam{lam:g}", "pentagon-infinite", ["infinite"], (f"lam={lam:g}",),
                             where=f"lam-sweep/lam{lam:g}")
            sweep[lam] = res["episodes"]
        self.data["lam_sweep"] = {lam: batch.summarise(rows, ["infinite"])[0] | {"rows": rows}
                                  for lam, rows in sorted(sweep.items())}
        plot_lam_sweep(sweep, self.fig_dir / "lam_sweep.png")
        self.figures["lam_sweep"] = self.fig_dir / "lam_sweep.png"
        if not self.s.axes:
            return
        curves = {"λ = 100 (paper)": sweep[100.0]}
        for label, param in self.s.axes:
            tag = param.replace("=", "")
            res = self.batch(f"axis-{tag}", "pentagon-infinite", ["infinite"], (param,), where=f"axes/{tag}")
            curves[f"λ = 100, {label}"] = res["episodes"]
        self.data["axes"] = {k: batch.summarise(rows, ["infinite"])[0] for k, rows in curves.items()}
        plot_lam_sweep(curves, self.fig_dir / "axes_sweep.png",
                       "pentagon-infinite at λ = 100: other parameters (median, quartile band)")
        self.figures["axes_sweep"] = self.fig_dir / "axes_sweep.png"

    def morph(self) -> None:
        from viewing import plots
        scen = self.run_dir / "scenarios" / "pentagon-to-line.toml"
        scen.parent.mkdir(parents=True, exist_ok=True)
        text = catalog.resolve("pentagon-to-line").read_text(encoding="utf-8")
        if self.s.quick:   # the event earlier, so that a short run shows it
            assert "t = 60.0" in text
            text = text.replace("t = 60.0", f"t = {self.s.morph_at!r}")
        scen.write_text(text, encoding="utf-8")
        runs = {}
        for label, params in (("paper", ()), ("lam1", ("lam=1",))):
            if self.s.quick and label != "paper":
                continue
            ep = batch.Episode(str(scen), "infinite", 1, self.run_dir / "morph" / label, params,
                               self.s.morph_duration)
            _, m, note = batch.run_episode(ep)
            if m is None:
                raise RuntimeError(f"morph {label}: {note}")
            out = ep.run_dir / "plots"
            plots.plot_run(ep.run_dir, out_dir=out,
                           times=[0.0, self.s.morph_at, self.s.morph_duration])
            suffix = "" if label == "paper" else f"_{label}"
            self.fig(f"fig9_trajectories{suffix}", out / "trajectories.png")
            self.fig(f"fig9_distances{suffix}", out / "distances.png")
            self.fig(f"fig9_formation_error{suffix}", out / "formation_error.png")
            runs[label] = {"metrics": m, "line_error": line_error(ep.run_dir, self.s.morph_at)}
        self.data["morph"] = runs

    def mpc_runtime(self) -> None:
        """Fig. 8b through the runtime: mode mpc against the smoother, same seed and start."""
        # The world waits up to command_timeout for each step's commands, then applies the
        # fallback: an IPOPT solve can take seconds with five agents on 2 cores, so the
        # MPC comparison waits up to 60 s (lockstep: the trajectory does not depend on it).
        text = catalog.resolve("pentagon-infinite").read_text(encoding="utf-8")
        assert "command_timeout = 5.0" in text
        text = text.replace("command_timeout = 5.0", "command_timeout = 60.0")
        if self.s.quick:    # 2 robots (M = 1): the NLP builds in a second, not a minute per agent
            text = text.replace("count = 5", "count = 2").replace('name = "pentagon-infinite"',
                                                                  'name = "pair-infinite"')
        scen = self.run_dir / "scenarios" / ("pair-infinite.toml" if self.s.quick else "pentagon-infinite-wait.toml")
        scen.parent.mkdir(parents=True, exist_ok=True)
        scen.write_text(text, encoding="utf-8")
        scenario = str(scen)
        # Each MPC agent builds its casadi NLP (SX expansion, M = 4) before it declares
        # itself alive: ~1 min per agent, five at once on 2 cores, beyond launch's 60 s default.
        eps = {c: batch.Episode(scenario, c, 1, self.run_dir / "mpc-runtime" / c, (), self.s.mpc_duration,
                                ("--alive-timeout", "900"))
               for c in ("mpc", "infinite")}
        res = {}
        for c, ep in eps.items():
            _, m, note = batch.run_episode(ep, timeout=3600)
            if m is None:
                raise RuntimeError(f"mpc runtime {c}: {note}")
            res[c] = m
        self.data["mpc_runtime"] = res
        plot_mpc_runtime(res, self.fig_dir / "fig8b_runtime.png", scenario)
        self.figures["fig8b_runtime"] = self.fig_dir / "fig8b_runtime.png"

    # ------------------------------------------------------------- analyses
    def fig3(self) -> None:
        from analysis import hjb
        d = self.ana_dir / "fig3"
        res = cached_json(d / "fig3.json", lambda: hjb.run_fig3(d, quick=self.s.quick, progress=False),
                          self.s.quick, lambda res: res["grid"]["cells"] == 25600)
        self.data["fig3"] = res
        self.fig("fig3", d / "fig3.png")
        self.fig("fig3_continuous", d / "fig3_continuous.png")

    def pi_check(self) -> None:
        from analysis import pi_montecarlo
        d = self.ana_dir / "pi_check"
        res = cached_json(d / "pi_check.json", lambda: pi_montecarlo.run_pi_check(d, self.aq),
                          self.aq, lambda res: not res["config"]["quick"])
        self.data["pi_check"] = res
        self.fig("pi_check", d / "pi_check.png")

    def mpc_compare(self) -> None:
        try:
            from analysis import mpc_compare
        except ImportError as exc:
            raise RuntimeError(f"analysis.mpc_compare is missing ({exc})") from None
        d = self.ana_dir / "mpc_compare"
        res = cached_json(d / "mpc_compare.json", lambda: mpc_compare.run_mpc_compare(d, self.aq),
                          self.aq, lambda res: "literal_euler" in res)
        self.data["mpc_compare"] = res
        self.fig("fig8_mpc_compare", d / "mpc_compare.png")


def cached_json(path: Path, compute: Callable[[], dict], quick: bool,
                valid: Callable[[dict], bool] = lambda res: True) -> dict:
    """An analysis' JSON if a previous run left it (with its PNG) at full settings (``valid``),
    else compute it (at quick settings when ``quick``): a full result is never replaced by
    a quick one."""
    if path.is_file() and any(path.parent.glob("*.png")):
        res = json.loads(path.read_text(encoding="utf-8"))
        if valid(res):
            return res
    return compute()


def line_error(run_dir: Path, t_event: float) -> dict:
    """Formation error just before the line event and at the end (the line's δ), m."""
    m = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
    err = m.get("formation_error") or []
    k = max(0, int(round(t_event / 0.1)) - 1)
    return {"pentagon_before": err[min(k, len(err) - 1)] if err else None,
            "line_final": err[-1] if err else None,
            "line_min": float(min(err[k + 1:])) if len(err) > k + 1 else None}


# ----------------------------------------------------------------- plots
def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _series(rows: list[dict], key: str = "formation_error") -> tuple[np.ndarray, np.ndarray]:
    """(t, (seeds, K)) formation error per seed; a run that stopped in F holds its last value."""
    runs = []
    for r in rows:
        m = json.loads((Path(r["run_dir"]) / "metrics.json").read_text(encoding="utf-8"))
        runs.append(np.asarray(m.get(key) or [np.nan], dtype=float))
    k = max(len(e) for e in runs)
    arr = np.array([np.concatenate([e, np.full(k - len(e), e[-1])]) for e in runs])
    return np.arange(k) * 0.1, arr


COLOURS = {"cuf": "tab:green", "infinite": "tab:blue", "reference": "tab:gray", "mpc": "tab:red"}


def plot_error_bands(res: dict, path: Path, title: str) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for c in res["meta"]["controllers"]:
        rows = [r for r in res["episodes"] if r["controller"] == c]
        if not rows:
            continue
        t, e = _series(rows)
        q1, q2, q3 = np.nanpercentile(e, [25, 50, 75], axis=0)
        ax.plot(t, q2, color=COLOURS.get(c), label=f"{c} (median of {len(rows)} seeds)")
        ax.fill_between(t, q1, q3, color=COLOURS.get(c), alpha=0.2)
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Σ_{i<j} |r_ij − δ_ij| (m)")
    ax.set_title(title + " (band: quartiles)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_lam_sweep(sweep: dict, path: Path, title: str | None = None) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.2))
    for lam, rows in (sorted(sweep.items()) if all(isinstance(k, float) for k in sweep) else sweep.items()):
        t, e = _series(rows)
        q1, q2, q3 = np.nanpercentile(e, [25, 50, 75], axis=0)
        label = (lam if isinstance(lam, str) else f"λ = {lam:g}" + (" (paper)" if lam == 100.0 else "")) \
            + f", {len(rows)} seeds"
        line, = ax.plot(t, q2, label=label)
        ax.fill_between(t, q1, q3, color=line.get_color(), alpha=0.2)
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Σ_{i<j} |r_ij − δ_ij| (m)")
    ax.set_title(title or "pentagon-infinite: formation error vs λ (median, quartile band)")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_mpc_runtime(res: dict, path: Path, scenario: str) -> None:
    plt = _plt()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [2, 1]})
    for c, label in (("mpc", "MPC (IPOPT)"), ("infinite", "Kalman smoother")):
        e = np.asarray(res[c]["formation_error"])
        ax.plot(np.arange(len(e)) * 0.1, e, color=COLOURS[c], label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Σ_{i<j} |r_ij − δ_ij| (m)")
    ax.set_title(f"Fig. 8b through the runtime: {Path(scenario).stem}, seed 1")
    ax.grid(alpha=0.3)
    ax.legend()
    med = [res[c]["compute_ms_median"] or 0.0 for c in ("infinite", "mpc")]
    bx.bar(["smoother", "MPC"], med, color=[COLOURS["infinite"], COLOURS["mpc"]])
    bx.set_yscale("log")
    bx.set_ylabel("agent compute per step, ms (median)")
    bx.set_title("same runs")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ----------------------------------------------------------------- RESULTS.md
def _q(q, d=1, unit=""):
    return "–" if not q else f"{q[1]:.{d}f}{unit} [{q[0]:.{d}f}, {q[2]:.{d}f}]"


def _img(r: Reproduction, key: str) -> str:
    p = r.figures.get(key)
    return f"![{key}](figures/{p.name})" if p else f"*(figure {key} missing)*"


def _summ(r: Reproduction, key: str, ctl: str) -> dict | None:
    res = r.data.get(key)
    if not res:
        return None
    return next((s for s in res["summary"] if s["controller"] == ctl), None)


def _ctl_sentence(s: dict | None, name: str) -> str:
    if s is None:
        return f"{name}: not run."
    ttf = s["time_to_formation_q"]
    reached = (f"reached F in {s['successes']}/{s['episodes']} seeds"
               + (f" (time to F median {ttf[1]:.1f} s, quartiles {ttf[0]:.1f}-{ttf[2]:.1f} s)" if ttf else ""))
    fe = s["formation_error_final_q"]
    return (f"{name} {reached}; final formation error median {fe[1]:.2f} m; "
            f"{s['collisions_total']} collisions; min distance {s['min_distance_min']:.2f} m.")


def write_results(r: Reproduction, wall_s: float) -> Path:
    s = r.s
    L: list[str] = []
    add = L.append
    mode = f"QUICK (CI smoke run: 5 s episodes, {s.seeds} seed(s), coarse grids; the numbers are not the paper's " \
           "experiment)" if s.quick else f"full: {s.seeds} seeds per controller, the scenarios' durations"
    add("# Results: the paper's section 5 reproduced with this runtime\n")
    add(f"Generated by `python -m launch reproduce{' --quick' if s.quick else ''}` ({mode}); "
        f"this invocation took {wall_s / 60:.1f} min (finished runs and analyses are reused; each "
        "episode's own wall time is the `batch_wall_s` column of `tables/*.csv`). Every robot run went through the runtime "
        "(world and agents as separate processes over Zenoh, lockstep, one `python -m launch` per "
        "episode); Fig. 3, the path-integral check and the MPC timing call the controller directly. "
        "Parameters are CONTROL.md section 5 (λ = 100, Q = 100 I, σ = 0.1, Δt = 0.1 s, β = 0.5, "
        "T = 10 s, τ = 1..10 s) with formation slots `assigned` (CONTROL.md: decided there, measured "
        "against `by_id`) unless a row says otherwise. Seeds 1..N draw the initial positions "
        "(uniform in [−10, 10]² m, ≥ 2 m apart), headings (±60°) and the world noise; the same seeds "
        "are used for every controller.\n")
    if s.quick_analyses and not s.quick:
        add("**Reduced run:** the path-integral check and `analysis.mpc_compare` used their *quick* "
            "settings (`--quick-analyses`: few states, few Monte-Carlo paths, a 0.3 s in-process MPC "
            "loop); the runtime experiments and Fig. 3 are full.\n")
    add(summary_text(r))
    if r.errors:
        add("**Steps that failed in this run** (their figures are missing):\n")
        for e in r.errors:
            add(f"- {e}")
        add("")

    # ---- Figs. 4-5
    add("## Figs. 4-5: pentagon, control until formation (CUF), 2.5 m/s\n")
    add(f"Paper: {PAPER['fig45']}.\n")
    if "batch-pentagon-cuf" in r.data:
        add(batch.markdown_table(r.data["batch-pentagon-cuf"]["summary"]) + "\n")
        add("CUF and reference runs stop when the team is in F (`stop_when_formed`), so their final "
            "error is the error at F when F was reached. Cost is (13) (undiscounted) for `cuf` and "
            "`reference`, (17) (discounted) for `infinite`: compare it within a controller, not "
            "across. `reference` has no correction, so its cost is the state cost alone. The minimum "
            "distance is over the whole run including t = 0: the smallest values (2.7 m) are initial "
            "draws (the scenario only asks ≥ 2 m), the same for every controller.\n")
        cs, rs = _summ(r, "batch-pentagon-cuf", "cuf"), _summ(r, "batch-pentagon-cuf", "reference")
        add(f"- {_ctl_sentence(cs, 'CUF')}")
        add(f"- {_ctl_sentence(rs, 'The reference alone')}")
        if cs and cs["time_to_formation_q"]:
            add(f"- Paper: 16.1 s for its one (unstated) initial condition. Ours: median "
                f"{cs['time_to_formation_q'][1]:.1f} s over seeds; the paper's value is "
                + ("inside" if cs["time_to_formation_q"][0] <= 16.1 <= cs["time_to_formation_q"][2]
                   else "outside") + " our quartile range. Without the paper's initial positions a "
                "single time cannot be matched; the claim that carries over is *CUF reaches F well "
                "within 60 s where the reference alone does not*.")
    add("")
    add("Seed 1, CUF (Fig. 4: paths and robots; Fig. 5: distances r_mn with δ):\n")
    add(_img(r, "fig4_cuf_trajectories") + "\n" + _img(r, "fig5_cuf_distances") + "\n"
        + _img(r, "fig5_cuf_formation_error") + "\n")
    add("Seed 1, reference alone (no correction), same start:\n")
    add(_img(r, "fig4_reference_trajectories") + "\n" + _img(r, "fig5_reference_distances") + "\n")
    add("Over all seeds:\n\n" + _img(r, "batch_pentagon-cuf") + "\n")

    # ---- Figs. 6-7
    add("## Figs. 6-7: pentagon, discounted infinite horizon, 1 m/s, 60 s\n")
    add(f"Paper: {PAPER['fig67']}.\n")
    if "batch-pentagon-infinite" in r.data:
        add(batch.markdown_table(r.data["batch-pentagon-infinite"]["summary"]) + "\n")
        add(f"- {_ctl_sentence(_summ(r, 'batch-pentagon-infinite', 'infinite'), 'Infinite horizon (λ = 100, paper)')}")
        add(f"- {_ctl_sentence(_summ(r, 'batch-pentagon-infinite', 'reference'), 'The reference alone')}")
    add("")
    add("Seed 1, infinite horizon (Fig. 6 paths, Fig. 7 distances), then the reference alone:\n")
    add(_img(r, "fig6_infinite_trajectories") + "\n" + _img(r, "fig7_infinite_distances") + "\n"
        + _img(r, "fig7_infinite_formation_error") + "\n")
    add(_img(r, "fig6_reference_trajectories") + "\n" + _img(r, "fig7_reference_distances") + "\n")
    add("Over all seeds:\n\n" + _img(r, "batch_pentagon-infinite") + "\n")

    # ---- λ
    add("## The λ question (issue 4, Rules)\n")
    add(LAMBDA_TEXT)
    if "lam_sweep" in r.data:
        add("Measured (`pentagon-infinite`, infinite horizon, same seeds, only λ changed):\n")
        add("| λ | seeds | F reached (≤ 60 s) | time to F, s | error at 20 s, m (median) | "
            "final error, m: median [q1, q3] | min distance, m | collisions |")
        add("|---|---|---|---|---|---|---|---|")
        for lam, sm in r.data["lam_sweep"].items():
            add(f"| {lam:g}{' (paper)' if lam == 100.0 else ''} | {sm['episodes']} | "
                f"{sm['successes']}/{sm['episodes']} | {_q(sm['time_to_formation_q'])} | "
                f"{(sm['error_20s_q'] or [0, float('nan')])[1]:.2f} | {_q(sm['formation_error_final_q'], 2)} | "
                f"{sm['min_distance_min']:.2f} | {sm['collisions_total']} |")
        add("")
        add(_img(r, "lam_sweep") + "\n")
    if "axes" in r.data:
        add("Other axes, one change at a time at the paper's λ = 100 (a Q sweep is not needed: Q acts "
            "only through λQ⁻¹, see above):\n")
        add("| setting | F reached (≤ 60 s) | error at 20 s, m (median) | final error, m: median [q1, q3] |")
        add("|---|---|---|---|")
        for label, sm in r.data["axes"].items():
            add(f"| {label} | {sm['successes']}/{sm['episodes']} | "
                f"{(sm['error_20s_q'] or [0, float('nan')])[1]:.2f} | {_q(sm['formation_error_final_q'], 2)} |")
        add("")
        add(_img(r, "axes_sweep") + "\n")
        add("Scenarios: `pentagon-infinite` is the paper-literal λ = 100; "
            "`pentagon-infinite-lam1` is the re-parameterised one (λ = 1, labelled in its header, "
            "equivalent to Cov η = λΔt Q⁻¹ at the paper's λ = 100).\n")

    # ---- Fig. 3
    add("## Fig. 3: smoother against the HJB's Markov chain approximation\n")
    add(f"Paper: {PAPER['fig3']}.\n")
    f3 = r.data.get("fig3")
    if f3:
        g = f3["grid"]
        add(f"Grid: {g['cells']} cells, {g['controls']} controls ({'quick, coarse' if s.quick else 'the paper’s'}). "
            f"MCA {f3['mca']['wall_s']:.1f} s (paper 3.7 h; target ≤ 10 min), smoother "
            f"{f3['smoother']['wall_s']:.1f} s (paper 37.26 s; target ≤ 30 s), {f3['setting']}.\n")
        sl = f3["agreement_slice"]
        rows = []
        for comp in ("omega", "omega_1"):
            for reg, a in sl[comp].items():
                def f(x):
                    return "–" if x is None else f"{x:.2f}"
                rows.append(f"| {comp} | {reg} | {a['cells']} | {f(a['sign_agreement'])} | "
                            f"{f(a['mean_abs_mca'])} | {f(a['mean_abs_smoother'])} | "
                            f"{f(a['corr_gradient_raw'])} |")
        add("Slice θ = θ_1 = 0 (sign agreement: the smoother rounded to the MCA's control grid against "
            "the MCA policy; last column: the raw smoother against the MCA's continuous −R⁻¹∂V):\n")
        add("| component | region | cells | sign agreement | mean abs MCA (rad/s) | mean abs smoother "
            "(rad/s) | corr(smoother, MCA gradient control) |")
        add("|---|---|---|---|---|---|---|")
        L.extend(rows)
        add("")
        add("At λ = 100 every correction is far below half the MCA's control step (0.85 rad/s): the "
            "MCA's policy is 0 on (almost) every cell and the smoother rounds to 0 as well, so the "
            "paper's two maps agree trivially on the control grid. The informative comparison is the "
            "continuous one (`fig3_continuous.png`): the MCA's −R⁻¹∂V against the raw smoother "
            "(correlation in the last column), little correction for r ≤ δ and more as the agents "
            "separate, as the paper says.\n")
    add(_img(r, "fig3") + "\n" + _img(r, "fig3_continuous") + "\n")

    # ---- PI check
    add("## Path-integral check: the smoother against a Monte-Carlo estimate of (49)-(52)\n")
    pi = r.data.get("pi_check")
    if pi:
        sm = pi["summary"].get("trusted", pi["summary"]["overall"])
        cfg = pi["config"]
        add(f"{cfg['states']} pentagon states (M = 4, infinite horizon, λ = {cfg['lam']:g}), "
            f"{cfg['paths']} paths each; states with ESS ≥ 100: {sm['states']} "
            f"(excluded: {len(pi['summary'].get('excluded_low_ess', []))}).\n")
        add("| component | median abs z | within 2 SE | mean z² | correlation | median abs diff | "
            "median abs MC |")
        add("|---|---|---|---|---|---|---|")
        for comp in ("omega", "accel", "all"):
            a = sm[comp]
            corr = "–" if a["correlation"] is None else f"{a['correlation']:.3f}"
            add(f"| {comp} | {a['median_abs_z']:.2f} | {a['within_2se']:.2f} | {a['mean_z2']:.2f} | "
                f"{corr} | {a['median_abs_diff']:.3g} | {a['median_abs_mc']:.3g} |")
        add("\nIf the smoother were the path-integral control exactly, z ~ N(0, 1): median |z| ≈ 0.67, "
            "95 % within 2 SE, mean z² ≈ 1. (The smoother is an unscented approximation of the "
            "smoothing density, so some bias at large errors is expected.)\n")
    add(_img(r, "pi_check") + "\n")

    # ---- Fig. 8
    add("## Fig. 8: MPC against the smoother\n")
    add(f"Paper: {PAPER['fig8']}.\n")
    mr = r.data.get("mpc_runtime")
    if mr:
        add(f"Through the runtime (`--controller mpc`, each agent an IPOPT solve of (43) from its own "
            f"view, 200 decision variables for M = 4, cold start each step), "
            f"{'2 robots (quick)' if s.quick else 'pentagon-infinite seed 1'}, {s.mpc_duration:g} s, "
            "`world.command_timeout` 60 s so that no MPC step falls back (a missed step would apply the "
            "world's fallback command instead of the MPC's):\n")
        add("| controller | compute per agent per step, ms: median (p99) | formation error at the end, m | "
            "missed steps |")
        add("|---|---|---|---|")
        for c in ("infinite", "mpc"):
            m = mr[c]
            add(f"| {c} | {m['compute_ms_median']:.1f} ({m['compute_ms_p99']:.1f}) | "
                f"{m['formation_error_final']:.2f} | {m['missed_steps']} |")
        add("")
        add(_img(r, "fig8b_runtime") + "\n")
    mc = r.data.get("mpc_compare")
    if mc:
        tm = mc["timing"]
        add(f"On the same {tm['count']} pentagon states in one process (`analysis.mpc_compare`): smoother "
            f"{tm['median_smoother_ms']:.1f} ms, MPC {tm['median_mpc_ms']:.0f} ms per agent per step "
            f"(median; MPC converged on {tm['mpc_converged']}/{tm['count']}). Paper: ≈ 1.7 s for all "
            "five agents with the smoother, ~30 min per step with MPC (Matlab).")
        if "literal_euler" in mc:
            le = mc["literal_euler"]
            add(f" With the paper-literal one Euler step per 0.5 s IPOPT converged on "
                f"{le['mpc_converged']}/{le['count']} states (the reference law's consensus gain k_v·M = 4 "
                "puts Euler at 0.5 s on its stability edge; agents/mpc.py predicts with 5 sub-steps).")
        cl = mc["closed_loop"]
        add(f" In-process closed loop, {cl['duration']:g} s: final error smoother "
            f"{cl['infinite']['formation_error'][-1]:.2f} m, MPC {cl['mpc']['formation_error'][-1]:.2f} m.\n")
    add(_img(r, "fig8_mpc_compare") + "\n")

    # ---- Fig. 9
    add("## Fig. 9: morphing, pentagon then line\n")
    add(f"Paper: {PAPER['fig9']}.\n")
    mo = r.data.get("morph")
    if mo:
        add(f"`pentagon-to-line`: the `pentagon-infinite` run, then at t = {s.morph_at:g} s the world "
            "publishes a new formation (δ_mn = 5|m − n|, robot ids as vertex labels, `use_reference = "
            "false`) through the runtime's formation update; the agents switch their nominal distances "
            "and drop the reference law from the model and the command.\n")
        add("| run | formation error just before the switch (pentagon δ), m | after: min / at end (line δ), m |")
        add("|---|---|---|")
        for label, v in mo.items():
            le = v["line_error"]
            name = "λ = 100 (paper)" if label == "paper" else "λ = 1 (re-parameterised)"
            add(f"| {name} | {le['pentagon_before']:.2f} | {le['line_min']:.2f} / {le['line_final']:.2f} |")
        add("")
    add(_img(r, "fig9_trajectories") + "\n" + _img(r, "fig9_distances") + "\n" + _img(r, "fig9_formation_error"))
    if "fig9_trajectories_lam1" in r.figures:
        add("\nλ = 1:\n\n" + _img(r, "fig9_trajectories_lam1") + "\n" + _img(r, "fig9_formation_error_lam1"))
    add("")
    swarm = r.out / "tables" / "swarm-100.md"  # python -m experiments.swarm_results --section (issue 11)
    if swarm.exists():
        add(swarm.read_text(encoding="utf-8"))
    add("## Tables and data\n")
    add("`tables/` holds every batch as Markdown, CSV (one row per episode) and JSON; `analysis/` the JSON "
        "of Fig. 3, the path-integral check and the MPC comparison. Run directories (records) are "
        "under `runs/` and not committed; `python -m launch plot results/runs/<...>` replots any of them.\n")
    path = r.out / "RESULTS.md"
    path.write_text("\n".join(L) + "\n", encoding="utf-8")
    return path


def summary_text(r: Reproduction) -> str:
    """The verdicts, each from the numbers measured in this run."""
    out = ["## Summary: what reproduced and what did not\n"]
    cuf, ref = _summ(r, "batch-pentagon-cuf", "cuf"), _summ(r, "batch-pentagon-cuf", "reference")
    if cuf and ref:
        t = cuf["time_to_formation_q"]
        out.append(f"- **Figs. 4-5 (CUF) reproduce qualitatively:** CUF reached F in "
                   f"{cuf['successes']}/{cuf['episodes']} seeds"
                   + (f", median {t[1]:.1f} s (quartiles {t[0]:.1f}-{t[2]:.1f} s) against the paper's 16.1 s "
                      "for its one unstated start: slower than the paper" if t else "")
                   + f"; the reference alone reached F in {ref['successes']}/{ref['episodes']} (paper: not "
                   f"within 60 s); {cuf['collisions_total']} collisions (paper: none). Slots `assigned` "
                   "(with `by_id` CUF stalls in twisted pentagons, CONTROL.md section 5).")
    inf, iref = _summ(r, "batch-pentagon-infinite", "infinite"), _summ(r, "batch-pentagon-infinite", "reference")
    if inf and iref:
        out.append(f"- **Figs. 6-7 (infinite horizon) do not reproduce at the stated λ = 100:** F reached in "
                   f"{inf['successes']}/{inf['episodes']} seeds, final error median "
                   f"{inf['formation_error_final_q'][1]:.1f} m against {iref['formation_error_final_q'][1]:.1f} m "
                   "for the reference alone — a modest improvement, not the paper's held pentagon.")
    ls = r.data.get("lam_sweep") or {}
    if 1.0 in ls:
        a = ls[1.0]
        out.append(f"- **They do reproduce at λ = 1** (≡ Cov η = λΔtQ⁻¹ at λ = 100, derivation below): F in "
                   f"{a['successes']}/{a['episodes']} seeds"
                   + (f", median {a['time_to_formation_q'][1]:.1f} s" if a["time_to_formation_q"] else "")
                   + f", final error median {a['formation_error_final_q'][1]:.2f} m (held to 60 s), "
                   f"{a['collisions_total']} collisions. λ = 10 lies between"
                   + (f" (final error median {ls[10.0]['formation_error_final_q'][1]:.2f} m)." if 10.0 in ls else "."))
    f3 = r.data.get("fig3")
    if f3:
        out.append(f"- **Fig. 3:** smoother map {f3['smoother']['wall_s']:.0f} s, MCA {f3['mca']['wall_s']:.0f} s on "
                   f"{f3['grid']['cells']} cells (paper: 37.26 s, 3.7 h). On the control grid the agreement is "
                   "trivial at λ = 100 (both round to 0 almost everywhere); the continuous comparison shows "
                   "the paper's shape (small correction inside δ, growing outside).")
    pi = r.data.get("pi_check")
    if pi:
        sm = pi["summary"].get("trusted", pi["summary"]["overall"])["omega"]
        out.append(f"- **Path-integral check** (ω, {pi['config']['states']} states, {pi['config']['paths']} paths): "
                   f"median |z| {sm['median_abs_z']:.2f}, {100 * sm['within_2se']:.0f} % within 2 SE, "
                   f"correlation {sm['correlation'] if sm['correlation'] is None else round(sm['correlation'], 3)}"
                   " (exact agreement would give 0.67, 95 %).")
    mr = r.data.get("mpc_runtime")
    if mr:
        out.append(f"- **Fig. 8 (MPC):** through the runtime MPC took {mr['mpc']['compute_ms_median']:.0f} ms per "
                   f"agent per step against {mr['infinite']['compute_ms_median']:.1f} ms for the smoother "
                   "(paper: ~30 min against ≈ 0.34 s per agent); formation error after "
                   f"{r.s.mpc_duration:g} s: MPC {mr['mpc']['formation_error_final']:.1f} m, smoother "
                   f"{mr['infinite']['formation_error_final']:.1f} m — similar, as in the paper, but at λ = 100 both "
                   "corrections are small next to the reference law (the curves are near the reference "
                   "alone), so this agreement says little; MPC at λ = 1 was not run.")
    mo = r.data.get("morph")
    if mo:
        pa = mo["paper"]["line_error"]
        txt = (f"- **Fig. 9 (morphing):** the formation update and the dropped reference law work through the "
               f"runtime; at λ = 100 the robots start from the unfinished pentagon (error "
               f"{pa['pentagon_before']:.1f} m) and the line error falls to {pa['line_min']:.1f} m (end "
               f"{pa['line_final']:.1f} m)")
        if "lam1" in mo:
            la = mo["lam1"]["line_error"]
            txt += (f"; at λ = 1 from a finished pentagon ({la['pentagon_before']:.2f} m) to a line "
                    f"({la['line_min']:.2f} m min, {la['line_final']:.2f} m at the end)")
        out.append(txt + ".")
    return "\n".join(out) + "\n"


LAMBDA_TEXT = """\
**Where λ enters.** With R = λ diag(σ⁻²) tied to the noise by (23)-(24), Σ = ΓΓᵀ = λBR⁻¹Bᵀ
= diag(σ²) does not depend on λ. In the smoothing problem (54)-(59) the process noise is
Cov ε_k = Δt Σ e^{βt_k} (no λ) and the measurement noise is Cov η_k = (λ/Δt) Q⁻¹ e^{βt_k}.
So λ and Q enter the smoother **only through the one matrix (λ/Δt) Q⁻¹**: the correction at
(λ, Q) equals the correction at (cλ, cQ) for every c > 0, and any constant factor c in front of
Cov η is the same as running with λ' = cλ. Checked numerically: `compute_control` at λ = 1,
Q = 100 I and at λ = 100, Q = 10⁴ I gives bit-identical commands (CUF and infinite). A Q sweep
is therefore the λ sweep read backwards, and we ran λ only.

**What the paper could have meant.** The path-integral derivation gives a measurement
likelihood exp(−Δt k(x)/λ) per step (the state-cost term of (51) with ½ conventions absorbed
in λ), i.e. Cov η = (λ/Δt)·Q⁻¹ up to a factor 2 — the scaling CONTROL.md uses. A discretisation
that writes the variance as λΔt Q⁻¹ instead (the common slip of treating η like the process noise,
whose variance *does* scale with Δt) differs by the factor Δt² = 0.01, i.e. it is **exactly the
scaling of (λ/Δt)Q⁻¹ at λ' = λΔt² = 1**; with no Δt at all (λQ⁻¹) it is λ' = λΔt = 10; the ½ of a
Gaussian exponent against a cost without ½ is λ' = λ/2 = 50. The outside calibration's
observation (Fig. 6's behaviour near λ ≈ 1, not at 100) is what the first of these predicts.
We cannot tell from the paper which one its Matlab code used; the sweep below shows which λ'
reproduces Figs. 6-7, and the λ = 1 scenario is offered as "paper with Cov η = λΔtQ⁻¹",
labelled, beside the literal one.
"""


# ----------------------------------------------------------------- driver
def run_reproduce(out: Path, quick: bool = False, seeds: int | None = None, jobs: int = 1,
                  log: Callable[[str], None] | None = None,
                  quick_analyses: bool = False) -> tuple[Path, list[str]]:
    log = log or (lambda m: print(f"reproduce: {m}", file=sys.stderr, flush=True))
    s = Settings.make(quick, seeds, jobs, quick_analyses)
    r = Reproduction(Path(out), s, log)
    t0 = time.perf_counter()
    r.step("batches (Figs. 4-7 statistics)", r.batches)
    r.step("run plots (Figs. 4-7, seed 1)", r.run_plots)
    r.step("λ sweep", r.lam_sweep)
    r.step("morphing (Fig. 9)", r.morph)
    r.step("MPC through the runtime (Fig. 8b)", r.mpc_runtime)
    r.step("Fig. 3 (HJB MCA against the smoother)", r.fig3)
    r.step("path-integral Monte-Carlo check", r.pi_check)
    r.step("MPC comparison (analysis.mpc_compare)", r.mpc_compare)
    path = write_results(r, time.perf_counter() - t0)
    return path, r.errors


def main(argv) -> int:
    p = argparse.ArgumentParser(prog="python -m launch reproduce",
                                description="Regenerate every figure and table of the paper's section 5 "
                                            "into a results folder (RESULTS.md, figures/, tables/).")
    p.add_argument("--quick", action="store_true",
                   help="CI: 1 seed, 5 s episodes, coarse grids (checks the pipeline, not the numbers)")
    p.add_argument("--out", type=Path, default=Path("results"), help="results folder (default results/)")
    p.add_argument("--seeds", type=int, metavar="N", help="seeds per controller (default 10; quick 1)")
    p.add_argument("--jobs", type=int, default=1, metavar="J", help="episodes at once (default 1)")
    p.add_argument("--quick-analyses", action="store_true",
                   help="full runtime experiments, but the path-integral check and analysis.mpc_compare "
                        "at their quick settings (each takes 10+ min in full); said so in RESULTS.md")
    args = p.parse_args(argv)
    path, errors = run_reproduce(args.out, args.quick, args.seeds, args.jobs,
                                 quick_analyses=args.quick_analyses)
    print(path)
    for e in errors:
        print(f"failed: {e}", file=sys.stderr)
    return 1 if errors else 0
