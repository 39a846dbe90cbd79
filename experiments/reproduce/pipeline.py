"""The reproduction's steps and what each runs: ``Settings`` (quick / full), ``Reproduction``
(one method per step, collecting figures, tables and data; one failure does not stop the
rest) and ``run_reproduce`` (every step of ``STEPS``, then ``report.write_results``).

Everything that moves robots runs through the real runtime (``experiments.batch``: one
``python -m launch`` per episode); the grid and Monte-Carlo analyses call ``analysis``.
Scenario variants (the MPC runs' longer command timeout, the quick pair, the quick morph
time) are made with the scenario API (``dataclasses.replace`` on the loaded ``Scenario``,
written with ``protocol.scenario.dump_scenario``), never by editing TOML text.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from experiments import batch
from launch import catalog
from protocol.scenario import Scenario, dump_scenario

from .figures import plot_error_bands, plot_lam_sweep, plot_mpc_runtime
from .report import write_results

# The world waits up to command_timeout for each step's commands, then applies the fallback: an
# IPOPT solve can take seconds with five agents on 2 cores, so the MPC runs wait up to this long
# (lockstep: the trajectory does not depend on it).
MPC_COMMAND_TIMEOUT = 60.0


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

    def write_scenario(self, sc: Scenario, name: str) -> Path:
        """A scenario variant as a file under runs/scenarios/ (``dump_scenario``: loads back equal),
        for the runs that take a scenario path."""
        path = self.run_dir / "scenarios" / f"{name}.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(dump_scenario(sc.with_overrides()), encoding="utf-8")
        return path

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
        saved = self.ana_dir / "morph.json"
        if self.s.reuse and saved.is_file() and not (self.run_dir / "morph").is_dir():
            self.data["morph"] = json.loads(saved.read_text(encoding="utf-8"))
            self.reused.append("analysis/morph.json")
            for label in self.data["morph"]:
                suffix = "" if label == "paper" else f"_{label}"
                self.keep(*(k for k in (f"fig9_trajectories{suffix}", f"fig9_distances{suffix}",
                                        f"fig9_formation_error{suffix}") if (self.fig_dir / f"{k}.png").is_file()))
            return
        sc = catalog.plan("pentagon-to-line").scenario
        if self.s.quick:   # the event earlier, so that a short run shows it
            sc = replace(sc, events=tuple(replace(ev, t=self.s.morph_at) for ev in sc.events))
        scen = self.write_scenario(sc, "pentagon-to-line")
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
        saved.write_text(json.dumps(runs, indent=1), encoding="utf-8")   # for --reuse / --report-only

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
        from its previous solution (each agent's ``agents.controller.Decider`` holds an ``MPCController``)."""
        sc = catalog.plan(base).scenario
        sc = replace(sc, world=replace(sc.world, command_timeout=MPC_COMMAND_TIMEOUT))
        name = f"{base}-wait"
        if self.s.quick:    # 2 robots (M = 1): the NLP builds in a second, not a minute per agent
            sc = replace(sc, name=f"pair-{base}", robots=replace(sc.robots, count=2),
                         sensing=replace(sc.sensing, k=1))   # k <= count - 1 (its default at 2 robots)
            name = f"pair-{base}"
        scenario = str(self.write_scenario(sc, name))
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
        if "iterated" not in res and not self.s.report_only:    # the iterated smoother on the same loop
            res = mpc_compare.add_iterated(d)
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


# The steps, in order: (what it produces, the Reproduction method that runs it).
STEPS = (
    ("batches (Figs. 4-7 statistics)", "batches"),
    ("CUF at λ = 1 (Figs. 4-5 re-parameterised)", "cuf_lam1"),
    ("run plots (Figs. 4-7, seed 1)", "run_plots"),
    ("λ sweep", "lam_sweep"),
    ("morphing (Fig. 9)", "morph"),
    ("animations (GIFs of Figs. 4-5 and 9)", "animations"),
    ("MPC through the runtime (Fig. 8b)", "mpc_runtime"),
    ("MPC through the runtime at λ = 1 (Fig. 8b)", "mpc_runtime_lam1"),
    ("Fig. 3 (HJB MCA against the smoother)", "fig3"),
    ("Fig. 3 at λ = 1", "fig3_lam1"),
    ("path-integral Monte-Carlo check", "pi_check"),
    ("importance-sampled path-integral check (λ = 1, 10, 100)", "is_check"),
    ("MPC comparison (analysis.mpc_compare, λ = 100 and 1)", "mpc_compare"),
    ("CUF terminal update (terminal_iters default against 0)", "terminal"),
    ("enhancement sweep (σ × team size × speed)", "sweep"),
)


def run_reproduce(out: Path, quick: bool = False, seeds: int | None = None, jobs: int = 1,
                  log: Callable[[str], None] | None = None,
                  quick_analyses: bool = False, sweep_budget_s: float | None = None,
                  reuse: bool = False, report_only: bool = False) -> tuple[Path, list[str]]:
    log = log or (lambda m: print(f"reproduce: {m}", file=sys.stderr, flush=True))
    s = Settings.make(quick, seeds, jobs, quick_analyses, sweep_budget_s, reuse, report_only)
    r = Reproduction(Path(out), s, log)
    t0 = time.perf_counter()
    for name, method in STEPS:
        r.step(name, getattr(r, method))
    path = write_results(r, time.perf_counter() - t0)
    return path, r.errors

