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


def _ms(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q) * 1e3)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="10 s episodes instead of 60 s")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object too")
    args = p.parse_args(argv)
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
