"""Sections 1-2 of ``python -m experiments.bench``: the runtime's lockstep step against the same
steps in one process, and the wall time of a whole episode.

``runtime_episode`` runs ``python -m launch`` once (world and agents as processes over
Zenoh on loopback) and times the steps as the intervals between consecutive
``{ns}/world/state`` samples, received by a Zenoh client of this process (``StateClock``,
opened after the launcher is started: never fork with a session open).

``in_process_steps`` is the baseline measured in the same run: the same scenario, seed and
config through the closed loop in one process (``analysis.closedloop.run_episode``: the
world's own ``Stepper``, the agents' own pipeline, no transport), timed the same way, as
the intervals between consecutive steps (the ``Stepper``'s ``on_step`` hook).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from analysis.closedloop import run_episode
from launch import catalog
from protocol.zconfig import free_port


def in_process_steps(plan: catalog.Plan, mode: str, steps: int) -> np.ndarray:
    """(steps - 1,) wall seconds per step of the world + controllers in one process, no transport:
    the intervals between consecutive steps of ``analysis.closedloop.run_episode``."""
    sc = replace(plan.scenario, controller=mode, stop_when_formed=False,
                 duration=steps * plan.scenario.world.dt).with_overrides()
    times: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-baseline-") as tmp:
        run_episode(sc, plan.config, Path(tmp) / "run", on_step=lambda *_: times.append(time.perf_counter()))
    return np.diff(np.asarray(times))


class StateClock:
    """Arrival times of ``{ns}/world/state`` samples (one per world step), drained by a thread."""

    def __init__(self, endpoint: str, namespace: str, deadline: float) -> None:
        from launch.watch import open_watch

        self.times: list[float] = []
        self.node = open_watch([endpoint], deadline, name="bench")
        if self.node is None:
            raise RuntimeError(f"bench: could not connect to {endpoint}")
        self.node.subscribe("state", f"{namespace}/world/state")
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

