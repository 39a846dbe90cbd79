"""The zygote (``launch.zygote``): agents forked from one warmed-up template process."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from launch import processes
from launch.zygote import Zygote
from tests.support import REPO, free_port, wait_for

SCENARIO = REPO / "launch" / "scenarios" / "pentagon-infinite.toml"


@pytest.fixture
def zygote():
    z = Zygote("reference", str(SCENARIO))
    try:
        assert z.wait_ready(60), z.child.tail_text()
        yield z
    finally:
        z.close(2.0)


def _agent_argv(agent_id: int, *extra: str) -> list[str]:
    # connects to a port nobody listens on: the agent waits for its world until stopped
    return processes.python_module("agents", "--id", str(agent_id), "--scenario", str(SCENARIO),
                                   "--controller", "reference",
                                   "--connect", f"tcp/127.0.0.1:{free_port()}", *extra)


def _cmdline(pid: int) -> str:
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()


def test_a_forked_agent_shows_its_own_command_line_and_stops_cleanly_on_sigterm(zygote):
    child = zygote.spawn("agent 3", _agent_argv(3), echo=False, keep_all=True)
    assert wait_for(lambda: any("alive" in line for line in child.lines), 30), child.tail_text()
    assert "-m agents --id 3 " in _cmdline(child.pid)
    assert child.pid != zygote.child.pid and child.running()
    child.signal(signal.SIGTERM)
    assert child.wait(10) == 0, child.tail_text()
    child.join_output()
    assert any('"agent": 3' in line for line in child.lines), "its stats line reached the launcher"


def test_a_forked_agents_exit_status_is_reported_as_for_a_subprocess(zygote):
    child = zygote.spawn("agent 99", _agent_argv(99), echo=False, keep_all=True)
    assert child.wait(30) == 1, child.tail_text()   # --id 99: not a robot of the scenario
    child.join_output()
    assert "not a robot of the scenario" in child.tail_text()
    killed = zygote.spawn("agent 1", _agent_argv(1), echo=False)
    killed.signal(signal.SIGKILL)
    assert killed.wait(10) == -signal.SIGKILL


def test_the_zygote_forks_only_agents(zygote):
    with pytest.raises(ValueError, match="forks only"):
        zygote.spawn("world", processes.python_module("world", "--scenario", str(SCENARIO)))
