"""``python -m experiments.bench --swarm``: at 5, 30 and 100 agents
(lattice, k-nearest k = 6, infinite, 20 lockstep steps), the start-up (from ``python -m
launch`` to every liveliness token seen by a client here), the PSS of each agent (``psutil``
``memory_full_info().pss``, sampled at the second step), the per-step wall time against the
ideal (the agents' compute CPU per step divided by the cores) measured two ways: replayed
from the record in this process after the run (``compute_cpu_per_step``) and in the run
(each agent's own ``time.thread_time`` around its controller calls, printed in its exit line),
and the CPU the world and the agents used per step. Baseline in the same run: each agent
started by its own ``exec`` (``--no-zygote``) at 5 and 30 agents.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from launch import catalog
from protocol.scenario import FormationSpec, RobotsSpec, Scenario, SensingSpec, WorldSpec, dump_scenario
from protocol.zconfig import free_port

from .runtime import StateClock

SWARM_SIZES = (5, 30, 100)
SWARM_STEPS = 20


def swarm_scenario(directory: Path, robots: int, steps: int = SWARM_STEPS, seed: int = 1) -> Path:
    """A lattice team of ``robots`` with k-nearest sensing (k = 6 or robots - 1), the
    infinite-horizon controller, ``steps`` lockstep steps; written to ``directory``."""
    box = max(10.0, 6.0 * robots ** 0.5)       # room for min_separation 2 m at any size
    sc = Scenario(name=f"swarm-{robots}", seed=seed, duration=steps * 0.1, stepping="lockstep",
                  controller="infinite", robots=RobotsSpec(count=robots, box=box),
                  formation=FormationSpec(shape="lattice", spacing=5.0),
                  sensing=SensingSpec(graph="knearest", k=min(6, robots - 1)),
                  world=WorldSpec(command_timeout=120.0))
    path = directory / f"swarm-{robots}.toml"
    path.write_text(dump_scenario(sc.with_overrides()), encoding="utf-8")   # validated
    return path


def _run_processes(port: int):
    """psutil processes of the run on ``port``: (world, agents, zygote or None)."""
    import psutil

    marker = f"127.0.0.1:{port}"
    world, agents = None, []
    for p in psutil.process_iter(["cmdline"]):
        cmd = p.info["cmdline"] or []
        text = " ".join(cmd)
        if marker not in text:
            continue
        if "agents" in cmd[:5] and "--id" in cmd:
            agents.append(p)
        elif "world" in cmd[:5]:
            world = p
    zygote = None
    if agents:
        try:
            parent = agents[0].parent()
            if parent is not None and "launch.zygote" in " ".join(parent.cmdline()):
                zygote = parent
        except psutil.Error:
            pass
    return world, agents, zygote


def _cpu(procs) -> float:
    import psutil

    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def compute_cpu_per_step(run_dir: Path, plan: catalog.Plan) -> np.ndarray:
    """(K,) CPU seconds of all agents' controller calls per recorded step, replayed in this
    process on the record's states (``time.process_time`` per call: the work the run's agents
    did, measured without their scheduling and transport). Each robot's view of a recorded
    state is ``analysis.closedloop.local_view`` (the world's sensing graph, the wire's
    Observation, the agent's view), with the formation the world assigned at the start."""
    from agents.controller import compute_control, warm_up
    from analysis.closedloop import formation_of, local_view
    from world.formation import formation_matrix
    from world.record import read_record
    from world.sensing import neighbor_sets

    sc = plan.scenario
    config = plan.config
    warm_up(plan.controller, config)
    record = read_record(run_dir)
    deltas, _ = formation_matrix(sc.formation, record.states[0][:, :2])
    formation = formation_of(deltas)
    out = []
    for states in record.states[:-1]:
        graph = neighbor_sets(states, sc.sensing.graph, sc.sensing.k, sc.sensing.radius)
        cpu = 0.0
        for i in range(len(states)):
            view = local_view(states, i, graph[i], formation)
            t = time.process_time()
            compute_control(view, plan.controller, config)
            cpu += time.process_time() - t
        out.append(cpu)
    return np.asarray(out)


def inrun_compute_cpu_per_step(run_dir: Path) -> float | None:
    """CPU seconds per step of all agents' controller calls as the agents measured them in the
    run (``time.thread_time`` around each ``compute_control``; each agent prints the mean in
    its exit line, kept in RUN_DIR/logs/agent-N.log); None if an agent's line is missing."""
    total = 0.0
    logs = sorted((run_dir / "logs").glob("agent-*.log"))
    for path in logs:
        stats = None
        for line in path.read_text(encoding="utf-8").splitlines():
            if line.startswith("{") and "compute_cpu_ms_mean" in line:
                stats = json.loads(line)
        if stats is None or stats["compute_cpu_ms_mean"] is None:
            return None
        total += stats["compute_cpu_ms_mean"] / 1e3
    return total if logs else None


def swarm_episode(scenario: Path, robots: int, zygote: bool = True, timeout: float = 600.0) -> dict:
    """One ``python -m launch`` of ``scenario``: start-up (launch to every token seen here),
    PSS per agent (psutil ``memory_full_info().pss``, sampled at the second step), per-step
    wall times, the CPU the world and the agents used per step, and the record's directory."""
    from launch.watch import AliveWatch, open_watch

    plan = catalog.plan(str(scenario))
    port = free_port()
    tmp = tempfile.mkdtemp(prefix="bench-swarm-")
    out = Path(tmp) / "run"
    argv = [sys.executable, "-m", "launch", str(scenario), "--port", str(port), "--out", str(out),
            "--quiet", "--alive-timeout", str(timeout)] + ([] if zygote else ["--no-zygote"])
    start = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    clock = node = None
    result: dict = {"robots": robots, "zygote": zygote}
    try:
        # both clients open while the run starts (a short run may be over before the tokens are seen)
        clock = StateClock(f"tcp/127.0.0.1:{port}", plan.namespace, time.monotonic() + timeout)
        node = open_watch([f"tcp/127.0.0.1:{port}"], time.monotonic() + timeout, name="bench-alive")
        if node is None:
            raise RuntimeError("bench: could not connect to the world")
        watch = AliveWatch(node, plan.namespace)
        deadline = time.monotonic() + timeout
        while len(watch.snapshot()[1]) < robots + 1:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"bench: not all up ({len(watch.snapshot()[1])}/{robots + 1})")
            watch.wait_change(0.05)
        result["startup_s"] = time.perf_counter() - start
        node.close()
        node = None
        steps = int(round(plan.duration / plan.scenario.world.dt))
        while len(clock.times) < 2 and proc.poll() is None:
            time.sleep(0.01)
        world, agents, zyg = _run_processes(port)
        cpu0 = (_cpu([world] if world else []), _cpu(agents), len(clock.times))
        pss = []
        for p in agents:
            try:
                pss.append(p.memory_full_info().pss / 2 ** 20)
            except Exception:
                pass
        result["pss_mb"] = pss
        result["world_pss_mb"] = world.memory_full_info().pss / 2 ** 20 if world else None
        result["zygote_pss_mb"] = zyg.memory_full_info().pss / 2 ** 20 if zyg else None
        while len(clock.times) < steps - 2 and proc.poll() is None:
            time.sleep(0.01)
        cpu1 = (_cpu([world] if world else []), _cpu(agents), len(clock.times))
        n = cpu1[2] - cpu0[2]
        alive = all(p.is_running() for p in agents + ([world] if world else []))
        result["world_cpu_per_step_s"] = (cpu1[0] - cpu0[0]) / n if n > 0 and alive else float("nan")
        result["agents_cpu_per_step_s"] = (cpu1[1] - cpu0[1]) / n if n > 0 and alive else float("nan")
        proc.communicate(timeout=timeout)
    finally:
        if node is not None:
            node.close()
        if clock is not None:
            clock.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"bench: launch exited {proc.returncode}")
    result["per_step_s"] = np.diff(np.asarray(clock.times))
    result["metrics"] = json.loads((out / "metrics.json").read_text())
    result["run_dir"] = out
    return result


def swarm_section(sizes=SWARM_SIZES, repeats: int = 1, exec_baseline: tuple[int, ...] = (5, 30),
                  cores: int | None = None) -> dict:
    """Start-up, PSS and per-step cost at each team size (medians over ``repeats``), with the
    exec-per-agent start-up and PSS (``--no-zygote``) at ``exec_baseline`` sizes as the baseline
    measured in the same run, and the ideal per-step time: the agents' compute CPU / cores."""
    import os
    import shutil

    cores = cores or os.cpu_count() or 1
    tmp = Path(tempfile.mkdtemp(prefix="bench-swarm-scenarios-"))
    rows = []
    for n in sizes:
        scenario = swarm_scenario(tmp, n)
        plan = catalog.plan(str(scenario))
        for zygote in (True, False):
            if not zygote and n not in exec_baseline:
                continue
            eps = [swarm_episode(scenario, n, zygote) for _ in range(repeats)]
            row = {"robots": n, "zygote": zygote,
                   "startup_s": float(np.median([e["startup_s"] for e in eps])),
                   "pss_mb_median": float(np.median(np.concatenate([e["pss_mb"] for e in eps]))),
                   "pss_mb_max": float(np.max(np.concatenate([e["pss_mb"] for e in eps]))),
                   "world_pss_mb": eps[0]["world_pss_mb"], "zygote_pss_mb": eps[0]["zygote_pss_mb"],
                   "step_s_median": float(np.median(np.concatenate([e["per_step_s"] for e in eps]))),
                   "world_cpu_per_step_s": float(np.median([e["world_cpu_per_step_s"] for e in eps])),
                   "agents_cpu_per_step_s": float(np.median([e["agents_cpu_per_step_s"] for e in eps]))}
            compute = compute_cpu_per_step(eps[0]["run_dir"], plan)
            row["compute_cpu_per_step_s"] = float(np.median(compute))
            row["ideal_step_s"] = row["compute_cpu_per_step_s"] / cores
            row["step_over_ideal"] = row["step_s_median"] / row["ideal_step_s"]
            inrun = [inrun_compute_cpu_per_step(e["run_dir"]) for e in eps]
            row["inrun_compute_cpu_per_step_s"] = float(np.median(inrun)) if None not in inrun else None
            row["step_over_inrun_ideal"] = (row["step_s_median"] * cores / row["inrun_compute_cpu_per_step_s"]
                                            if row["inrun_compute_cpu_per_step_s"] else None)
            # load-independent: all the CPU the run's processes spent per step over the compute
            row["cpu_over_compute"] = ((row["world_cpu_per_step_s"] + row["agents_cpu_per_step_s"])
                                       / row["compute_cpu_per_step_s"])
            row["load_average_1min"] = os.getloadavg()[0]
            row["fallbacks"] = sum(int(e["metrics"].get("fallbacks") or 0) for e in eps)
            rows.append(row)
            for e in eps:
                shutil.rmtree(e["run_dir"].parent, ignore_errors=True)
    shutil.rmtree(tmp, ignore_errors=True)
    return {"cores": cores, "rows": rows}


def print_swarm(section: dict) -> None:
    print(f"swarm: lattice, k-nearest (k = 6), infinite, lockstep, {SWARM_STEPS} steps, "
          f"{section['cores']} cores; start-up = launch to every token; PSS per agent; "
          "ideal step = the agents' compute CPU / cores: replayed here after the run (hot, one "
          "process), and in-run (each agent's own thread CPU of its controller calls, same moments)")
    print("  robots  start    up, s  PSS/agent MB (max)  step ms  ideal ms  ratio  in-run ideal ms  ratio  "
          "CPU/step s: world, agents (compute), all/compute  load")
    by = {(r["robots"], r["zygote"]): r for r in section["rows"]}
    for r in section["rows"]:
        base = by.get((r["robots"], False))
        vs = "" if not r["zygote"] or base is None else \
            f"  [exec: {base['startup_s'] / r['startup_s']:.1f}x slower up, " \
            f"{base['pss_mb_median'] / r['pss_mb_median']:.1f}x PSS]"
        print(f"  {r['robots']:>6}  {'zygote' if r['zygote'] else 'exec':<6} {r['startup_s']:>7.1f}  "
              f"{r['pss_mb_median']:>9.1f} ({r['pss_mb_max']:.1f})  {r['step_s_median'] * 1e3:>8.1f}  "
              f"{r['ideal_step_s'] * 1e3:>8.1f}  {r['step_over_ideal']:>5.2f}  "
              f"{_or_dash(r['inrun_compute_cpu_per_step_s'], 1e3 / section['cores'], 15, 1)}  "
              f"{_or_dash(r['step_over_inrun_ideal'], 1.0, 5, 2)}  "
              f"{r['world_cpu_per_step_s']:.3f}, {r['agents_cpu_per_step_s']:.3f} "
              f"({r['compute_cpu_per_step_s']:.3f}), {r['cpu_over_compute']:.2f}  "
              f"{r['load_average_1min']:.0f}{vs}")


def _or_dash(x: float | None, scale: float, width: int, digits: int) -> str:
    return f"{'-':>{width}}" if x is None else f"{x * scale:>{width}.{digits}f}"


