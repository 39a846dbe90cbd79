"""The world as a real process over real Zenoh sessions on 127.0.0.1 (multicast off).

Its helpers (a scenario file, the processes of one test) are in tests/support.py.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from tests.support import REPO as ROOT, agent, free_port, procs, summary, world, write_scenario  # noqa: F401
from world.record import read_record


def test_world_help_names_every_flag():
    out = subprocess.run([sys.executable, "-m", "world", "--help"], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0
    for flag in ("--scenario", "--seed", "--out", "--duration", "--stepping", "--listen", "--connect",
                 "--namespace", "--wait-agents", "--controller"):
        assert flag in out.stdout


def test_invalid_scenario_exits_1_naming_the_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[robots]\nspeed = -1.0\n")
    out = subprocess.run([sys.executable, "-m", "world", "--scenario", str(bad)], cwd=ROOT,
                         capture_output=True, text=True)
    assert out.returncode == 1 and "robots.speed" in out.stderr


def test_missing_agents_get_the_coast_fallback_and_it_is_recorded(procs, tmp_path):
    port = free_port()
    sc = write_scenario(tmp_path, port, duration=1.0)
    w = world(procs, sc, tmp_path / "run", "--wait-agents", "0.5")
    assert w.wait(30) == 0
    rec = read_record(tmp_path / "run")
    assert rec.completed_steps == 10 and rec.has_final
    assert rec.fallback[:-1].all()
    assert rec.metrics["fallbacks"] == 20 and rec.metrics["completed"] is True
    assert (rec.applied[:-1] == 0).all()
    kinds = {e["kind"] for e in rec.events}
    assert {"start", "formation", "start_incomplete", "fallback", "stop"} <= kinds
    fb = next(e for e in rec.events if e["kind"] == "fallback")
    assert fb["reasons"] == {"0": "not_alive", "1": "not_alive"} and fb["command"] == [0.0, 0.0]
    s = summary(procs)
    assert s["completed"] is True and s["run_dir"] == str(tmp_path / "run")
    assert procs.text("world", "out").strip().splitlines()[-1] == str(tmp_path / "run")


FAKE_AGENTS = """
import sys, time, zenoh
sys.path.insert(0, {root!r})
from protocol.zconfig import build_config
from protocol.keys import Keys
k = Keys({ns!r})
with zenoh.open(build_config(connect=[{ep!r}], lease_ms=1000)) as s:
    tokens = [s.liveliness().declare_token(k.alive_agent(i)) for i in (0, 1)]
    print("alive", flush=True)
    time.sleep(60)
"""


def test_an_alive_agent_that_never_answers_times_out_into_the_fallback(procs, tmp_path):
    port = free_port()
    sc = write_scenario(tmp_path, port, "[world]\ncommand_timeout = 0.2\n", duration=0.3)
    w = world(procs, sc, tmp_path / "run", "--wait-agents", "20")
    procs.start("fake", "-c", FAKE_AGENTS.format(root=str(ROOT), ns=f"t{port}", ep=f"tcp/127.0.0.1:{port}"))
    assert w.wait(30) == 0
    rec = read_record(tmp_path / "run")
    assert rec.completed_steps == 3 and rec.fallback[:-1].all()
    assert rec.metrics["timeouts"] == 6
    assert any(e["kind"] == "timeout" for e in rec.events)
    assert next(e for e in rec.events if e["kind"] == "fallback")["reasons"]["0"] == "timeout"


def test_sigint_finishes_the_step_writes_metrics_and_exits_3(procs, tmp_path):
    port = free_port()
    sc = write_scenario(tmp_path, port, duration=100000.0)
    w = world(procs, sc, tmp_path / "run", "--wait-agents", "0")
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(read_record(tmp_path / "run").t) < 20:
        time.sleep(0.05)
    w.send_signal(signal.SIGINT)
    assert w.wait(20) == 3
    rec = read_record(tmp_path / "run")
    assert rec.metrics["completed"] is False and rec.has_final
    assert rec.metrics["completed_steps"] == rec.completed_steps >= 20
    assert any(e["kind"] == "stop" and e["reason"] == "signal" for e in rec.events)


def test_record_of_a_sigkilled_world_is_readable(procs, tmp_path):
    port = free_port()
    sc = write_scenario(tmp_path, port, duration=100000.0)
    w = world(procs, sc, tmp_path / "run", "--wait-agents", "0")
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(read_record(tmp_path / "run").t) < 20:
        time.sleep(0.05)
    w.kill()
    w.wait(10)
    rec = read_record(tmp_path / "run")
    assert rec.completed_steps >= 20 and rec.metrics is None and not rec.has_final
    assert rec.states.shape[1:] == (2, 4) and rec.deltas.shape[1:] == (2, 2)
