"""The launcher cannot orphan its children, and restarts a crashed agent (``--respawn``).

Real processes over Zenoh on loopback, one free port per test; the processes of
a run are found by that port in their command lines.
"""

from __future__ import annotations

import json
import os
import signal
import time

from tests.support import free_port, kill_group, launch_argv, pids_with, start, wait_for
from tests.support import events_of, pentagon_reference, trajectory_rows


def _cmdlines(pids):
    out = []
    for pid in pids:
        try:
            out.append(open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode()[:200])
        except OSError:
            pass
    return out


def test_a_sigkilled_launcher_leaves_no_process_of_the_run_within_2_s_and_a_readable_record(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_dir = tmp_path / "run"
    launcher = start(launch_argv("pentagon-infinite", "--controller", "reference", "--port", str(port),
                                 "--out", str(run_dir), "--stepping", "lockstep", "--duration", "400",
                                 "--quiet"), tmp_path / "launch.log")
    try:
        assert wait_for(lambda: (run_dir / "trajectory.jsonl").is_file()
                        and len(trajectory_rows(run_dir)) >= 10, 60), \
            (tmp_path / "launch.log").read_text()
        assert len(pids_with(endpoint)) == 6  # the world and five agents
        os.kill(launcher.pid, signal.SIGKILL)
        killed = time.monotonic()
        gone = wait_for(lambda: not pids_with(endpoint), 10, interval=0.02)
        took = time.monotonic() - killed
        left = _cmdlines(pids_with(endpoint))
    finally:
        kill_group(launcher)
        for pid in pids_with(endpoint):
            os.kill(pid, signal.SIGKILL)
    assert gone and took <= 2.0, f"left after {took:.2f} s: {left}"
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["completed"] is False and metrics["completed_steps"] >= 10
    from world.record import read_record
    record = read_record(run_dir)
    assert len(record.t) >= 10
    assert [e["kind"] for e in events_of(run_dir)][-1] == "stop"


class _TokenWatch:
    """PUT/DELETE of one agent's liveliness token, seen by a client node here (opened after
    the launcher started: nothing forks from this process afterwards)."""

    def __init__(self, port: int, namespace: str, agent: int) -> None:
        from launch.watch import open_watch

        self.node = open_watch([f"tcp/127.0.0.1:{port}"], time.monotonic() + 60)
        assert self.node is not None
        self.node.watch_liveliness("token", f"{namespace}/alive/agent/{agent}")
        self.seen: list[str] = []

    def kinds(self) -> list[str]:
        from protocol.node import appeared

        while (event := self.node.next_nowait()) is not None:
            self.seen.append("join" if appeared(event[1]) else "leave")
        return self.seen

    def close(self) -> None:
        self.node.close()


def test_respawn_restarts_a_killed_agent_which_drives_its_robot_again(tmp_path):
    scenario = pentagon_reference(tmp_path, command_timeout=0.5)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_dir = tmp_path / "run"
    launcher = start(launch_argv(str(scenario), "--port", str(port), "--out", str(run_dir),
                                 "--duration", "400", "--stepping", "lockstep", "--respawn", "1",
                                 "--quiet"), tmp_path / "launch.log")
    watch = None
    try:
        assert wait_for(lambda: (run_dir / "trajectory.jsonl").is_file()
                        and len(trajectory_rows(run_dir)) >= 10, 60), \
            (tmp_path / "launch.log").read_text()
        watch = _TokenWatch(port, "formation", 2)
        assert wait_for(lambda: watch.kinds()[:1] == ["join"], 10), watch.seen
        victims = [p for p in pids_with(endpoint) if p in pids_with("--id 2 ")]
        assert len(victims) == 1, victims
        os.kill(victims[0], signal.SIGKILL)
        killed_at = len(trajectory_rows(run_dir))
        assert wait_for(lambda: watch.kinds()[-2:] == ["leave", "join"], 60), watch.seen
        back_at = len(trajectory_rows(run_dir))
        assert wait_for(lambda: len(trajectory_rows(run_dir)) >= back_at + 20, 60)
        launcher.send_signal(signal.SIGINT)
        assert launcher.wait(40) == 128 + signal.SIGINT, (tmp_path / "launch.log").read_text()
    finally:
        if watch is not None:
            watch.close()
        kill_group(launcher)
    assert wait_for(lambda: not pids_with(endpoint), 10), pids_with(endpoint)

    rows = [r for r in trajectory_rows(run_dir) if not r.get("final")]
    assert any(2 in r["fallback"] for r in rows[killed_at:back_at + 5]), "fallback while it was dead"
    tail = rows[-10:]
    assert all(2 not in r["fallback"] and r["compute_ms"][2] is not None for r in tail), \
        "agent 2's commands drive robot 2 again"
    restarts = [json.loads(line) for line in (run_dir / "launch_events.jsonl").read_text().splitlines()]
    assert [(e["kind"], e["agent"], e["restart"], e["exit"]) for e in restarts] == \
        [("respawn", 2, 1, -signal.SIGKILL)]
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["restarts"] == 1 and metrics["restarts_by_agent"] == {"2": 1}
    assert (run_dir / "logs" / "agent-2.life1.log").is_file()
