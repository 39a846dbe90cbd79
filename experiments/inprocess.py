"""``python -m experiments.inprocess SCENARIO``: one lockstep episode in one process, no Zenoh.

The world's own ``Stepper`` against an in-memory link whose agents are the
agent process's pipeline without the transport: decode the Observation (the
wire bytes the world published), ``agents.wire.view_of`` with the Formation
message in force, ``compute_control`` (falling back to the reference part if
the controller fails, as ``agents/__main__`` does), ``agents.wire.command_of``,
encode. Each agent still computes from
its own observation only; they run one after another, so the wall time is the
sum of the agents' compute. In lockstep the record is the one the distributed
runtime writes for the same scenario and seed (the commands are the same
function of the same observations), except the measured ``compute_ms``.

For runs too large for one machine's process count (e.g. ``swarm-100`` while
100 agent processes start slowly), for checks of the scaling code, and as the
baseline of the runtime's overhead. Writes an ordinary run directory
(``python -m launch plot RUN_DIR`` works on it).
"""

from __future__ import annotations

import argparse
import dataclasses
import contextlib
import io
import json
import signal
import sys
import time
from pathlib import Path

from agents.config import from_mapping
from agents.controller import compute_control, warm_up
from agents.view import ViewError
from agents.wire import command_of, view_of
from launch import catalog
from protocol.codec import decode, encode
from protocol.messages import Formation, Observation
from protocol.scenario import dump_scenario
from world.record import RunWriter
from world.stepping import Stepper


class InProcessAgents:
    """A link double: every observation is answered by that robot's controller, in process."""

    def __init__(self, plan: catalog.Plan, progress=None) -> None:
        sc = plan.scenario
        self.ns, self.n = sc.network.namespace, sc.robots.count
        self.mode = plan.controller
        self.config = from_mapping(dict(plan.controller_table))
        self.queue = [("join", f"{self.ns}/alive/agent/{i}", None) for i in range(self.n)]
        self.head = 0
        self.formation: Formation | None = None
        self.failures = 0
        self.progress = progress

    def announce(self) -> None:
        pass

    def publish_formation(self, payload: bytes) -> None:
        self.formation = decode(payload, expect=Formation)

    def publish_state(self, payload: bytes) -> None:
        if self.progress is not None:
            self.progress()

    def publish_observation(self, i: int, payload: bytes) -> None:
        obs = decode(payload, expect=Observation)
        f = self.formation
        config = self.config if f.use_reference == self.config.use_reference else \
            self.config.replace(use_reference=f.use_reference)
        view = view_of(obs, f)
        try:
            result = compute_control(view, self.mode, config)
        except (ViewError, FloatingPointError, ValueError, ArithmeticError):
            self.failures += 1
            result = compute_control(view, "reference", config)
        msg = command_of(i, obs.step, result)
        self.queue.append(("cmd", f"{self.ns}/agent/{i}/cmd", encode(msg)))

    def poll(self, timeout: float):
        if self.head < len(self.queue):
            self.head += 1
            return self.queue[self.head - 1]
        return None


def run_episode(plan: catalog.Plan, out: Path, quiet: bool = True) -> dict:
    """Run one episode of the plan into ``out``; returns its metrics."""
    sc = plan.scenario
    if sc.stepping != "lockstep":
        raise catalog.ScenarioError("stepping: the in-process runner is lockstep only")
    warm_up(plan.controller, from_mapping(dict(plan.controller_table)))
    bar = None
    try:
        from tqdm import tqdm
        bar = tqdm(total=sc.steps + 1, desc=f"{sc.name} {plan.controller} seed {sc.seed}", unit="step",
                   disable=quiet, file=sys.stderr)
    except ImportError:  # pragma: no cover - tqdm is a dependency of the experiments
        pass
    link = InProcessAgents(plan, progress=bar.update if bar is not None else None)
    writer = RunWriter(out, dump_scenario(sc), {"seed": sc.seed, "runner": "experiments.inprocess"})
    start = time.perf_counter()
    try:
        stepper = Stepper(sc, link, writer, wait_agents=1.0)
        previous = {sig: signal.signal(sig, lambda *_: stepper.stop()) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:  # a signal ends the episode after the step in flight, metrics written (completed = false)
            with contextlib.redirect_stderr(io.StringIO()) if quiet else contextlib.nullcontext():
                completed = stepper.run()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        m = stepper.metrics(completed)
        m["wall_s"] = time.perf_counter() - start
        m["controller_failures"] = link.failures
        writer.metrics(m)
    finally:
        writer.close()
        if bar is not None:
            bar.close()
    return m


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.inprocess", description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", help="a TOML file or a shipped scenario's name (e.g. swarm-100)")
    p.add_argument("--controller", choices=catalog.CONTROLLERS, help="override the scenario's controller")
    p.add_argument("--seed", type=int, help="override the scenario's seed")
    p.add_argument("--duration", type=float, help="override the duration, s")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override a [controller] value (agents.config field), e.g. lam=1; repeatable")
    p.add_argument("--out", help="run directory (default runs/<scenario>-<controller>-seed<N>-inprocess)")
    p.add_argument("--progress", action="store_true", help="a progress bar on stderr")
    args = p.parse_args(argv)
    try:
        plan = catalog.with_params(catalog.plan(args.scenario, seed=args.seed, duration=args.duration,
                                                controller=args.controller), args.param)
        plan = dataclasses.replace(plan, scenario=dataclasses.replace(
            plan.scenario, controller_params=dict(plan.controller_table)))  # recorded as run
    except catalog.ScenarioError as exc:
        print(f"inprocess: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or f"runs/{plan.name}-{plan.controller}-seed{plan.seed}-inprocess")
    m = run_episode(plan, out, quiet=not args.progress)
    keys = ("completed", "completed_steps", "time_to_formation", "time_to_neighbors", "time_to_shape",
            "formation_error_final", "neighbor_error_final", "shape_error_final", "min_distance", "collisions",
            "fallbacks", "controller_failures", "compute_ms_median", "wall_s")
    print(json.dumps({k: m.get(k) for k in keys}))
    print(f"run directory: {out}\nnext: python -m launch plot {out}")
    return 0 if m.get("completed") else 1


if __name__ == "__main__":
    raise SystemExit(main())
