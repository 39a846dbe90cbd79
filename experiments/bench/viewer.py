"""``python -m experiments.bench --viewing``: what ``run.mcap`` and a live viewer cost the 60 s
``pentagon-infinite`` lockstep episode (the section is described in ``experiments.bench``)."""

from __future__ import annotations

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

from .runtime import StateClock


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

