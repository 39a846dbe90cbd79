"""``python -m experiments.bench.world_step``: the world's per-step cost at 100 and 1,000 robots, in process.

No Zenoh and no agent processes: the world's own ``Stepper`` runs against an
in-memory link whose agents answer every observation at once with a command
encoded before the run (so the agents' cost is not counted; decoding and
checking the commands is, as it is the world's). The scenario is a hexagonal
lattice (spacing 5 m) with k-nearest sensing (k = 6), the robots placed
uniformly in a box of the lattice's size (``robots.box`` = 2.5·√N m).

Times are CPU seconds of this process (``time.process_time``), not wall
time: on a shared machine the wall time of in-process work mostly measures
the other tenants, the CPU time does not (run with OPENBLAS_NUM_THREADS=1 so
that no BLAS thread pool adds its spinning).
Printed, for each team size (medians over the steps):
    step        the full period of the loop, between consecutive world-state
                publications: sensing graph (once per step), the F (63) test,
                the N observations (built and encoded), the world state, the
                commands decoded and checked, Euler–Maruyama, the per-step
                metrics and the record line;
and a breakdown measured separately on the same state: sensing, F test,
observations, world state, commands, integration, metrics, record; and the
slot assignment of the lattice (once per formation, not per step).
Baseline, in the same run: the same step at 5 robots (the pentagon, complete
sensing); each figure is also given as a ratio to it. ``--before`` adds the
previous O(N²) Python sensing (kept here as the reference) for comparison.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from protocol.codec import decode, encode
from protocol.messages import Command, ObservedNeighbor, Observation, WorldState
from protocol.scenario import FormationSpec, RobotsSpec, Scenario, SensingSpec, WorldSpec
from world import dynamics, formation, metrics, sensing
from world.record import RunWriter
from world.stepping import Stepper


def scenario(n: int, steps: int) -> Scenario:
    """The benchmark scenario of n robots (5: the pentagon with complete sensing)."""
    if n <= 5:
        robots, form, sensing = RobotsSpec(count=n), FormationSpec(shape="polygon"), SensingSpec(graph="complete")
    else:
        robots = RobotsSpec(count=n, box=round(2.5 * math.sqrt(n), 1))
        form = FormationSpec(shape="lattice", lattice="hex", spacing=5.0)
        sensing = SensingSpec(graph="knearest", k=6)
    return Scenario(name="bench-world", seed=1, duration=round(steps * 0.1, 1), robots=robots, formation=form,
                    sensing=sensing, world=WorldSpec(command_timeout=5.0)).with_overrides()   # validated


class InstantLink:
    """Agents that answer every observation at once with a command encoded beforehand."""

    def __init__(self, sc: Scenario, steps: int) -> None:
        ns, n = sc.network.namespace, sc.robots.count
        rng = np.random.default_rng(0)
        self.keys = [f"{ns}/agent/{i}/cmd" for i in range(n)]
        self.cmds = [[encode(Command(i, k, float(w), 0.0, 0.0, 0.0, float(w), 0.0))
                      for i, w in enumerate(rng.uniform(-0.05, 0.05, n))] for k in range(steps + 1)]
        self.queue = [("join", f"{ns}/alive/agent/{i}", None) for i in range(n)]
        self.head = 0
        self.step = 0
        self.state_times: list[float] = []

    def announce(self) -> None:
        pass

    def publish_formation(self, payload: bytes) -> None:
        pass

    def publish_observation(self, i: int, payload: bytes) -> None:
        self.queue.append(("cmd", self.keys[i], self.cmds[self.step][i]))

    def publish_state(self, payload: bytes) -> None:
        self.state_times.append(time.process_time())
        self.step += 1

    def poll(self, timeout: float):
        if self.head < len(self.queue):
            self.head += 1
            return self.queue[self.head - 1]
        return None


def stepper_per_step(sc: Scenario, steps: int) -> np.ndarray:
    """(steps − 1,) CPU seconds per step of the world's loop (between world-state publications)."""
    link = InstantLink(sc, steps)
    with tempfile.TemporaryDirectory(prefix="bench-world-") as tmp, \
            contextlib.redirect_stderr(io.StringIO()):  # the world's log lines
        w = RunWriter(Path(tmp) / "run", "", {})
        st = Stepper(sc, link, w, wait_agents=1.0)
        st.run()
        w.close()
    return np.diff(np.asarray(link.state_times))


def _median(fn, reps: int) -> float:
    out = []
    for _ in range(reps):
        t0 = time.process_time()
        fn()
        out.append(time.process_time() - t0)
    return float(np.median(out))


def _old_neighbor_sets(states: np.ndarray, k: int) -> list[list[int]]:
    """The previous k-nearest sensing (all pairs in Python), the reference for --before."""
    n = len(states)
    d = sensing.distances(states)
    return [sorted(sorted((j for j in range(n) if j != i), key=lambda j: (d[i, j], j))[:k]) for i in range(n)]


def phases(sc: Scenario, reps: int, before: bool) -> dict[str, float]:
    """Median seconds of each part of a step, measured on the initial state."""
    s = dynamics.initial_states(sc)
    n = len(s)
    g = sc.sensing
    out: dict[str, float] = {}
    out["slots"] = _median(lambda: formation.formation_target(sc.formation, s[:, :2]),
                           max(1, min(reps, 3 if n <= 200 else 1)))
    target = formation.formation_target(sc.formation, s[:, :2])
    graph = sensing.neighbor_sets(s, g.graph, g.k, g.radius, g.max_neighbors)
    out["sensing"] = _median(lambda: sensing.neighbor_sets(s, g.graph, g.k, g.radius, g.max_neighbors), reps)
    if before and g.graph == "knearest":
        out["sensing_before"] = _median(lambda: _old_neighbor_sets(s, g.k), max(1, reps // 5))
    eps = sc.eps()
    out["f_test"] = _median(lambda: metrics.team_in_formation(s, target.deltas, graph, eps), reps)

    def observations():
        for i, (own, rows) in enumerate(sensing.observe_all(s, graph)):
            encode(Observation(i, 0, 0.0, own, tuple(ObservedNeighbor(m, (x, y), h, v) for m, x, y, h, v in rows), 0))
    out["observations"] = _median(observations, reps)
    out["world_state"] = _median(lambda: encode(WorldState(0, 0.0, tuple(range(n)),
                                                           tuple(tuple(float(x) for x in r) for r in s))), reps)
    cmds = [encode(Command(i, 0, 0.01, 0.0)) for i in range(n)]
    out["commands"] = _median(lambda: [decode(c, expect=Command) for c in cmds], reps)
    rng = dynamics.noise_rng(0)
    w = sc.world
    zeros = np.zeros(n)
    out["integration"] = _median(lambda: dynamics.step(s, zeros, zeros, w.dt, w.substeps, w.sigma_theta,
                                                       w.sigma_v, rng), reps)
    sm = metrics.StepMetrics()
    sm.set_target(target)
    out["metrics"] = _median(lambda: sm.row(s), reps)
    with tempfile.TemporaryDirectory(prefix="bench-world-") as tmp:
        writer = RunWriter(Path(tmp) / "run", "", {})
        cmd4, app2 = np.zeros((n, 4)), np.zeros((n, 2))
        row = sm.row(s)
        out["record"] = _median(lambda: writer.step(0, 0.0, s, cmd4, app2, [0.5] * n, [], 0, metrics=row), reps)
        writer.close()
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench.world_step", description=__doc__.split("\n\n")[0],
                                epilog="Run it under `nice -n 15` on a shared machine.")
    p.add_argument("--robots", default="100,1000", help="comma-separated team sizes (default 100,1000)")
    p.add_argument("--steps", type=int, default=40, help="steps of the loop per size (default 40)")
    p.add_argument("--reps", type=int, default=15, help="repetitions of each phase (default 15)")
    p.add_argument("--before", action="store_true", help="also time the previous O(N²) Python sensing")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)
    try:
        sizes = [int(x) for x in args.robots.split(",") if x.strip()]
        if not sizes or min(sizes) < 2 or args.steps < 3 or args.reps < 1:
            raise ValueError
    except ValueError:
        print("world_step: --robots takes sizes >= 2 (e.g. 100,1000), --steps >= 3, --reps >= 1",
              file=sys.stderr)
        return 2
    results = {}
    base = float(np.median(stepper_per_step(scenario(5, args.steps), args.steps)))
    for n in sizes:
        print(f"world_step: {n} robots ...", file=sys.stderr, flush=True)
        sc = scenario(n, args.steps)
        step = float(np.median(stepper_per_step(sc, args.steps)))
        base_again = float(np.median(stepper_per_step(scenario(5, args.steps), args.steps)))
        base = min(base, base_again)  # the quieter of the two baseline runs
        results[n] = {"step": step, **phases(sc, args.reps, args.before)}
    if args.json:
        print(json.dumps({"baseline_5_robots_step_s": base,
                          "sizes": {str(n): r for n, r in results.items()}}, indent=2))
        return 0
    names = list(next(iter(results.values())))
    print(f"world per-step CPU cost, in process (medians; baseline: 5 robots, pentagon, {base * 1e3:.3f} ms/step)")
    print(f"{'':16}" + "".join(f"{n:>12} robots" for n in results) + "   ratio to baseline")
    for name in names:
        vals = [results[n][name] for n in results]
        ratios = "  ".join(f"{v / base:8.1f}x" for v in vals)
        label = name + (" (once)" if name == "slots" else "")
        print(f"{label:16}" + "".join(f"{v * 1e3:>15.3f} ms" for v in vals) + f"   {ratios}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
