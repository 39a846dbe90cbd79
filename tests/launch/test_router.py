"""One scenario split over several launches joined by a router, as across machines."""

from __future__ import annotations

import json
import signal

from tests.support import free_port, kill_group, launch_argv, pids_with, start, wait_for


def _states(run_dir):
    rows = [json.loads(line) for line in (run_dir / "trajectory.jsonl").read_text().splitlines()]
    return [r["states"] for r in rows]


def test_world_and_agents_through_a_router_match_the_single_launch(tmp_path):
    router_port, world_port = free_port(), free_port()
    router_ep = f"tcp/127.0.0.1:{router_port}"
    common = ["pentagon-infinite", "--controller", "reference", "--duration", "3", "--seed", "5",
              "--quiet"]
    router = start(launch_argv("router", "--listen", router_ep), tmp_path / "router.log")
    world = agents = single = None
    try:
        world = start(launch_argv(*common, "--only", "world", "--listen",
                                  f"tcp/127.0.0.1:{world_port}", "--connect", router_ep,
                                  "--out", str(tmp_path / "split")), tmp_path / "world.log")
        agents = start(launch_argv(*common, "--only", "agents", "--connect", router_ep),
                       tmp_path / "agents.log")
        assert world.wait(90) == 0, (tmp_path / "world.log").read_text()
        assert agents.wait(30) == 0, (tmp_path / "agents.log").read_text()
        router.send_signal(signal.SIGINT)
        assert router.wait(10) == 0, (tmp_path / "router.log").read_text()
        single = start(launch_argv(*common, "--port", str(free_port()), "--out", str(tmp_path / "one")),
                       tmp_path / "one.log")
        assert single.wait(90) == 0, (tmp_path / "one.log").read_text()
    finally:
        for p in (world, agents, single, router):
            if p is not None:
                kill_group(p)
    assert wait_for(lambda: not pids_with(router_ep) and not pids_with(f":{world_port}"), 10)
    assert _states(tmp_path / "split") == _states(tmp_path / "one")
