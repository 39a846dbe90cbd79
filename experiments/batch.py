"""``python -m experiments.batch`` (``formation batch``): N seeded episodes per controller through the runtime, and a table.

    python -m experiments.batch SCENARIO --seeds N [--controllers reference,cuf,infinite]
                           [--out DIR] [--jobs J] [--duration S] [--param NAME=VALUE ...]
                           [--executor local|dask] [--scheduler tcp://HOST:8786] [--workers N]

Every episode is one ``python -m launch SCENARIO --seed s --controller c`` in a
subprocess (world and agents as their own processes over Zenoh), recorded in
``DIR/<controller>/seed<s>/``. A run directory that already holds a
``metrics.json`` from a completed run is not rerun (resumable: interrupt and
start again). Seeds are 1..N, the same for every controller.

Parallel episodes (``--jobs``): default 1. Lockstep makes the trajectories
independent of scheduling (two episodes at once gave bit-identical metrics), so
the choice is only about wall time and the compute-time columns. On 2 cores
``--jobs 2`` saves little (one smoother episode already keeps both cores busy
with five agents) and doubles the agents' compute p99 (docs/benchmarks.md §3). So 1 by
default, keeping the compute column honest; 2 is fine for short or reference
runs (``reproduce --quick`` uses 2).

Executors (``--executor``): ``local`` (default) runs the episodes from a thread
pool of ``--jobs`` threads here. ``dask`` submits each episode as one task to
Dask distributed (``dask.distributed``): an embedded ``LocalCluster`` of
``--workers`` worker processes (default ``--jobs``; one thread each, so one
episode per worker at a time), or, with ``--scheduler tcp://HOST:8786``, the
workers of a running cluster. A task is a whole episode as above (its own
``python -m launch`` subprocess on the worker's machine, its own free port and
its own namespace ``batch/<controller>/s<seed>``), so a worker needs N + 1 cores
for an N-robot episode (the world and N agents, each single-threaded): give
each machine one single-threaded worker per N + 1 cores. The workers must see
this repository and ``DIR`` at the same paths (a shared file system). Results
come back to this process, which writes the tables; resumability and the
progress bar are as with ``local``, and lockstep makes the metrics the same as
the sequential runner's (tested). A scheduler that does not answer within
``SCHEDULER_TIMEOUT`` s is an error before anything is written.

Outputs in DIR: ``batch.md`` (the table), ``batch.csv`` (one row per episode)
and ``batch.json`` (both). Columns per controller:

    success      fraction of seeds with the team in F (63) at some t ≤ 60 s
    time to F    median [q1, q3] over the successful seeds, s
    min dist     smallest pairwise distance over all seeds (and the median), m
    collisions   total contact episodes over all seeds
    err@20s      formation error Σ|r − δ| at t = 20 s, median (a run that stopped
                 in F before 20 s contributes its last value), m
    final err    formation error at the end of the run, median [q1, q3], m
    cost         accumulated cost (13) (CUF, reference) / (17) (infinite), median
    compute      the agents' controller time per step: median of the runs'
                 medians, and the largest p99, ms
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from launch import catalog
from protocol import extras
from launch.catalog import ScenarioError

SUCCESS_WITHIN = 60.0     # s: "F reached within 60 s" (paper, Figs. 4-7)
EPISODE_TIMEOUT = 1800.0  # s of wall time one episode may take before it is killed
EXECUTORS = ("local", "dask")
SCHEDULER_TIMEOUT = 8.0   # s to reach a --scheduler before giving up (the issue allows 10)
ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Episode:
    scenario: str
    controller: str
    seed: int
    run_dir: Path
    params: tuple[str, ...] = ()
    duration: float | None = None
    extra: tuple[str, ...] = ()     # further ``python -m launch`` options

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", "launch", self.scenario, "--seed", str(self.seed),
               "--controller", self.controller, "--out", str(self.run_dir), "--quiet",
               "--namespace", f"batch/{self.controller}/s{self.seed}"]
        if self.duration is not None:
            cmd += ["--duration", repr(float(self.duration))]
        for p in self.params:
            cmd += ["--param", p]
        return cmd + list(self.extra)


def finished(run_dir: Path) -> dict | None:
    """The metrics of a completed run in ``run_dir``, or None (not run, interrupted, broken)."""
    try:
        m = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return m if m.get("completed") else None


def run_episode(ep: Episode, timeout: float = EPISODE_TIMEOUT) -> tuple[Episode, dict | None, str]:
    """Run one episode in a subprocess unless it is finished; (episode, metrics, note)."""
    done = finished(ep.run_dir)
    if done is not None:
        return ep, done, "cached"
    ep.run_dir.parent.mkdir(parents=True, exist_ok=True)
    if ep.run_dir.exists():     # an interrupted run: its record would be mixed with the new one
        import shutil
        shutil.rmtree(ep.run_dir)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(ep.command(), cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return ep, None, f"timed out after {timeout:.0f} s"
    wall = time.perf_counter() - t0
    ep.run_dir.mkdir(parents=True, exist_ok=True)
    (ep.run_dir / "launch.log").write_text(proc.stdout or "", encoding="utf-8")
    m = finished(ep.run_dir)
    if m is None:
        tail = " | ".join((proc.stdout or "").strip().splitlines()[-3:])
        return ep, None, f"exit {proc.returncode}: {tail}"
    m = dict(m, batch_wall_s=wall)
    (ep.run_dir / "metrics.json").write_text(json.dumps(m, indent=1), encoding="utf-8")
    return ep, m, f"{wall:.1f} s"


# ----------------------------------------------------------------- table
def error_at(metrics: dict, t: float, dt: float) -> float | None:
    err = metrics.get("formation_error") or []
    if not err:
        return None
    k = int(round(t / dt))
    return float(err[min(k, len(err) - 1)])


def episode_row(ep: Episode, m: dict, dt: float) -> dict[str, Any]:
    ttf = m.get("time_to_formation")
    return {"controller": ep.controller, "seed": ep.seed,
            "success": ttf is not None and ttf <= SUCCESS_WITHIN + 1e-9,
            "time_to_formation": ttf, "min_distance": m.get("min_distance"),
            "collisions": m.get("collisions"), "error_20s": error_at(m, 20.0, dt),
            "formation_error_final": m.get("formation_error_final"),
            "cost_total": m.get("cost_total"), "compute_ms_median": m.get("compute_ms_median"),
            "compute_ms_p99": m.get("compute_ms_p99"), "duration_simulated": m.get("duration_simulated"),
            "missed_steps": m.get("missed_steps"), "fallbacks": m.get("fallbacks"),
            "wall_per_step_ms_median": m.get("wall_per_step_ms_median"),
            "batch_wall_s": m.get("batch_wall_s"), "run_dir": str(ep.run_dir)}


def _q(values: Iterable[Any]) -> list[float] | None:
    v = np.array([x for x in values if x is not None], dtype=float)
    return None if v.size == 0 else [float(np.percentile(v, q)) for q in (25, 50, 75)]


def summarise(rows: list[dict], controllers: Sequence[str]) -> list[dict[str, Any]]:
    """One summary per controller (same seeds)."""
    out = []
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        if not rs:
            continue
        md = [r["min_distance"] for r in rs if r["min_distance"] is not None]
        p99 = [r["compute_ms_p99"] for r in rs if r["compute_ms_p99"] is not None]
        out.append({
            "controller": c, "episodes": len(rs), "successes": sum(r["success"] for r in rs),
            "success_rate": sum(r["success"] for r in rs) / len(rs),
            "time_to_formation_q": _q(r["time_to_formation"] for r in rs if r["success"]),
            "min_distance_min": min(md) if md else None,
            "min_distance_q": _q(md),
            "collisions_total": int(sum(r["collisions"] or 0 for r in rs)),
            "error_20s_q": _q(r["error_20s"] for r in rs),
            "formation_error_final_q": _q(r["formation_error_final"] for r in rs),
            "cost_total_q": _q(r["cost_total"] for r in rs),
            "compute_ms_median": (_q(r["compute_ms_median"] for r in rs) or [None] * 3)[1],
            "compute_ms_p99_max": max(p99) if p99 else None,
            "missed_steps_total": int(sum(r["missed_steps"] or 0 for r in rs)),
        })
    return out


def _f(x: float | None, d: int = 1) -> str:
    return "–" if x is None else f"{x:.{d}f}"


def _qf(q: list[float] | None, d: int = 1) -> str:
    return "–" if q is None else f"{q[1]:.{d}f} [{q[0]:.{d}f}, {q[2]:.{d}f}]"


def markdown_table(summary: list[dict]) -> str:
    head = ("| controller | seeds | success (F ≤ 60 s) | time to F, s: median [q1, q3] | "
            "min distance, m: min (median) | collisions | error at 20 s, m (median) | "
            "final error, m: median [q1, q3] | cost (13)/(17): median | compute ms/step: median, max p99 |")
    lines = [head, "|" + "---|" * 10]
    for s in summary:
        lines.append(
            f"| {s['controller']} | {s['episodes']} | {s['successes']}/{s['episodes']} "
            f"({100 * s['success_rate']:.0f} %) | {_qf(s['time_to_formation_q'])} | "
            f"{_f(s['min_distance_min'], 2)} ({_f((s['min_distance_q'] or [None] * 3)[1], 2)}) | "
            f"{s['collisions_total']} | {_f((s['error_20s_q'] or [None] * 3)[1], 2)} | "
            f"{_qf(s['formation_error_final_q'], 2)} | {_f((s['cost_total_q'] or [None] * 3)[1], 0)} | "
            f"{_f(s['compute_ms_median'], 2)}, {_f(s['compute_ms_p99_max'], 1)} |")
    return "\n".join(lines)


def write_outputs(out: Path, meta: dict, rows: list[dict], summary: list[dict]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "batch.json").write_text(json.dumps({"meta": meta, "summary": summary, "episodes": rows},
                                               indent=1), encoding="utf-8")
    with open(out / "batch.csv", "w", newline="", encoding="utf-8") as fh:
        if rows:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    params = ", ".join(meta["params"]) or "scenario defaults"
    (out / "batch.md").write_text(
        f"Scenario `{meta['scenario']}`, seeds {meta['seeds'][0]}..{meta['seeds'][-1]}, "
        f"parameters: {params}; duration {meta['duration'] or 'as scenario'}.\n\n"
        + markdown_table(summary) + "\n", encoding="utf-8")


# ----------------------------------------------------------------- executors
def _local_results(episodes: Sequence[Episode], jobs: int):
    """(episode, metrics, note) as episodes finish, from a pool of ``jobs`` threads here."""
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(run_episode, ep) for ep in episodes]
        for fut in as_completed(futures):
            yield fut.result()


def dask_client(scheduler: str | None, workers: int):
    """A ``dask.distributed.Client``: of the cluster at ``scheduler``, or of an embedded
    ``LocalCluster`` of ``workers`` single-threaded worker processes. Raises ScenarioError
    naming ``--scheduler`` when it cannot be reached within SCHEDULER_TIMEOUT s."""
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        if "://" not in scheduler:
            raise ScenarioError(f"--scheduler: expected an address like tcp://HOST:8786, got {scheduler!r}")
        try:
            return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT}s")
        except (OSError, TimeoutError) as exc:
            raise ScenarioError(
                f"--scheduler: cannot reach the Dask scheduler at {scheduler} within "
                f"{SCHEDULER_TIMEOUT:g} s ({type(exc).__name__}); start one with "
                "'dask scheduler' and workers with 'dask worker --nthreads 1 ADDRESS', "
                "or leave --scheduler out for an embedded cluster") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return Client(cluster)


def _dask_results(client, episodes: Sequence[Episode]):
    """(episode, metrics, note) as the cluster finishes them; one task per episode."""
    from dask.distributed import as_completed as dask_completed

    futures = {client.submit(run_episode, ep, pure=False,
                             key=f"episode-{ep.controller}-seed{ep.seed}-{n}"): ep
               for n, ep in enumerate(episodes)}
    for fut in dask_completed(list(futures)):
        try:
            yield fut.result()
        except Exception as exc:  # a worker died under the task, or the task raised
            yield futures[fut], None, f"dask task failed: {type(exc).__name__}: {exc}"


def _chain(first, second):
    yield from first
    yield from second


# ----------------------------------------------------------------- driver
def run_batch(scenario: str, seeds: int | Sequence[int], controllers: Sequence[str], out: Path,
              jobs: int = 1, params: Sequence[str] = (), duration: float | None = None,
              progress: bool = True, log=None, executor: str = "local",
              scheduler: str | None = None, workers: int | None = None) -> dict:
    """Run (or resume) the batch and write its tables; returns {"summary", "episodes", "meta"}.

    executor   "local" (a pool of ``jobs`` threads) or "dask" (``scheduler``'s cluster, or a
               LocalCluster of ``workers`` processes, default ``jobs``); see the module docstring.
    """
    plan = catalog.plan(scenario)                 # validates the scenario (and names the field)
    config = catalog.with_params(plan, list(params)).config   # ... and the parameters, before anything runs
    for c in controllers:
        if c not in catalog.CONTROLLERS:
            raise ScenarioError(f"--controllers: {c!r} is not one of {catalog.CONTROLLERS}")
    seed_list = list(range(1, seeds + 1)) if isinstance(seeds, int) else list(seeds)
    if not seed_list:
        raise ScenarioError("--seeds: expected at least 1")
    if jobs < 1:
        raise ScenarioError(f"--jobs: expected >= 1, got {jobs}")
    if executor not in EXECUTORS:
        raise ScenarioError(f"--executor: {executor!r} is not one of {EXECUTORS}")
    for c in controllers:
        extras.require_controller(c, "--controllers")       # MissingExtra is a ScenarioError: exit 2
    if executor == "dask":
        extras.require("cluster", "--executor dask")
    if executor != "dask" and (scheduler is not None or workers is not None):
        raise ScenarioError("--scheduler/--workers: only with --executor dask")
    if workers is not None and workers < 1:
        raise ScenarioError(f"--workers: expected >= 1, got {workers}")
    # Reach the cluster before anything is compiled or written (nothing half-written).
    client = dask_client(scheduler, workers or jobs) if executor == "dask" else None
    out = Path(out)
    episodes = [Episode(scenario, c, s, out / c / f"seed{s}", tuple(params), duration)
                for c in controllers for s in seed_list]
    # Compile the kernels once here (cached on disk) so parallel launches do not all compile.
    for c in dict.fromkeys(controllers):
        if c in ("cuf", "infinite"):
            from agents.controller import warm_up
            warm_up(c, config)

    results: dict[Episode, dict] = {}
    failures: list[str] = []
    lock = threading.Lock()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(episodes), desc=f"batch {plan.name}", unit="ep", file=sys.stderr)
    t0 = time.perf_counter()
    try:
        if client is None:
            done = _local_results(episodes, jobs)
        else:   # finished episodes are read here, not shipped to the cluster
            cached = [(ep, finished(ep.run_dir)) for ep in episodes]
            done = _chain([(ep, m, "cached") for ep, m in cached if m is not None],
                          _dask_results(client, [ep for ep, m in cached if m is None]))
        for ep, m, note in done:
            with lock:
                if m is None:
                    failures.append(f"{ep.controller} seed {ep.seed}: {note}")
                else:
                    results[ep] = m
                if bar is not None:
                    bar.set_postfix_str(f"{ep.controller} seed {ep.seed}: {note}"[:60])
                    bar.update(1)
                if log is not None:
                    log(f"{ep.controller} seed {ep.seed}: {note}")
    finally:
        if bar is not None:
            bar.close()
        if client is not None:
            cluster = client.cluster
            client.close()
            if cluster is not None and scheduler is None:
                cluster.close()
    rows = [episode_row(ep, results[ep], plan.scenario.world.dt) for ep in episodes if ep in results]
    summary = summarise(rows, list(dict.fromkeys(controllers)))
    meta = {"scenario": plan.name, "seeds": seed_list, "controllers": list(controllers),
            "params": list(params), "duration": duration, "jobs": jobs, "executor": executor,
            "wall_s": time.perf_counter() - t0, "failures": failures}
    write_outputs(out, meta, rows, summary)
    return {"meta": meta, "summary": summary, "episodes": rows}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.batch",
        description="Run N seeded episodes per controller through the runtime (one 'python -m "
                    "launch' per episode) and write a table: batch.md, batch.csv, batch.json. "
                    "Resumable: a finished seed's run directory is not rerun.")
    p.add_argument("scenario", metavar="SCENARIO")
    p.add_argument("--seeds", type=int, required=True, metavar="N", help="seeds 1..N")
    p.add_argument("--controllers", default="reference,cuf,infinite",
                   help="comma-separated modes (default reference,cuf,infinite)")
    p.add_argument("--out", type=Path, metavar="DIR", help="default runs/batch-<scenario>")
    p.add_argument("--jobs", type=int, default=1, metavar="J",
                   help="episodes at once (default 1: one smoother episode already uses both cores)")
    p.add_argument("--duration", type=float, metavar="S", help="override the simulated duration")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="local: a thread pool of --jobs here (default); dask: Dask distributed, "
                        "an embedded LocalCluster or the cluster at --scheduler")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="with --executor dask: a running scheduler, e.g. tcp://HOST:8786 "
                        "(each worker: --nthreads 1, N+1 cores per N-robot episode)")
    p.add_argument("--workers", type=int, metavar="N",
                   help="with --executor dask and no --scheduler: LocalCluster worker processes "
                        "(default --jobs)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="controller parameter for every episode (as python -m launch); repeatable")
    return p


def main(argv: Sequence[str]) -> int:
    args = parser().parse_args(argv)
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    try:
        name = catalog.plan(args.scenario).name
        out = args.out or Path("runs") / f"batch-{name}"
        res = run_batch(args.scenario, args.seeds, controllers, out, jobs=args.jobs,
                        params=args.param, duration=args.duration, executor=args.executor,
                        scheduler=args.scheduler, workers=args.workers)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(res["summary"]))
    for f in res["meta"]["failures"]:
        print(f"failed: {f}", file=sys.stderr)
    print(f"tables: {out / 'batch.md'}, {out / 'batch.csv'}, {out / 'batch.json'}")
    return 0 if not res["meta"]["failures"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
