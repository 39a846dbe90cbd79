"""``python -m experiments.bench --headline``: the speed targets side by side, each against a
baseline measured in the same run.

    kernel     one M = 4 correction (both modes) and M = 16, against a plain numpy
               implementation of the same smoother (``experiments.bench.kernel_baseline``),
               interleaved: medians and ratios
    runtime    a 60 s ``pentagon-infinite`` (its own controller): the stepping wall of
               ``python -m launch`` (world + five agent processes) against the same episode
               in one process (``python -m experiments.inprocess``), and the whole launch's
               wall against that in-process stepping; alternating order, medians
    phases     the launcher's own timeline (``RUN_DIR/launch_phases.json``): start-up until
               every process is alive, and teardown from the world's last step (its
               ``stop`` event) to the launcher's exit
    compile    a cold first run: the controller kernels of each mode compiled into an empty
               numba cache (``NUMBA_CACHE_DIR``) in a fresh process: CPU seconds
    machine    what it ran on: CPU, vector ISA, CPUs, the BLAS libraries and the kernel set
               each chose, numba's CPU target, the math libraries' environment variables

Both runs of a pair use the same scenario and seed, so their steps are the same work.
The machine's speed drifts (1.5x within minutes on a shared 2-core machine): only ratios
within a pair are meaningful; dated figures go to docs/benchmarks.md.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SCENARIO = "pentagon-infinite"
TARGETS = {"kernel_ms_m4": 1.0, "kernel_ms_m16": 15.0, "ratio_infinite": 20.0, "ratio_cuf": 80.0,
           "stepping_ratio": 0.6, "launch_ratio": 0.8, "launch_s": 7.0, "startup_s": 1.5,
           "teardown_s": 0.3, "compile_cpu_s": 10.0}


def _run(argv: list[str], env: dict | None = None, timeout: float = 600) -> tuple[float, float, subprocess.CompletedProcess]:
    """(wall s, CPU s of the child and its children, the completed process)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    done = subprocess.run(argv, cwd=REPO, env={**os.environ, **(env or {})}, capture_output=True, text=True,
                          timeout=timeout)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if done.returncode not in (0, 1):
        raise RuntimeError(f"bench: {' '.join(argv[1:4])} exited {done.returncode}:\n{done.stderr[-2000:]}")
    return wall, cpu, done


def runtime_pair(seed: int, duration: float, out: Path, order: int) -> dict:
    """One in-process episode and one ``python -m launch`` of the same scenario and seed."""
    common = [SCENARIO, "--seed", str(seed), "--duration", str(duration)]
    rows = {}
    for kind in (("inprocess", "launch") if order % 2 == 0 else ("launch", "inprocess")):
        run_dir = out / f"{kind}-{order}"
        argv = ([sys.executable, "-m", "experiments.inprocess", *common, "--out", str(run_dir)] if kind == "inprocess"
                else [sys.executable, "-m", "launch", *common, "--out", str(run_dir), "--quiet", "--no-mcap"])
        wall, _, _ = _run(argv)
        metrics = json.loads((run_dir / "metrics.json").read_text())
        row = {"wall_s": wall, "stepping_wall_s": metrics["stepping_wall_s"], "steps": metrics["completed_steps"],
               "step_phases_ms": metrics.get("step_phases_ms_median")}
        if kind == "launch":
            phases = json.loads((run_dir / "launch_phases.json").read_text())
            stop = [json.loads(line) for line in (run_dir / "events.jsonl").read_text().splitlines()
                    if '"kind":"stop"' in line]
            row["startup_s"] = phases.get("all_alive_s")
            row["teardown_s"] = (phases["started_unix"] + phases["end_s"] - stop[-1]["wall"]) if stop else None
            row["phases"] = phases
        rows[kind] = row
    return rows


def runtime_section(seed: int = 1, duration: float = 60.0, reps: int = 3) -> dict:
    """Medians over ``reps`` alternating pairs of the runtime against the in-process episode."""
    with tempfile.TemporaryDirectory(prefix="bench-headline-") as tmp:
        pairs = [runtime_pair(seed, duration, Path(tmp), r) for r in range(reps)]
    med = lambda kind, key: statistics.median(p[kind][key] for p in pairs)  # noqa: E731
    stepping = [p["launch"]["stepping_wall_s"] / p["inprocess"]["stepping_wall_s"] for p in pairs]
    whole = [p["launch"]["wall_s"] / p["inprocess"]["stepping_wall_s"] for p in pairs]
    return {"scenario": SCENARIO, "seed": seed, "duration_s": duration, "reps": reps,
            "inprocess_stepping_s": med("inprocess", "stepping_wall_s"),
            "launch_stepping_s": med("launch", "stepping_wall_s"), "launch_wall_s": med("launch", "wall_s"),
            "stepping_ratio": statistics.median(stepping), "launch_ratio": statistics.median(whole),
            "startup_s": med("launch", "startup_s"), "teardown_s": med("launch", "teardown_s"),
            "step_phases_ms": {kind: _median_phases([p[kind]["step_phases_ms"] for p in pairs])
                               for kind in ("inprocess", "launch")},
            "pairs": pairs}


def _median_phases(rows: list) -> dict | None:
    """Per phase of the world's step (``world.stepping.STEP_PHASES``), the median over runs of each
    run's median, ms."""
    rows = [r for r in rows if r]
    return {name: statistics.median(r[name] for r in rows) for name in rows[0]} if rows else None


_COMPILE = """
import time
from agents.config import ControllerConfig
from agents.controller import warm_up
t = time.process_time()
warm_up({mode!r}, ControllerConfig())
print(time.process_time() - t)
"""


def compile_section(modes=("cuf", "infinite")) -> dict:
    """CPU seconds of a cold first run of each mode: a fresh process, an empty numba cache."""
    out = {}
    for mode in modes:
        with tempfile.TemporaryDirectory(prefix="bench-numba-cache-") as cache:
            wall, cpu, done = _run([sys.executable, "-c", _COMPILE.format(mode=mode)],
                                   env={"NUMBA_CACHE_DIR": cache}, timeout=900)
            out[mode] = {"cpu_s": cpu, "wall_s": wall, "warm_up_cpu_s": float(done.stdout.strip().splitlines()[-1])}
    return out


def machine_section() -> dict:
    """What the figures ran on (``world.record.machine_facts``), with each BLAS library loaded in
    this process and the kernel set it chose (``threadpoolctl``), and numba's CPU target: called
    after the kernel section, when numpy's and scipy's BLAS are loaded."""
    import threadpoolctl
    from numba.core import config as numba_config

    from world.record import machine_facts

    out = machine_facts()
    out["blas"] = [{"library": Path(lib["filepath"]).name.split("-")[0], "version": lib.get("version"),
                    "kernels": lib.get("architecture"), "threads": lib.get("num_threads")}
                   for lib in threadpoolctl.threadpool_info() if lib.get("user_api") == "blas"]
    out["numba_cpu"] = numba_config.CPU_NAME or "host"
    return out


def machine_line(m: dict) -> str:
    """One line of ``machine_section``."""
    family = f", x86 family {m['cpu_family']}" if m.get("cpu_family") is not None else ""
    blas = ", ".join(f"{b['library']} {b['version']} ({b['kernels']} kernels)" for b in m["blas"]) or "none loaded"
    env = " ".join(f"{k}={v}" for k, v in m["math_env"].items()) or "none"
    return (f"machine: {m['cpu']}{family}, {m['vector_isa']}, {m['usable_cpus']} of {m['cpus']} CPUs; BLAS: {blas}; "
            f"numba CPU target {m['numba_cpu']}; math environment: {env}")


def kernel_section() -> dict | None:
    """The kernel against its numpy baseline (``experiments.bench.kernel_baseline``), if present."""
    try:
        from . import kernel_baseline
    except ImportError:
        return None
    return kernel_baseline.headline()


def verdicts(k: dict | None, r: dict, c: dict) -> list[tuple[str, float | None, str, bool | None]]:
    """(what, measured, target text, met) rows of the targets."""
    rows = []
    if k is not None:
        rows += [("kernel M=4 infinite, ms", k["m4"]["infinite"]["kernel_ms"], "<= 1.0",
                  k["m4"]["infinite"]["kernel_ms"] <= TARGETS["kernel_ms_m4"]),
                 ("kernel M=4 cuf, ms", k["m4"]["cuf"]["kernel_ms"], "<= 1.0",
                  k["m4"]["cuf"]["kernel_ms"] <= TARGETS["kernel_ms_m4"]),
                 ("numpy baseline / kernel, infinite", k["m4"]["infinite"]["ratio"], ">= 20",
                  k["m4"]["infinite"]["ratio"] >= TARGETS["ratio_infinite"]),
                 ("numpy baseline / kernel, cuf", k["m4"]["cuf"]["ratio"], ">= 80",
                  k["m4"]["cuf"]["ratio"] >= TARGETS["ratio_cuf"]),
                 ("kernel M=16 (worst mode), ms", k["m16_ms"], "<= 15", k["m16_ms"] <= TARGETS["kernel_ms_m16"])]
    rows += [("runtime stepping / in-process stepping", r["stepping_ratio"], "<= 0.6",
              r["stepping_ratio"] <= TARGETS["stepping_ratio"]),
             ("whole launch / in-process stepping", r["launch_ratio"], "<= 0.8",
              r["launch_ratio"] <= TARGETS["launch_ratio"]),
             ("whole launch, s", r["launch_wall_s"], "<= 7", r["launch_wall_s"] <= TARGETS["launch_s"]),
             ("start-up until all alive, s", r["startup_s"], "<= 1.5", r["startup_s"] <= TARGETS["startup_s"]),
             ("teardown, s", r["teardown_s"], "<= 0.3", r["teardown_s"] <= TARGETS["teardown_s"])]
    rows += [(f"cold compile {m}, CPU s", v["cpu_s"], "<= 10", v["cpu_s"] <= TARGETS["compile_cpu_s"])
             for m, v in c.items()]
    return rows


def main(args) -> int:
    duration = 10.0 if args.quick else 60.0
    print("kernel against its numpy baseline ...", file=sys.stderr, flush=True)
    k = kernel_section()
    print(f"runtime against in-process: {SCENARIO}, {duration:g} s, seed {args.seed}, {args.reps} pairs ...",
          file=sys.stderr, flush=True)
    r = runtime_section(args.seed, duration, args.reps)
    print("cold compile ...", file=sys.stderr, flush=True)
    c = compile_section()
    m = machine_section()
    print("\n" + machine_line(m))
    print(f"\n{'target':44s} {'measured':>10s}  {'target':>7s}  met")
    for what, value, target, met in verdicts(k, r, c):
        if args.quick and what.startswith("whole launch"):
            met = None      # the targets are for the 60 s episode: start-up weighs more in 10 s
        print(f"{what:44s} {value:10.3f}  {target:>7s}  {'--' if met is None else 'yes' if met else 'NO'}")
    if args.quick:
        print("(--quick: 10 s episodes; the whole-launch targets are for 60 s ones, so not judged: --)")
    if k is None:
        print("(no kernel baseline module here: experiments/bench/kernel_baseline.py)")
    else:
        run = k["m4_run"]
        print(f"\nkernel on a run's views ({run['scenario']}, {run['views']} M = 4 views): {run['kernel_ms']:.2f} ms "
              f"(median; no target); {run['projected_share']:.0%} of them project a covariance at some step, "
              "which the random views above never do (docs/benchmarks.md §2.8)")
    print(f"\nruntime: in-process stepping {r['inprocess_stepping_s']:.2f} s, launch stepping "
          f"{r['launch_stepping_s']:.2f} s, whole launch {r['launch_wall_s']:.2f} s (medians of {args.reps})")
    for kind, phases in r["step_phases_ms"].items():
        if phases:
            print(f"  the world's step, {kind:9s}: " + ", ".join(f"{n} {v:.2f}" for n, v in phases.items()) + " ms")
    if args.json:
        print(json.dumps({"machine": m, "kernel": k, "runtime": r, "compile": c}))
    return 0
