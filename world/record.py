"""Run directory: written as the run goes, read back as numpy arrays.

Files (a crash loses at most the line in flight; the reader skips a torn last line):

    scenario.toml     the scenario as run (seed, duration, mode overrides included)
    meta.json         versions (python, numpy, zenoh, this package), start time, command line,
                      machine (CPU, vector ISA, CPUs, the math libraries' environment variables:
                      what the rounding of a lockstep run depends on besides the code; ``machine_facts``),
                      log_time_origin_ns (ns since the epoch: t = 0 of run.mcap's log times),
                      obstacles [[x, y, radius], ...] (the stepper's; [] without; ``Record.obstacles``
                      reads them from scenario.toml)
    trajectory.jsonl  one JSON object per control step k, flushed each step:
        {"step": k, "t": t_k, "states": [[x, y, θ, v], ...],          state at t_k, by robot id
         "commands": [[ω_ref, a_ref, ω_corr, a_corr], ...],          applied over [t_k, t_k+1)
         "applied": [[ω, a], ...],                                   totals after actuator limits
         "compute_ms": [ms or null, ...], "fallback": [ids...],      robots on the fallback command
         "formation_version": v,
         "metrics": {"formation_error", "neighbor_error", "shape_error"},  of the state at t_k
                                                                      (world.metrics.StepMetrics)
         "in_formation": [bool or null, ...],                        each agent's own view in F (63),
                                                                     as its command reported it
         "solver": [[status, iterations] or null, ...],             only when a controller reports a
                                                                     solver (mode "mpc": IPOPT)
         "received": [[ω, a], ...],                                  only on a step where the actuation
                                                                     limits clipped some robot's command:
                                                                     the totals as received (``applied``
                                                                     holds them as clipped)
         "clamped": [[ids] or null, ...]}                            only when some agent reported
                                                                     neighbours clamped into the envelope
      and, when the run ends normally or on a signal, one last line with the
      state reached: {"step": K, "t": t_K, "states": ..., "final": true,
      "formation_version": v} (no commands: those columns read back as NaN).
    events.jsonl      one JSON object per event: {"wall": unix s, "step", "t", "kind", ...};
      kinds: start, formation (version, name, use_reference, deltas (up to 128 robots),
      points and pairs (robot-indexed targets and target-neighbour pairs, shapes with coordinates), slots),
      join, leave, timeout, fallback, rejected (reason, key, detail), deadline_miss,
      actuation_clipped / speed_limited (robot, limits; the first time for each robot), stop
    metrics.json      at the end (see ``world.metrics.run_metrics``)

    run.mcap          the same run as Foxglove channels (``world.foxglove_channels``), when the
                      writer is given ``mcap=True``; every line written above is also given,
                      as written, to the taps (``add_tap``): the MCAP record, the viewers' key

Floats are written with Python's shortest round-trip repr: reading back is bit-exact.
"""

from __future__ import annotations

import functools
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .sensing import obstacle_array


def _clean(value: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, NaN/inf to None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "iub" or (value.dtype.kind == "f" and np.isfinite(value).all()):
            return value.tolist()  # already JSON-safe Python values (the common, fast case)
        return _clean(value.tolist())
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def software_versions() -> dict[str, str]:
    """Versions of python, numpy, zenoh and this package."""
    from importlib import metadata

    out = {"python": platform.python_version(), "numpy": np.__version__}
    for dist, name in (("eclipse-zenoh", "zenoh"), ("formation-runtime", "formation-runtime"),
                       ("msgpack", "msgpack"), ("scipy", "scipy")):
        try:
            out[name] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[name] = "unknown"
    return out


# Environment variables that choose the math libraries' kernels and threads: a run's rounding
# (and speed) depends on them besides the code, so the record keeps them.
MATH_ENV = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
            "MKL_NUM_THREADS", "MKL_CBWR", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "NUMBA_OPT")


def machine_facts() -> dict[str, Any]:
    """The machine a run or a benchmark ran on: CPU model (and x86 family), its widest vector
    instruction set, the CPUs online and usable here, and the ``MATH_ENV`` variables set.

    A lockstep run repeats bit for bit on the same machine; on another CPU, or with another BLAS
    kernel set, its rounding may differ (docs/benchmarks.md §2.11), so the record says which."""
    # /proc/cpuinfo, not platform.processor(): on Linux that runs `uname -p` in a child process
    # and gives only "x86_64".
    family = None
    try:
        block = Path("/proc/cpuinfo").read_text(errors="replace").split("\n\n", 1)[0]
    except OSError:
        block = ""
    fields = dict((k.strip(), v.strip()) for k, _, v in (line.partition(":") for line in block.splitlines()))
    cpu = fields.get("model name") or platform.machine()
    if fields.get("cpu family", "").isdigit():
        family = int(fields["cpu family"])
    flags = set(fields.get("flags", "").split())
    isa = next((name for name, need in (("avx512", "avx512f"), ("avx2", "avx2"), ("avx", "avx"), ("sse2", "sse2"))
                if need in flags), None)
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {"cpu": cpu, "cpu_family": family, "vector_isa": isa, "cpus": os.cpu_count(), "usable_cpus": usable,
            "math_env": {k: os.environ[k] for k in MATH_ENV if k in os.environ}}


class RunWriter:
    """Writes one run directory incrementally (see the module docstring)."""

    def __init__(self, run_dir: str | Path, scenario_text: str, meta: dict[str, Any] | None = None,
                 *, mcap: bool = False, collision_radius: float = 0.2):
        self.dir = Path(run_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "scenario.toml").write_text(scenario_text, encoding="utf-8")
        origin = time.time_ns()
        info = {"versions": software_versions(), "start_time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "start_unix": origin / 1e9, "log_time_origin_ns": origin,
                "command_line": list(sys.argv), "platform": platform.platform(), "machine": machine_facts()}
        info.update(meta or {})
        self.meta = _clean(info)
        self._write_meta()
        self._traj = open(self.dir / "trajectory.jsonl", "w", encoding="utf-8")
        self._events = open(self.dir / "events.jsonl", "w", encoding="utf-8")
        # The lines as written, kept: ``record()`` (the world's metrics at the end) parses them
        # instead of reading the files back (150 ms of a 60 s pentagon's teardown, loaded machine).
        self.scenario_text = scenario_text
        self.lines: dict[str, list[dict[str, Any]]] = {"traj": [], "events": []}
        self._taps: list[Any] = []
        self._mcap = None
        if mcap:
            from .foxglove_channels import McapRecord

            self._mcap = McapRecord(self.dir / "run.mcap", scenario_text, self.meta, collision_radius,
                                    scenario_obstacles(scenario_text))
            self._taps.append(self._mcap.line)

    def add_meta(self, **items: Any) -> None:
        """Add ``items`` to meta.json (rewritten), e.g. the world's ``obstacles``."""
        self.meta.update(_clean(items))
        self._write_meta()

    def _write_meta(self) -> None:
        (self.dir / "meta.json").write_text(json.dumps(self.meta, indent=2), encoding="utf-8")

    def add_tap(self, tap) -> None:
        """Also give every later line to ``tap(stream, line)`` (stream "step", "final", "event")."""
        self._taps.append(tap)

    def record(self) -> "Record":
        """The run as written so far: ``read_record`` of the directory, from the lines kept."""
        return record_of(self.lines["traj"], self.lines["events"], None, self.meta, self.scenario_text, self.dir)

    def step(self, step: int, t: float, states: np.ndarray, commands: np.ndarray, applied: np.ndarray,
             compute_ms: list[float | None], fallback: list[int], formation_version: int,
             metrics: dict[str, float | None] | None = None, solver: list | None = None,
             in_formation: list[bool | None] | None = None, received: np.ndarray | None = None,
             clamped: list | None = None) -> None:
        """One control step: state at t_k and what was applied over [t_k, t_k+1).
        solver: per robot [status, iterations] of an optimising controller (MPC) or None;
        written only when given, so other records are unchanged. in_formation: per robot, the
        agent's own view in F (63) as its command reported it (None: no command). received: the
        (R, 2) totals as received, given on a step where the limits clipped some command;
        clamped: per robot the neighbour ids its agent clamped into the envelope (or None)."""
        line = {"step": step, "t": t, "states": states, "commands": commands, "applied": applied,
                "compute_ms": compute_ms, "fallback": fallback, "formation_version": formation_version}
        if metrics is not None:
            line["metrics"] = metrics
        if solver is not None:
            line["solver"] = solver
        if in_formation is not None:
            line["in_formation"] = in_formation
        if received is not None:
            line["received"] = received
        if clamped is not None:
            line["clamped"] = clamped
        self._tap("step", self._put("traj", line))

    def final(self, step: int, t: float, states: np.ndarray, formation_version: int) -> None:
        """The state reached at the end of the run."""
        self._tap("final", self._put("traj", {"step": step, "t": t, "states": states, "final": True,
                                                    "formation_version": formation_version}))

    def event(self, kind: str, step: int | None = None, t: float | None = None, **data: Any) -> None:
        self._tap("event", self._put("events", {"wall": time.time(), "step": step, "t": t,
                                                      "kind": kind, **data}))

    def _tap(self, stream: str, line: dict[str, Any]) -> None:
        for tap in self._taps:
            tap(stream, line)

    def metrics(self, metrics: dict[str, Any]) -> None:
        path = self.dir / "metrics.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(_clean(metrics), indent=2), encoding="utf-8")
        tmp.replace(path)

    def close(self) -> None:
        """Close the files (run.mcap too: its summary is written here)."""
        self._taps.clear()
        for f in (self._traj, self._events):
            if not f.closed:
                f.close()
        if self._mcap is not None:
            self._mcap.close()

    def _put(self, stream: str, obj: dict[str, Any]) -> dict[str, Any]:
        """Write one line to ``stream`` ("traj" or "events"); returns it as written."""
        line = _clean(obj)
        f = self._traj if stream == "traj" else self._events
        f.write(json.dumps(line, separators=(",", ":"), allow_nan=False) + "\n")
        f.flush()
        self.lines[stream].append(line)
        return line


class MemoryWriter(RunWriter):
    """A ``RunWriter`` that keeps the run in memory and writes no file.

    For studies that run thousands of episodes (``analysis.closedloop`` with no run
    directory). The same lines as ``RunWriter`` (``_clean``ed, so ``record()`` equals
    ``read_record`` of the directory a ``RunWriter`` would have written, bit for bit);
    ``dir`` is None, there are no taps' MCAP record and no software versions in ``meta``.
    """

    def __init__(self, scenario_text: str, meta: dict[str, Any] | None = None) -> None:
        self.dir = None
        self.scenario_text = scenario_text
        self.meta = _clean(dict(meta or {}))
        self.lines: dict[str, list[dict[str, Any]]] = {"traj": [], "events": []}
        self.metrics_written: dict[str, Any] | None = None
        self._taps = []
        self._mcap = None

    def _put(self, stream: str, obj: dict[str, Any]) -> dict[str, Any]:
        line = _clean(obj)
        self.lines[stream].append(line)
        return line

    def _write_meta(self) -> None:
        pass

    def metrics(self, metrics: dict[str, Any]) -> None:
        self.metrics_written = _clean(metrics)

    def close(self) -> None:
        self._taps.clear()

    def record(self) -> "Record":
        return record_of(self.lines["traj"], self.lines["events"], self.metrics_written, self.meta,
                         self.scenario_text)


@dataclass
class Record:
    """A run read back. K rows (the final-state row included when present), R robots.

    steps (K,), t (K,) s, states (K, R, 4), commands (K, R, 4) [ω_ref, a_ref,
    ω_corr, a_corr] (NaN on the final row), applied (K, R, 2), compute_ms (K, R)
    (NaN for fallbacks), fallback (K, R) bool, formation_version (K,),
    deltas (K, R, R) in force at each row, formations {version: (R, R)},
    events [dict], metrics dict or None, scenario_text, meta, has_final,
    step_metrics {name: (K,)} of the rows' "metrics" (NaN where absent),
    solver_status (K lists of R str, "" where no solver) and solver_iters (K, R) (−1 where none),
    received (K, R, 2) the command totals as received (equal to ``applied`` on rows where the
    limits clipped nothing), clamped (K lists of R tuples of neighbour ids an agent clamped);
    obstacles (O, 3) [x, y, radius] of the scenario's static discs (a property of scenario_text).
    """

    run_dir: Path | None
    steps: np.ndarray
    t: np.ndarray
    states: np.ndarray
    commands: np.ndarray
    applied: np.ndarray
    compute_ms: np.ndarray
    fallback: np.ndarray
    formation_version: np.ndarray
    deltas: np.ndarray
    formations: dict[int, np.ndarray]
    events: list[dict[str, Any]] = field(default_factory=list)
    metrics: dict[str, Any] | None = None
    scenario_text: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    has_final: bool = False
    step_metrics: dict[str, np.ndarray] = field(default_factory=dict)
    solver_status: list[list[str]] = field(default_factory=list)   # (K, R), "" where none
    solver_iters: np.ndarray | None = None                          # (K, R) int, −1 where none
    received: np.ndarray | None = None                              # (K, R, 2) totals as received
    clamped: list[list[tuple[int, ...]]] = field(default_factory=list)

    @property
    def completed_steps(self) -> int:
        """Steps integrated (rows with commands)."""
        return int(len(self.t) - (1 if self.has_final else 0))

    @functools.cached_property
    def obstacles(self) -> np.ndarray:
        """(K, 3) [x, y, radius] of the run's static obstacles, m, world frame, from the recorded
        scenario (``scenario_obstacles``; (0, 3) without obstacles or scenario text).
        Raises ``ScenarioError`` when the recorded scenario does not parse."""
        return scenario_obstacles(self.scenario_text)


def scenario_obstacles(scenario_text: str) -> np.ndarray:
    """(K, 3) [x, y, radius] of a scenario text's ``[[obstacles]]``, in file order, m.

    Parsed with ``protocol.scenario.parse_scenario`` (the one parser; its error names
    the field); an empty text has none: (0, 3).
    """
    if not scenario_text.strip():
        return np.zeros((0, 3))
    from protocol.scenario import parse_scenario

    return obstacle_array(parse_scenario(scenario_text).obstacles)


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The objects of a JSON Lines file ([] if missing), up to a torn last line."""
    return _read_jsonl(path)


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                break  # a torn last line after a crash
    return out


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def read_record(run_dir: str | Path) -> Record:
    """Read a run directory (complete, interrupted or crashed)."""
    d = Path(run_dir)
    rows = _read_jsonl(d / "trajectory.jsonl")
    events = _read_jsonl(d / "events.jsonl")
    metrics = json.loads((d / "metrics.json").read_text()) if (d / "metrics.json").exists() else None
    meta = json.loads((d / "meta.json").read_text()) if (d / "meta.json").exists() else {}
    scenario_text = (d / "scenario.toml").read_text() if (d / "scenario.toml").exists() else ""
    return record_of(rows, events, metrics, meta, scenario_text, d)


def record_of(rows: list[dict[str, Any]], events: list[dict[str, Any]], metrics: dict[str, Any] | None = None,
              meta: dict[str, Any] | None = None, scenario_text: str = "", run_dir: Path | None = None) -> Record:
    """A ``Record`` of a run's trajectory lines and events as written (``read_record``'s parser)."""
    d = run_dir
    meta = {} if meta is None else meta
    formations = {int(e["version"]): _formation_deltas(e) for e in events if e.get("kind") == "formation"}
    k = len(rows)
    r = len(rows[0]["states"]) if rows else (len(next(iter(formations.values()))) if formations else 0)
    nan = math.nan
    states = np.array([row["states"] for row in rows], dtype=float).reshape(k, r, 4)
    commands = np.array([[[_num(v) for v in c] for c in row.get("commands", [[nan] * 4] * r)]
                         for row in rows], dtype=float).reshape(k, r, 4)
    applied = np.array([[[_num(v) for v in c] for c in row.get("applied", [[nan] * 2] * r)]
                        for row in rows], dtype=float).reshape(k, r, 2)
    compute = np.array([[_num(v) for v in row.get("compute_ms", [None] * r)] for row in rows],
                       dtype=float).reshape(k, r)
    fallback = np.zeros((k, r), dtype=bool)
    for i, row in enumerate(rows):
        for rid in row.get("fallback", []):
            fallback[i, rid] = True
    version = np.array([row.get("formation_version", 0) for row in rows], dtype=np.int64)
    deltas = np.full((k, r, r), nan)
    for i, v in enumerate(version):
        if int(v) in formations:
            deltas[i] = formations[int(v)]
    has_final = bool(rows and rows[-1].get("final"))
    solver = [[(s or ["", -1]) for s in row.get("solver", [None] * r)] for row in rows]
    names = sorted({name for row in rows for name in row.get("metrics", {})})
    step_metrics = {name: np.array([_num(row.get("metrics", {}).get(name)) for row in rows], dtype=float)
                    for name in names}
    received = applied.copy()
    for i, row in enumerate(rows):
        if "received" in row:
            received[i] = [[_num(v) for v in c] for c in row["received"]]
    clamped = [[tuple(c or ()) for c in row.get("clamped", [None] * r)] for row in rows]
    return Record(d, np.array([row["step"] for row in rows], dtype=np.int64),
                  np.array([row["t"] for row in rows], dtype=float), states, commands, applied,
                  compute, fallback, version, deltas, formations, events, metrics, scenario_text,
                  meta, has_final, step_metrics, [[str(s[0]) for s in row] for row in solver],
                  np.array([[int(s[1]) for s in row] for row in solver], dtype=np.int64).reshape(k, r),
                  received, clamped)


def _formation_deltas(event: dict[str, Any]) -> np.ndarray:
    """δ (R, R) of a formation event: its matrix, or |q_i − q_j| of its points (large teams)."""
    if "deltas" in event:
        return np.array(event["deltas"], dtype=float)
    q = np.array(event["points"], dtype=float)
    d = q[:, None, :] - q[None, :, :]
    return np.hypot(d[..., 0], d[..., 1])
