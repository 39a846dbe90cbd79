"""A hundred agents as real processes (forked from the zygote), lockstep, over Zenoh on loopback.

The shipped ``swarm-100`` (100 robots in a hexagonal lattice, k-nearest sensing, k = 6,
the infinite-horizon controller) for 20 lockstep steps: every step completes with every
agent's command (no fallback, no timeout), and the same seed gives a bit-identical record.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.support import free_port, kill_group, launch_argv, pids_with, start, wait_for

ROBOTS = 100
STEPS = 20


def _run(tmp_path, name, scenario):
    port = free_port()
    out = tmp_path / name
    log = tmp_path / f"{name}.log"
    proc = start(launch_argv(scenario, "--port", str(port), "--out", str(out), "--quiet",
                             "--duration", repr(STEPS * 0.1), "--alive-timeout", "120"), log)
    try:
        code = proc.wait(300)
    finally:
        kill_group(proc)
    assert wait_for(lambda: not pids_with(f"tcp/127.0.0.1:{port}"), 10)
    assert code == 0, log.read_text()[-3000:]
    return out


@pytest.fixture(scope="module")
def swarm_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("swarm")
    return _run(tmp, "first", "swarm-100"), _run(tmp, "second", "swarm-100")


def test_a_hundred_agents_complete_every_lockstep_step_with_no_fallback(swarm_runs):
    run = swarm_runs[0]
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["completed"] is True
    assert metrics["completed_steps"] == STEPS
    assert metrics["fallbacks"] == 0 and metrics["timeouts"] == 0
    from world.record import read_record
    record = read_record(run)
    assert record.states.shape[1] == ROBOTS
    steps = [json.loads(line) for line in (run / "trajectory.jsonl").read_text().splitlines()]
    assert all(not r.get("fallback") and None not in r["compute_ms"] for r in steps if not r.get("final"))


def test_a_hundred_agents_rerun_with_the_same_seed_is_bit_identical(swarm_runs):
    from world.record import read_record
    first, second = (read_record(r) for r in swarm_runs)
    assert np.array_equal(first.states, second.states)
    assert np.array_equal(first.commands, second.commands, equal_nan=True)
