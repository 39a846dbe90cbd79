"""``python -m experiments.bench``: what the distributed runtime costs, measured in one run.

1. **Lockstep transport overhead per step**, 5 agents, ``reference`` (no
   smoother): the per-step wall time of the real runtime (world + 5 agent
   processes over Zenoh on loopback, started by ``python -m launch``) against a
   baseline measured in the same run: the same steps in one process with no
   transport (sensing, the five reference-law commands, Euler–Maruyama, the
   record line), built from the world's and the controller's own functions.
2. **Wall time of a 60 s pentagon episode** with the ``infinite`` controller
   (target ≤ 6 s on 2 cores, ≥ 10× faster than real time), stepping only and
   including process start-up.
3. **Swarms** (``--swarm``; issue 11): at 5, 30 and 100 agents (lattice, k-nearest
   k = 6, infinite, 20 lockstep steps), the start-up (from ``python -m launch`` to
   every liveliness token seen by a client here), the PSS of each agent
   (``psutil`` ``memory_full_info().pss``, sampled at the second step), the
   per-step wall time against the ideal (the agents' compute CPU per step divided by
   the cores) measured two ways: replayed from the record in this process after the
   run (``time.process_time``: the controller hot in one process, at another moment
   of a machine whose speed drifts), and in the run (each agent's own
   ``time.thread_time`` around its controller calls, printed in its exit line: the
   same moments as the wall time, in processes that share the cores), and the CPU
   the world and the agents used per step (where the rest goes). Baseline in the
   same run: each agent started by its own ``exec`` (``--no-zygote``) at 5 and 30
   agents.
4. **Inbox** (``--inbox``, this section only): 30 agent-like processes (a session,
   an agent's three declarations, a pure-Python loop in the main thread) deliver
   their inbox through zenoh-python's indirect callbacks (``protocol.node``) or,
   the baseline, through a channel and a pump thread per declaration; rounds
   alternate in one run; the work done per second and the voluntary context
   switches per second.

3. **Viewing cost** (``--viewing``, this section only): what ``run.mcap`` and a live
   viewer cost the 60 s ``pentagon-infinite`` lockstep episode. MCAP writing: the CPU
   time of writing the episode's record through the world's own channel functions
   (``viewing.export``, the same calls the world makes per line) over the episode's
   stepping wall time (target ≤ 3 %), and end to end, the stepping wall with
   ``run.mcap`` against ``--no-mcap``. Viewer: the stepping wall with ``--view`` and a
   Foxglove WebSocket client subscribed to every channel, against no viewer (target
   ≤ 5 %), and the viewer process's CPU time (psutil) per stepping second. Episodes
   alternate (no-mcap, mcap, viewer; the next repetition in reverse order) ``--reps``
   times; medians over the repetitions and their ratios. **The machine's speed
   drifts** (the same bit-identical lockstep episode by tens of per cent within
   minutes, docs/benchmarks.md, the agents' pure compute moving with it), which blurs ratios
   between episodes by more than the 3-5 % to be shown. The figure that the drift does
   not blur: **within one run**, a viewed episode whose viewer process is stopped
   (SIGSTOP) and resumed every ``TOGGLE_S`` s, the mean step with the viewer (and its
   client) running against the steps while it is stopped, plus the CPU share the
   world spends encoding record lines for viewers (it does so in both phases).

Per-step wall times of the runtime are the intervals between consecutive
``{ns}/world/state`` samples (one per step), received by a Zenoh client of this
process; it is opened after the launcher is started (never fork with a session open).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from launch import catalog
from protocol.zconfig import free_port


def in_process_steps(plan: catalog.Plan, mode: str, steps: int) -> np.ndarray:
    """(steps,) wall seconds per step of the world + controllers in one process, no transport."""
    from agents.controller import compute_control
    from agents.view import LocalView, Neighbor
    from world.dynamics import initial_states, noise_rng, step
    from world.formation import formation_matrix
    from world.sensing import neighbor_sets, observe

    from world.record import RunWriter

    sc = plan.scenario
    config = plan.config
    tmp = tempfile.TemporaryDirectory(prefix="bench-baseline-")
    writer = RunWriter(Path(tmp.name) / "run", "", {})
    states = initial_states(sc)
    deltas, _ = formation_matrix(sc.formation, states[:, :2])
    rng = noise_rng(sc.seed)
    count = len(states)
    out = np.empty(steps)
    for k in range(steps):
        start = time.perf_counter()
        graph = neighbor_sets(states, sc.sensing.graph, sc.sensing.k, sc.sensing.radius)
        omega, accel = np.zeros(count), np.zeros(count)
        commands, compute = np.zeros((count, 4)), np.zeros(count)
        for i in range(count):
            own, rows = observe(states, i, graph[i])
            view = LocalView(own, tuple(Neighbor(m, (rx, ry), rh, vm, float(deltas[i, m]))
                                        for m, rx, ry, rh, vm in rows))
            cmd = compute_control(view, mode, config)
            omega[i], accel[i] = cmd.omega, cmd.accel
            commands[i] = (cmd.omega_ref, cmd.accel_ref, cmd.omega_corr, cmd.accel_corr)
            compute[i] = cmd.compute_ms
        writer.step(k, k * sc.world.dt, states, commands, np.column_stack([omega, accel]),
                    list(compute), [], 0)
        states = step(states, omega, accel, sc.world.dt, sc.world.substeps,
                      sc.world.sigma_theta, sc.world.sigma_v, rng)
        out[k] = time.perf_counter() - start
    writer.close()
    tmp.cleanup()
    return out


class StateClock:
    """Arrival times of ``{ns}/world/state`` samples (one per world step), drained by a thread."""

    def __init__(self, endpoint: str, namespace: str, deadline: float) -> None:
        from launch.watch import open_watch

        self.times: list[float] = []
        self.node = open_watch([endpoint], deadline, name="bench")
        if self.node is None:
            raise RuntimeError(f"bench: could not connect to {endpoint}")
        self.node.subscribe("state", f"{namespace}/world/state")
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while self.node.session is not None:
            if self.node.next(0.1) is not None:
                self.times.append(time.perf_counter())

    def close(self) -> None:
        self.node.close()
        self._thread.join(1.0)


def runtime_episode(scenario: str, controller: str, duration: float, seed: int,
                    timeout: float = 300.0) -> dict:
    """Run ``python -m launch`` once; per-step wall times and total wall time."""
    plan = catalog.plan(scenario, controller=controller, duration=duration, seed=seed)
    port = free_port()
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        out = Path(tmp) / "run"
        argv = [sys.executable, "-m", "launch", scenario, "--controller", controller,
                "--duration", str(duration), "--seed", str(seed), "--stepping", "lockstep",
                "--port", str(port), "--out", str(out), "--quiet"]
        start = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
        clock = StateClock(f"tcp/127.0.0.1:{port}", plan.namespace, time.monotonic() + 60.0)
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        finally:
            if proc.poll() is None:
                proc.kill()
            clock.close()
        total = time.perf_counter() - start
        if proc.returncode != 0:
            raise RuntimeError(f"bench: launch exited {proc.returncode}:\n{stderr[-2000:]}")
        metrics = json.loads((out / "metrics.json").read_text())
    arrivals = np.asarray(clock.times)
    return {"per_step": np.diff(arrivals), "stepping_wall": float(arrivals[-1] - arrivals[0])
            if len(arrivals) > 1 else float("nan"), "total_wall": total,
            "steps": int(metrics.get("completed_steps", len(arrivals))), "metrics": metrics,
            "summary": stdout}


def _viewing_episode(plan: catalog.Plan, duration: float, seed: int, extra: list[str], run_dir: Path,
                     view_port: int | None = None, timeout: float = 300.0, toggle_s: float | None = None) -> dict:
    """One ``python -m launch`` episode with ``extra`` options, its record kept in ``run_dir``;
    with ``view_port``, a WebSocket client subscribes to every channel while it runs; with
    ``toggle_s`` too, the viewer process is stopped (SIGSTOP) and resumed every ``toggle_s``
    s once it streams (``phases``: (time, running) of each change)."""
    port = free_port()
    argv = [sys.executable, "-m", "launch", "pentagon-infinite", "--controller", "infinite",
            "--duration", str(duration), "--seed", str(seed), "--stepping", "lockstep",
            "--port", str(port), "--out", str(run_dir), "--quiet", *extra]
    if view_port is not None:
        argv += ["--view", "--view-port", str(view_port)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    clock = StateClock(f"tcp/127.0.0.1:{port}", plan.namespace, time.monotonic() + 180.0)
    watcher = _Watcher(view_port) if view_port is not None else None
    toggler = _Toggler(watcher, proc, toggle_s) if watcher is not None and toggle_s else None
    try:
        _stdout, stderr = proc.communicate(timeout=timeout)
    finally:
        if toggler is not None:
            toggler.stop()
        if proc.poll() is None:
            proc.kill()
        clock.close()
        if watcher is not None:
            watcher.stop()
    if proc.returncode != 0:
        raise RuntimeError(f"bench: launch exited {proc.returncode}:\n{stderr[-2000:]}")
    arrivals = np.asarray(clock.times)
    return {"stepping_wall": float(arrivals[-1] - arrivals[0]), "per_step": np.diff(arrivals),
            "ws_messages": watcher.count if watcher is not None else 0,
            "viewer_cpu": watcher.viewer_cpu if watcher is not None else float("nan"),
            "arrivals": arrivals, "phases": toggler.phases if toggler is not None else []}


class _Toggler:
    """Stops and resumes the viewer process every ``period`` s once it streams, so that one
    run has steps with and without a viewer at the same machine speed; always resumes it."""

    def __init__(self, watcher: "_Watcher", proc: subprocess.Popen, period: float) -> None:
        self.phases: list[tuple[float, bool]] = []
        self._watcher, self._proc, self._period = watcher, proc, period
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import signal

        while not self._stop.is_set() and (self._watcher.count == 0 or self._watcher.process is None):
            if self._proc.poll() is not None:
                return
            time.sleep(0.05)
        viewer = self._watcher.process
        running = True
        self.phases.append((time.perf_counter(), True))
        try:
            while not self._stop.wait(self._period) and self._proc.poll() is None:
                running = not running
                viewer.send_signal(signal.SIGCONT if running else signal.SIGSTOP)
                self.phases.append((time.perf_counter(), running))
        except Exception:   # the viewer has exited
            pass
        finally:
            try:
                viewer.send_signal(signal.SIGCONT)
            except Exception:
                pass

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)


def split_by_phase(arrivals: np.ndarray, phases: list[tuple[float, bool]]) -> dict[bool, np.ndarray]:
    """The step intervals lying wholly inside a phase, by whether the viewer ran."""
    out: dict[bool, list[float]] = {True: [], False: []}
    bounds = [t for t, _ in phases] + [float("inf")]
    for (start, running), end in zip(phases, bounds[1:]):
        inside = arrivals[(arrivals >= start) & (arrivals <= end)]
        out[running] += list(np.diff(inside))
    return {k: np.asarray(v) for k, v in out.items()}


class _Watcher:
    """A Foxglove WebSocket client (subprotocol foxglove.sdk.v1) in a thread: subscribes to
    every advertised channel and counts the messages it receives."""

    def __init__(self, port: int) -> None:
        import asyncio

        self.count = 0
        self.viewer_cpu = float("nan")   # CPU s of the viewer process (psutil), last sample
        self.process = None              # the viewer's psutil.Process, once found
        self._port = port
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run(port)), daemon=True)
        self._thread.start()

    async def _run(self, port: int) -> None:
        import asyncio

        import websockets

        deadline = time.monotonic() + 60
        while not self._stop.is_set():
            try:
                async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                                              max_size=None) as ws:
                    next_id = 1
                    while not self._stop.is_set():
                        try:
                            msg = await asyncio.wait_for(ws.recv(), 0.5)
                        except asyncio.TimeoutError:
                            continue
                        self._sample_cpu()
                        if isinstance(msg, str):
                            body = json.loads(msg)
                            if body.get("op") == "advertise":
                                subs = [{"id": next_id + k, "channelId": c["id"]}
                                        for k, c in enumerate(body["channels"])]
                                next_id += len(subs)
                                await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        else:
                            self.count += 1
            except (OSError, websockets.exceptions.WebSocketException):
                if time.monotonic() > deadline:
                    return
                await asyncio.sleep(0.2)

    def _sample_cpu(self) -> None:
        """The viewer's CPU time, twice a second (the process is looked up once: scanning every
        process's command line each time would itself cost the run CPU)."""
        try:
            import psutil
        except ImportError:
            return
        now = time.monotonic()
        if now < getattr(self, "_next_sample", 0.0):
            return
        self._next_sample = now + 0.5
        if self.process is None:
            marker = f"view --port {self._port}"
            self.process = next((p for p in psutil.process_iter(["cmdline"])
                                 if marker in " ".join(p.info["cmdline"] or ())), None)
        if self.process is not None:
            try:
                t = self.process.cpu_times()
                self.viewer_cpu = t.user + t.system
            except psutil.Error:
                pass

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)


def mcap_write_cpu(run_dir: Path) -> tuple[float, int]:
    """(CPU seconds, rows) to write ``run_dir``'s record as MCAP with the world's functions."""
    from viewing.export import load_run
    from world.foxglove_channels import McapRecord, record_order

    rows, events, scenario_text, meta, radius = load_run(run_dir)
    lines = list(record_order(rows, events))
    with tempfile.TemporaryDirectory(prefix="bench-mcap-") as tmp:
        start = time.process_time()
        with McapRecord(Path(tmp) / "run.mcap", scenario_text, meta, radius) as record:
            for stream, line in lines:
                record.line(stream, line)
        return time.process_time() - start, len(rows)


TOGGLE_S = 1.5   # s per phase of the within-run viewer on/off measurement


def record_tap_cpu(run_dir: Path) -> float:
    """CPU seconds the world spends on a viewer's behalf for ``run_dir``'s record: one
    ``RecordLine`` checked and encoded per record line (``world.process``'s viewer tap)."""
    from protocol.codec import encode
    from protocol.messages import RecordLine
    from viewing.export import load_run
    from world.foxglove_channels import record_order

    rows, events, _scenario, _meta, radius = load_run(run_dir)
    lines = list(record_order(rows, events))
    start = time.process_time()
    for stream, line in lines:
        encode(RecordLine(stream, 1, radius, line))
    return time.process_time() - start


def viewing_cost(seed: int, duration: float, reps: int) -> dict:
    """Section 3 (see the module docstring): medians and ratios of one run."""
    plan = catalog.plan("pentagon-infinite", controller="infinite", duration=duration, seed=seed)
    walls: dict[str, list[float]] = {"no_mcap": [], "mcap": [], "viewer": []}
    write_cpu, ws_messages, viewer_cpu, tap, toggled = [], [], [], [], []
    with tempfile.TemporaryDirectory(prefix="bench-view-") as tmp:
        for r in range(reps):
            for name in (list(walls) if r % 2 == 0 else list(walls)[::-1]):
                run_dir = Path(tmp) / f"{name}-{r}"
                extra = ["--no-mcap"] if name == "no_mcap" else []
                ep = _viewing_episode(plan, duration, seed, extra, run_dir,
                                      view_port=free_port() if name == "viewer" else None)
                walls[name].append(ep["stepping_wall"])
                if name == "mcap":
                    cpu, rows = mcap_write_cpu(run_dir)
                    write_cpu.append(cpu)
                if name == "viewer":
                    ws_messages.append(ep["ws_messages"])
                    viewer_cpu.append(ep["viewer_cpu"] / ep["stepping_wall"])
                    tap.append(record_tap_cpu(run_dir) / ep["stepping_wall"])
                print(f"  {name:8s} rep {r + 1}/{reps}: stepping wall {ep['stepping_wall']:.2f} s", flush=True)
            ep = _viewing_episode(plan, duration, seed, [], Path(tmp) / f"toggled-{r}",
                                  view_port=free_port(), toggle_s=TOGGLE_S)
            split = split_by_phase(ep["arrivals"], ep["phases"])
            if len(split[True]) and len(split[False]):
                on, off = float(np.mean(split[True])), float(np.mean(split[False]))
                toggled.append(on / off - 1.0)
                print(f"  toggled  rep {r + 1}/{reps}: {len(ep['phases'])} phases of {TOGGLE_S:g} s; mean step "
                      f"{1e3 * on:.2f} ms viewer running ({len(split[True])} steps), {1e3 * off:.2f} ms stopped "
                      f"({len(split[False])}): {100 * toggled[-1]:+.1f} %", flush=True)
    med = {k: float(np.median(v)) for k, v in walls.items()}
    return {"stepping_wall_s": med, "mcap_write_cpu_s": float(np.median(write_cpu)),
            "mcap_write_ratio": float(np.median(write_cpu)) / med["mcap"],
            "mcap_end_to_end_ratio": med["mcap"] / med["no_mcap"] - 1.0,
            "viewer_ratio": med["viewer"] / med["mcap"] - 1.0,
            "viewer_toggled_ratio": float(np.median(toggled)) if toggled else float("nan"),
            "viewer_toggled_reps": [float(x) for x in toggled],
            "world_tap_ratio": float(np.median(tap)) if tap else float("nan"),
            "ws_messages_median": float(np.median(ws_messages)), "reps": reps,
            "viewer_cpu_share": float(np.median(viewer_cpu)),
            "rows": rows}

# ----------------------------------------------------------------- inbox (issue 11, point 4)
INBOX_PROCESSES = 30
INBOX_SECONDS = 4.0

# One agent-like process: a Zenoh session (loopback, listening nowhere) and the three
# declarations an agent has (observations, formation, the world's liveliness), delivered
# into one inbox either the project's way (``Node``: zenoh-python's indirect callback) or the
# baseline way (a FifoChannel per declaration and a pump thread calling ``recv``, as the
# node did before the inbox change). Its main thread does the agent's part: pure-Python work
# (a stand-in for the controller) in a loop. Prints one JSON line: the work done per second,
# the process's CPU per second and its threads' voluntary context switches per second.
_INBOX_CHILD = r"""
import json, os, queue, sys, threading, time
import zenoh
from protocol.node import Node, Transport
mode, seconds = sys.argv[1], float(sys.argv[2])
node = Node(Transport(), "bench").open()
keys = ("bench/obs", "bench/formation", "bench/alive")
if mode == "callback":
    for k in keys:
        node.subscribe(k, k)
else:
    inbox, subs = queue.SimpleQueue(), []
    def pump(tag, sub):
        try:
            while True:
                inbox.put((tag, sub.recv()))
        except Exception:
            return
    for k in keys:
        sub = node.session.declare_subscriber(k, zenoh.handlers.FifoChannel(256))
        subs.append(sub)
        threading.Thread(target=pump, args=(k, sub), daemon=True).start()
def switches():
    total = 0
    for t in os.listdir("/proc/self/task"):
        for line in open(f"/proc/self/task/{t}/status"):
            if line.startswith("voluntary_ctxt_switches"):
                total += int(line.split()[1])
    return total
print("ready", flush=True)
sys.stdin.readline()
c0, s0, t0, work = time.process_time(), switches(), time.monotonic(), 0
while time.monotonic() - t0 < seconds:
    x = 0
    for i in range(2000):
        x += i * i
    work += 1
dt = time.monotonic() - t0
print(json.dumps({"work_per_s": work / dt, "cpu_per_s": (time.process_time() - c0) / dt,
                  "switches_per_s": (switches() - s0) / dt}), flush=True)
node.close()
if mode != "callback":
    os._exit(0)
"""


def inbox_round(mode: str, processes: int = INBOX_PROCESSES, seconds: float = INBOX_SECONDS) -> dict:
    """``processes`` agent-like processes delivering their inbox ``mode``'s way ("callback"
    or "pump"), all working at once for ``seconds``: medians over the processes."""
    repo = Path(__file__).resolve().parents[1]   # ``python -c`` imports from its working directory
    procs = [subprocess.Popen([sys.executable, "-c", _INBOX_CHILD, mode, repr(seconds)], cwd=repo,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) for _ in range(processes)]
    try:
        for p in procs:
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("bench: an inbox process did not start")
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        rows = [json.loads(p.stdout.readline()) for p in procs]
    finally:
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def inbox_section(rounds: int = 2) -> dict:
    """The inbox's cost: callback against pump rounds, alternating (ABBA...) in this run."""
    order = [m for i in range(rounds) for m in (("callback", "pump") if i % 2 == 0 else ("pump", "callback"))]
    results: dict[str, list[dict]] = {"callback": [], "pump": []}
    for mode in order:
        results[mode].append(inbox_round(mode))
    med = {m: {k: float(np.median([r[k] for r in rs])) for k in rs[0]} for m, rs in results.items()}
    return {"processes": INBOX_PROCESSES, "seconds": INBOX_SECONDS, "rounds": rounds, **med,
            "work_ratio": med["callback"]["work_per_s"] / med["pump"]["work_per_s"]}


def print_inbox(r: dict) -> None:
    print(f"inbox: {r['processes']} agent-like processes (3 declarations each, a pure-Python loop in the "
          f"main thread) on the cores at once, {r['seconds']:g} s, {r['rounds']} rounds each way, alternating")
    for m in ("pump", "callback"):
        x = r[m]
        print(f"  {m:<8}  work {x['work_per_s']:8.0f}/s per process  CPU {x['cpu_per_s']:.3f} s/s  "
              f"voluntary switches {x['switches_per_s']:7.1f}/s per process")
    print(f"  callback / pump: {r['work_ratio']:.3f}x the work done; voluntary switches per process "
          f"{r['pump']['switches_per_s']:.1f}/s -> {r['callback']['switches_per_s']:.1f}/s")


# ----------------------------------------------------------------- swarm (issue 11, points 3-4)
SWARM_SIZES = (5, 30, 100)
SWARM_STEPS = 20


def swarm_scenario(directory: Path, robots: int, steps: int = SWARM_STEPS, seed: int = 1) -> Path:
    """A lattice team of ``robots`` with k-nearest sensing (k = 6 or robots - 1), the
    infinite-horizon controller, ``steps`` lockstep steps; written to ``directory``."""
    k = min(6, robots - 1)
    box = max(10.0, 6.0 * robots ** 0.5)       # room for min_separation 2 m at any size
    path = directory / f"swarm-{robots}.toml"
    path.write_text(f"""name = "swarm-{robots}"
seed = {seed}
duration = {steps * 0.1!r}
stepping = "lockstep"
[robots]
count = {robots}
box = {box!r}
[formation]
shape = "lattice"
spacing = 5.0
[sensing]
graph = "knearest"
k = {k}
[world]
command_timeout = 120.0
[controller]
mode = "infinite"
""", encoding="utf-8")
    return path


def _run_processes(port: int):
    """psutil processes of the run on ``port``: (world, agents, zygote or None)."""
    import psutil

    marker = f"127.0.0.1:{port}"
    world, agents = None, []
    for p in psutil.process_iter(["cmdline"]):
        cmd = p.info["cmdline"] or []
        text = " ".join(cmd)
        if marker not in text:
            continue
        if "agents" in cmd[:5] and "--id" in cmd:
            agents.append(p)
        elif "world" in cmd[:5]:
            world = p
    zygote = None
    if agents:
        try:
            parent = agents[0].parent()
            if parent is not None and "launch.zygote" in " ".join(parent.cmdline()):
                zygote = parent
        except psutil.Error:
            pass
    return world, agents, zygote


def _cpu(procs) -> float:
    import psutil

    total = 0.0
    for p in procs:
        try:
            t = p.cpu_times()
            total += t.user + t.system
        except psutil.Error:
            pass
    return total


def compute_cpu_per_step(run_dir: Path, plan: catalog.Plan) -> np.ndarray:
    """(K,) CPU seconds of all agents' controller calls per recorded step, replayed in this
    process on the record's states (``time.process_time`` per call: the work the run's agents
    did, measured without their scheduling and transport)."""
    from agents.controller import compute_control, warm_up
    from agents.view import LocalView, Neighbor
    from world.formation import formation_matrix
    from world.record import read_record
    from world.sensing import neighbor_sets, observe

    sc = plan.scenario
    config = plan.config
    warm_up(plan.controller, config)
    record = read_record(run_dir)
    deltas, _ = formation_matrix(sc.formation, record.states[0][:, :2])
    out = []
    for states in record.states[:-1]:
        graph = neighbor_sets(states, sc.sensing.graph, sc.sensing.k, sc.sensing.radius)
        cpu = 0.0
        for i in range(len(states)):
            own, rows = observe(states, i, graph[i])
            view = LocalView(own, tuple(Neighbor(m, (rx, ry), rh, vm, float(deltas[i, m]))
                                        for m, rx, ry, rh, vm in rows))
            t = time.process_time()
            compute_control(view, plan.controller, config)
            cpu += time.process_time() - t
        out.append(cpu)
    return np.asarray(out)


def inrun_compute_cpu_per_step(run_dir: Path) -> float | None:
    """CPU seconds per step of all agents' controller calls as the agents measured them in the
    run (``time.thread_time`` around each ``compute_control``; each agent prints the mean in
    its exit line, kept in RUN_DIR/logs/agent-N.log); None if an agent's line is missing."""
    total = 0.0
    logs = sorted((run_dir / "logs").glob("agent-*.log"))
    for path in logs:
        stats = None
        for line in path.read_text(encoding="utf-8").splitlines():
            if line.startswith("{") and "compute_cpu_ms_mean" in line:
                stats = json.loads(line)
        if stats is None or stats["compute_cpu_ms_mean"] is None:
            return None
        total += stats["compute_cpu_ms_mean"] / 1e3
    return total if logs else None


def swarm_episode(scenario: Path, robots: int, zygote: bool = True, timeout: float = 600.0) -> dict:
    """One ``python -m launch`` of ``scenario``: start-up (launch to every token seen here),
    PSS per agent (psutil ``memory_full_info().pss``, sampled at the second step), per-step
    wall times, the CPU the world and the agents used per step, and the record's directory."""
    from launch.watch import AliveWatch, open_watch

    plan = catalog.plan(str(scenario))
    port = free_port()
    tmp = tempfile.mkdtemp(prefix="bench-swarm-")
    out = Path(tmp) / "run"
    argv = [sys.executable, "-m", "launch", str(scenario), "--port", str(port), "--out", str(out),
            "--quiet", "--alive-timeout", str(timeout)] + ([] if zygote else ["--no-zygote"])
    start = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    clock = node = None
    result: dict = {"robots": robots, "zygote": zygote}
    try:
        # both clients open while the run starts (a short run may be over before the tokens are seen)
        clock = StateClock(f"tcp/127.0.0.1:{port}", plan.namespace, time.monotonic() + timeout)
        node = open_watch([f"tcp/127.0.0.1:{port}"], time.monotonic() + timeout, name="bench-alive")
        if node is None:
            raise RuntimeError("bench: could not connect to the world")
        watch = AliveWatch(node, plan.namespace)
        deadline = time.monotonic() + timeout
        while len(watch.snapshot()[1]) < robots + 1:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"bench: not all up ({len(watch.snapshot()[1])}/{robots + 1})")
            watch.wait_change(0.05)
        result["startup_s"] = time.perf_counter() - start
        node.close()
        node = None
        steps = int(round(plan.duration / plan.scenario.world.dt))
        while len(clock.times) < 2 and proc.poll() is None:
            time.sleep(0.01)
        world, agents, zyg = _run_processes(port)
        cpu0 = (_cpu([world] if world else []), _cpu(agents), len(clock.times))
        pss = []
        for p in agents:
            try:
                pss.append(p.memory_full_info().pss / 2 ** 20)
            except Exception:
                pass
        result["pss_mb"] = pss
        result["world_pss_mb"] = world.memory_full_info().pss / 2 ** 20 if world else None
        result["zygote_pss_mb"] = zyg.memory_full_info().pss / 2 ** 20 if zyg else None
        while len(clock.times) < steps - 2 and proc.poll() is None:
            time.sleep(0.01)
        cpu1 = (_cpu([world] if world else []), _cpu(agents), len(clock.times))
        n = cpu1[2] - cpu0[2]
        alive = all(p.is_running() for p in agents + ([world] if world else []))
        result["world_cpu_per_step_s"] = (cpu1[0] - cpu0[0]) / n if n > 0 and alive else float("nan")
        result["agents_cpu_per_step_s"] = (cpu1[1] - cpu0[1]) / n if n > 0 and alive else float("nan")
        proc.communicate(timeout=timeout)
    finally:
        if node is not None:
            node.close()
        if clock is not None:
            clock.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"bench: launch exited {proc.returncode}")
    result["per_step_s"] = np.diff(np.asarray(clock.times))
    result["metrics"] = json.loads((out / "metrics.json").read_text())
    result["run_dir"] = out
    return result


def swarm_section(sizes=SWARM_SIZES, repeats: int = 1, exec_baseline: tuple[int, ...] = (5, 30),
                  cores: int | None = None) -> dict:
    """Start-up, PSS and per-step cost at each team size (medians over ``repeats``), with the
    exec-per-agent start-up and PSS (``--no-zygote``) at ``exec_baseline`` sizes as the baseline
    measured in the same run, and the ideal per-step time: the agents' compute CPU / cores."""
    import os
    import shutil

    cores = cores or os.cpu_count() or 1
    tmp = Path(tempfile.mkdtemp(prefix="bench-swarm-scenarios-"))
    rows = []
    for n in sizes:
        scenario = swarm_scenario(tmp, n)
        plan = catalog.plan(str(scenario))
        for zygote in (True, False):
            if not zygote and n not in exec_baseline:
                continue
            eps = [swarm_episode(scenario, n, zygote) for _ in range(repeats)]
            row = {"robots": n, "zygote": zygote,
                   "startup_s": float(np.median([e["startup_s"] for e in eps])),
                   "pss_mb_median": float(np.median(np.concatenate([e["pss_mb"] for e in eps]))),
                   "pss_mb_max": float(np.max(np.concatenate([e["pss_mb"] for e in eps]))),
                   "world_pss_mb": eps[0]["world_pss_mb"], "zygote_pss_mb": eps[0]["zygote_pss_mb"],
                   "step_s_median": float(np.median(np.concatenate([e["per_step_s"] for e in eps]))),
                   "world_cpu_per_step_s": float(np.median([e["world_cpu_per_step_s"] for e in eps])),
                   "agents_cpu_per_step_s": float(np.median([e["agents_cpu_per_step_s"] for e in eps]))}
            compute = compute_cpu_per_step(eps[0]["run_dir"], plan)
            row["compute_cpu_per_step_s"] = float(np.median(compute))
            row["ideal_step_s"] = row["compute_cpu_per_step_s"] / cores
            row["step_over_ideal"] = row["step_s_median"] / row["ideal_step_s"]
            inrun = [inrun_compute_cpu_per_step(e["run_dir"]) for e in eps]
            row["inrun_compute_cpu_per_step_s"] = float(np.median(inrun)) if None not in inrun else None
            row["step_over_inrun_ideal"] = (row["step_s_median"] * cores / row["inrun_compute_cpu_per_step_s"]
                                            if row["inrun_compute_cpu_per_step_s"] else None)
            # load-independent: all the CPU the run's processes spent per step over the compute
            row["cpu_over_compute"] = ((row["world_cpu_per_step_s"] + row["agents_cpu_per_step_s"])
                                       / row["compute_cpu_per_step_s"])
            row["load_average_1min"] = os.getloadavg()[0]
            row["fallbacks"] = sum(int(e["metrics"].get("fallbacks") or 0) for e in eps)
            rows.append(row)
            for e in eps:
                shutil.rmtree(e["run_dir"].parent, ignore_errors=True)
    shutil.rmtree(tmp, ignore_errors=True)
    return {"cores": cores, "rows": rows}


def print_swarm(section: dict) -> None:
    print(f"swarm: lattice, k-nearest (k = 6), infinite, lockstep, {SWARM_STEPS} steps, "
          f"{section['cores']} cores; start-up = launch to every token; PSS per agent; "
          "ideal step = the agents' compute CPU / cores: replayed here after the run (hot, one "
          "process), and in-run (each agent's own thread CPU of its controller calls, same moments)")
    print("  robots  start    up, s  PSS/agent MB (max)  step ms  ideal ms  ratio  in-run ideal ms  ratio  "
          "CPU/step s: world, agents (compute), all/compute  load")
    by = {(r["robots"], r["zygote"]): r for r in section["rows"]}
    for r in section["rows"]:
        base = by.get((r["robots"], False))
        vs = "" if not r["zygote"] or base is None else \
            f"  [exec: {base['startup_s'] / r['startup_s']:.1f}x slower up, " \
            f"{base['pss_mb_median'] / r['pss_mb_median']:.1f}x PSS]"
        print(f"  {r['robots']:>6}  {'zygote' if r['zygote'] else 'exec':<6} {r['startup_s']:>7.1f}  "
              f"{r['pss_mb_median']:>9.1f} ({r['pss_mb_max']:.1f})  {r['step_s_median'] * 1e3:>8.1f}  "
              f"{r['ideal_step_s'] * 1e3:>8.1f}  {r['step_over_ideal']:>5.2f}  "
              f"{_or_dash(r['inrun_compute_cpu_per_step_s'], 1e3 / section['cores'], 15, 1)}  "
              f"{_or_dash(r['step_over_inrun_ideal'], 1.0, 5, 2)}  "
              f"{r['world_cpu_per_step_s']:.3f}, {r['agents_cpu_per_step_s']:.3f} "
              f"({r['compute_cpu_per_step_s']:.3f}), {r['cpu_over_compute']:.2f}  "
              f"{r['load_average_1min']:.0f}{vs}")


def _or_dash(x: float | None, scale: float, width: int, digits: int) -> str:
    return f"{'-':>{width}}" if x is None else f"{x * scale:>{width}.{digits}f}"


def _ms(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q) * 1e3)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="10 s episodes instead of 60 s")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object too")
    p.add_argument("--viewing", action="store_true",
                   help="only section 3: what run.mcap and a live viewer cost the pentagon-infinite episode")
    p.add_argument("--reps", type=int, default=3, help="--viewing: episodes per configuration (default 3)")
    p.add_argument("--inbox", action="store_true",
                   help="only the inbox section: zenoh callbacks against channel pumps in agent-like processes")
    p.add_argument("--swarm", action="store_true",
                   help="only the swarm section: start-up, PSS and per-step cost at 5, 30, 100 agents")
    p.add_argument("--sizes", default=",".join(map(str, SWARM_SIZES)), metavar="N,N,...",
                   help="team sizes of the swarm section")
    p.add_argument("--repeats", type=int, default=1, help="episodes per size in the swarm section")
    args = p.parse_args(argv)
    if args.inbox:
        section = inbox_section()
        print_inbox(section)
        if args.json:
            print(json.dumps(section))
        return 0
    if args.swarm:
        section = swarm_section(tuple(int(x) for x in args.sizes.split(",")), args.repeats)
        print_swarm(section)
        if args.json:
            print(json.dumps(section))
        return 0
    duration = 10.0 if args.quick else 60.0
    steps = int(round(duration / 0.1))
    if args.viewing:
        print(f"viewing cost, pentagon-infinite, {duration:g} s lockstep, infinite controller, "
              f"{args.reps} episodes per configuration", flush=True)
        v = viewing_cost(args.seed, duration, args.reps)
        w = v["stepping_wall_s"]
        print(f"  stepping wall median: no mcap {w['no_mcap']:.2f} s, mcap {w['mcap']:.2f} s, "
              f"mcap + viewer {w['viewer']:.2f} s")
        print(f"  MCAP writing: {v['mcap_write_cpu_s'] * 1e3:.0f} ms CPU for {v['rows']} rows = "
              f"{100 * v['mcap_write_ratio']:.2f} % of the stepping wall (target <= 3 %); "
              f"end to end {100 * v['mcap_end_to_end_ratio']:+.1f} %")
        print(f"  viewer attached (WebSocket client on every channel, {v['ws_messages_median']:.0f} messages): "
              f"{100 * v['viewer_ratio']:+.1f} % stepping wall (target <= 5 %); the viewer process used "
              f"{100 * v['viewer_cpu_share']:.1f} % of one core over the episode (nice 10)")
        tog = v["viewer_toggled_ratio"] + v["world_tap_ratio"]
        print(f"  within one run (the viewer process stopped and resumed every {TOGGLE_S:g} s; same machine speed): "
              f"viewer running {100 * v['viewer_toggled_ratio']:+.1f} % mean step (per run: "
              + ", ".join(f"{100 * x:+.1f}" for x in v["viewer_toggled_reps"]) + " %), plus the world's "
              f"record lines for viewers {100 * v['world_tap_ratio']:.2f} % = {100 * tog:+.1f} % "
              f"(target <= 5 %: {'met' if tog <= 0.05 else 'NOT met'})")
        if args.json:
            print(json.dumps(v))
        return 0

    plan = catalog.plan("pentagon-infinite", controller="reference", seed=args.seed)
    in_process_steps(plan, "reference", 20)  # imports, caches
    base = in_process_steps(plan, "reference", steps)
    ref = runtime_episode("pentagon-infinite", "reference", duration, args.seed)
    rt = ref["per_step"]
    print(f"lockstep, 5 agents, reference, {steps} steps")
    print(f"  in-process baseline (no transport): median {_ms(base, 50):.3f} ms/step, "
          f"p99 {_ms(base, 99):.3f} ms/step")
    print(f"  runtime over zenoh (6 processes):   median {_ms(rt, 50):.3f} ms/step, "
          f"p99 {_ms(rt, 99):.3f} ms/step")
    print(f"  transport overhead:                 median {_ms(rt, 50) - _ms(base, 50):.3f} ms/step, "
          f"p99 {_ms(rt, 99) - _ms(base, 99):.3f} ms/step")

    inf = runtime_episode("pentagon-infinite", "infinite", duration, args.seed)
    target = duration / 10.0
    print(f"pentagon-infinite, {duration:g} s simulated ({inf['steps']} steps), infinite controller")
    print(f"  stepping wall {inf['stepping_wall']:.2f} s (target <= {target:g} s: "
          f"{'met' if inf['stepping_wall'] <= target else 'NOT met'}), "
          f"{duration / inf['stepping_wall']:.1f}x real time; "
          f"median {_ms(inf['per_step'], 50):.2f} ms/step, p99 {_ms(inf['per_step'], 99):.2f} ms/step")
    print(f"  whole launch incl. start-up and shutdown {inf['total_wall']:.2f} s; "
          f"agent compute median {inf['metrics'].get('compute_ms_median')} ms, "
          f"p99 {inf['metrics'].get('compute_ms_p99')} ms")
    if args.json:
        print(json.dumps({
            "baseline_ms_median": _ms(base, 50), "baseline_ms_p99": _ms(base, 99),
            "runtime_ms_median": _ms(rt, 50), "runtime_ms_p99": _ms(rt, 99),
            "episode_stepping_wall_s": inf["stepping_wall"], "episode_total_wall_s": inf["total_wall"],
            "episode_steps": inf["steps"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
