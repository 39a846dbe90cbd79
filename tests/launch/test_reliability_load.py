"""Several hosts and load (slow: ``python -m pytest -q -m slow``).

- World, router and agents in three network namespaces joined only through the router's
  namespace by veth pairs (no IP forwarding: world and agents cannot reach each other
  except through the router session); the pentagon completes over TCP.
- 30 agents with k-nearest sensing (k = 6), ``reference`` controller, 1,000 lockstep steps:
  0 lost messages (no fallback, no timeout, 30,000 commands), per-step wall time.
- Real time at 10 Hz with 10 agents: deadline misses and command age.

Each test prints one ``LOAD {json}`` line on stderr with its figures (docs/reliability.md).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from tests.support import REPO, free_port, kill_group, launch_argv, pids_with, start, wait_for

pytestmark = pytest.mark.slow


def _figure(name: str, **data) -> None:
    print("LOAD", json.dumps({"test": name, **data}), file=sys.stderr)


def _metrics(run_dir):
    return json.loads((run_dir / "metrics.json").read_text())


def _scenario(tmp, name: str, body: str):
    path = tmp / f"{name}.toml"
    path.write_text(textwrap.dedent(body))
    return path


def test_thirty_agents_with_k_nearest_sensing_lose_no_message_over_1000_lockstep_steps(tmp_path):
    sc = _scenario(tmp_path, "thirty", """
        name = "thirty"
        seed = 7
        duration = 100.0
        [robots]
        count = 30
        box = 25.0
        [sensing]
        graph = "knearest"
        k = 6
        [world]
        command_timeout = 30.0
        [controller]
        mode = "reference"
    """)
    run_dir = tmp_path / "run"
    port = free_port()
    log = tmp_path / "launch.log"
    p = start(launch_argv(str(sc), "--port", str(port), "--out", str(run_dir), "--quiet",
                          "--alive-timeout", "240"), log)
    try:
        code = p.wait(900)
    finally:
        kill_group(p)
    assert code == 0, log.read_text()[-3000:]
    assert wait_for(lambda: not pids_with(f"tcp/127.0.0.1:{port}"), 10)
    m = _metrics(run_dir)
    assert m["completed_steps"] == 1000 and m["fallbacks"] == 0 and m["timeouts"] == 0
    assert m["rejected_total"] == 0
    commands = 0
    for i in range(30):
        lines = (run_dir / "logs" / f"agent-{i}.log").read_text().splitlines()
        commands += json.loads(next(x for x in reversed(lines) if x.startswith("{")))["commands"]
    assert commands == 30 * 1000, "every observation answered, every command applied"
    _figure("thirty_agents_knearest", steps=m["completed_steps"], commands=commands, lost=30_000 - commands,
            fallbacks=m["fallbacks"], wall_per_step_ms_median=round(m["wall_per_step_ms_median"], 2),
            wall_per_step_ms_p99=round(m["wall_per_step_ms_p99"], 2),
            compute_ms_median=round(m["compute_ms_median"], 3))


def test_realtime_at_10_hz_with_ten_agents_reports_deadline_misses_and_command_age(tmp_path):
    sc = _scenario(tmp_path, "ten", """
        name = "ten"
        seed = 7
        duration = 30.0
        stepping = "realtime"
        [robots]
        count = 10
        box = 15.0
        [controller]
        mode = "reference"
    """)
    run_dir = tmp_path / "run"
    log = tmp_path / "launch.log"
    p = start(launch_argv(str(sc), "--port", str(free_port()), "--out", str(run_dir), "--quiet"), log)
    try:
        code = p.wait(300)
    finally:
        kill_group(p)
    assert code == 0, log.read_text()[-3000:]
    m = _metrics(run_dir)
    robot_steps = 10 * m["completed_steps"]
    assert m["completed_steps"] == 300
    assert m["deadline_misses"] <= 0.2 * robot_steps, m["deadline_misses"]
    assert m["command_age_steps_max"] is not None
    _figure("realtime_10hz_ten_agents", steps=m["completed_steps"], robot_steps=robot_steps,
            deadline_misses=m["deadline_misses"], stale_commands=m["stale_commands"],
            command_age_steps_mean=round(m["command_age_steps_mean"], 3),
            command_age_steps_max=m["command_age_steps_max"], fallbacks=m["fallbacks"],
            overruns=m["overruns"])


# ---------------------------------------------------------------- namespaces
def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


@pytest.fixture
def namespaces():
    """world ─ router ─ agents: three namespaces, two veth pairs, no forwarding."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (ip netns)")
    tag = f"{os.getpid() % 100000}"
    names = {k: f"fr{k}{tag}" for k in ("w", "r", "a")}
    try:
        _ip("netns", "add", names["w"])
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        pytest.skip(f"cannot create a network namespace here: {exc}")
    try:
        _ip("netns", "add", names["r"])
        _ip("netns", "add", names["a"])
        for side, net in (("w", 1), ("a", 2)):
            a, b = f"fv{side}{tag}a", f"fv{side}{tag}b"
            _ip("link", "add", a, "type", "veth", "peer", "name", b)
            _ip("link", "set", a, "netns", names[side])
            _ip("link", "set", b, "netns", names["r"])
            _ip("-n", names[side], "addr", "add", f"10.213.{net}.1/24", "dev", a)
            _ip("-n", names["r"], "addr", "add", f"10.213.{net}.2/24", "dev", b)
            _ip("-n", names[side], "link", "set", a, "up")
            _ip("-n", names["r"], "link", "set", b, "up")
        for ns in names.values():
            _ip("-n", ns, "link", "set", "lo", "up")
        subprocess.run(["ip", "netns", "exec", names["r"], "sysctl", "-qw", "net.ipv4.ip_forward=0"],
                       check=True, capture_output=True)
        yield names
    finally:
        for ns in names.values():
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _in(ns: str, argv: list[str]) -> list[str]:
    return ["ip", "netns", "exec", ns, *argv]


def test_the_pentagon_completes_across_network_namespaces_through_a_router(namespaces, tmp_path):
    ns = namespaces
    # the world and the agents cannot reach each other directly
    ping = subprocess.run(_in(ns["a"], ["ping", "-c", "1", "-W", "1", "10.213.1.1"]), capture_output=True)
    assert ping.returncode != 0, "agents must not reach the world's namespace except through the router"
    router_w, router_a = "tcp/10.213.1.2:7447", "tcp/10.213.2.2:7447"
    common = ["pentagon-infinite", "--controller", "reference", "--duration", "10", "--seed", "5", "--quiet",
              "--client"]
    run_dir = tmp_path / "run"
    router = start(_in(ns["r"], launch_argv("router", "--listen", router_w, "--listen", router_a)),
                   tmp_path / "router.log")
    world = agents = None
    try:
        assert wait_for(lambda: "listening" in (tmp_path / "router.log").read_text(), 30)
        world = start(_in(ns["w"], launch_argv(*common, "--only", "world", "--listen", "tcp/10.213.1.1:7448",
                                                "--connect", router_w, "--out", str(run_dir),
                                                "--alive-timeout", "120")), tmp_path / "world.log")
        agents = start(_in(ns["a"], launch_argv(*common, "--only", "agents", "--connect", router_a,
                                                 "--alive-timeout", "120")), tmp_path / "agents.log")
        assert world.wait(240) == 0, (tmp_path / "world.log").read_text()[-3000:]
        assert agents.wait(60) == 0, (tmp_path / "agents.log").read_text()[-3000:]
    finally:
        for p in (world, agents, router):
            if p is not None:
                kill_group(p)
    m = _metrics(run_dir)
    assert m["completed"] is True and m["completed_steps"] == 100 and m["fallbacks"] == 0
    _figure("netns_pentagon", steps=m["completed_steps"], fallbacks=m["fallbacks"],
            wall_per_step_ms_median=round(m["wall_per_step_ms_median"], 2))


def test_a_router_restart_between_network_namespaces_reconnects_every_client(namespaces, tmp_path):
    """Here the router is the only path: its restart interrupts the run, which then goes on.
    Real time, so that the world does not coast through the rest of the run (in lockstep a
    world without agents steps as fast as it can) before the router is back."""
    ns = namespaces
    router_w, router_a = "tcp/10.213.1.2:7447", "tcp/10.213.2.2:7447"
    common = ["pentagon-infinite", "--controller", "reference", "--duration", "20", "--seed", "5", "--quiet",
              "--client", "--stepping", "realtime"]
    run_dir = tmp_path / "run"
    router_argv = _in(ns["r"], launch_argv("router", "--listen", router_w, "--listen", router_a))
    router = start(router_argv, tmp_path / "router.log")
    world = agents = router2 = None
    try:
        assert wait_for(lambda: "listening" in (tmp_path / "router.log").read_text(), 30)
        world = start(_in(ns["w"], launch_argv(*common, "--only", "world", "--listen", "tcp/10.213.1.1:7448",
                                                "--connect", router_w, "--out", str(run_dir),
                                                "--alive-timeout", "120")), tmp_path / "world.log")
        agents = start(_in(ns["a"], launch_argv(*common, "--only", "agents", "--connect", router_a,
                                                 "--alive-timeout", "120")), tmp_path / "agents.log")
        rows = lambda: (run_dir / "trajectory.jsonl").read_text().count("\n") if (run_dir / "trajectory.jsonl").is_file() else 0  # noqa: E731
        assert wait_for(lambda: rows() >= 50, 120), (tmp_path / "world.log").read_text()[-2000:]
        os.killpg(router.pid, 9)
        router.wait(10)
        killed_at = rows()
        import time
        time.sleep(1.0)
        router2 = start(router_argv, tmp_path / "router2.log")
        assert world.wait(300) == 0, (tmp_path / "world.log").read_text()[-3000:]
        assert agents.wait(60) == 0, (tmp_path / "agents.log").read_text()[-3000:]
    finally:
        for p in (world, agents, router, router2):
            if p is not None:
                kill_group(p)
    from world.record import read_record
    rec = read_record(run_dir)
    assert rec.completed_steps == 200 and rec.metrics["completed"] is True
    fb = rec.fallback[:-1]
    assert fb[killed_at - 1:].any(), "the router was the only path"
    assert not fb[-50:].any(), "every agent drives its robot again after the restart"
    back = next(k for k in range(len(fb) - 1, -1, -1) if fb[k].any()) + 1
    _figure("netns_router_restart", steps=rec.completed_steps, killed_at_step=killed_at,
            fallback_robot_steps=int(fb.sum()), all_back_at_step=back, lost_steps=200 - rec.completed_steps)
