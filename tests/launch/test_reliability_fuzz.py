"""Hostile input during a lockstep run: a fuzzing peer on every subscribed key (tests/peers/fuzz_peer.py).

The world and three reference agents run as real processes over Zenoh on
127.0.0.1; the agents also listen so that the fuzzing peer reaches their
subscriptions directly. Nothing crashes, every payload sent is counted as a
rejection on the receiving side (world metrics and events, agent stats), and
the trajectory is bit-identical to the same seed without the fuzzer.
"""

from __future__ import annotations

import json
import signal
import sys

import pytest

from protocol.scenario import WorldSpec
from tests.support import REPO as ROOT, agent, free_port, procs, world, write_scenario  # noqa: F401
from world.record import read_record

ROBOTS = 3
EVENTS_FIRST = 200  # world.stepping.EVENTS_FIRST
FUZZ_RATE = 1500.0  # payloads per second at most (the fuzzer's --rate)
DT = WorldSpec().dt  # write_scenario sets no [world] dt


def pace_for(steps: int, count: int) -> float:
    """The world's --pace that makes a run of ``steps`` last at least twice the fuzzer's
    ``count / FUZZ_RATE`` seconds, plus 2 s, on any machine. The fuzzer must finish while the
    run goes on; on a fast machine 4,000 reference steps took less than 10,000 payloads do."""
    return steps * DT / (2 * count / FUZZ_RATE + 2.0)


def _run(procs, tmp, name: str, steps: int, pace: float, fuzz: int | None = None):
    """One lockstep run at ``pace`` (the world's --pace); returns (record, agent stats by id,
    fuzz report or None)."""
    port = free_port()
    sc = write_scenario(tmp, port, "[world]\ncommand_timeout = 20.0\n", count=ROBOTS,
                        duration=steps / 10, name=name)
    agent_eps = [f"tcp/127.0.0.1:{free_port()}" for _ in range(ROBOTS)]
    run_dir = tmp / name
    w = world(procs, sc, run_dir, "--wait-agents", "60", "--pace", str(pace), name=f"{name}-world")
    agents = []

    def start_agent(i):
        p = agent(procs, i, sc, "--controller", "reference", "--listen", agent_eps[i])
        agents.append(p)

    for i in range(ROBOTS - 1):
        start_agent(i)
    fuzzer = None
    if fuzz is not None:
        fuzzer = procs.start(f"{name}-fuzz", "-m", "tests.peers.fuzz_peer", "--namespace", f"t{port}",
                             "--robots", str(ROBOTS), "--count", str(fuzz), "--rate", str(FUZZ_RATE),
                             "--report", str(tmp / f"{name}-fuzz.json"),
                             "--connect", f"tcp/127.0.0.1:{port}",
                             *[a for ep in agent_eps for a in ("--connect", ep)])
        # the world waits for every agent before step 0: the last one starts once the fuzzer is ready
        procs.wait_for_text(f"{name}-fuzz", "fuzz: ready", timeout=60)
    start_agent(ROBOTS - 1)
    assert w.wait(600) == 0, procs.text(f"{name}-world")[-3000:]
    report = None
    if fuzzer is not None:
        assert fuzzer.wait(60) == 0, procs.text(f"{name}-fuzz")[-3000:]
        report = json.loads((tmp / f"{name}-fuzz.json").read_text())
    stats = {}
    for i, p in enumerate(agents):
        assert p.poll() is None, f"agent {i} died: {procs.text(f'agent{i}')[-2000:]}"
        p.send_signal(signal.SIGTERM)
        assert p.wait(20) == 0
        stats[i] = json.loads((tmp / f"agent{i}.out").read_text().strip().splitlines()[-1])
        # procs names files by the start() name: keep each run's agent output apart
        (tmp / f"agent{i}.out").rename(tmp / f"{name}-agent{i}.out")
        (tmp / f"agent{i}.err").rename(tmp / f"{name}-agent{i}.err")
    return read_record(run_dir), stats, report


def _rows(run_dir):
    return [json.loads(line) for line in (run_dir / "trajectory.jsonl").read_text().splitlines()]


def check_fuzzed_run(procs, tmp, steps: int, count: int) -> dict:
    pace = pace_for(steps, count)     # both runs: pacing only sleeps, so the trajectories compare
    clean, clean_stats, _ = _run(procs, tmp, "clean", steps, pace)
    fuzzed, stats, report = _run(procs, tmp, "fuzzed", steps, pace, fuzz=count)
    assert report["total"] >= count
    assert report["last_step"] is not None and report["last_step"] < steps - 1, \
        f"the fuzzer must finish while the run goes on: {report}"
    # every payload on a world-subscribed key is counted once, by reason
    world_rejected = fuzzed.metrics["rejected"]
    assert sum(world_rejected.values()) == report["sent"]["cmd"], (world_rejected, report)
    assert clean.metrics["rejected"] == {}
    events = [e for e in fuzzed.events if e["kind"] == "rejected"]
    for reason, n in world_rejected.items():
        assert sum(e["reason"] == reason for e in events) == min(n, EVENTS_FIRST), reason
    # every payload on an agent's observation key, and on the formation, by that agent
    for i in range(ROBOTS):
        expected = report["sent"].get(f"obs/{i}", 0) + report["sent"].get("formation", 0)
        assert sum(stats[i]["rejected"].values()) == expected, (i, stats[i], report)
        assert stats[i]["commands"] == clean_stats[i]["commands"] == steps
        assert clean_stats[i]["rejected"] == {}
    # no step lost, nothing applied from the fuzzer
    assert fuzzed.completed_steps == clean.completed_steps == steps
    assert not fuzzed.fallback.any()
    a, b = _rows(tmp / "clean"), _rows(tmp / "fuzzed")
    assert [r["states"] for r in a] == [r["states"] for r in b]
    assert [r.get("commands") for r in a] == [r.get("commands") for r in b]
    unknown_tokens = [e for e in fuzzed.events if e["kind"] == "unknown_token"]
    assert len(unknown_tokens) >= 1
    figures = {"payloads": report["total"], "forgeries_skipped": report["forgeries_skipped"],
               "world_rejected": world_rejected,
               "agent_rejected": {i: stats[i]["rejected"] for i in stats},
               "tokens": report["tokens"], "queries": report["queries"], "steps": steps,
               "seconds": report["seconds"]}
    print("FUZZ", json.dumps(figures), file=sys.stderr)
    (tmp / "figures.json").write_text(json.dumps(figures))
    return figures


def test_fuzzed_payloads_on_every_subscribed_key_are_rejected_counted_and_change_nothing(procs, tmp_path):
    check_fuzzed_run(procs, tmp_path, steps=800, count=1500)


@pytest.mark.slow
def test_ten_thousand_fuzzed_payloads_during_a_lockstep_run(procs, tmp_path):
    check_fuzzed_run(procs, tmp_path, steps=4000, count=10_000)
