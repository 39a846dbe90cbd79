"""Run directory: written as the run goes, read back as numpy arrays.

Files (a crash loses at most the line in flight; the reader skips a torn last line):

    scenario.toml     the scenario as run (seed, duration, mode overrides included)
    meta.json         versions (python, numpy, zenoh, this package), start time, command line
    trajectory.jsonl  one JSON object per control step k, flushed each step:
        {"step": k, "t": t_k, "states": [[x, y, θ, v], ...],          state at t_k, by robot id
         "commands": [[ω_ref, a_ref, ω_corr, a_corr], ...],          applied over [t_k, t_k+1)
         "applied": [[ω, a], ...],                                   totals after actuator limits
         "compute_ms": [ms or null, ...], "fallback": [ids...],      robots on the fallback command
         "formation_version": v,
         "metrics": {"formation_error", "neighbor_error", "shape_error"}}   of the state at t_k
                                                                     (world.metrics.StepMetrics)
      and, when the run ends normally or on a signal, one last line with the
      state reached: {"step": K, "t": t_K, "states": ..., "final": true,
      "formation_version": v} (no commands: those columns read back as NaN).
    events.jsonl      one JSON object per event: {"wall": unix s, "step", "t", "kind", ...};
      kinds: start, formation (version, name, use_reference, deltas (up to 128 robots),
      points and pairs (robot-indexed targets and target-neighbour pairs, shapes with coordinates), slots),
      join, leave, timeout, fallback, rejected (reason, key, detail), deadline_miss, stop
    metrics.json      at the end (see ``world.metrics.run_metrics``)

Floats are written with Python's shortest round-trip repr: reading back is bit-exact.
"""

from __future__ import annotations

import json
import math
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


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


class RunWriter:
    """Writes one run directory incrementally (see the module docstring)."""

    def __init__(self, run_dir: str | Path, scenario_text: str, meta: dict[str, Any] | None = None):
        self.dir = Path(run_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "scenario.toml").write_text(scenario_text, encoding="utf-8")
        info = {"versions": software_versions(), "start_time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "start_unix": time.time(), "command_line": list(sys.argv), "platform": platform.platform()}
        info.update(meta or {})
        (self.dir / "meta.json").write_text(json.dumps(_clean(info), indent=2), encoding="utf-8")
        self._traj = open(self.dir / "trajectory.jsonl", "w", encoding="utf-8")
        self._events = open(self.dir / "events.jsonl", "w", encoding="utf-8")

    def step(self, step: int, t: float, states: np.ndarray, commands: np.ndarray, applied: np.ndarray,
             compute_ms: list[float | None], fallback: list[int], formation_version: int,
             metrics: dict[str, float | None] | None = None) -> None:
        """One control step: state at t_k and what was applied over [t_k, t_k+1)."""
        line = {"step": step, "t": t, "states": states, "commands": commands, "applied": applied,
                "compute_ms": compute_ms, "fallback": fallback, "formation_version": formation_version}
        if metrics is not None:
            line["metrics"] = metrics
        self._write(self._traj, line)

    def final(self, step: int, t: float, states: np.ndarray, formation_version: int) -> None:
        """The state reached at the end of the run."""
        self._write(self._traj, {"step": step, "t": t, "states": states, "final": True,
                                 "formation_version": formation_version})

    def event(self, kind: str, step: int | None = None, t: float | None = None, **data: Any) -> None:
        self._write(self._events, {"wall": time.time(), "step": step, "t": t, "kind": kind, **data})

    def metrics(self, metrics: dict[str, Any]) -> None:
        path = self.dir / "metrics.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(_clean(metrics), indent=2), encoding="utf-8")
        tmp.replace(path)

    def close(self) -> None:
        for f in (self._traj, self._events):
            if not f.closed:
                f.close()

    @staticmethod
    def _write(f, obj: dict[str, Any]) -> None:
        f.write(json.dumps(_clean(obj), separators=(",", ":"), allow_nan=False) + "\n")
        f.flush()


@dataclass
class Record:
    """A run read back. K rows (the final-state row included when present), R robots.

    steps (K,), t (K,) s, states (K, R, 4), commands (K, R, 4) [ω_ref, a_ref,
    ω_corr, a_corr] (NaN on the final row), applied (K, R, 2), compute_ms (K, R)
    (NaN for fallbacks), fallback (K, R) bool, formation_version (K,),
    deltas (K, R, R) in force at each row, formations {version: (R, R)},
    events [dict], metrics dict or None, scenario_text, meta, has_final,
    step_metrics {name: (K,)} of the rows' "metrics" (NaN where absent).
    """

    run_dir: Path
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

    @property
    def completed_steps(self) -> int:
        """Steps integrated (rows with commands)."""
        return int(len(self.t) - (1 if self.has_final else 0))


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
    names = sorted({name for row in rows for name in row.get("metrics", {})})
    step_metrics = {name: np.array([_num(row.get("metrics", {}).get(name)) for row in rows], dtype=float)
                    for name in names}
    return Record(d, np.array([row["step"] for row in rows], dtype=np.int64),
                  np.array([row["t"] for row in rows], dtype=float), states, commands, applied,
                  compute, fallback, version, deltas, formations, events, metrics, scenario_text,
                  meta, has_final, step_metrics)


def _formation_deltas(event: dict[str, Any]) -> np.ndarray:
    """δ (R, R) of a formation event: its matrix, or |q_i − q_j| of its points (large teams)."""
    if "deltas" in event:
        return np.array(event["deltas"], dtype=float)
    q = np.array(event["points"], dtype=float)
    d = q[:, None, :] - q[None, :, :]
    return np.hypot(d[..., 0], d[..., 1])
