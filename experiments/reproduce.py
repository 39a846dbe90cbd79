"""``python -m launch reproduce``: every figure and table of the paper's section 5, one command.

    python -m launch reproduce [--quick] [--out DIR] [--seeds N] [--jobs J] [--reuse]
                               [--report-only] [--sweep-budget S]

Writes into DIR (default ``results/``):

    RESULTS.md                 experiments/results_template.md with its placeholders
                               filled from the run's data: tables, each figure beside
                               the paper's numbers (docs/controller.md §7), a verdict per
                               figure at λ = 100 and λ = 1 by the rules stated in this
                               module (never a finding written into the prose)
    figures/*.png              Figs. 3-9 and the batch / λ-sweep statistics
    tables/*.md|csv|json       the batch tables
    analysis/                  the JSON of the grid and Monte-Carlo analyses
    runs/                      every run directory (big; not for git)

Everything that moves robots runs through the real runtime (``python -m
launch`` in a subprocess: world and agents as processes over Zenoh), via
``experiments.batch``; the grid and Monte-Carlo analyses (Fig. 3, the path-integral
check, the MPC timing on fixed states) call the controller directly; so does
the enhancement sweep (``analysis.sweep``), which runs the world's own dynamics
code in process. Finished runs and analyses are reused (resumable: the sweep and
the importance-sampled check append per-episode / per-state JSON Lines), so an
interrupted reproduce continues where it stopped; delete ``DIR/runs`` to start
afresh. ``--reuse`` takes a batch's table and figures from ``DIR/tables`` and
``DIR/figures`` when its run directories are not on this machine (run
directories are not committed); ``--report-only`` starts nothing new and writes
RESULTS.md from what is finished, listing the rest.

``--quick`` (CI): 1 seed, 5 s episodes, a morph at 2 s, coarse grids, the
analyses' quick settings, a 2-robot MPC episode (λ = 100 only: the λ = 1 MPC
runs are the same code), one sweep cell of 3 s: a few minutes on 2 cores.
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
from protocol import extras
from . import batch

PAPER = {   # docs/controller.md §7 (the paper's section 5)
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
    sweep_budget_s: float | None = None   # start no new sweep episode after this long (resumes next time)
    reuse: bool = False          # --reuse: committed tables/ and figures/ stand in for absent run directories
    report_only: bool = False    # --report-only: start nothing new; report what is finished

    @staticmethod
    def make(quick: bool, seeds: int | None, jobs: int, quick_analyses: bool = False,
             sweep_budget_s: float | None = None, reuse: bool = False,
             report_only: bool = False) -> "Settings":
        if quick:
            # 1 seed and 2 episodes at once: start-up (≈ 5 s per episode) dominates short runs
            return Settings(True, seeds or 1, 5.0, 2.0, 4.0, 0.3, (1.0,), max(jobs, 2))
        return Settings(False, seeds or 10, None, 60.0, 120.0, 20.0, (1.0, 10.0), jobs, quick_analyses,
                        (("β = 0.1 (paper 0.5)", "beta=0.1"), ("κ = 0 (paper's toolbox default 3 − n)", "ut_kappa=0")),
                        0.0 if report_only else sweep_budget_s, reuse or report_only, report_only)


class NotFinished(RuntimeError):
    """--report-only: a step's work is not finished (nothing new is started)."""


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
        self.reused: list[str] = []   # tables/figures taken from a previous full run (--reuse)
        self.pending: list[str] = []  # --report-only: steps whose work is not finished
        self.aq = s.quick or s.quick_analyses

    def keep(self, *keys: str) -> None:
        """--reuse: register figures a previous full run left in figures/ (their runs are absent)."""
        for key in keys:
            p = self.fig_dir / f"{key}.png"
            if not p.is_file():
                raise FileNotFoundError(f"figure {key}: neither its run directory nor a previous figure")
            self.figures[key] = p
            self.reused.append(f"figures/{key}.png")

    def runs_absent(self, key: str) -> bool:
        res = self.data.get(key)
        return bool(res) and not all(Path(e["run_dir"]).is_dir() for e in res["episodes"])

    def step(self, name: str, fn: Callable[[], None]) -> None:
        t0 = time.perf_counter()
        self.log(f"{name} ...")
        try:
            fn()
            self.log(f"{name} done in {time.perf_counter() - t0:.0f} s")
        except NotFinished as exc:   # --report-only: listed in RESULTS.md as not finished
            self.pending.append(f"{name}: {exc}")
            self.log(f"{name}: not finished ({exc})")
        except Exception as exc:   # reported in RESULTS.md and the exit status, not hidden
            self.errors.append(f"{name}: {type(exc).__name__}: {exc}")
            self.log(f"{name} FAILED: {exc}\n{traceback.format_exc()}")

    def fig(self, key: str, src: Path) -> None:
        if not src.is_file() and self.s.reuse:
            self.keep(key)
            return
        dst = self.fig_dir / f"{key}.png"
        shutil.copyfile(src, dst)
        self.figures[key] = dst

    # ------------------------------------------------------------- runtime
    def batch(self, key: str, scenario: str, controllers: list[str], params: tuple[str, ...] = (),
              where: str | None = None, seeds: int | None = None) -> dict:
        where = where or key
        tab = self.tab_dir / f"{key}.json"
        if self.s.reuse and tab.is_file() and not (self.run_dir / where).is_dir():
            res = json.loads(tab.read_text(encoding="utf-8"))
            if len(res["meta"]["seeds"]) >= (seeds or self.s.seeds) and not res["meta"]["failures"]:
                self.data[key] = res
                self.reused.append(f"tables/{key}.json")
                return res
        if self.s.report_only:
            done = self.run_dir / where / "batch.json"
            if not done.is_file():
                raise NotFinished(f"batch {key} has not finished under runs/{where}")
            res = json.loads(done.read_text(encoding="utf-8"))
            self.data[key] = res
            for ext in ("md", "csv", "json"):
                shutil.copyfile(self.run_dir / where / f"batch.{ext}", self.tab_dir / f"{key}.{ext}")
            return res
        res = batch.run_batch(scenario, seeds or self.s.seeds, controllers, self.run_dir / where, jobs=self.s.jobs,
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
        if self.runs_absent("batch-pentagon-cuf") or self.runs_absent("batch-pentagon-infinite"):
            self.keep("batch_pentagon-cuf", "batch_pentagon-infinite")
            return
        plot_error_bands(self.data["batch-pentagon-cuf"], self.fig_dir / "batch_pentagon-cuf.png",
                         "pentagon-cuf (2.5 m/s): formation error over seeds")
        plot_error_bands(self.data["batch-pentagon-infinite"], self.fig_dir / "batch_pentagon-infinite.png",
                         "pentagon-infinite (1 m/s): formation error over seeds")
        self.figures["batch_pentagon-cuf"] = self.fig_dir / "batch_pentagon-cuf.png"
        self.figures["batch_pentagon-infinite"] = self.fig_dir / "batch_pentagon-infinite.png"

    def cuf_lam1(self) -> None:
        """CUF at λ = 1 (the re-parameterisation of Figs. 6-7 applied to Figs. 4-5), same seeds."""
        self.batch("batch-pentagon-cuf-lam1", "pentagon-cuf", ["cuf"], ("lam=1",), where="cuf-lam1")

    def run_plots(self) -> None:
        from viewing import plots
        for key, ctl, figs in (("batch-pentagon-cuf", "cuf", ("fig4", "fig5")),
                               ("batch-pentagon-cuf", "reference", ("fig4", "fig5")),
                               ("batch-pentagon-infinite", "infinite", ("fig6", "fig7")),
                               ("batch-pentagon-infinite", "reference", ("fig6", "fig7"))):
            rd = self.run_dir / key / ctl / "seed1"
            if self.s.reuse and not rd.is_dir():
                self.keep(f"{figs[0]}_{ctl}_trajectories", f"{figs[1]}_{ctl}_distances")
                if (self.fig_dir / f"{figs[1]}_{ctl}_formation_error.png").is_file():
                    self.keep(f"{figs[1]}_{ctl}_formation_error")
                continue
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
        absent = any(not Path(e["run_dir"]).is_dir() for rows in sweep.values() for e in rows)
        if absent:
            self.keep("lam_sweep")
        else:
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
        if absent or any(not Path(e["run_dir"]).is_dir() for rows in curves.values() for e in rows):
            self.keep("axes_sweep")
            return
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
            if self.s.report_only and batch.finished(ep.run_dir) is None:
                raise NotFinished(f"morph run {label} has not finished")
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

    def animations(self) -> None:
        """GIFs (viewing.animate) of the CUF pentagon (seed 1) and the pentagon-to-line morph."""
        from viewing import animate
        fps, dpi = (5, 40) if self.s.quick else (10, 60)
        for key, rd, speed in (("anim_pentagon-cuf", self.run_dir / "batch-pentagon-cuf" / "cuf" / "seed1", 4),
                               ("anim_pentagon-to-line", self.run_dir / "morph" / "paper", 8)):
            gif = self.fig_dir / f"{key}.gif"
            if self.s.reuse and not rd.is_dir():   # its run is not on this machine: a previous GIF, if any
                if gif.is_file():
                    self.figures[key] = gif
                    self.reused.append(f"figures/{gif.name}")
                continue
            if self.s.report_only and gif.is_file():
                self.figures[key] = gif
                continue
            dst, _frames = animate.animate(rd, gif, fps=fps, speed=speed, dpi=dpi)
            self.figures[key] = dst

    def mpc_runtime(self) -> None:
        """Fig. 8b through the runtime at the paper's λ = 100."""
        self._mpc_runtime("pentagon-infinite", "mpc-runtime", "mpc_runtime", "fig8b_runtime")

    def mpc_runtime_lam1(self) -> None:
        """Fig. 8b through the runtime at λ = 1, where the corrections are large (not in --quick:
        the same pipeline as at λ = 100 with another λ, and MPC start-up costs minutes)."""
        if self.s.quick:
            return
        self._mpc_runtime("pentagon-infinite-lam1", "mpc-runtime-lam1", "mpc_runtime_lam1",
                          "fig8b_runtime_lam1")

    def _mpc_runtime(self, base: str, where: str, key: str, fig: str) -> None:
        """mode mpc against the smoother, same seed and start; each MPC agent warm-starts
        from its previous solution (agents/__main__.py holds an ``MPCController``)."""
        # The world waits up to command_timeout for each step's commands, then applies the
        # fallback: an IPOPT solve can take seconds with five agents on 2 cores, so the
        # MPC comparison waits up to 60 s (lockstep: the trajectory does not depend on it).
        text = catalog.resolve(base).read_text(encoding="utf-8")
        assert "command_timeout = 5.0" in text
        text = text.replace("command_timeout = 5.0", "command_timeout = 60.0")
        name = f"{base}-wait"
        if self.s.quick:    # 2 robots (M = 1): the NLP builds in a second, not a minute per agent
            text = text.replace("count = 5", "count = 2").replace(f'name = "{base}"', f'name = "pair-{base}"')
            name = f"pair-{base}"
        scen = self.run_dir / "scenarios" / f"{name}.toml"
        scen.parent.mkdir(parents=True, exist_ok=True)
        scen.write_text(text, encoding="utf-8")
        scenario = str(scen)
        saved = self.ana_dir / f"{key}.json"
        if self.s.reuse and saved.is_file() and not (self.run_dir / where).is_dir():
            self.data[key] = json.loads(saved.read_text(encoding="utf-8"))
            self.reused.append(f"analysis/{key}.json")
            self.keep(fig)
            return
        # Each MPC agent builds its casadi NLP (SX expansion, M = 4) before it declares
        # itself alive: ~1 min per agent, five at once on 2 cores, beyond launch's 60 s default.
        eps = {c: batch.Episode(scenario, c, 1, self.run_dir / where / c, (), self.s.mpc_duration,
                                ("--alive-timeout", "900"))
               for c in ("mpc", "infinite")}
        res = {}
        for c, ep in eps.items():
            if self.s.report_only and batch.finished(ep.run_dir) is None:
                raise NotFinished(f"{where} {c} has not finished")
            _, m, note = batch.run_episode(ep, timeout=7200)
            if m is None:
                raise RuntimeError(f"{where} {c}: {note}")
            res[c] = m
        res["solver"] = solver_stats(eps["mpc"].run_dir)
        self.data[key] = res
        (self.ana_dir / f"{key}.json").write_text(json.dumps(res, indent=1), encoding="utf-8")
        plot_mpc_runtime(res, self.fig_dir / f"{fig}.png", scenario)
        self.figures[fig] = self.fig_dir / f"{fig}.png"

    # ------------------------------------------------------------- analyses
    def fig3(self) -> None:
        self._fig3(None, "fig3", "")

    def fig3_lam1(self) -> None:
        self._fig3(1.0, "fig3_lam1", "_lam1")

    def _fig3(self, lam: float | None, key: str, suffix: str) -> None:
        from analysis import hjb
        d = self.ana_dir / key
        want = 100.0 if lam is None else lam
        res = cached_json(d / "fig3.json", lambda: hjb.run_fig3(d, quick=self.s.quick, lam=lam, progress=False),
                          self.s.quick, lambda res: res["config"]["lam"] == want and (
                              res["grid"]["cells"] == 25600 or self.s.report_only),
                          self.s.report_only)
        self.data[key] = res
        self.fig(f"fig3{suffix}", d / "fig3.png")
        self.fig(f"fig3_continuous{suffix}", d / "fig3_continuous.png")

    def is_check(self) -> None:
        """The importance-sampled PI check on states of real λ = 1 pentagon runs."""
        from analysis import pi_importance
        runs = self.batch("pi-states", "pentagon-infinite-lam1", ["infinite"], where="pi-states",
                          seeds=1 if self.aq else 3)
        dirs = [Path(e["run_dir"]) for e in runs["episodes"]]
        d = self.ana_dir / "is_check"
        per_run, paths = (1, 2_000) if self.aq else (20, 10_000)
        res = cached_json(d / "is_check.json",
                          lambda: pi_importance.run_is_check(d, dirs, per_run, paths, progress=sys.stderr.isatty()),
                          self.aq, lambda res: res["config"]["states"] >= 60,
                          self.s.report_only, partial=lambda: pi_importance.run_is_check(d, dirs, per_run, paths, compute=False))
        self.data["is_check"] = res
        self.fig("is_check", d / "is_check.png")

    def sweep(self) -> None:
        from analysis import sweep
        d = self.ana_dir / "sweep"
        self.data["sweep"] = sweep.run_sweep(d, 1 if self.s.quick else self.s.seeds, self.s.quick,
                                             progress=sys.stderr.isatty(), budget_s=self.s.sweep_budget_s)
        for law in self.data["sweep"]["config"]["laws"]:
            self.fig(Path(sweep.figure_name(law)).stem, d / sweep.figure_name(law))

    def terminal(self) -> None:
        from analysis import sweep
        d = self.ana_dir / "sweep"
        self.data["terminal"] = sweep.terminal_study(d, 1 if self.s.quick else self.s.seeds,
                                                     progress=sys.stderr.isatty(),
                                                     duration=3.0 if self.s.quick else None,
                                                     compute=not self.s.report_only)

    def pi_check(self) -> None:
        from analysis import pi_montecarlo
        d = self.ana_dir / "pi_check"
        res = cached_json(d / "pi_check.json", lambda: pi_montecarlo.run_pi_check(d, self.aq),
                          self.aq, lambda res: not res["config"]["quick"], self.s.report_only)
        self.data["pi_check"] = res
        self.fig("pi_check", d / "pi_check.png")

    def mpc_compare(self) -> None:
        try:
            from analysis import mpc_compare
        except ImportError as exc:
            raise RuntimeError(f"analysis.mpc_compare is missing ({exc})") from None
        d = self.ana_dir / "mpc_compare"
        res = cached_json(d / "mpc_compare.json", lambda: mpc_compare.run_mpc_compare(d, self.aq),
                          self.aq, lambda res: "literal_euler" in res, self.s.report_only)
        self.data["mpc_compare"] = res
        self.fig("fig8_mpc_compare", d / "mpc_compare.png")
        if self.s.quick:    # the same code at another λ: not repeated in the CI smoke run
            return
        d = self.ana_dir / "mpc_compare_lam1"
        res = cached_json(d / "mpc_compare.json",
                          lambda: mpc_compare.run_mpc_compare(d, self.aq, lam=1.0, duration=20.0),
                          self.aq, lambda res: "literal_euler" in res and res.get("lam") == 1.0,
                          self.s.report_only)
        self.data["mpc_compare_lam1"] = res
        self.fig("fig8_mpc_compare_lam1", d / "mpc_compare.png")


def cached_json(path: Path, compute: Callable[[], dict], quick: bool,
                valid: Callable[[dict], bool] = lambda res: True, report_only: bool = False,
                partial: Callable[[], dict] | None = None) -> dict:
    """An analysis' JSON if a previous run left it (with its PNG) at full settings (``valid``),
    else compute it (at quick settings when ``quick``): a full result is never replaced by
    a quick one."""
    if path.is_file() and (report_only or any(path.parent.glob("*.png"))):
        res = json.loads(path.read_text(encoding="utf-8"))
        if valid(res):
            return res
    if report_only:
        if partial is not None:
            return partial()
        raise NotFinished(f"{path.name} is not there at full settings")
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
# RESULTS.md is experiments/results_template.md with its $placeholders filled from the data
# of the run: every number and every verdict below is computed, the prose is the template's.
TEMPLATE = Path(__file__).with_name("results_template.md")

# Rules that turn numbers into verdicts (fixed before looking at the results).
SUCCESS_REPRODUCES = 0.8     # share of seeds reaching F for "reproduces"
NONTRIVIAL_CELLS = 0.05      # Fig. 3: share of slice cells with a nonzero MCA control for a non-trivial map
ALIKE_SIGN, ALIKE_CORR = 0.8, 0.8   # Fig. 3: sign agreement and continuous correlation for "alike"
PI_WITHIN, PI_CORR = 0.8, 0.9       # PI check: share within 2 SE and correlation for "agrees"
SIMILAR_REL, SIMILAR_ABS = 0.25, 0.5  # Fig. 8: |error MPC − smoother| ≤ max(25 %, 0.5 m) is "similar"
LINE_FORMED = 2.0            # Fig. 9: final line error (Σ over pairs) below this, m, is "a line"


def _q(q, d=1, unit=""):
    return "–" if not q else f"{q[1]:.{d}f}{unit} [{q[0]:.{d}f}, {q[2]:.{d}f}]"


def _f(x, d=2):
    return "–" if x is None else f"{x:.{d}f}"


def _img(r: Reproduction, key: str) -> str:
    p = r.figures.get(key)
    return f"![{key}](figures/{p.name})" if p else f"*(figure {key} not produced in this run)*"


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


def solver_stats(run_dir: Path) -> dict:
    """IPOPT status counts and iterations of an MPC run, from its record."""
    from world.record import read_record
    rec = read_record(run_dir)
    status = [s for row in rec.solver_status for s in row if s]
    iters = rec.solver_iters[rec.solver_iters >= 0] if rec.solver_iters is not None else np.zeros(0)
    return {"solves": len(status), "status_counts": {s: status.count(s) for s in sorted(set(status))},
            "converged": int(sum(s == "Solve_Succeeded" for s in status)),
            "iters_median": float(np.median(iters)) if iters.size else None,
            "iters_max": int(iters.max()) if iters.size else None,
            "iters_first_step_median": float(np.median(rec.solver_iters[0][rec.solver_iters[0] >= 0]))
            if iters.size else None}


# ---- verdicts: (holds: bool | None, markdown cell)
def v_success(s: dict | None, ref: dict | None = None) -> tuple[bool | None, str]:
    if not s:
        return None, "not run"
    ok = s["success_rate"] >= SUCCESS_REPRODUCES and (ref is None or ref["success_rate"] < SUCCESS_REPRODUCES)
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
    trivial = nonzero < NONTRIVIAL_CELLS
    alike = (not trivial and (a["all"]["sign_agreement"] or 0) >= ALIKE_SIGN
             and (a["all"]["corr_gradient_raw"] or 0) >= ALIKE_CORR)
    return {"a": a, "nonzero": nonzero, "shape": shape, "trivial": trivial, "alike": alike,
            "picture": alike and shape}


def v_fig3(f3: dict | None) -> tuple[bool | None, str]:
    if not f3:
        return None, "not run"
    fa = fig3_facts(f3)
    a = fa["a"]["all"]
    if fa["trivial"]:
        return False, (f"**trivial on the control grid**: MCA and rounded smoother nonzero on "
                       f"{100 * fa['nonzero']:.0f} % of the slice; continuous corr {_f(a['corr_gradient_raw'])}")
    word = "the paper's picture" if fa["picture"] else ("alike, shape differs" if fa["alike"] else "not alike")
    grid = "" if f3["grid"]["cells"] == 25600 else (f" (not the paper's grid: {f3['grid']['cells']} cells, control step "
                                                    f"{f3['grid']['ctrl_step']:g} rad/s)")
    return fa["picture"], (f"**{word}**{grid}: sign agreement {_f(a['sign_agreement'])}, exact {_f(a['exact_match'])}, "
                           f"continuous corr {_f(a['corr_gradient_raw'])}; MCA nonzero on "
                           f"{100 * fa['nonzero']:.0f} % of the slice")


def v_pi(sm: dict | None, label: str) -> tuple[bool | None, str]:
    if not sm:
        return None, "not run"
    o = sm["omega"]
    corr = o["correlation"] or 0.0
    ok = o["within_2se"] >= PI_WITHIN and corr >= PI_CORR
    word = "agrees" if ok else ("correlated, outside its SE" if corr >= PI_CORR else "disagrees")
    return ok, (f"**{word}** ({label}, ω, {sm['states']} trusted states): median |z| {o['median_abs_z']:.2f}, "
                f"{100 * o['within_2se']:.0f} % within 2 SE, corr {corr:.3f}")


def v_mpc(mr: dict | None) -> tuple[bool | None, str]:
    if not mr:
        return None, "not run"
    em, es = mr["mpc"]["formation_error_final"], mr["infinite"]["formation_error_final"]
    ok = abs(em - es) <= max(SIMILAR_REL * es, SIMILAR_ABS)
    word = "similar" if ok else ("different, MPC lower" if em < es else "different, smoother lower")
    return ok, (f"**{word}**: error after the run MPC {em:.2f} m, smoother {es:.2f} m; "
                f"compute {mr['mpc']['compute_ms_median']:.0f} against {mr['infinite']['compute_ms_median']:.1f} ms")


def v_morph(mo: dict | None) -> tuple[bool | None, str]:
    if not mo:
        return None, "not run"
    le = mo["line_error"]
    ok = le["line_final"] is not None and le["line_final"] < LINE_FORMED
    return ok, (f"**{'a line' if ok else 'no line'}**: from pentagon error {le['pentagon_before']:.2f} m to line "
                f"error {le['line_min']:.2f} m (min), {le['line_final']:.2f} m (end)")


def verdict_rows(r: Reproduction) -> tuple[str, str]:
    """The side-by-side table and the sentence on which reading of the paper the evidence supports."""
    ls = r.data.get("lam_sweep") or {}
    ref_c, ref_i = _summ(r, "batch-pentagon-cuf", "reference"), _summ(r, "batch-pentagon-infinite", "reference")
    pi = r.data.get("pi_check")
    is_ = (r.data.get("is_check") or {}).get("summary", {})
    mo = r.data.get("morph") or {}
    rows = [
        ("Figs. 4-5 — CUF reaches F within 60 s, the reference alone does not",
         v_success(_summ(r, "batch-pentagon-cuf", "cuf"), ref_c),
         v_success(_summ(r, "batch-pentagon-cuf-lam1", "cuf"), ref_c)),
        ("Figs. 6-7 — the infinite horizon reaches and holds the pentagon",
         v_success(_summ(r, "batch-pentagon-infinite", "infinite"), ref_i),
         v_success({k: v for k, v in ls[1.0].items() if k != "rows"} if 1.0 in ls else None, ref_i)),
        ("Fig. 3 — MCA and smoother maps alike; little correction for r ≤ δ, more outside",
         v_fig3(r.data.get("fig3")), v_fig3(r.data.get("fig3_lam1"))),
        ("Path integral — the smoother computes the PI control (52)",
         v_pi((pi["summary"].get("trusted") or pi["summary"]["overall"]) if pi else None, "plain MC"),
         v_pi(is_.get("lam1_is", {}).get("trusted"), "importance sampling")),
        ("Fig. 8 — MPC gives a formation error close to the smoother's",
         v_mpc(r.data.get("mpc_runtime")), v_mpc(r.data.get("mpc_runtime_lam1"))),
        ("Fig. 9 — after the pentagon, the robots form a line",
         v_morph(mo.get("paper")), v_morph(mo.get("lam1"))),
    ]
    table = "\n".join(f"| {name} | {a[1]} | {b[1]} |" for name, a, b in rows)
    both = [(a[0], b[0]) for _, a, b in rows if a[0] is not None and b[0] is not None]
    at100, at1 = sum(a for a, _ in both), sum(b for _, b in both)
    if not both:
        reading = "No figure was measured at both λ in this run."
    else:
        lead = (f"Of the {len(both)} claims measured at both λ, {at1} hold at λ = 1 and {at100} at the "
                f"paper-literal λ = 100. ")
        if at1 > at100:
            reading = lead + ("The evidence supports the reading that the paper's experiments ran at the "
                              "equivalent of λ = 1 here (Cov η = λΔtQ⁻¹ at λ = 100), not at (λ/Δt)Q⁻¹ with "
                              "λ = 100 as written.")
        elif at1 < at100:
            reading = lead + "The evidence supports the paper-literal scaling."
        else:
            reading = lead + "The evidence does not separate the two readings."
    return table, reading


def fig3_section(r: Reproduction) -> tuple[str, str]:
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
                lines.append(f"| {lam:g} | {comp} | {reg} | {a['cells']} | {_f(a['sign_agreement'])} | "
                             f"{_f(a['exact_match'])} | {_f(a['nonzero_mca'])} | {_f(a['mean_abs_mca'])} | "
                             f"{_f(a['mean_abs_smoother'])} | {_f(a['corr_gradient_raw'])} |")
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
            f"{_f(a['all']['sign_agreement_nonzero'])}); r ≤ δ: exact {_f(a['r_le_delta']['exact_match'])}, "
            f"r > δ: exact {_f(a['r_gt_delta']['exact_match'])}. The raw smoother correlates with the MCA's "
            f"continuous control at {_f(a['all']['corr_gradient_raw'])} (r ≤ δ {_f(a['r_le_delta']['corr_gradient_raw'])}, "
            f"r > δ {_f(a['r_gt_delta']['corr_gradient_raw'])}). Mean |ω| inside / outside δ: MCA "
            f"{_f(a['r_le_delta']['mean_abs_mca'])} / {_f(a['r_gt_delta']['mean_abs_mca'])}, smoother "
            f"{_f(a['r_le_delta']['mean_abs_smoother'])} / {_f(a['r_gt_delta']['mean_abs_smoother'])} rad/s. "
            + ("**The paper's Fig. 3 picture appears**: non-trivial maps on the control grid that agree, "
               "small inside δ and larger outside." if fa["picture"] else
               "**The paper's Fig. 3 picture does not appear**: "
               + ("both maps are 0 on the control grid almost everywhere." if fa["trivial"] else
                  ("the maps agree but the correction is not larger outside δ." if fa["alike"] else
                   "the maps are non-trivial but do not agree by the rule above (sign ≥ "
                   f"{ALIKE_SIGN}, corr ≥ {ALIKE_CORR})."))))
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
                   f"{_f(a['correlation'], 3)} | {a['median_abs_diff']:.3g} | {a['median_abs_mc']:.3g} |")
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
                             f"{o['mean_z2']:.2f} | {_f(o['correlation'], 3)} | {o['median_abs_diff']:.3g} | "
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
                    f"{_f(d['spearman_absdiff_omega_vs_formation_error'])}, with the closest distance "
                    f"{_f(d['spearman_absdiff_omega_vs_min_distance'])}.")
    both = summ.get("lam100_is_vs_plain")
    if both:
        sentences.append(f"- λ = 100, the two estimators on the same {both['states']} states: median |z| "
                         f"{both['median_abs_z_all']:.2f} in their joint SE, {100 * both['within_2se_all']:.0f} % "
                         f"within 2 SE, correlation of ω {_f(both['corr_omega'], 3)}.")
    return setup, "\n".join(lines), "\n".join(sentences)


def mpc_runtime_section(r: Reproduction) -> tuple[str, str]:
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
            ip = (f"{sv.get('converged')} / {sv.get('solves')} | {_f(sv.get('iters_median'), 0)} "
                  f"({sv.get('iters_max')}; {_f(sv.get('iters_first_step_median'), 0)})") \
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


def mpc_compare_section(r: Reproduction) -> tuple[str, str]:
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
                     f"{_f(m.get('mpc_iters_median'), 0)} ({m.get('mpc_iters_max', '–')}) |")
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


def lam_table(r: Reproduction) -> str:
    if "lam_sweep" not in r.data:
        return "*(not run)*"
    out = ["| λ | seeds | F reached (≤ 60 s) | time to F, s | error at 20 s, m (median) | "
           "final error, m: median [q1, q3] | min distance, m | collisions |", "|---|---|---|---|---|---|---|---|"]
    for lam, sm in r.data["lam_sweep"].items():
        out.append(f"| {lam:g}{' (paper)' if lam == 100.0 else ''} | {sm['episodes']} | "
                   f"{sm['successes']}/{sm['episodes']} | {_q(sm['time_to_formation_q'])} | "
                   f"{(sm['error_20s_q'] or [0, float('nan')])[1]:.2f} | {_q(sm['formation_error_final_q'], 2)} | "
                   f"{sm['min_distance_min']:.2f} | {sm['collisions_total']} |")
    return "\n".join(out)


def axes_section(r: Reproduction) -> str:
    if "axes" not in r.data:
        return ""
    out = ["Other axes, one change at a time at the paper's λ = 100 (a Q sweep is not needed: Q acts only "
           "through λQ⁻¹, see above):\n",
           "| setting | F reached (≤ 60 s) | error at 20 s, m (median) | final error, m: median [q1, q3] |",
           "|---|---|---|---|"]
    for label, sm in r.data["axes"].items():
        out.append(f"| {label} | {sm['successes']}/{sm['episodes']} | "
                   f"{(sm['error_20s_q'] or [0, float('nan')])[1]:.2f} | {_q(sm['formation_error_final_q'], 2)} |")
    return "\n".join(out) + "\n\n" + _img(r, "axes_sweep")


def terminal_section(t: dict | None) -> tuple[str, str]:
    if not t:
        return "*(not run)*", ""
    lines = ["| seed | time to F, s: default | time to F, s: `terminal_iters = 0` |", "|---|---|---|"]
    for seed, v in sorted(t["by_seed"].items(), key=lambda kv: int(kv[0])):
        lines.append(f"| {seed} | {_f(v.get('default'), 1)} | {_f(v.get('plain'), 1)} |")
    s = (f"Over {t['seeds']} seeds: F reached {t['reached_default']} times with the Newton steps and "
         f"{t['reached_plain']} times without; median time to F {_f(t['median_default'], 1)} s against "
         f"{_f(t['median_plain'], 1)} s (where both reached F: the Newton steps faster on {t['default_faster']} "
         f"seeds, equal on {t['equal']}, slower on {t['plain_faster']}).")
    return "\n".join(lines), s


def sweep_section(r: Reproduction, sw: dict | None) -> tuple[str, str, str]:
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
    headline = (f"**The sweep's main finding** (issue 12, point 4; {done}): " + "; ".join(heads) + ".") if heads else ""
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


def compute_budget(r: Reproduction) -> str:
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
        eps = list(sweep_mod._load(log).values())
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


def write_results(r: Reproduction, wall_s: float) -> Path:
    from string import Template
    s = r.s
    v: dict[str, str] = {}
    v["invocation"] = f"python -m launch reproduce{' --quick' if s.quick else ''}"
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
                     "`python -m launch reproduce`): " + "; ".join(r.pending) + ".\n" if r.pending else "")
    v["failures"] = ("\n**Steps that failed in this run** (their figures are missing):\n\n"
                     + "\n".join(f"- {e}" for e in r.errors) + "\n" if r.errors else "")
    v["verdict_rows"], v["reading"] = verdict_rows(r)
    for k in ("fig45", "fig67", "fig3", "fig8", "fig9"):
        v[f"paper_{k}"] = PAPER[k]
    v["fig45_table"] = (batch.markdown_table(r.data["batch-pentagon-cuf"]["summary"])
                        if "batch-pentagon-cuf" in r.data else "*(not run)*")
    cs, rs = _summ(r, "batch-pentagon-cuf", "cuf"), _summ(r, "batch-pentagon-cuf", "reference")
    sent = [f"- {_ctl_sentence(cs, 'CUF')}", f"- {_ctl_sentence(rs, 'The reference alone')}"]
    if cs and cs["time_to_formation_q"]:
        q = cs["time_to_formation_q"]
        sent.append(f"- Paper: 16.1 s for its one (unstated) initial condition; ours: median {q[1]:.1f} s over "
                    f"seeds, so the paper's value is {'inside' if q[0] <= 16.1 <= q[2] else 'outside'} our quartile "
                    "range. Without the paper's initial positions a single time cannot be matched.")
    v["fig45_sentences"] = "\n".join(sent)
    v["fig45_lam1_table"] = (batch.markdown_table(r.data["batch-pentagon-cuf-lam1"]["summary"])
                             if "batch-pentagon-cuf-lam1" in r.data else "*(not run)*")
    v["terminal_default"] = str(__import__("agents.config", fromlist=["x"]).ControllerConfig().terminal_iters)
    v["terminal_table"], v["terminal_sentence"] = terminal_section(r.data.get("terminal"))
    v["fig67_table"] = (batch.markdown_table(r.data["batch-pentagon-infinite"]["summary"])
                        if "batch-pentagon-infinite" in r.data else "*(not run)*")
    v["fig67_sentences"] = "\n".join([
        f"- {_ctl_sentence(_summ(r, 'batch-pentagon-infinite', 'infinite'), 'Infinite horizon (λ = 100, paper)')}",
        f"- {_ctl_sentence(_summ(r, 'batch-pentagon-infinite', 'reference'), 'The reference alone')}"])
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
    swarm = r.out / "tables" / "swarm-100.md"  # python -m experiments.swarm_results --section (issue 11)
    v["swarm_section"] = swarm.read_text(encoding="utf-8") if swarm.exists() else ""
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


# ----------------------------------------------------------------- driver
def run_reproduce(out: Path, quick: bool = False, seeds: int | None = None, jobs: int = 1,
                  log: Callable[[str], None] | None = None,
                  quick_analyses: bool = False, sweep_budget_s: float | None = None,
                  reuse: bool = False, report_only: bool = False) -> tuple[Path, list[str]]:
    log = log or (lambda m: print(f"reproduce: {m}", file=sys.stderr, flush=True))
    s = Settings.make(quick, seeds, jobs, quick_analyses, sweep_budget_s, reuse, report_only)
    r = Reproduction(Path(out), s, log)
    t0 = time.perf_counter()
    r.step("batches (Figs. 4-7 statistics)", r.batches)
    r.step("CUF at λ = 1 (Figs. 4-5 re-parameterised)", r.cuf_lam1)
    r.step("run plots (Figs. 4-7, seed 1)", r.run_plots)
    r.step("λ sweep", r.lam_sweep)
    r.step("morphing (Fig. 9)", r.morph)
    r.step("animations (GIFs of Figs. 4-5 and 9)", r.animations)
    r.step("MPC through the runtime (Fig. 8b)", r.mpc_runtime)
    r.step("MPC through the runtime at λ = 1 (Fig. 8b)", r.mpc_runtime_lam1)
    r.step("Fig. 3 (HJB MCA against the smoother)", r.fig3)
    r.step("Fig. 3 at λ = 1", r.fig3_lam1)
    r.step("path-integral Monte-Carlo check", r.pi_check)
    r.step("importance-sampled path-integral check (λ = 1, 10, 100)", r.is_check)
    r.step("MPC comparison (analysis.mpc_compare, λ = 100 and 1)", r.mpc_compare)
    r.step("CUF terminal update (terminal_iters default against 0)", r.terminal)
    r.step("enhancement sweep (σ × team size × speed)", r.sweep)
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
    p.add_argument("--reuse", action="store_true",
                   help="where a batch's run directories are not on this machine, take its table from "
                        "tables/ and its figures from figures/ of the previous full run (listed in RESULTS.md)")
    p.add_argument("--report-only", action="store_true",
                   help="start no new work: write RESULTS.md from what is finished (implies --reuse; "
                        "unfinished steps are listed)")
    p.add_argument("--sweep-budget", type=float, metavar="S",
                   help="start no new sweep episode after S seconds (the sweep resumes at the next run); "
                        "default: run it to the end (hours on 2 cores)")
    args = p.parse_args(argv)
    if not args.report_only:   # Fig. 8's MPC steps: checked before any step starts
        try:
            extras.require("mpc", "reproduce (the MPC steps of Fig. 8)")
        except extras.MissingExtra as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    path, errors = run_reproduce(args.out, args.quick, args.seeds, args.jobs,
                                 quick_analyses=args.quick_analyses, sweep_budget_s=args.sweep_budget,
                                 reuse=args.reuse, report_only=args.report_only)
    print(path)
    for e in errors:
        print(f"failed: {e}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
