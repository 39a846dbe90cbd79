"""Figures of a recorded run, like the paper's Figs. 4-7 (from the record, never live).

    trajectories.png     paths in the plane, robots drawn as unicycle triangles at
                         chosen times, the formation drawn at the end (Figs. 4, 6),
                         the scenario's obstacles as filled grey discs (true radius)
    distances.png        inter-agent distances r_mn(t) with the nominal δ (Figs. 5, 7)
    headings.png         headings θ_i(t)
    speeds.png           speeds v_i(t)
    formation_error.png  E(t) = Σ_{m<n} |r_mn − δ_mn| over time (the world's metric)

The record is read with ``world.record.read_record`` (the world's reader);
a minimal reader of the same run-directory layout stands in when the world
package is not importable (e.g. plotting on a machine without it).
"""

from __future__ import annotations

import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

FIGURES = ("trajectories.png", "distances.png", "headings.png", "speeds.png", "formation_error.png")
OBSTACLE_FACE = (0.55, 0.55, 0.55)   # the scenario's static obstacles: filled grey discs ...
OBSTACLE_EDGE = (0.3, 0.3, 0.3)      # ... with a darker rim (the live view's grey)


class RecordError(ValueError):
    """The run directory cannot be plotted; the message says what is missing."""


@dataclass(frozen=True)
class Run:
    """The parts of a record the figures need.

    t        (K,) time of each recorded step, s.
    states   (K, R, 4) x, y (m), θ (rad), v (m/s) of each robot.
    deltas   (K, R, R) nominal distances δ_mn in force at each step, m (None if unknown).
    time_to_formation  s, or None.
    title    scenario name and controller.
    obstacles (O, 3) [x, y, radius] of the scenario's static discs, m (``Record.obstacles``;
             (0, 3) without the world package).
    """

    t: np.ndarray
    states: np.ndarray
    deltas: np.ndarray | None
    time_to_formation: float | None
    title: str
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def delta(self) -> np.ndarray | None:
        """(R, R) nominal distances at the end of the run."""
        return None if self.deltas is None else self.deltas[-1]


# ----------------------------------------------------------------- reading
def _field(obj: Any, *names: str) -> Any:
    for name in names:
        if isinstance(obj, dict) and name in obj:
            return obj[name]
        if not isinstance(obj, dict) and hasattr(obj, name):
            return getattr(obj, name)
    return None


def _read_trajectory(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    path = run_dir / "trajectory.jsonl"
    if not path.is_file():
        raise RecordError(f"{run_dir}: no trajectory.jsonl (is this a run directory?)")
    t, states = [], []
    with path.open(encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                row = json.loads(line)
            except ValueError:
                break  # the step in flight when the world was killed
            t.append(float(row["t"]))
            states.append(row["states"])
    if not t:
        raise RecordError(f"{run_dir}: trajectory.jsonl has no complete step")
    return np.asarray(t, float), np.asarray(states, float)


def formation_vertices(spec: dict, count: int) -> tuple[np.ndarray | None, np.ndarray | None, bool]:
    """(vertex positions (R, 2) or None, δ (R, R), closed) of a scenario formation table."""
    shape = spec.get("shape", "polygon")
    if shape == "polygon":
        side = float(spec.get("side", 5.0))
        radius = side / (2.0 * math.sin(math.pi / count))
        ang = 2.0 * math.pi * np.arange(count) / count
        verts = radius * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        return verts, np.linalg.norm(verts[:, None] - verts[None], axis=-1), True
    if shape == "line":
        spacing = float(spec.get("spacing", 5.0))
        verts = np.stack([spacing * np.arange(count), np.zeros(count)], axis=1)
        return verts, np.linalg.norm(verts[:, None] - verts[None], axis=-1), False
    deltas = spec.get("deltas")
    if deltas is not None:
        d = np.asarray(deltas, float)
        if d.shape == (count, count):
            return None, d, False
    return None, None, False


def assign_slots(p0: np.ndarray, delta: np.ndarray) -> list[int]:
    """Vertex of each robot: the permutation π minimising Σ_{i<j} (|p_i − p_j| − δ_π(i)π(j))²
    (docs/controller.md §5, "Formation slots"; exact search, used here for R ≤ 8 only)."""
    count = len(p0)
    r = np.linalg.norm(p0[:, None] - p0[None], axis=-1)
    iu = np.triu_indices(count, 1)
    best, best_cost = list(range(count)), math.inf
    for perm in itertools.permutations(range(count)):
        pm = np.asarray(perm)
        cost = float(np.sum((r[iu] - delta[pm[:, None], pm[None, :]][iu]) ** 2))
        if cost < best_cost:
            best, best_cost = list(perm), cost
    return best


def _formation_from_scenario(run_dir: Path, p0: np.ndarray):
    """(δ between robots (R, R) of the final formation or None, title) from ``scenario.toml``."""
    path = run_dir / "scenario.toml"
    if not path.is_file():
        return None, ""
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    count = p0.shape[0]
    spec = dict(raw.get("formation", {}))
    for event in raw.get("events", []) or []:
        if isinstance(event, dict) and isinstance(event.get("formation"), dict):
            spec = {**spec, **event["formation"]}  # the last change is in force at the end
    controller = raw.get("controller")
    mode = controller.get("mode", "") if isinstance(controller, dict) else (controller or "")
    title = f"{raw.get('name', run_dir.name)} ({mode})" if mode else str(raw.get("name", run_dir.name))
    _, dv, _ = formation_vertices(spec, count)
    if dv is None:
        return None, title
    slots = spec.get("slots", "assigned")
    vertex_of = list(range(count)) if slots == "by_id" or count > 8 else assign_slots(p0[:, :2], dv)
    v = np.asarray(vertex_of)
    return dv[v[:, None], v[None, :]], title


def load_run(run_dir: str | Path) -> Run:
    """Read a run directory into the arrays the figures need."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RecordError(f"{run_dir}: no such run directory")
    record = None
    try:
        from world.record import read_record
    except ImportError:
        read_record = None
    if read_record is not None:
        try:
            record = read_record(run_dir)
        except Exception as exc:  # fall back to the plain reader below, but say why
            print(f"plot: world.record.read_record failed ({exc}); reading the files directly")
    if record is not None:
        t = np.asarray(_field(record, "t"), float)
        states = np.asarray(_field(record, "states"), float)
    else:
        t, states = _read_trajectory(run_dir)
    if states.ndim != 3 or states.shape[-1] < 4 or len(t) != len(states):
        raise RecordError(f"{run_dir}: states have shape {states.shape}, expected (K, R, 4)")

    delta, title = _formation_from_scenario(run_dir, states[0])
    deltas = None if delta is None else np.broadcast_to(delta, (len(t),) + delta.shape)
    rec_deltas = _field(record, "deltas") if record is not None else None
    if rec_deltas is not None:
        rec_deltas = np.array(rec_deltas, dtype=float)
        if rec_deltas.shape == (len(t),) + states.shape[1:2] * 2 and np.isfinite(rec_deltas[-1]).all():
            # rows before the first formation message (if any) take the first known one
            known = np.isfinite(rec_deltas.reshape(len(t), -1)).all(axis=1)
            first = int(np.argmax(known))
            rec_deltas[:first] = rec_deltas[first]
            deltas = rec_deltas
    ttf = None
    try:
        metrics = json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
        ttf = metrics.get("time_to_formation")
    except (OSError, ValueError):
        pass
    obstacles = np.zeros((0, 3))
    if record is not None:
        try:
            obstacles = record.obstacles
        except ValueError as exc:   # protocol.scenario.ScenarioError: plot the rest, but say why
            print(f"plot: {run_dir / 'scenario.toml'}: {exc}; the obstacles are not drawn")
    return Run(t=t, states=states, deltas=deltas, time_to_formation=ttf,
               title=title or run_dir.name, obstacles=obstacles)


# ----------------------------------------------------------------- figures
def pair_distances(states: np.ndarray) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """(K, P) distances r_mn over time for the P = R(R−1)/2 pairs, and the pairs."""
    pairs = list(itertools.combinations(range(states.shape[1]), 2))
    p = states[:, :, :2]
    r = np.stack([np.linalg.norm(p[:, m] - p[:, n], axis=-1) for m, n in pairs], axis=1)
    return r, pairs


def formation_error(states: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """(K,) E(t_k) = Σ_{m<n} |r_mn − δ_mn| (the world's metric), m; deltas (R, R) or (K, R, R)."""
    r, pairs = pair_distances(states)
    deltas = np.broadcast_to(deltas, (len(states),) + deltas.shape[-2:])
    d = np.stack([deltas[:, m, n] for m, n in pairs], axis=1)
    return np.sum(np.abs(r - d), axis=1)


def outline_pairs(delta: np.ndarray) -> list[tuple[int, int]]:
    """Pairs at the smallest nominal distance: a polygon's sides, a line's neighbours."""
    pairs = list(itertools.combinations(range(len(delta)), 2))
    smallest = min(delta[m, n] for m, n in pairs)
    return [(m, n) for m, n in pairs if abs(delta[m, n] - smallest) <= 1e-9 * max(1.0, smallest)]


def draw_obstacles(ax, obstacles: np.ndarray, zorder: float = 0.5) -> list:
    """Filled grey discs of the obstacles (O, 3) [x, y, radius], m, on ``ax``; returns the patches.

    Circles in data units: round with the true radius when the axes' aspect is equal.
    ``add_patch`` puts them in the data limits, so autoscaled axes include them.
    """
    from matplotlib.patches import Circle

    return [ax.add_patch(Circle((x, y), r, facecolor=OBSTACLE_FACE, edgecolor=OBSTACLE_EDGE, linewidth=0.8,
                                zorder=zorder, label="obstacle" if k == 0 else None))
            for k, (x, y, r) in enumerate(np.asarray(obstacles, dtype=float).reshape(-1, 3).tolist())]


def _triangle(x: float, y: float, theta: float, size: float) -> np.ndarray:
    """Vertices of a unicycle glyph: an isosceles triangle pointing along θ."""
    pts = np.array([[1.0, 0.0], [-0.6, 0.5], [-0.6, -0.5]]) * size
    c, s = math.cos(theta), math.sin(theta)
    return pts @ np.array([[c, s], [-s, c]]) + (x, y)


def _draw_times(run: Run, times: Sequence[float] | None) -> list[int]:
    t = run.t
    if times is None:
        times = np.linspace(t[0], t[-1], 5)
    return sorted({int(np.argmin(np.abs(t - tt))) for tt in times})


def trajectories_figure(run: Run, times: Sequence[float] | None = None):
    """The trajectories figure (Figs. 4, 6): paths, robots drawn at ``times`` (default five,
    evenly spaced), the formation at the end, the obstacles as grey discs; equal aspect."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    t, s = run.t, run.states
    count = s.shape[1]
    colors = plt.get_cmap("tab10")(np.arange(count) % 10)
    fig, ax = plt.subplots(figsize=(7, 7))
    span = float(np.ptp(s[:, :, :2].reshape(-1, 2), axis=0).max()) or 1.0
    size = span / 40.0
    draw_obstacles(ax, run.obstacles)
    for i in range(count):
        ax.plot(s[:, i, 0], s[:, i, 1], color=colors[i], lw=1, label=f"robot {i}")
    for k in _draw_times(run, times):
        for i in range(count):
            x, y, th = s[k, i, :3]
            ax.add_patch(Polygon(_triangle(x, y, th, size), closed=True, fc=colors[i], ec="k", lw=0.5))
        ax.annotate(f"{t[k]:.1f}s", s[k, 0, :2], xytext=(4, 4), textcoords="offset points",
                    fontsize=7, alpha=0.8)
    if run.delta is not None:
        for j, (m, n) in enumerate(outline_pairs(run.delta)):
            ax.plot(s[-1, [m, n], 0], s[-1, [m, n], 1], "k--", lw=1,
                    label="formation at end" if j == 0 else None)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{run.title}: trajectories")
    ax.legend(fontsize=7, loc="best")
    return fig


def plot_run(run_dir: str | Path, out_dir: str | Path | None = None,
             times: Sequence[float] | None = None) -> list[Path]:
    """Write the PNG figures of a run; returns their paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = load_run(run_dir)
    out = Path(out_dir) if out_dir is not None else Path(run_dir) / "plots"
    out.mkdir(parents=True, exist_ok=True)
    t, s = run.t, run.states
    count = s.shape[1]
    colors = plt.get_cmap("tab10")(np.arange(count) % 10)
    written: list[Path] = []

    def save(fig, name):
        path = out / name
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
        written.append(path)

    def mark_formation(ax):
        if run.time_to_formation is not None:
            ax.axvline(run.time_to_formation, color="k", ls=":", lw=1, label="formation reached")

    save(trajectories_figure(run, times), "trajectories.png")

    # Inter-agent distances with the nominal δ (Figs. 5, 7)
    r, pairs = pair_distances(s)
    fig, ax = plt.subplots(figsize=(8, 4))
    for j, (m, n) in enumerate(pairs):
        ax.plot(t, r[:, j], lw=1, label=f"r{m}{n}")
    if run.deltas is not None:
        for d in sorted({round(float(run.deltas[k, m, n]), 6) for k in (0, -1) for m, n in pairs}):
            ax.axhline(d, color="k", ls="--", lw=0.8)
    mark_formation(ax)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("r_mn [m]")
    ax.set_title(f"{run.title}: inter-agent distances (dashed: nominal δ)")
    ax.legend(fontsize=6, ncol=5, loc="upper right")
    save(fig, "distances.png")

    for name, col, label in (("headings.png", 2, "θ [rad]"), ("speeds.png", 3, "v [m/s]")):
        fig, ax = plt.subplots(figsize=(8, 3.5))
        for i in range(count):
            y = np.unwrap(s[:, i, col]) if col == 2 else s[:, i, col]
            ax.plot(t, y, color=colors[i], lw=1, label=f"robot {i}")
        mark_formation(ax)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(label)
        ax.set_title(f"{run.title}: {name[:-4]}")
        ax.legend(fontsize=7, ncol=5, loc="best")
        save(fig, name)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    if run.deltas is not None:
        ax.semilogy(t, np.maximum(formation_error(s, run.deltas), 1e-6), "k", lw=1)
        ax.set_ylabel("Σ |r_mn − δ_mn| [m]")
    else:
        ax.text(0.5, 0.5, "formation unknown: no nominal distances in the record",
                ha="center", transform=ax.transAxes)
    mark_formation(ax)
    ax.set_xlabel("t [s]")
    ax.set_title(f"{run.title}: formation error")
    save(fig, "formation_error.png")
    return written
