"""When does the enhancement pay? A sweep over noise, team size and speed.

Controllers: the reference law alone, the infinite horizon at λ = 1 (the
re-parameterised Figs. 6-7, ``pentagon-infinite-lam1``) and CUF at the paper's
λ = 100 (Figs. 4-5). Axes: noise intensity σ ∈ {0.03, 0.1, 0.3} (the world's
σ_θ = σ_v and the controller's σ_θ = σ_v = σ_θ,m = σ_v,m, as (23)-(24) tie them),
team size R ∈ {3, 5, 8} (a regular polygon of side 5 m, slots assigned,
complete sensing graph, M = R − 1 neighbours) and initial common speed
{1, 2.5} m/s; seeds 1..10 (the same starts and world noise for every controller:
common random numbers). All of it for each reference law of ``LAWS``: the paper's flocking law and the heading-and-speed consensus law of
``agents/reference.py``, each as the reference alone and as the model of the
smoother-based controllers. Every episode runs 60 s (no stop at F, so that the
final error says whether F is held); success = the team in F (63) at some
t ≤ 60 s.

**In process, on the runtime's own loop.** Each episode is
``analysis.closedloop.run_recorded``: the world's ``Stepper`` (its plant, noise
streams, fault clipping, formation slots, F test and record) with the agents
answered in process by the agent's pipeline (Observation, ``agents.wire.view_of``,
``agents.controller.Decider``), the config from the one recipe
(``agents.recipe.run_config``: the scenario's ``[controller]`` table with the
cell's σ, λ and law), and the record kept in memory
(``world.record.MemoryWriter``). In lockstep that is the trajectory ``python -m
experiments.inprocess`` (and ``python -m launch``) writes for the same scenario,
seed and config (tests/analysis/test_sweep.py checks it bit for bit).

Per episode: success, time to F, final formation error Σ_{i<j}|r_ij − δ_ij| at
60 s, minimum distance and collisions (< ``world.collision_radius`` = 0.2 m): the
world's metrics of the record (``world.metrics.run_metrics``: the record's rows
include the state reached at the end, so F at t = 60 s and a contact in the last
step count); **state cost** ∫ Σ_i k_i dt of (14) over the rows with commands
(Q = 100 I, the same for every controller, undiscounted: twice the world's cost
(13) with λ = 0, ``world.metrics.accumulated_cost``) and **control effort**
∫ Σ_i (ω_i² + a_i²) dt of the corrections as commanded (the record's
ω_corr, a_corr), the controller's median wall time per call (the record's
compute_ms), and the episode's wall time. Results go to a JSON Lines file as
episodes finish (resumable), seed-major so that an interrupted sweep covers
every cell with its first seeds.

Also here: the iterated smoother on a part of the sweep, ``smoother_study``: the
infinite-horizon cells at λ = 1 (σ = 0.1, R ∈ {3, 5}, both speeds, seeds 1..5 by
default, the paper's law) with ``smoother = "unscented"`` (the default) and
``"iterated"`` on the same starts and world noise, into ``smoother_episodes.jsonl``
(resumable) and ``smoother.json``; the iterated episodes also carry their solver
status counts and non-converged commands (the world's metrics).

And the CUF terminal update's effect,
``terminal_study``: ``pentagon-cuf`` (stop at F, as the scenario) with
``terminal_iters`` default (50 Newton steps) against 0 (the toolbox's plain
unscented update) over 10 seeds.

``python -m analysis.sweep [--seeds N] [--quick] [--out DIR] [--terminal | --smoothers]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np

from agents.config import ControllerConfig
from agents.recipe import run_config
from analysis.closedloop import run_recorded
from analysis.resume import appended
from protocol.scenario import Scenario, load_scenario
from world import metrics, sensing
from world.record import Record

SCENARIOS = Path(__file__).resolve().parents[1] / "launch" / "scenarios"
CONTROLLERS = (("reference", None), ("infinite", 1.0), ("cuf", 100.0))   # (mode, λ)
# The reference laws swept: the paper's and the second shipped law,
# agents/reference.py. Each is both the "reference alone" controller and the smoother's model.
LAWS = {"flocking": "agents.reference:flocking", "consensus": "agents.reference:consensus"}
SIGMAS = (0.03, 0.1, 0.3)
SIZES = (3, 5, 8)
SPEEDS = (1.0, 2.5)
DURATION = 60.0
QUICK = {"sigmas": (0.1,), "sizes": (3,), "speeds": (1.0,), "duration": 3.0}


@dataclasses.dataclass(frozen=True)
class Cell:
    mode: str
    lam: float | None
    sigma: float
    size: int
    speed: float
    seed: int
    law: str = "flocking"

    @property
    def key(self) -> str:
        """The record's key; the paper's law keeps the key it had before laws were swept."""
        base = f"{self.mode}|{self.sigma:g}|{self.size}|{self.speed:g}|{self.seed}"
        return base if self.law == "flocking" else f"{self.law}|{base}"

    @property
    def group(self) -> tuple:
        """(law, setting, seed): the episodes that share their random numbers."""
        return (self.law, self.sigma, self.size, self.speed, self.seed)


def group_of(rec: dict) -> tuple:
    return (rec.get("law", "flocking"), rec["sigma"], rec["size"], rec["speed"], rec["seed"])


def params_for(cell: Cell) -> dict:
    """The cell's controller overrides: the model's σ_θ = σ_v = σ_θ,m = σ_v,m = σ (tied to the
    world's, (23)-(24)), the law, and λ unless the controller keeps the scenario's."""
    sg = cell.sigma
    params = {"sigma_theta": sg, "sigma_v": sg, "sigma_theta_nb": sg, "sigma_v_nb": sg,
              "reference": LAWS[cell.law]}
    if cell.lam is not None:
        params["lam"] = cell.lam
    return params


def scenario_for(cell: Cell, duration: float) -> Scenario:
    """``pentagon-infinite`` with the cell's team, speed, σ, seed and controller, no stop at F;
    the cell's controller overrides are in its ``[controller]`` table (as run)."""
    base = load_scenario(SCENARIOS / "pentagon-infinite.toml")
    return base.with_overrides(
        seed=cell.seed, duration=duration, stop_when_formed=False, controller=cell.mode,
        controller_params={**base.controller_params, **params_for(cell)},
        robots=dataclasses.replace(base.robots, count=cell.size, speed=cell.speed),
        world=dataclasses.replace(base.world, sigma_theta=cell.sigma, sigma_v=cell.sigma))


def config_for(cell: Cell, sc: Scenario) -> ControllerConfig:
    """The cell's controller config: the one recipe (``agents.recipe.run_config``) of ``sc``
    with the cell's overrides."""
    return run_config(sc, params_for(cell))


def costs(rec: Record, sc: Scenario, config: ControllerConfig) -> tuple[float, float]:
    """(state cost ∫ Σ_i k_i dt, control effort ∫ Σ_i (ω_corr² + a_corr²) dt) of a record,
    over the rows that carry commands; k_i of (14) with the config's Q over the world's
    sensing graph of each row."""
    g, dt = sc.sensing, sc.world.dt
    q = {"q_r": config.q_r, "q_theta": config.q_theta, "q_v": config.q_v, "lam": 0.0}
    graph = lambda s: sensing.neighbor_sets(s, g.graph, g.k, g.radius, g.max_neighbors)  # noqa: E731
    state = 2.0 * float(metrics.accumulated_cost(rec.t, rec.states, rec.commands, rec.deltas, q, dt,
                                                 False, graph).sum())
    corr = rec.commands[:, :, 2:4]
    corr = corr[np.all(np.isfinite(corr), axis=(1, 2))]
    return state, float(dt * np.sum(corr * corr))


def episode(sc: Scenario, mode: str, config: ControllerConfig, stop_when_formed: bool = False) -> dict:
    """One episode of ``sc`` with controller ``mode`` and ``config`` on the runtime's loop
    (``analysis.closedloop``); the metrics of the module docstring."""
    t_wall = time.perf_counter()
    run = sc.with_overrides(controller=mode, stop_when_formed=stop_when_formed)
    m, rec = run_recorded(run, config)
    state_cost, effort = costs(rec, run, config)
    ttf = m["time_to_formation"]
    return {"success": ttf is not None and ttf <= DURATION + 1e-9, "time_to_formation": ttf,
            "formation_error_final": m["formation_error_final"], "min_distance": m["min_distance"],
            "collisions": m["collisions"], "obstacle_collisions": m.get("obstacle_collisions", 0),
            "min_obstacle_clearance": m.get("min_obstacle_clearance"),
            "state_cost": state_cost, "control_effort": effort,
            "compute_ms_median": m["compute_ms_median"], "compute_ms_p90": _percentile(rec.compute_ms, 90),
            "solver_status_counts": m["solver_status_counts"], "solver_not_converged": m["solver_not_converged"],
            "steps": m["completed_steps"], "wall_s": time.perf_counter() - t_wall}


def _percentile(x: np.ndarray, q: float) -> float | None:
    v = x[np.isfinite(x)]
    return float(np.percentile(v, q)) if v.size else None


def cells(seeds: int, quick: bool = False, laws=tuple(LAWS)) -> list[Cell]:
    """Every episode, seed-major (all cells of seed 1, for every law, first)."""
    q = QUICK if quick else {"sigmas": SIGMAS, "sizes": SIZES, "speeds": SPEEDS}
    return [Cell(mode, lam, sg, sz, sp, seed, law)
            for seed in range(1, seeds + 1)
            for law in laws
            for sz, sg, sp in itertools.product(q["sizes"], q["sigmas"], q["speeds"])
            for mode, lam in CONTROLLERS]


def load_results(path: Path) -> dict[str, dict]:
    """Every record of ``path`` and of its ``.part<i>`` siblings (parallel workers), by key."""
    done = {}
    for f in [path] + sorted(path.parent.glob(path.stem + ".part*" + path.suffix)):
        if not f.exists():
            continue
        for line in f.read_text(encoding="utf-8").splitlines():
            try:
                r = json.loads(line)
            except ValueError:
                continue
            done[r["key"]] = r
    return done


def run_sweep(out_dir, seeds: int = 10, quick: bool = False, progress: bool = False,
              budget_s: float | None = None, part: tuple[int, int] = (0, 1), laws=tuple(LAWS)) -> dict:
    """Run (or resume) the sweep; ``budget_s`` stops starting new episodes after that long.
    Writes ``sweep_episodes.jsonl``, ``sweep.json``, ``sweep.md`` and one heat map per law
    (``sweep.png`` for the paper's law, ``sweep_<law>.png`` for the others).
    part (i, n): run only every n-th remaining episode from the i-th, into
    ``sweep_episodes.part<i>.jsonl`` (n workers side by side; the summary reads all)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = out / ("sweep_quick.jsonl" if quick else "sweep_episodes.jsonl")
    done = load_results(log)
    planned = cells(seeds, quick, laws)
    todo = [c for c in planned if c.key not in done]
    if part != (0, 1):   # whole (law, setting, seed) groups per worker, so that the controllers stay paired
        groups = list(dict.fromkeys(c.group for c in todo))
        mine = set(groups[part[0]::part[1]])
        todo = [c for c in todo if c.group in mine]
        log = log.with_name(f"{log.stem}.part{part[0]}{log.suffix}")
    duration = QUICK["duration"] if quick else DURATION
    start = time.perf_counter()

    def run(c):
        sc = scenario_for(c, duration)
        return dataclasses.asdict(c) | {"key": c.key} | episode(sc, c.mode, config_for(c, sc))

    in_budget = itertools.takewhile(lambda _: budget_s is None or time.perf_counter() - start <= budget_s, todo)
    for c, rec in appended(log, in_budget, run, progress=progress, desc="sweep", total=len(planned),
                           initial=len(planned) - len(todo)):
        done[c.key] = rec
    rows = [r for r in done.values() if r.get("law", "flocking") in laws]
    # Compare controllers on common random numbers only: a (law, setting, seed) counts once all
    # of its controllers have run (parallel workers can leave some unpaired for a while).
    have: dict[tuple, set] = {}
    for r in rows:
        have.setdefault(group_of(r), set()).add(r["mode"])
    full = {k for k, v in have.items() if len(v) == len(CONTROLLERS)}
    paired = [r for r in rows if group_of(r) in full]
    result = {"config": {"seeds_planned": seeds, "episodes_planned": len(planned),
                         "episodes_done": len(rows), "episodes_paired": len(paired),
                         "duration": duration, "quick": quick, "laws": {k: LAWS[k] for k in laws},
                         "controllers": [f"{m}" + ("" if lam is None else f" (λ = {lam:g})")
                                         for m, lam in CONTROLLERS]},
              "cells": summarise(paired)}
    (out / "sweep.json").write_text(json.dumps(result, indent=1), encoding="utf-8")
    (out / "sweep.md").write_text("\n\n".join(
        f"{name} law (`{LAWS[name]}`):\n\n" + markdown_table([c for c in result["cells"] if c["law"] == name])
        for name in laws) + "\n", encoding="utf-8")
    for name in laws:
        plot([c for c in result["cells"] if c["law"] == name], out / figure_name(name), name)
    return result




def figure_name(law: str) -> str:
    return "sweep.png" if law == "flocking" else f"sweep_{law}.png"


def summarise(rows: list[dict]) -> list[dict]:
    """One row per (σ, size, speed, controller): seeds, success, time to F, final error, cost,
    effort, compute (medians over seeds)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r.get("law", "flocking"), r["sigma"], r["size"], r["speed"], r["mode"]), []).append(r)
    out = []
    order = {m: i for i, (m, _) in enumerate(CONTROLLERS)}
    laws = {name: i for i, name in enumerate(LAWS)}
    for (law, sg, sz, sp, mode), rs in sorted(groups.items(), key=lambda kv: (
            laws.get(kv[0][0], 9), kv[0][2], kv[0][1], kv[0][3], order.get(kv[0][4], 9))):
        ttf = [r["time_to_formation"] for r in rs if r["time_to_formation"] is not None]

        def med(key):
            v = [r[key] for r in rs if r[key] is not None]
            return float(np.median(v)) if v else None
        out.append({"law": law, "sigma": sg, "size": sz, "speed": sp, "mode": mode, "seeds": len(rs),
                    "seed_list": sorted(r["seed"] for r in rs),
                    "successes": int(sum(r["success"] for r in rs)),
                    "success_rate": float(np.mean([r["success"] for r in rs])),
                    "time_to_formation_median": float(np.median(ttf)) if ttf else None,
                    "formation_error_final_median": med("formation_error_final"),
                    "state_cost_median": med("state_cost"), "control_effort_median": med("control_effort"),
                    "compute_ms_median": med("compute_ms_median"), "collisions": int(sum(r["collisions"] for r in rs)),
                    "min_distance": float(min(r["min_distance"] for r in rs))})
    return out


def markdown_table(cells_: list[dict]) -> str:
    head = ("| R | σ | v₀ m/s | controller | seeds | success | time to F, s (median) | final error, m (median) | "
            "state cost (median) | correction effort (median) | compute ms/call | collisions |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for c in cells_:
        def f(x, d=1):
            return "–" if x is None else f"{x:.{d}f}"
        lines.append(f"| {c['size']} | {c['sigma']:g} | {c['speed']:g} | {c['mode']} | {c['seeds']} | "
                     f"{c['successes']}/{c['seeds']} | {f(c['time_to_formation_median'])} | "
                     f"{f(c['formation_error_final_median'], 2)} | {f(c['state_cost_median'], 0)} | "
                     f"{f(c['control_effort_median'], 1)} | {f(c['compute_ms_median'], 2)} | {c['collisions']} |")
    return "\n".join(lines)


def plot(cells_: list[dict], path: Path, law: str = "flocking") -> None:
    """Heat maps of one law: rows = controllers, columns = speeds; each panel σ × team size,
    colour = success rate, text = success and median final error."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    sigmas = sorted({c["sigma"] for c in cells_}) or list(SIGMAS)
    sizes = sorted({c["size"] for c in cells_}) or list(SIZES)
    speeds = sorted({c["speed"] for c in cells_}) or list(SPEEDS)
    modes = [m for m, _ in CONTROLLERS]
    fig, axes = plt.subplots(len(modes), len(speeds), figsize=(4.4 * len(speeds), 3.2 * len(modes)),
                             squeeze=False, constrained_layout=True)
    lookup = {(c["mode"], c["speed"], c["sigma"], c["size"]): c for c in cells_}
    im = None
    for i, mode in enumerate(modes):
        for j, sp in enumerate(speeds):
            ax = axes[i, j]
            grid = np.full((len(sizes), len(sigmas)), np.nan)
            for a, sz in enumerate(sizes):
                for b, sg in enumerate(sigmas):
                    c = lookup.get((mode, sp, sg, sz))
                    if c is None:
                        continue
                    grid[a, b] = c["success_rate"]
                    fe = c["formation_error_final_median"]
                    ttf = c["time_to_formation_median"]
                    ax.text(b, a, f"{c['successes']}/{c['seeds']}\n"
                                  + ("" if ttf is None else f"{ttf:.0f} s, ") + f"{fe:.1f} m",
                            ha="center", va="center", fontsize=7.5)
            im = ax.imshow(grid, cmap="RdYlGn", vmin=0, vmax=1, origin="lower", aspect="auto")
            ax.set_xticks(range(len(sigmas)), [f"{s:g}" for s in sigmas])
            ax.set_yticks(range(len(sizes)), [str(s) for s in sizes])
            ax.set_xlabel("σ (world and model)")
            ax.set_ylabel("robots")
            label = dict(CONTROLLERS)[mode]
            ax.set_title(f"{mode}" + ("" if label is None else f" (λ = {label:g})") + f", v₀ = {sp:g} m/s",
                         fontsize=9)
    if im is not None:
        fig.colorbar(im, ax=axes, shrink=0.6, label="success rate (F within 60 s)")
    fig.suptitle(f"When does the enhancement pay? {law} law (`{LAWS.get(law, law)}`): "
                 "success / median time to F / median final error")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ the iterated smoother
SMOOTHER_CELLS = {"sigmas": (0.1,), "sizes": (3, 5), "speeds": (1.0, 2.5)}
STUDIED_SMOOTHERS = ("unscented", "iterated")


def _resumable(log: Path, done: dict, jobs: list, key_of, run, desc: str, progress: bool, compute: bool) -> None:
    """Run the jobs whose key is not in ``done`` (``compute``) through ``analysis.resume.appended``,
    keeping each record in ``done``; the bar counts all ``jobs``."""
    todo = [job for job in jobs if key_of(job) not in done] if compute else []
    for job, rec in appended(log, todo, lambda job: run(job, key_of(job)), progress=progress, desc=desc,
                             total=len(jobs), initial=len(jobs) - len(todo)):
        done[key_of(job)] = rec


def smoother_study(out_dir, seeds: int = 5, progress: bool = False, duration: float | None = None,
                   compute: bool = True, cells_=SMOOTHER_CELLS) -> dict:
    """The sweep's infinite-horizon λ = 1 cells of ``cells_`` (the paper's law), each with the
    default and the iterated smoother on the same starts and noise; resumable JSONL
    (``smoother_episodes.jsonl``; ``smoother_quick.jsonl`` with a ``duration``), summary in
    ``smoother.json``: per (σ, size, speed, smoother) the ``summarise`` row plus the p90 of
    compute per call (median over seeds) and the non-converged commands' share."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = out / ("smoother_episodes.jsonl" if duration is None else "smoother_quick.jsonl")
    done = load_results(log)
    jobs = [(Cell("infinite", 1.0, sg, sz, sp, seed), sm) for seed in range(1, seeds + 1)
            for sz, sg, sp in itertools.product(cells_["sizes"], cells_["sigmas"], cells_["speeds"])
            for sm in STUDIED_SMOOTHERS]

    def run(job, key):
        c, sm = job
        sc = scenario_for(c, duration or DURATION)
        sc = sc.with_overrides(controller_params={**sc.controller_params, "smoother": sm})
        return dataclasses.asdict(c) | {"key": key, "smoother": sm} | episode(
            sc, c.mode, run_config(sc, {**params_for(c), "smoother": sm}))

    _resumable(log, done, jobs, lambda job: f"{job[1]}|{job[0].key}", run, "smoothers", progress, compute)
    rows = [r for r in done.values() if any(r["key"] == f"{sm}|{c.key}" for c, sm in jobs)]
    have: dict[tuple, set] = {}
    for r in rows:
        have.setdefault(group_of(r), set()).add(r["smoother"])
    paired = [r for r in rows if len(have[group_of(r)]) == len(STUDIED_SMOOTHERS)]
    summary = []
    for sm in STUDIED_SMOOTHERS:
        mine = [r for r in paired if r["smoother"] == sm]
        for cell in summarise(mine):
            rs = [r for r in mine if (r["sigma"], r["size"], r["speed"]) == (cell["sigma"], cell["size"], cell["speed"])]
            p90 = [r["compute_ms_p90"] for r in rs if r.get("compute_ms_p90") is not None]
            commands = sum(sum(r["solver_status_counts"].values()) for r in rs)
            statuses: dict[str, int] = {}
            for r in rs:
                for st, n in r["solver_status_counts"].items():
                    statuses[st] = statuses.get(st, 0) + n
            summary.append(cell | {"smoother": sm, "compute_ms_p90_median": float(np.median(p90)) if p90 else None,
                                   "status_counts": dict(sorted(statuses.items())),
                                   "not_converged_share": (sum(r["solver_not_converged"] for r in rs) / commands
                                                           if commands else None)})
    res = {"config": {"seeds": seeds, "duration": duration or DURATION, "cells": {k: list(v) for k, v in cells_.items()},
                      "lam": 1.0, "law": LAWS["flocking"], "episodes_done": len(rows), "episodes_paired": len(paired)},
           "cells": summary}
    (out / ("smoother.json" if duration is None else "smoother_quick.json")).write_text(
        json.dumps(res, indent=1), encoding="utf-8")
    return res


# ------------------------------------------------------------------ point 6
def terminal_study(out_dir, seeds: int = 10, progress: bool = False, duration: float | None = None,
                   compute: bool = True) -> dict:
    """pentagon-cuf (stop at F) with terminal_iters default against 0; resumable JSONL.
    duration: shorter episodes (CI; then kept in a separate file)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log = out / ("terminal_episodes.jsonl" if duration is None else "terminal_quick.jsonl")
    done = load_results(log)
    base = load_scenario(SCENARIOS / "pentagon-cuf.toml")
    default_iters = ControllerConfig().terminal_iters
    jobs = [(s, ti) for s in range(1, seeds + 1) for ti in (default_iters, 0)]

    def run(job, key):
        s, ti = job
        sc = base.with_overrides(seed=s) if duration is None else base.with_overrides(seed=s, duration=duration)
        cfg = run_config(sc, {"terminal_iters": ti})
        return {"key": key, "seed": s, "terminal_iters": ti} | episode(sc, "cuf", cfg, stop_when_formed=True)

    _resumable(log, done, jobs, lambda job: f"{job[0]}|{job[1]}", run, "CUF terminal update", progress, compute)
    rows = sorted(done.values(), key=lambda r: (r["seed"], -r["terminal_iters"]))
    by_seed = {}
    for r in rows:
        by_seed.setdefault(r["seed"], {})["default" if r["terminal_iters"] else "plain"] = r["time_to_formation"]
    pairs = [(v["default"], v["plain"]) for v in by_seed.values() if "default" in v and "plain" in v]
    both = [(a, b) for a, b in pairs if a is not None and b is not None]
    res = {"terminal_iters_default": default_iters, "seeds": len(by_seed), "by_seed": by_seed,
           "median_default": float(np.median([a for a, _ in both])) if both else None,
           "median_plain": float(np.median([b for _, b in both])) if both else None,
           "default_faster": int(sum(a < b - 1e-9 for a, b in both)),
           "equal": int(sum(abs(a - b) <= 1e-9 for a, b in both)),
           "plain_faster": int(sum(b < a - 1e-9 for a, b in both)),
           "reached_default": int(sum(v.get("default") is not None for v in by_seed.values())),
           "reached_plain": int(sum(v.get("plain") is not None for v in by_seed.values()))}
    (out / ("terminal.json" if duration is None else "terminal_quick.json")).write_text(
        json.dumps(res, indent=1), encoding="utf-8")
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m analysis.sweep",
                                description="The enhancement sweep (reference / infinite λ = 1 / CUF over σ, "
                                            "team size and speed), in process with the world's dynamics; "
                                            "resumable. --terminal: the CUF terminal-update study instead.")
    p.add_argument("--seeds", type=int, default=10, help="seeds per cell (default 10)")
    p.add_argument("--quick", action="store_true", help="one cell, 3 s episodes (CI)")
    p.add_argument("--out", type=Path, default=Path("results/analysis/sweep"), help="output folder")
    p.add_argument("--budget", type=float, default=None, metavar="S",
                   help="start no new episode after S seconds (the rest resumes next time)")
    p.add_argument("--terminal", action="store_true", help="run the CUF terminal_iters study")
    p.add_argument("--smoothers", action="store_true",
                   help="the default against the iterated smoother on the λ = 1 cells σ = 0.1, R = 3, 5, "
                        "both speeds, --seeds seeds (the saved study: --seeds 5)")
    p.add_argument("--part", default="0/1", metavar="I/N",
                   help="run every N-th remaining episode from the I-th (N workers side by side)")
    p.add_argument("--laws", default=",".join(LAWS), metavar="L[,L]",
                   help=f"reference laws to sweep (default all: {', '.join(LAWS)})")
    args = p.parse_args(argv)
    laws = tuple(x.strip() for x in args.laws.split(",") if x.strip())
    unknown = [x for x in laws if x not in LAWS]
    if unknown or not laws:
        p.error(f"--laws: unknown {', '.join(unknown) or '(none given)'}; choose from {', '.join(LAWS)}")
    if args.smoothers:
        print(json.dumps(smoother_study(args.out, args.seeds, progress=sys.stderr.isatty())["config"], indent=1))
        return 0
    if args.terminal:
        print(json.dumps(terminal_study(args.out, args.seeds, progress=sys.stderr.isatty()), indent=1))
        return 0
    i, n = (int(v) for v in args.part.split("/"))
    res = run_sweep(args.out, args.seeds, args.quick, progress=True, budget_s=args.budget, part=(i, n),
                    laws=laws)
    print(json.dumps(res["config"], indent=1))
    return 0




if __name__ == "__main__":
    raise SystemExit(main())
