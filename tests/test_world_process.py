"""The world as a real process over real Zenoh sessions on 127.0.0.1 (multicast off).

Helpers here are shared with tests/test_agent_process.py.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from protocol.zconfig import free_port  # noqa: F401  (shared with the other process tests)
from world.record import read_record

ROOT = Path(__file__).resolve().parents[1]


def write_scenario(tmp_path: Path, port: int, body: str = "", count: int = 2, duration: float = 2.0,
                   name: str = "t") -> Path:
    text = textwrap.dedent(f"""
        name = "{name}"
        seed = 5
        duration = {duration}
        [robots]
        count = {count}
        speed = 1.0
        [network]
        namespace = "t{port}"
        endpoint = "tcp/127.0.0.1:{port}"
        lease_ms = 1000
    """) + textwrap.dedent(body)
    path = tmp_path / f"scenario-{port}.toml"
    path.write_text(text)
    return path


class Procs:
    """Subprocesses of one test, all cleaned up at teardown."""

    def __init__(self, tmp_path: Path):
        self.tmp, self.items = tmp_path, []

    def start(self, name: str, *args: str) -> subprocess.Popen:
        out = open(self.tmp / f"{name}.out", "w")
        err = open(self.tmp / f"{name}.err", "w")
        env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
        p = subprocess.Popen([sys.executable, *args], stdout=out, stderr=err, cwd=str(ROOT), env=env)
        p.name = name
        self.items.append(p)
        return p

    def text(self, name: str, stream: str = "err") -> str:
        return (self.tmp / f"{name}.{stream}").read_text()

    def wait_for_text(self, name: str, needle: str, timeout: float = 30.0, stream: str = "err") -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if needle in self.text(name, stream):
                return
            time.sleep(0.05)
        raise AssertionError(f"{name} never wrote {needle!r}:\n{self.text(name, stream)[-2000:]}")

    def cleanup(self) -> None:
        for p in self.items:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for p in self.items:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.cleanup()


def world(procs: Procs, scenario: Path, out: Path, *extra: str, name: str = "world") -> subprocess.Popen:
    return procs.start(name, "-m", "world", "--scenario", str(scenario), "--out", str(out), *extra)


def agent(procs: Procs, i: int, scenario: Path, *extra: str) -> subprocess.Popen:
    return procs.start(f"agent{i}", "-m", "agents", "--id", str(i), "--scenario", str(scenario), *extra)


def summary(procs: Procs, name: str = "world") -> dict:
    lines = procs.text(name, "out").strip().splitlines()
    return json.loads(lines[-2])


# --------------------------------------------------------------------------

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
