"""Agent processes with a world over real Zenoh sessions: the run, formation changes, bad input."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from tests.support import REPO as ROOT, agent, free_port, procs, summary, world, write_scenario  # noqa: F401
from world.record import read_record


def test_agent_help_and_config_errors_name_the_field(tmp_path):
    out = subprocess.run([sys.executable, "-m", "agents", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0
    for flag in ("--id", "--scenario", "--controller", "--param", "--connect", "--namespace"):
        assert flag in out.stdout
    bad = subprocess.run([sys.executable, "-m", "agents", "--id", "0", "--param", "lam=-1"], cwd=ROOT,
                         capture_output=True, text=True)
    assert bad.returncode == 1 and "lam" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "agents", "--id", "0", "--param", "warp=9"], cwd=ROOT,
                         capture_output=True, text=True)
    assert bad.returncode == 1 and "warp" in bad.stderr


def test_world_and_two_reference_agents_complete_in_lockstep_and_follow_a_formation_change(procs, tmp_path):
    port = free_port()
    sc = write_scenario(tmp_path, port, """
        [[events]]
        t = 1.0
        formation = { shape = "line", spacing = 4.0, use_reference = false, slots = "by_id" }
    """, duration=2.0)
    a0, a1 = agent(procs, 0, sc), agent(procs, 1, sc)
    w = world(procs, sc, tmp_path / "run", "--wait-agents", "60")
    assert w.wait(90) == 0, procs.text("world")
    rec = read_record(tmp_path / "run")
    assert rec.completed_steps == 20 and rec.has_final
    assert not rec.fallback.any() and rec.metrics["fallbacks"] == 0 and rec.metrics["rejected_total"] == 0
    assert rec.metrics["completed"] is True and np.isfinite(rec.compute_ms[:-1]).all()
    # reference law before the change, none after it (use_reference = false in the event)
    assert np.abs(rec.commands[:10, :, 0]).max() > 0
    assert np.all(rec.commands[10:20, :, :2] == 0)
    assert rec.formation_version.tolist() == [0] * 10 + [1] * 11
    assert rec.deltas[-1, 0, 1] == 4.0
    assert set(rec.formations) == {0, 1}
    s = summary(procs)
    assert s["completed_steps"] == 20
    for p, i in ((a0, 0), (a1, 1)):
        assert p.poll() is None  # agents outlive the world, waiting for the next one
        p.send_signal(signal.SIGTERM)
        assert p.wait(15) == 0
        stats = json.loads(procs.text(f"agent{i}", "out").strip().splitlines()[-1])
        assert stats["commands"] == 20 and stats["rejected"] == {}


BAD_PUBLISHER = r"""
import sys, time, math, msgpack, zenoh
sys.path.insert(0, {root!r})
from protocol.zconfig import build_config
from protocol.keys import Keys
from protocol.codec import encode, MAX_PAYLOAD_BYTES
from protocol.messages import Command
k = Keys({ns!r})
from protocol.messages import Observation
def variants(message, field):
    good = msgpack.unpackb(encode(message))
    def variant(**ch):
        b = dict(good); b.update(ch); return msgpack.packb(b)
    return [b"\xc1\x00garbage", variant(schema=99), variant(kind="teleport"),
            variant(**{{field: "fast"}}), variant(**{{field: math.nan}}),
            b"\x00" * (MAX_PAYLOAD_BYTES + 10)]
to_world = variants(Command(0, 0, 0.0, 0.0), "accel")
to_agent = variants(Observation(0, 0, 0.0, 1.0), "own_speed")
with zenoh.open(build_config(connect=[{ep!r}, {agent_ep!r}], lease_ms=1000)) as s:
    for key in (k.alive_world, k.alive_agent(0)):
        live = s.liveliness().declare_subscriber(key, zenoh.handlers.FifoChannel(8), history=True)
        live.recv()
    time.sleep(0.3)
    # congestion control BLOCK, as the runtime's own publishers: zenoh's default DROP gives
    # up on a message after ~1 ms without room, and on a loaded machine it lost the
    # fragmented 256 kB one (CI, 2026-12-18: 'oversized' never reached the world)
    def put(key, payload):
        s.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
    for w, a in zip(to_world, to_agent):
        put(k.cmd(0), w)       # at the world
        put(k.obs(0), a)       # at agent 0
    put(k.cmd(9), encode(Command(9, 0, 0.0, 0.0)))          # unknown agent
    put(k.cmd(1), encode(Command(0, 0, 0.0, 0.0)))          # id mismatch
    put(k.cmd(0), encode(Command(0, 5, 0.0, 0.0)))          # before the run: stale
    put("{ns}/agent/x/cmd", encode(Command(0, 0, 0.0, 0.0)))  # a key that names no agent
    time.sleep(0.5)
    print("sent", flush=True)
"""


def test_bad_input_from_another_process_is_rejected_counted_and_survived(procs, tmp_path):
    port = free_port()
    sc = write_scenario(tmp_path, port, duration=1.0)
    ns, ep = f"t{port}", f"tcp/127.0.0.1:{port}"
    w = world(procs, sc, tmp_path / "run", "--wait-agents", "60")
    agent_port = free_port()
    a0 = agent(procs, 0, sc, "--listen", f"tcp/127.0.0.1:{agent_port}")
    pub = procs.start("bad", "-c", BAD_PUBLISHER.format(root=str(ROOT), ns=ns, ep=ep,
                                                      agent_ep=f"tcp/127.0.0.1:{agent_port}"))
    assert pub.wait(60) == 0, procs.text("bad")
    assert w.poll() is None and a0.poll() is None  # both still running
    agent(procs, 1, sc)  # now the run can start
    assert w.wait(90) == 0, procs.text("world")
    rec = read_record(tmp_path / "run")
    counted = rec.metrics["rejected"]
    for reason in ("malformed", "schema", "kind", "field", "non_finite", "oversized", "unknown_agent",
                   "id_mismatch", "stale_step", "bad_key"):
        assert counted.get(reason) == 1, (reason, counted)
    rejected = [e for e in rec.events if e["kind"] == "rejected"]
    assert {e["reason"] for e in rejected} == set(counted)
    assert all(e["detail"] for e in rejected)
    assert rec.completed_steps == 10 and not rec.fallback.any()
    a0.send_signal(signal.SIGTERM)
    assert a0.wait(15) == 0
    stats = json.loads(procs.text("agent0", "out").strip().splitlines()[-1])
    assert stats["rejected"] == {r: 1 for r in ("malformed", "schema", "kind", "field", "non_finite",
                                                 "oversized")}
    assert stats["commands"] == 10
    err = procs.text("agent0")
    assert "rejected (non_finite): observation: observation.own_speed: must be finite" in err


def realtime_run(procs, tmp_path):
    """Two reference agents and a real-time world for 15 periods; the record."""
    port = free_port()
    sc = write_scenario(tmp_path, port, duration=1.5, body='')
    sc.write_text(sc.read_text().replace('name = "t"', 'name = "t"\nstepping = "realtime"'))
    agent(procs, 0, sc), agent(procs, 1, sc)
    w = world(procs, sc, tmp_path / "run", "--wait-agents", "60")
    assert w.wait(90) == 0, procs.text("world")
    return read_record(tmp_path / "run")


def test_realtime_run_steps_on_the_wall_clock_with_the_newest_commands(procs, tmp_path):
    rec = realtime_run(procs, tmp_path)
    assert rec.completed_steps == 15 and rec.metrics["stepping"] == "realtime"
    started = next(e["wall"] for e in rec.events if e["kind"] == "stop") - \
        next(e["wall"] for e in rec.events if e["kind"] == "join" and e["agent"] == max(
            ev["agent"] for ev in rec.events if ev["kind"] == "join"))
    assert started >= 1.4  # 15 periods of 0.1 s on the wall clock
    # agents' commands drive the robots (how many steps make their deadline depends on the
    # machine's load: bounded in the slow stage, test_realtime_deadlines_hold_on_an_idle_machine)
    assert not rec.fallback[1:-1].all()
    assert {e["agent"] for e in rec.events if e["kind"] == "join"} == {0, 1}


@pytest.mark.slow
def test_realtime_deadlines_hold_on_an_idle_machine(procs, tmp_path):
    rec = realtime_run(procs, tmp_path)
    # after the first period every robot runs on an agent's command, not the fallback
    assert rec.fallback[2:-1].sum() <= 2
    assert rec.metrics["deadline_misses"] <= 8
