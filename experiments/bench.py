"""``python -m experiments.bench``: what the distributed runtime costs, measured in one run.

1. **Lockstep transport overhead per step**, 5 agents, ``reference`` (no
   smoother): the per-step wall time of the real runtime (world + 5 agent
   processes over Zenoh on loopback, started by ``python -m launch``) against a
   baseline measured in the same run: the same steps in one process with no
   transport (sensing, the five reference-law commands, Euler–Maruyama, the
   record line), built from the world's and the controller's own functions.
2. **Wall time of a 60 s pentagon episode** with the ``infinite`` controller
   (target ≤ 6 s on 2 cores, ≥ 10× faster than real time), stepping only and
   including process start-up.
3. **Swarms** (``--swarm``; issue 11): at 5, 30 and 100 agents (lattice, k-nearest
   k = 6, infinite, 20 lockstep steps), the start-up (from ``python -m launch`` to
   every liveliness token seen by a client here), the PSS of each agent
   (``psutil`` ``memory_full_info().pss``, sampled at the second step), the
   per-step wall time against the ideal (the agents' compute CPU per step, replayed
   from the record in this process with ``time.process_time``, divided by the
   cores), and the CPU the world and the agents used per step (where the rest
   goes). Baseline in the same run: each agent started by its own ``exec``
   (``--no-zygote``) at 5 and 30 agents.

Per-step wall times of the runtime are the intervals between consecutive
``{ns}/world/state`` samples (one per step), received by a Zenoh client of this
process; it is opened after the launcher is started (never fork with a session open).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from launch import catalog
from protocol.zconfig import free_port


def in_process_steps(plan: catalog.Plan, mode: str, steps: int) -> np.ndarray:
    """(steps,) wall seconds per step of the world + controllers in one process, no transport."""
    from agents.config import from_mapping
    from agents.controller import compute_control
    from agents.view import LocalView, Neighbor
    from world.dynamics import initial_states, noise_rng, step
    from world.formation import formation_matrix
    from world.sensing import neighbor_sets, observe

    from world.record import RunWriter

    sc = plan.scenario
    config = from_mapping(dict(plan.controller_table))
    tmp = tempfile.TemporaryDirectory(prefix="bench-baseline-")
    writer = RunWriter(Path(tmp.name) / "run", "", {})
    states = initial_states(sc)
    deltas, _ = formation_matrix(sc.formation, states[:, :2])
    rng = noise_rng(sc.seed)
    count = len(states)
    out = np.empty(steps)
    for k in range(steps):
        start = time.perf_counter()
        graph = neighbor_sets(states, sc.sensing.graph, sc.sensing.k, sc.sensing.radius)
        omega, accel = np.zeros(count), np.zeros(count)
        commands, compute = np.zeros((count, 4)), np.zeros(count)
        for i in range(count):
            own, rows = observe(states, i, graph[i])
            view = LocalView(own, tuple(Neighbor(m, (rx, ry), rh, vm, float(deltas[i, m]))
                                        for m, rx, ry, rh, vm in rows))
            cmd = compute_control(view, mode, config)
            omega[i], accel[i] = cmd.omega, cmd.accel
            commands[i] = (cmd.omega_ref, cmd.accel_ref, cmd.omega_corr, cmd.accel_corr)
            compute[i] = cmd.compute_ms
        writer.step(k, k * sc.world.dt, states, commands, np.column_stack([omega, accel]),
                    list(compute), [], 0)
        states = step(states, omega, accel, sc.world.dt, sc.world.substeps,
                      sc.world.sigma_theta, sc.world.sigma_v, rng)
        out[k] = time.perf_counter() - start
    writer.close()
    tmp.cleanup()
    return out


class StateClock:
    """Arrival times of ``{ns}/world/state`` samples (one per world step), drained by a thread."""

    def __init__(self, endpoint: str, namespace: str, deadline: float) -> None:
        from launch.watch import open_watch

        self.times: list[float] = []
        self.node = open_watch([endpoint], deadline, name="bench")
        if self.node is None:
            raise RuntimeError(f"bench: could not connect to {endpoint}")
        self.node.subscribe("state", f"{namespace}/world/state", size=4096)
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while self.node.session is not None:
            if self.node.next(0.1) is not None:
                self.times.append(time.perf_counter())

    def close(self) -> None:
        self.node.close()
        self._thread.join(1.0)


def runtime_episode(scenario: str, controller: str, duration: float, seed: int,
                    timeout: float = 300.0) -> dict:
    """Run ``python -m launch`` once; per-step wall times and total wall time."""
    plan = catalog.plan(scenario, controller=controller, duration=duration, seed=seed)
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        out = Path(tmp) / "run"
        argv = [sys.executable, "-m", "launch", scenario, "--controller", controller,
                "--duration", str(duration), "--seed", str(seed), "--stepping", "lockstep",
                "--port", str(port), "--out", str(out), "--quiet"]
        start = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        clock = StateClock(f"tcp/127.0.0.1:{port}", plan.namespace, time.monotonic() + 60.0)
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        finally:
            if proc.poll() is None:
                proc.kill()
            clock.close()
        total = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(f"bench: launch exited {proc.returncode}:\n{stderr[-2000:]}")
        metrics = json.loads((out / "metrics.json").read_text())
    arrivals = np.asarray(clock.times)
    return {"per_step": np.diff(arrivals), "stepping_wall": float(arrivals[-1] - arrivals[0])
            if len(arrivals) > 1 else float("nan"), "total_wall": total,
            "steps": int(metrics.get("completed_steps", len(arrivals))), "metrics": metrics,
            "summary": stdout}



# ----------------------------------------------------------------- swarm (issue 11, points 3-4)
SWARM_SIZES = (5, 30, 100)
SWARM_STEPS = 20


def swarm_scenario(directory: Path, robots: int, steps: int = SWARM_STEPS, seed: int = 1) -> Path:
    """A lattice team of ``robots`` with k-nearest sensing (k = 6 or robots - 1), the
    infinite-horizon controller, ``steps`` lockstep steps; written to ``directory``."""
    k = min(6, robots - 1)
    box = max(10.0, 6.0 * robots ** 0.5)       # room for min_separation 2 m at any size
    path = directory / f"swarm-{robots}.toml"
    path.write_text(f"""name = "swarm-{robots}"
seed = {seed}
duration = {steps * 0.1!r}
stepping = "lockstep"
[robots]
count = {robots}
box = {box!r}
[formation]
shape = "lattice"
spacing = 5.0
[sensing]
graph = "knearest"
k = {k}
[world]
command_timeout = 120.0
[controller]
mode = "infinite"
""", encoding="utf-8")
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
    did, measured without their scheduling and transport)."""
    from agents.config import from_mapping
    from agents.controller import compute_control, warm_up
    from agents.view import LocalView, Neighbor
    from world.formation import formation_matrix
    from world.record import read_record
    from world.sensing import neighbor_sets, observe

    sc = plan.scenario
    config = from_mapping(dict(plan.controller_table))
    warm_up(plan.controller, config)
    record = read_record(run_dir)
    deltas, _ = formation_matrix(sc.formation, record.states[0][:, :2])
    out = []
    for states in record.states[:-1]:
        graph = neighbor_sets(states, sc.sensing.graph, sc.sensing.k, sc.sensing.radius)
        cpu = 0.0
        for i in range(len(states)):
            own, rows = observe(states, i, graph[i])
            view = LocalView(own, tuple(Neighbor(m, (rx, ry), rh, vm, float(deltas[i, m]))
                                        for m, rx, ry, rh, vm in rows))
            t = time.process_time()
            compute_control(view, plan.controller, config)
            cpu += time.process_time() - t
        out.append(cpu)
    return np.asarray(out)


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
          "ideal step = the agents' compute CPU / cores")
    print("  robots  start    up, s  PSS/agent MB (max)  step ms  ideal ms  ratio  "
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
              f"{r['world_cpu_per_step_s']:.3f}, {r['agents_cpu_per_step_s']:.3f} "
              f"({r['compute_cpu_per_step_s']:.3f}), {r['cpu_over_compute']:.2f}  "
              f"{r['load_average_1min']:.0f}{vs}")


def _ms(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q) * 1e3)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="10 s episodes instead of 60 s")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object too")
    p.add_argument("--swarm", action="store_true",
                   help="only the swarm section: start-up, PSS and per-step cost at 5, 30, 100 agents")
    p.add_argument("--sizes", default=",".join(map(str, SWARM_SIZES)), metavar="N,N,...",
                   help="team sizes of the swarm section")
    p.add_argument("--repeats", type=int, default=1, help="episodes per size in the swarm section")
    args = p.parse_args(argv)
    if args.swarm:
        section = swarm_section(tuple(int(x) for x in args.sizes.split(",")), args.repeats)
        print_swarm(section)
        if args.json:
            print(json.dumps(section))
        return 0
    duration = 10.0 if args.quick else 60.0
    steps = int(round(duration / 0.1))

    plan = catalog.plan("pentagon-infinite", controller="reference", seed=args.seed)
    in_process_steps(plan, "reference", 20)  # imports, caches
    base = in_process_steps(plan, "reference", steps)
    ref = runtime_episode("pentagon-infinite", "reference", duration, args.seed)
    rt = ref["per_step"]
    print(f"lockstep, 5 agents, reference, {steps} steps")
    print(f"  in-process baseline (no transport): median {_ms(base, 50):.3f} ms/step, "
          f"p99 {_ms(base, 99):.3f} ms/step")
    print(f"  runtime over zenoh (6 processes):   median {_ms(rt, 50):.3f} ms/step, "
          f"p99 {_ms(rt, 99):.3f} ms/step")
    print(f"  transport overhead:                 median {_ms(rt, 50) - _ms(base, 50):.3f} ms/step, "
          f"p99 {_ms(rt, 99) - _ms(base, 99):.3f} ms/step")

    inf = runtime_episode("pentagon-infinite", "infinite", duration, args.seed)
    target = duration / 10.0
    print(f"pentagon-infinite, {duration:g} s simulated ({inf['steps']} steps), infinite controller")
    print(f"  stepping wall {inf['stepping_wall']:.2f} s (target <= {target:g} s: "
          f"{'met' if inf['stepping_wall'] <= target else 'NOT met'}), "
          f"{duration / inf['stepping_wall']:.1f}x real time; "
          f"median {_ms(inf['per_step'], 50):.2f} ms/step, p99 {_ms(inf['per_step'], 99):.2f} ms/step")
    print(f"  whole launch incl. start-up and shutdown {inf['total_wall']:.2f} s; "
          f"agent compute median {inf['metrics'].get('compute_ms_median')} ms, "
          f"p99 {inf['metrics'].get('compute_ms_p99')} ms")
    if args.json:
        print(json.dumps({
            "baseline_ms_median": _ms(base, 50), "baseline_ms_p99": _ms(base, 99),
            "runtime_ms_median": _ms(rt, 50), "runtime_ms_p99": _ms(rt, 99),
            "episode_stepping_wall_s": inf["stepping_wall"], "episode_total_wall_s": inf["total_wall"],
            "episode_steps": inf["steps"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
