"""Helpers of the launch tests: free ports, child cleanup, a fake run directory."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from protocol.zconfig import free_port  # noqa: F401  (re-exported for the tests)

REPO = Path(__file__).resolve().parents[1]


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO) + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    e.setdefault("PYTHONUNBUFFERED", "1")
    return e


def launch_argv(*args: str) -> list[str]:
    return [sys.executable, "-u", "-m", "launch", *args]


def start(argv: list[str], log: Path) -> subprocess.Popen:
    """Start a process in its own group, output to ``log``."""
    fh = open(log, "wb")
    try:
        return subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True, cwd=REPO, env=env())
    finally:
        fh.close()


def kill_group(p: subprocess.Popen) -> None:
    """SIGKILL a child's process group, whatever state it is in."""
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    try:
        p.wait(5)
    except subprocess.TimeoutExpired:
        pass


def pids_with(marker: str) -> list[int]:
    """Pids of live processes whose command line contains ``marker``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode("utf-8", "replace")
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        if marker in cmd and ") Z " not in stat:
            found.append(int(entry.name))
    return found


def wait_for(predicate, timeout: float, interval: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def fake_run_dir(path: Path, steps: int = 80, robots: int = 5, dt: float = 0.1) -> Path:
    """A small run directory in the world's record layout (docs/runtime.md §5):
    robots spiral from random starts onto a pentagon of side 5 m."""
    rng = np.random.default_rng(0)
    path.mkdir(parents=True, exist_ok=True)
    radius = 5.0 / (2 * math.sin(math.pi / robots))
    ang = 2 * math.pi * np.arange(robots) / robots
    goal = radius * np.stack([np.cos(ang), np.sin(ang)], 1)
    start = rng.uniform(-10, 10, (robots, 2))
    with (path / "trajectory.jsonl").open("w") as fh:
        for k in range(steps):
            w = min(1.0, k / (0.7 * steps))
            p = (1 - w) * start + w * goal
            th = 0.3 * np.sin(0.1 * k + np.arange(robots))
            v = 2.5 - 1.5 * w + 0.05 * rng.standard_normal(robots)
            states = np.column_stack([p, th, v]).tolist()
            fh.write(json.dumps({"step": k, "t": round(k * dt, 10), "states": states,
                                 "commands": [[0.0, 0.0, 0.0, 0.0]] * robots,
                                 "compute_ms": [0.1] * robots, "fallback": [],
                                 "formation_version": 0}) + "\n")
    (path / "scenario.toml").write_text(
        'name = "fake"\nseed = 1\nduration = 8.0\n'
        '[robots]\ncount = 5\n[formation]\nshape = "polygon"\nside = 5.0\nslots = "by_id"\n')
    (path / "meta.json").write_text(json.dumps({"fake": True}))
    (path / "events.jsonl").write_text("")
    (path / "metrics.json").write_text(json.dumps({
        "time_to_formation": 5.6, "min_distance": 3.0, "collisions": 0,
        "completed_steps": steps, "formation_error_final": 0.0, "completed": True}))
    return path
