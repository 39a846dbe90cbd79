"""The pentagon as real processes over Zenoh on loopback, started by ``python -m launch``.

Every run uses its own free port (and so its own Zenoh network); every child is
killed at the end of its test whatever happened, and the tests check that the
launcher itself leaves nothing behind.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time

import numpy as np
import pytest

from tests.support import (REPO, events_of, free_port, kill_group, launch_argv, pentagon_reference, pids_with,
                           start, trajectory_rows, wait_for)

METRIC_FIELDS = ("time_to_formation", "min_distance", "collisions", "completed_steps",
                 "formation_error_final", "completed")
DURATION = 5.0   # s simulated: 50 lockstep steps
DT = 0.1


def _read_record(run_dir):
    from world.record import read_record
    return read_record(run_dir)


def _field(record, name):
    return record[name] if isinstance(record, dict) else getattr(record, name)


def _run_launch(tmp, name, *args, timeout=150):
    """Run ``python -m launch`` to the end; returns (exit status, output, run dir, port)."""
    port = free_port()
    out = tmp / name
    log = tmp / f"{name}.log"
    proc = start(launch_argv(*args, "--port", str(port), "--out", str(out), "--quiet"), log)
    try:
        code = proc.wait(timeout)
    finally:
        kill_group(proc)
    marker = f"tcp/127.0.0.1:{port}"
    assert wait_for(lambda: not pids_with(marker), 10), f"left behind: {pids_with(marker)}"
    return code, log.read_text(), out, port


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two lockstep runs with the same seed for each mode: {mode: (first, second)}."""
    tmp = tmp_path_factory.mktemp("pentagon")
    done = {}
    for mode in ("reference", "infinite"):
        pair = []
        for k in range(2):
            pair.append(_run_launch(tmp, f"{mode}-{k}", "pentagon-infinite", "--controller", mode,
                                    "--duration", str(DURATION), "--seed", "11",
                                    "--stepping", "lockstep"))
        done[mode] = tuple(pair)
    return done


@pytest.mark.parametrize("mode", ["reference", "infinite"])
def test_pentagon_lockstep_run_completes_and_prints_the_summary(runs, mode):
    code, output, run_dir, _ = runs[mode][0]
    assert code == 0, output
    for words in ("time to formation", "min pairwise distance", "collisions",
                  "final formation error", "compute p99", "missed steps", str(run_dir),
                  "python -m launch plot"):
        assert words in output, output


@pytest.mark.parametrize("mode", ["reference", "infinite"])
def test_pentagon_record_is_complete(runs, mode):
    _, output, run_dir, _ = runs[mode][0]
    for name in ("scenario.toml", "meta.json", "trajectory.jsonl", "events.jsonl", "metrics.json"):
        assert (run_dir / name).is_file(), name
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert all(f in metrics for f in METRIC_FIELDS), metrics
    assert metrics["completed"] is True
    steps = [row["step"] for row in trajectory_rows(run_dir)]
    assert steps == list(range(len(steps))) and len(steps) >= round(DURATION / DT)
    assert metrics["completed_steps"] in (len(steps), len(steps) - 1)
    record = _read_record(run_dir)
    states = np.asarray(_field(record, "states"))
    assert states.shape == (len(steps), 5, 4) and np.all(np.isfinite(states))
    assert np.asarray(_field(record, "commands")).shape == (len(steps), 5, 4)
    assert np.asarray(_field(record, "compute_ms")).shape == (len(steps), 5)


@pytest.mark.parametrize("mode", ["reference", "infinite"])
def test_same_seed_gives_bit_identical_trajectories(runs, mode):
    (_, _, first, _), (_, _, second, _) = runs[mode]
    a, b = trajectory_rows(first), trajectory_rows(second)
    assert len(a) == len(b)
    assert [r["states"] for r in a] == [r["states"] for r in b]
    assert [r.get("commands") for r in a] == [r.get("commands") for r in b]


def test_the_smoother_changes_the_commands(runs):
    ref, inf = trajectory_rows(runs["reference"][0][2]), trajectory_rows(runs["infinite"][0][2])
    corr = lambda rows: np.abs(np.asarray([r["commands"] for r in rows if "commands" in r])[:, :, 2:]).max()  # noqa: E731
    assert corr(ref) == 0.0 and corr(inf) > 0.0


def test_plot_of_a_real_run_writes_the_figures(runs, tmp_path):
    from viewing import plots

    run_dir = runs["infinite"][0][2]
    written = plots.plot_run(run_dir, out_dir=tmp_path)
    assert sorted(p.name for p in written) == sorted(plots.FIGURES)


@pytest.mark.parametrize("stepping, duration", [("realtime", 12), ("lockstep", 400)])
def test_killed_agent_gets_the_fallback_and_is_picked_up_when_restarted(tmp_path, stepping, duration):
    scenario = pentagon_reference(tmp_path, command_timeout=0.5)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_dir = tmp_path / "run"
    launcher = start(launch_argv(str(scenario), "--port", str(port), "--out", str(run_dir),
                                 "--duration", str(duration), "--stepping", stepping, "--quiet"),
                     tmp_path / "launch.log")
    restarted = None
    try:
        assert wait_for(lambda: (run_dir / "trajectory.jsonl").is_file()
                        and len(trajectory_rows(run_dir)) >= 15, 60), \
            (tmp_path / "launch.log").read_text()
        victims = [p for p in pids_with(endpoint) if p in pids_with("--id 2 ")]
        assert len(victims) == 1, victims
        import os
        os.kill(victims[0], signal.SIGKILL)
        killed_at = len(trajectory_rows(run_dir))
        time.sleep(1.5)
        restarted = start(launch_argv(str(scenario), "--only", "agents", "--agents", "2",
                                      "--port", str(port), "--stepping", stepping, "--quiet"),
                          tmp_path / "restart.log")
        assert launcher.wait(90) == 0, (tmp_path / "launch.log").read_text()
        assert restarted.wait(30) == 0, (tmp_path / "restart.log").read_text()
    finally:
        kill_group(launcher)
        if restarted is not None:
            kill_group(restarted)
    assert wait_for(lambda: not pids_with(endpoint), 10), pids_with(endpoint)

    rows = trajectory_rows(run_dir)
    steps = [r["step"] for r in rows]
    assert steps == list(range(len(steps))), "the world kept stepping"
    fallback = [2 in r["fallback"] for r in rows if not r.get("final")]
    assert not any(fallback[:killed_at - 5]), "agent 2 answered before the kill"
    assert any(fallback[killed_at:]), "the fallback was applied while agent 2 was dead"
    assert not any(fallback[-10:]), "agent 2 was picked up again after its restart"
    agent2 = [e["kind"] for e in events_of(run_dir) if e.get("agent") == 2 or 2 in e.get("agents", [])]
    assert agent2[0] == "join" and "leave" in agent2, agent2
    assert "fallback" in agent2[agent2.index("leave"):], "the fallback is recorded as an event"
    assert "join" in agent2[agent2.index("leave"):], "the rejoin is recorded"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_launch_stops_everything_and_leaves_a_readable_record(tmp_path, signum):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run_dir = tmp_path / "run"
    launcher = start(launch_argv("pentagon-infinite", "--controller", "reference", "--port", str(port),
                                 "--out", str(run_dir), "--stepping", "realtime", "--quiet"),
                     tmp_path / "launch.log")
    try:
        assert wait_for(lambda: (run_dir / "trajectory.jsonl").is_file()
                        and len(trajectory_rows(run_dir)) >= 10, 60), \
            (tmp_path / "launch.log").read_text()
        assert len(pids_with(endpoint)) >= 6  # the world and five agents
        launcher.send_signal(signum)
        code = launcher.wait(40)
    finally:
        kill_group(launcher)
    assert code == 128 + signum, (tmp_path / "launch.log").read_text()
    assert wait_for(lambda: not pids_with(endpoint), 5), pids_with(endpoint)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["completed"] is False
    record = _read_record(run_dir)
    assert len(_field(record, "t")) >= 10
    assert "interrupted" in (tmp_path / "launch.log").read_text()


def test_sigint_while_the_processes_come_up_stops_them_all(tmp_path):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log = tmp_path / "launch.log"
    launcher = start(launch_argv("pentagon-infinite", "--controller", "reference", "--port", str(port),
                                 "--out", str(tmp_path / "run"), "--quiet"), log)
    try:
        # a fine poll: on a quick machine the processes are alive a few tenths of a second later
        assert wait_for(lambda: "launch: started" in log.read_text(), 60, interval=0.005), log.read_text()
        assert "all 6 processes alive" not in log.read_text()
        launcher.send_signal(signal.SIGINT)
        code = launcher.wait(40)
    finally:
        kill_group(launcher)
    assert code == 128 + signal.SIGINT, log.read_text()
    assert wait_for(lambda: not pids_with(endpoint), 5), pids_with(endpoint)


def test_an_agent_that_does_not_come_up_is_named_and_everything_stops(tmp_path, monkeypatch, capsys):
    import sys

    from launch import catalog, runner
    from protocol.node import StopSignal
    from launch.report import EXIT_NOT_UP

    real = runner.agent_argv

    def broken_agent_3(plan, agent_id, connect, params=(), *more):
        if agent_id == 3:
            return [sys.executable, "-c", "import sys; print('agent 3 cannot start'); sys.exit(4)"]
        return real(plan, agent_id, connect, params, *more)

    monkeypatch.setattr(runner, "agent_argv", broken_agent_3)
    plan = catalog.plan("pentagon-infinite", controller="reference", duration=2.0)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    status = runner.execute(plan=plan, ids=range(5), run_dir=tmp_path / "run", listen=endpoint,
                            connect=[endpoint], start_world=True, world_connect=[],
                            alive_timeout=30.0, quiet=True, interrupt=StopSignal(signals=()))
    err = capsys.readouterr().err
    assert status == EXIT_NOT_UP
    assert "agent 3 exited with status 4 before coming up" in err and "cannot start" in err
    assert wait_for(lambda: not pids_with(endpoint), 5), pids_with(endpoint)
