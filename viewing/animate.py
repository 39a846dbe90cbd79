"""``python -m launch animate RUN_DIR``: an animated GIF (or MP4) of a recorded run.

    python -m launch animate RUN_DIR [--out FILE] [--fps 20] [--speed 4] [--trail 5]

Robots are unicycle triangles (nose along θ) with trails of the last ``--trail``
simulated seconds; the formation's edges (``world.foxglove_channels.formation_edges``:
a polygon's sides, a line's consecutive pairs) are coloured by |r_mn − δ_mn|
(green 0 to red ≥ 2 m, as in the live view); the scenario's obstacles are filled grey
discs of their true radius (``viewing.plots.draw_obstacles``; equal aspect, inside the
axis limits). The time and the formation's error are overlaid top left (``Frame.overlay``):
E = Σ_{m<n}|r_mn − δ_mn| for a polygon, line or explicit matrix; for a lattice or a
point set (``SHAPE_ERRORS``), where the all-pairs sum grows with the team and means
little, the run summary's two errors instead (``world.metrics``): E_pair, the mean
|r − δ| over the target's neighbour pairs, and E_shape, the RMS distance to the shape
after the best rigid motion (Procrustes). The formation in force (name and version)
is above the axes on the right (``LABEL_BOX``), so a formation change (Fig. 9) shows
as a new edge set and a new label. One frame every ``speed / fps`` simulated seconds (the nearest recorded
row at or before it), played at ``fps``: ``speed`` × real time.

``.gif`` is written with Pillow (matplotlib's PillowWriter); ``.mp4`` with ffmpeg,
which must be on PATH (a clear error names it otherwise). Default output
RUN_DIR/plots/run.gif. Unreadable or partial run directories: an error naming the
file, exit 2 (``viewing.export.load_run`` checks the record).
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

EXIT_OK, EXIT_USAGE = 0, 2
EDGE_ERROR_RED = 2.0  # m, as world.foxglove_channels
LABEL_BOX = (0.5, 0.0, 1.0, 0.06)  # the formation label's part of a frame (x0, y0, x1, y1), fractions from top left
SHAPE_ERRORS = ("lattice", "points")  # formations whose overlay shows E_pair and E_shape, not E


class AnimateError(ValueError):
    """The animation cannot be made; the message names the file or the tool."""


@dataclass(frozen=True)
class Frame:
    """What one frame shows: the row drawn, its time, the formation, the edges, the errors (m;
    None where undefined): E all pairs, E_pair and E_shape (``world.metrics.shape_series``)."""

    row: int
    t: float
    formation_version: int
    formation_name: str
    edges: tuple[tuple[int, int], ...]
    error: float | None
    neighbor_error: float | None = None
    shape_error: float | None = None

    def overlay(self) -> str:
        """The overlay text: the time and the errors that mean something for this formation."""
        if self.formation_name in SHAPE_ERRORS:
            errors = [f"E_pair  = {_metres(self.neighbor_error)}", f"E_shape = {_metres(self.shape_error)}"]
        else:
            errors = [f"E = {_metres(self.error)}"]
        return "\n".join([f"t = {self.t:6.1f} s", *errors])


def _metres(value: float | None) -> str:
    return "n/a" if value is None else f"{value:7.2f} m"


def frame_rows(t: np.ndarray, fps: float, speed: float) -> np.ndarray:
    """Row index of each frame: the last row at or before frame time k · speed / fps."""
    if len(t) == 0:
        return np.zeros(0, np.int64)
    step = speed / fps
    count = int(math.floor((t[-1] - t[0]) / step + 1e-9)) + 1
    times = t[0] + step * np.arange(count)
    return np.clip(np.searchsorted(t, times + 1e-9, side="right") - 1, 0, len(t) - 1)


def describe_frames(rec, fps: float, speed: float) -> list[Frame]:
    """The frames of a ``world.record.Record``."""
    from world.foxglove_channels import formation_edges
    from world.metrics import shape_series, shape_targets

    names = {int(e["version"]): str(e.get("name", "")) for e in rec.events if e.get("kind") == "formation"}
    edges_of: dict[int, tuple[tuple[int, int], ...]] = {}
    rows = frame_rows(rec.t, fps, speed)
    # The run summary's neighbour-pair and shape errors (the same functions), at the frames' rows
    nb, sh = shape_series(rec.states[rows], rec.deltas[rows], rec.formation_version[rows],
                          shape_targets(rec.events))
    out = []
    for n, k in enumerate(rows.tolist()):
        v = int(rec.formation_version[k])
        d = rec.deltas[k]
        known = bool(np.all(np.isfinite(d)))
        if v not in edges_of:
            edges_of[v] = tuple(zip(*(a.tolist() for a in formation_edges(d)))) if known else ()
        err = None
        if known:
            p = rec.states[k, :, :2]
            r = np.linalg.norm(p[:, None] - p[None, :], axis=-1)
            iu = np.triu_indices(len(p), 1)
            err = float(np.sum(np.abs(r[iu] - d[iu])))
        out.append(Frame(k, float(rec.t[k]), v, names.get(v, ""), edges_of[v], err,
                         float(nb[n]) if np.isfinite(nb[n]) else None,
                         float(sh[n]) if np.isfinite(sh[n]) else None))
    return out


def _writer(out: Path, fps: float):
    from matplotlib import animation

    suffix = out.suffix.lower()
    if suffix == ".gif":
        return animation.PillowWriter(fps=fps)
    if suffix == ".mp4":
        if shutil.which("ffmpeg") is None:
            raise AnimateError(f"{out}: writing .mp4 needs ffmpeg on PATH, and there is none "
                               "(install it, e.g. apt-get install ffmpeg, or write a .gif)")
        return animation.FFMpegWriter(fps=fps)
    raise AnimateError(f"--out: {out}: expected a .gif or .mp4 file name")


def _glyph(x: float, y: float, th: float, size: float) -> np.ndarray:
    body = np.array([[2 / 3, 0.0], [-1 / 3, 0.3], [-1 / 3, -0.3]]) * size
    c, s = math.cos(th), math.sin(th)
    return body @ np.array([[c, s], [-s, c]]) + (x, y)


def figure(rec, frames: Sequence[Frame], title: str, trail: float = 5.0, dpi: int = 80):
    """(fig, draw) of a ``world.record.Record``'s animation: ``draw(i)`` sets frame i's artists
    (and returns them). The axes hold every robot position and every obstacle, equal aspect."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors
    from matplotlib.collections import LineCollection, PolyCollection

    from viewing.plots import draw_obstacles

    xy = rec.states[:, :, :2]
    obstacles = rec.obstacles
    lo, hi = np.nanmin(xy, axis=(0, 1)), np.nanmax(xy, axis=(0, 1))
    if len(obstacles):
        lo = np.minimum(lo, np.min(obstacles[:, :2] - obstacles[:, 2:], axis=0))
        hi = np.maximum(hi, np.max(obstacles[:, :2] + obstacles[:, 2:], axis=0))
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 10.0))
    mid = (lo + hi) / 2
    size = max(span / 25.0, 0.8)
    dt = float(np.median(np.diff(rec.t))) if len(rec.t) > 1 else 0.1
    trail_rows = max(int(round(trail / dt)), 0)
    count = rec.states.shape[1]

    fig, ax = plt.subplots(figsize=(6, 6), dpi=dpi)
    fig.subplots_adjust(top=0.92)
    ax.set_aspect("equal")
    ax.set_xlim(mid[0] - 0.55 * span, mid[0] + 0.55 * span)
    ax.set_ylim(mid[1] - 0.55 * span, mid[1] + 0.55 * span)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    # Labels above the axes, where nothing else is drawn: the formation's label changes
    # the pixels of LABEL_BOX only when the formation does.
    fig.text(0.02, 0.985, title, ha="left", va="top", fontsize=10)
    cmap = colors.LinearSegmentedColormap.from_list("err", [(0, 0.8, 0), (1, 0, 0)])
    norm = colors.Normalize(0.0, EDGE_ERROR_RED, clip=True)
    draw_obstacles(ax, obstacles, zorder=0.5)
    edges = LineCollection([], cmap=cmap, norm=norm, linewidths=2.0, zorder=2)
    trails = LineCollection([], colors=[(0.12, 0.47, 0.71, 0.45)], linewidths=1.0, zorder=1)
    robots = PolyCollection([], facecolors=[(0.12, 0.47, 0.71)], edgecolors="k", linewidths=0.5, zorder=3)
    for coll in (trails, edges, robots):
        ax.add_collection(coll)
    clock = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", ha="left", fontsize=9,
                    family="monospace", bbox=dict(facecolor="white", alpha=0.8, edgecolor="none"))
    shape = fig.text(0.98, 0.985, "", ha="right", va="top", fontsize=10)
    fig.colorbar(edges, ax=ax, fraction=0.04, pad=0.02, label="|r - δ| (m)")

    def draw(i: int):
        f = frames[i]
        s = rec.states[f.row]
        robots.set_verts([_glyph(x, y, th, size) for x, y, th in s[:, :3]])
        first = max(0, f.row - trail_rows)
        trails.set_segments([xy[first:f.row + 1, j] for j in range(count)] if f.row > first else [])
        segs = [s[[a, b], :2] for a, b in f.edges]
        edges.set_segments(segs)
        if f.edges:
            d = rec.deltas[f.row]
            edges.set_array(np.array([abs(np.hypot(*(s[a, :2] - s[b, :2])) - d[a, b]) for a, b in f.edges]))
        clock.set_text(f.overlay())
        shape.set_text(f"formation v{f.formation_version}: {f.formation_name or '?'}")
        return robots, trails, edges, clock, shape

    return fig, draw


def animate(run_dir: Path, out: Path | None = None, fps: float = 20.0, speed: float = 4.0,
            trail: float = 5.0, dpi: int = 80) -> tuple[Path, int]:
    """Write the animation; returns (path, frame count)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    from protocol.scenario import ScenarioError
    from viewing.export import ExportError, load_run
    from world.record import read_record

    if not fps > 0 or not speed > 0 or not trail >= 0:
        raise AnimateError("--fps and --speed must be > 0 and --trail >= 0")
    run_dir = Path(run_dir)
    try:
        load_run(run_dir)  # names a missing or broken file
    except ExportError as exc:
        raise AnimateError(str(exc)) from None
    rec = read_record(run_dir)
    try:
        rec.obstacles   # the scenario as run, parsed (its error names the field)
    except ScenarioError as exc:
        raise AnimateError(f"{run_dir / 'scenario.toml'}: {exc}") from None
    out = Path(out) if out is not None else run_dir / "plots" / "run.gif"
    writer = _writer(out, fps)
    frames = describe_frames(rec, fps, speed)
    title = Path(str(rec.meta.get("scenario_file") or run_dir.name)).stem
    fig, draw = figure(rec, frames, title, trail, dpi)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim = animation.FuncAnimation(fig, draw, frames=len(frames), blit=False)
    try:
        anim.save(str(out), writer=writer, dpi=dpi)
    finally:
        plt.close(fig)
    return out, len(frames)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m launch animate",
        description="Write an animated GIF (Pillow) or MP4 (ffmpeg on PATH) of a recorded run: "
                    "unicycle triangles with trails, formation edges coloured by error, time and "
                    "formation error overlaid.",
        epilog="Exit status: 0 written, 2 unreadable or partial run directory, bad option, or "
               "no ffmpeg for .mp4.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    p.add_argument("--out", type=Path, metavar="FILE", help="a .gif or .mp4 (default RUN_DIR/plots/run.gif)")
    p.add_argument("--fps", type=float, default=20.0, help="frames per second of the output (default 20)")
    p.add_argument("--speed", type=float, default=4.0, help="simulated seconds per second shown (default 4)")
    p.add_argument("--trail", type=float, default=5.0, help="trail length, simulated seconds (default 5)")
    p.add_argument("--dpi", type=int, default=80, help="pixels per inch of the 6 x 6 in figure (default 80)")
    args = p.parse_args(argv)
    try:
        path, count = animate(args.run_dir, args.out, args.fps, args.speed, args.trail, args.dpi)
    except AnimateError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(path)
    print(f"animate: {count} frames at {args.fps:g} fps ({args.speed:g} x real time)", file=sys.stderr)
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
