"""Shared helpers of the test suite (the one support module).

Processes and ports for the tests that cross a process boundary (real processes,
real Zenoh sessions on 127.0.0.1), scenes and local views for the controller
tests (through ``analysis.closedloop.local_view``, the runtime's own path from a
world state to a view), and closed-loop episodes on the runtime's own loop
(``simulate``: a scenario from a given start and δ matrix, run by
``analysis.closedloop.run_recorded``, its world-computed discounted cost (17)).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from agents.config import ControllerConfig
from agents.view import LocalView
from analysis.closedloop import local_view, run_recorded
from protocol.codec import decode, encode
from protocol.messages import Command, Formation, Observation
from protocol.scenario import FormationSpec, RobotsSpec, Scenario, WorldSpec
from protocol.zconfig import free_port  # noqa: F401  (re-exported for the tests)
from world import metrics


# ---------- Processes, ports, run directories (the tests that cross a process boundary)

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


# ---------- Scenes and local views for controller tests, drawn as the scenarios draw starts

def random_scene(rng: np.random.Generator, robots: int, box: float = 10.0, min_sep: float = 2.0
                 ) -> np.ndarray:
    """(robots, 4) global states [x, y, θ, v]: docs/controller.md §5's default draw,
    with headings over the whole circle and speeds in [0.5, 3] m/s (the general case)."""
    while True:
        p = rng.uniform(-box, box, size=(robots, 2))
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        if d[np.triu_indices(robots, 1)].min() >= min_sep:
            break
    return np.column_stack([p, rng.uniform(-np.pi, np.pi, robots), rng.uniform(0.5, 3.0, robots)])


def view_from_scene(states: np.ndarray, i: int, deltas: np.ndarray, order=None) -> LocalView:
    """Robot i's body-frame view of all others (or of ``order``, listed in that order):
    ``analysis.closedloop.local_view``, the one world-state-to-view path."""
    return local_view(states, i, None if order is None else list(order), deltas)


def random_view(rng: np.random.Generator, m: int) -> LocalView:
    """A view of robot 0 over m neighbours with nominal distances in [3, 9] m."""
    states = random_scene(rng, m + 1)
    deltas = rng.uniform(3.0, 9.0, size=(m + 1, m + 1))
    deltas = 0.5 * (deltas + deltas.T)
    np.fill_diagonal(deltas, 0.0)      # a formation's δ_ii (unused by any view; the wire wants 0)
    return view_from_scene(states, 0, deltas)


def polygon(robots: int, side: float = 5.0) -> np.ndarray:
    """(robots, 2) vertices of a regular polygon with the given side."""
    radius = side / (2 * np.sin(np.pi / robots))
    a = 2 * np.pi * np.arange(robots) / robots
    return radius * np.column_stack([np.cos(a), np.sin(a)])


def polygon_deltas(robots: int, side: float = 5.0) -> np.ndarray:
    v = polygon(robots, side)
    return np.linalg.norm(v[:, None] - v[None], axis=-1)


# ---------- Closed-loop episodes for controller tests, on the runtime's own loop

def scenario_of(start: np.ndarray, deltas: np.ndarray, mode: str, config: ControllerConfig, seed: int,
                duration: float, substeps: int = 10) -> Scenario:
    """The scenario of an episode from ``start`` (R, 4) towards ``deltas`` (R, R), robot i on vertex i."""
    start, deltas = np.asarray(start, dtype=float), np.asarray(deltas, dtype=float)
    base = Scenario()
    return base.with_overrides(
        name="simulate", seed=seed, duration=duration, controller=mode,
        robots=RobotsSpec(count=len(start), initial=tuple(tuple(float(v) for v in row) for row in start)),
        formation=FormationSpec(shape="explicit", deltas=tuple(tuple(float(v) for v in row) for row in deltas),
                                slots="by_id"),
        sensing=dataclasses.replace(base.sensing, k=min(base.sensing.k, len(start) - 1)),   # complete graph
        world=dataclasses.replace(WorldSpec(), dt=config.dt, substeps=substeps,
                                  sigma_theta=config.sigma_theta, sigma_v=config.sigma_v))


def simulate(start: np.ndarray, deltas: np.ndarray, mode: str, config: ControllerConfig, seed: int,
        duration: float, substeps: int = 10) -> float:
    """Total discounted cost (17) over all robots of one closed-loop episode.

    The noise stream depends only on the seed, so runs of different modes from
    the same start and seed use common random numbers.
    """
    sc = scenario_of(start, deltas, mode, config, seed, duration, substeps)
    _, rec = run_recorded(sc, config)
    params = {k: getattr(config, k) for k in ("lam", "sigma_theta", "sigma_v", "q_r", "q_theta", "q_v", "beta")}
    return float(metrics.accumulated_cost(rec.t, rec.states, rec.commands, rec.deltas, params, config.dt,
                                          True).sum())


# ---------- A world and agents as real processes (tests/world, tests/agents, tests/launch)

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
        env = {**os.environ, "PYTHONPATH": str(REPO), "PYTHONUNBUFFERED": "1"}
        p = subprocess.Popen([sys.executable, *args], stdout=out, stderr=err, cwd=str(REPO), env=env)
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


# ---------- Records of launched runs

def jsonl_rows(path: Path, skip_bad: bool = False) -> list[dict]:
    """The JSON lines of ``path`` as written so far ([] without the file): a line that does not
    parse (one being written) ends the list, or with ``skip_bad`` is skipped."""
    rows = []
    for line in path.read_text().splitlines() if path.exists() else []:
        try:
            rows.append(json.loads(line))
        except ValueError:
            if not skip_bad:
                break
    return rows


def trajectory_rows(run_dir):
    return jsonl_rows(run_dir / "trajectory.jsonl")


def events_of(run_dir):
    return jsonl_rows(run_dir / "events.jsonl", skip_bad=True)


def pentagon_reference(tmp, **world):
    """The pentagon with a short command timeout, as a file of its own."""
    text = (REPO / "launch" / "scenarios" / "pentagon-infinite.toml").read_text()
    text = text.replace('mode = "infinite"', 'mode = "reference"')
    for key, value in world.items():
        text = text.replace("[world]\n", f"[world]\n{key} = {value}\n", 1) if key not in text else \
            "\n".join(f"{key} = {value}" if line.startswith(f"{key} =") else line
                      for line in text.splitlines())
    path = tmp / "pentagon-test.toml"
    path.write_text(text)
    return path


# ---------- The step loop against an in-memory link (tests/world/test_stepping.py)

class FakeClock:
    """Simulated wall time: it advances only when the stepper waits on an empty link, so
    real-time stepping is judged the same however loaded the machine is."""

    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


class FakeLink:
    """Agents simulated in-process: `answer(obs) -> list of (key, payload)` per observation."""

    def __init__(self, ns: str, n: int, answer, clock: FakeClock):
        self.ns, self.answer, self.clock = ns, answer, clock
        self.queue = [("join", f"{ns}/alive/agent/{i}", None) for i in range(n)]
        self.formations: list[Formation] = []

    def announce(self):
        pass

    def publish_formation(self, payload):
        self.formations.append(decode(payload))

    def publish_observation(self, i, payload):
        obs = decode(payload, expect=Observation)
        self.queue += [("cmd", key, p) for key, p in self.answer(obs)]

    def publish_state(self, payload):
        pass

    def poll(self, timeout):
        if self.queue:
            return self.queue.pop(0)
        self.clock.now += max(0.0, timeout)
        return None


def coast(obs):
    return [(f"formation/agent/{obs.agent_id}/cmd", encode(Command(obs.agent_id, obs.step, 0.1, 0.0, 0.1)))]
