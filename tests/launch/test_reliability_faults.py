"""Faults with real processes and real Zenoh sessions on 127.0.0.1: frozen agents, a killed
world, injected loss and delay, signals to the launcher while it shuts down, a router restart.

The slower ones carry the ``slow`` marker (second CI stage). Each test prints one ``FAULT {json}`` line on stderr with its figures (docs/reliability.md).
(Agent SIGKILL + restart, and SIGINT/SIGTERM to launch at start-up and mid-run, are in
tests/launch/test_distributed.py.)
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import pytest

from tests.support import kill_group, launch_argv, pids_with, start, wait_for
from tests.support import agent, free_port, procs, world, write_scenario  # noqa: F401
from world.record import read_record

TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far, s."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def rows(run_dir) -> list[dict]:
    out = []
    for line in (run_dir / "trajectory.jsonl").read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            break
    return out


def figure(name: str, **data) -> None:
    print("FAULT", json.dumps({"test": name, **data}), file=sys.stderr)


def stats_of(procs, name: str) -> dict:
    return json.loads(procs.text(name, "out").strip().splitlines()[-1])


@pytest.mark.slow
def test_an_agent_frozen_longer_than_its_timeout_gets_the_fallback_and_is_picked_up(procs, tmp_path):
    port = free_port()
    sc = write_scenario(tmp_path, port, "[world]\ncommand_timeout = 0.3\n", count=3, duration=200.0)
    w = world(procs, sc, tmp_path / "run", "--wait-agents", "60")
    agents = [agent(procs, i, sc, "--controller", "reference") for i in range(3)]
    assert wait_for(lambda: (tmp_path / "run" / "trajectory.jsonl").is_file() and len(rows(tmp_path / "run")) >= 20, 60)
    os.kill(agents[1].pid, signal.SIGSTOP)
    stopped_at = len(rows(tmp_path / "run"))
    time.sleep(2.5)  # > command_timeout and > the 1 s lease
    os.kill(agents[1].pid, signal.SIGCONT)
    resumed_at = len(rows(tmp_path / "run"))
    assert w.wait(120) == 0, procs.text("world")[-3000:]
    rec = read_record(tmp_path / "run")
    steps = [r["step"] for r in rows(tmp_path / "run")]
    assert steps == list(range(len(steps))) and rec.completed_steps == 2000, "the world never stopped"
    fb = rec.fallback[:, 1]
    assert not fb[:stopped_at - 2].any()
    assert fb[stopped_at - 1:resumed_at + 1].any(), "the fallback is applied while agent 1 is frozen"
    assert not fb[-20:].any(), "agent 1 is picked up again after SIGCONT"
    assert not rec.fallback[:, [0, 2]].any()
    reasons = {e["reasons"]["1"] for e in rec.events if e["kind"] == "fallback"}
    assert reasons <= {"timeout", "not_alive"} and reasons
    for a in agents:
        a.send_signal(signal.SIGTERM)
        assert a.wait(20) == 0
    figure("agent_sigstop", frozen_s=2.5, steps=rec.completed_steps, fallback_steps=int(fb.sum()),
           reasons=sorted(reasons), lost_steps=2000 - rec.completed_steps,
           agent_sessions=stats_of(procs, "agent1")["sessions"])


def test_agents_of_a_killed_world_idle_exit_cleanly_and_resume_with_a_restarted_world(procs, tmp_path):
    port = free_port()
    sc = write_scenario(tmp_path, port, "[world]\ncommand_timeout = 0.5\n", count=2, duration=10000.0)
    w = world(procs, sc, tmp_path / "run1", "--wait-agents", "60", name="world1")
    agents = [agent(procs, i, sc, "--controller", "reference") for i in range(2)]
    assert wait_for(lambda: (tmp_path / "run1" / "trajectory.jsonl").is_file()
                    and len(rows(tmp_path / "run1")) >= 30, 60)
    w.kill()
    w.wait(10)
    assert wait_for(lambda: all("world left" in procs.text(f"agent{i}") for i in range(2)), 20), \
        "the agents notice the world leaving"
    before = [cpu_seconds(a.pid) for a in agents]
    time.sleep(4.0)
    cpu = [cpu_seconds(a.pid) - b for a, b in zip(agents, before)]
    assert all(a.poll() is None for a in agents), "the agents survive the world"
    assert max(cpu) < 0.4, f"agents spin without a world: {cpu} CPU s in 4 s"
    rec1 = read_record(tmp_path / "run1")
    assert rec1.completed_steps >= 30 and rec1.metrics is None
    # a restarted world on the same endpoint: the same agents drive it to the end
    w2 = world(procs, sc, tmp_path / "run2", "--wait-agents", "30", "--duration", "2.0", name="world2")
    assert w2.wait(60) == 0, procs.text("world2")[-3000:]
    rec2 = read_record(tmp_path / "run2")
    assert rec2.completed_steps == 20 and not rec2.fallback[:-1].any(), "resumed with every agent"
    for a in agents:
        a.send_signal(signal.SIGTERM)
        assert a.wait(20) == 0, "exit cleanly when asked"
    commands = [stats_of(procs, f"agent{i}")["commands"] for i in range(2)]
    assert all(c >= rec1.completed_steps - 1 + 20 for c in commands)
    figure("world_sigkill", idle_cpu_s_per_4s=[round(c, 3) for c in cpu], steps_before_kill=rec1.completed_steps,
           restarted_world_steps=rec2.completed_steps, restarted_fallbacks=int(rec2.fallback[:-1].sum()),
           agent_exit=[a.returncode for a in agents])


FAULTS = "[faults]\ndrop_prob = 0.2\ndelay_steps = 2\n"


def test_lockstep_with_injected_loss_and_delay_completes_every_step_reproducibly(procs, tmp_path):
    recs = []
    for k in range(2):
        port = free_port()
        sc = write_scenario(tmp_path, port, FAULTS, count=3, duration=10.0)
        w = world(procs, sc, tmp_path / f"run{k}", "--wait-agents", "60", name=f"world{k}")
        agents = [agent(procs, i, sc, "--controller", "reference") for i in range(3)]
        assert w.wait(120) == 0, procs.text(f"world{k}")[-3000:]
        for a in agents:
            a.send_signal(signal.SIGTERM)
            a.wait(20)
        recs.append(read_record(tmp_path / f"run{k}"))
    rec = recs[0]
    assert rec.completed_steps == 100 and rec.metrics["completed"] is True
    reasons = [r for e in rec.events if e["kind"] == "fallback" for r in e["reasons"].values()]
    assert reasons and set(reasons) == {"dropped"}, "only dropped observations fall back, no timeout"
    assert rec.metrics["timeouts"] == 0
    dropped = len(reasons)
    assert 0.1 * 300 < dropped < 0.3 * 300
    a, b = rows(tmp_path / "run0"), rows(tmp_path / "run1")
    assert [r["states"] for r in a] == [r["states"] for r in b], "seeded faults: same trajectory"
    figure("lockstep_loss_delay", robot_steps=300, dropped=dropped, timeouts=0,
           completed_steps=rec.completed_steps, identical_rerun=True)


@pytest.mark.slow
def test_realtime_with_injected_loss_counts_deadline_misses_and_stale_commands(procs, tmp_path):
    port = free_port()
    sc = write_scenario(tmp_path, port, FAULTS, count=3, duration=5.0)
    sc.write_text(sc.read_text().replace('name = "t"', 'name = "t"\nstepping = "realtime"'))
    agents = [agent(procs, i, sc, "--controller", "reference") for i in range(3)]
    w = world(procs, sc, tmp_path / "run", "--wait-agents", "60")
    assert w.wait(60) == 0, procs.text("world")[-3000:]
    for a in agents:
        a.send_signal(signal.SIGTERM)
        a.wait(20)
    m = read_record(tmp_path / "run").metrics
    assert m["completed_steps"] == 50
    assert m["deadline_misses"] >= 0.1 * 150 and m["stale_commands"] >= 0.1 * 150
    assert m["command_age_steps_max"] >= 1 and 0 < m["command_age_steps_mean"] < 1
    figure("realtime_loss_delay", robot_steps=150, deadline_misses=m["deadline_misses"],
           stale_commands=m["stale_commands"], command_age_mean=m["command_age_steps_mean"],
           command_age_max=m["command_age_steps_max"], fallbacks=m["fallbacks"])


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_launch_while_it_stops_the_agents_leaves_nothing_behind(tmp_path, signum):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_dir = tmp_path / "run"
    log = tmp_path / "launch.log"
    launcher = start(launch_argv("pentagon-infinite", "--controller", "reference", "--port", str(port),
                                 "--out", str(run_dir), "--stepping", "realtime", "--duration", "3",
                                 "--quiet"), log)
    try:
        assert wait_for(lambda: (run_dir / "trajectory.jsonl").is_file() and len(rows(run_dir)) >= 5, 60), \
            log.read_text()
        # A frozen agent holds the launcher in its shutdown phase (SIGTERM, 5 s grace, SIGKILL).
        frozen = [p for p in pids_with(endpoint) if p in pids_with("--id 4 ")]
        assert len(frozen) == 1
        os.kill(frozen[0], signal.SIGSTOP)
        assert wait_for(lambda: (run_dir / "metrics.json").is_file(), 30), log.read_text()
        time.sleep(0.5)
        assert launcher.poll() is None, "the launcher is stopping the agents"
        launcher.send_signal(signum)
        code = launcher.wait(30)
    finally:
        kill_group(launcher)
    assert code == 128 + signum, log.read_text()
    assert wait_for(lambda: not pids_with(endpoint), 5), pids_with(endpoint)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["completed"] is True and metrics["completed_steps"] == 30
    assert len(read_record(run_dir).t) == 31
    figure("launch_signal_during_shutdown", signal=signal.Signals(signum).name, exit=code,
           left_behind=len(pids_with(endpoint)))


@pytest.mark.slow
def test_a_router_restart_in_the_several_hosts_layout_reconnects_and_the_run_goes_on(tmp_path):
    router_port, world_port = free_port(), free_port()
    router_ep = f"tcp/127.0.0.1:{router_port}"
    common = ["pentagon-infinite", "--controller", "reference", "--duration", "60", "--seed", "5",
              "--quiet", "--connect", router_ep]
    run_dir = tmp_path / "run"
    router = start(launch_argv("router", "--listen", router_ep), tmp_path / "router.log")
    world_l = agents_l = router2 = None
    try:
        world_l = start(launch_argv(*common, "--only", "world", "--listen", f"tcp/127.0.0.1:{world_port}",
                                    "--out", str(run_dir)), tmp_path / "world.log")
        agents_l = start(launch_argv(*common, "--only", "agents"), tmp_path / "agents.log")
        assert wait_for(lambda: (run_dir / "trajectory.jsonl").is_file() and len(rows(run_dir)) >= 20, 90), \
            (tmp_path / "world.log").read_text()
        os.killpg(router.pid, signal.SIGKILL)
        router.wait(10)
        killed_at = len(rows(run_dir))
        time.sleep(1.0)
        router2 = start(launch_argv("router", "--listen", router_ep), tmp_path / "router2.log")
        assert world_l.wait(180) == 0, (tmp_path / "world.log").read_text()[-3000:]
        assert agents_l.wait(60) == 0, (tmp_path / "agents.log").read_text()[-3000:]
    finally:
        for p in (world_l, agents_l, router, router2):
            if p is not None:
                kill_group(p)
    rec = read_record(run_dir)
    assert rec.completed_steps == 600 and rec.metrics["completed"] is True
    fb = rec.fallback[:-1]
    assert not fb[-20:].any(), "every agent drives its robot again after the restart"
    figure("router_restart", steps=rec.completed_steps, killed_at_step=killed_at,
           fallback_robot_steps=int(fb.sum()), lost_steps=600 - rec.completed_steps)
