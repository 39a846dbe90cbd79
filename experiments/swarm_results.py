"""``python -m experiments.swarm_results RUN_DIR ...``: the table and figure of large-team runs.

For each run directory (``python -m launch`` or ``python -m experiments.inprocess``; a run
stopped without metrics.json is measured from its record and marked "stopped at t"):
controller (with λ), seed, steps, the final all-pairs formation error, the
final neighbour-pair error and shape error (``world.metrics``), the times at
which they first fall to ε_r, the smallest distance, collisions and fallbacks.
Prints a Markdown table; ``--figure PATH`` writes the neighbour-pair and shape
errors against time, one line per run (coloured by controller).
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path


def _metrics(run_dir: Path) -> dict:
    """metrics.json, or, for a run stopped without one, the same metrics computed from its record."""
    if (run_dir / "metrics.json").exists():
        return json.loads((run_dir / "metrics.json").read_text())
    from protocol.scenario import parse_scenario
    from world.metrics import run_metrics
    from world.record import read_record

    rec = read_record(run_dir)
    sc = parse_scenario((run_dir / "scenario.toml").read_text())
    m = run_metrics(rec, sc, completed=False, rejected={}, missed_steps=0, fallbacks=int(rec.fallback.sum()))
    m.update(seed=sc.seed, partial=True)
    return m


def _sizes(run_dir: Path) -> tuple[int, int]:
    """(robots, target neighbour pairs) of a run's first formation."""
    for line in (run_dir / "events.jsonl").read_text().splitlines():
        e = json.loads(line)
        if e.get("kind") == "formation":
            return len(e["assignment"]), len(e.get("pairs") or [])
    return 0, 0


def row(run_dir: Path) -> dict:
    """The table row of one run directory."""
    m = _metrics(run_dir)
    sc = tomllib.loads((run_dir / "scenario.toml").read_text())
    ctl = sc.get("controller", {})
    label = ctl.get("mode", "?") + (f" λ={ctl['lam']:g}" if ctl.get("mode") not in ("reference", None)
                                    and "lam" in ctl else "")
    if m.get("partial"):
        label += f" (stopped at {m['duration_simulated']:.1f} s)"
    return {"run": run_dir.name, "controller": label, "seed": m.get("seed"), "steps": m.get("completed_steps"),
            "formation_error_final": m.get("formation_error_final"),
            "neighbor_error_final": m.get("neighbor_error_final"), "shape_error_final": m.get("shape_error_final"),
            "time_to_neighbors": m.get("time_to_neighbors"), "time_to_shape": m.get("time_to_shape"),
            "time_to_formation": m.get("time_to_formation"), "min_distance": m.get("min_distance"),
            "collisions": m.get("collisions"), "fallbacks": m.get("fallbacks"),
            "compute_ms_median": m.get("compute_ms_median"),
            "t": [i * 0.1 for i in range(len(m.get("shape_error", [])))],
            "neighbor_error": m.get("neighbor_error", []), "shape_error": m.get("shape_error", [])}


def _fmt(v, digits: int = 2) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _at(r: dict, key: str, when: float):
    k = int(round(when / 0.1))
    vals = r[key]
    return vals[k] if k < len(vals) and vals[k] is not None else None


def table(rows: list[dict], at: float = 20.0) -> str:
    """Markdown table of the rows (errors at the end and at t = ``at`` s)."""
    head = (f"| controller | seed | steps | all-pairs error (m) | neighbour-pair error at {at:g} s / end (m) "
            f"| shape error at {at:g} s / end (m) "
            "| t neighbours ≤ ε_r (s) | t shape ≤ ε_r (s) | t in F (s) | min distance (m) | collisions "
            "| fallbacks | compute median (ms) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in sorted(rows, key=lambda r: (r["controller"], r["seed"] or 0)):
        lines.append("| " + " | ".join([r["controller"], _fmt(r["seed"]), _fmt(r["steps"]),
                                        _fmt(r["formation_error_final"], 0),
                                        _fmt(_at(r, "neighbor_error", at)) + " / " + _fmt(r["neighbor_error_final"]),
                                        _fmt(_at(r, "shape_error", at)) + " / " + _fmt(r["shape_error_final"]),
                                        _fmt(r["time_to_neighbors"], 1),
                                        _fmt(r["time_to_shape"], 1), _fmt(r["time_to_formation"], 1),
                                        _fmt(r["min_distance"]), _fmt(r["collisions"]), _fmt(r["fallbacks"]),
                                        _fmt(r["compute_ms_median"])]) + " |")
    return "\n".join(lines)


SECTION = """## swarm-100: 100 robots, hexagonal lattice, k-nearest sensing

Not in the paper. `launch/scenarios/swarm-100.toml`: 100 robots start uniform in [−25, 25]² m
(≥ 2 m apart), headings ±60°, 1 m/s; the target is the 100 sites of a hexagonal lattice of
bond 5 m nearest its centre; each agent observes its 6 nearest robots and keeps, for those, the
lattice distances of the slots assigned once at the start (Hungarian assignment over a pose
search, `world/formation.py`); 40 s, lockstep, the paper's parameters otherwise (λ as in each row).
Metrics (`world/metrics.py`): the all-pairs error Σ|r − δ| over the {pairs:,} pairs (which no agent
sees), the mean |r − δ| over the {bonds} lattice bonds (neighbour-pair error), and the RMS distance to
the lattice after the best rotation/reflection and translation (shape error); the times are the
first at which each falls to ε_r = 0.1 m. {runner}

{table}

{verdict}

![swarm-100 errors](figures/swarm-100-errors.png)
{gif}"""


def verdict(rows: list[dict], at: float = 20.0) -> str:
    """One sentence per controller: median errors over its seeds at ``at`` s and at the end (from the data)."""
    import statistics

    out = []
    for ctl in sorted({r["controller"] for r in rows}):
        rs = [r for r in rows if r["controller"] == ctl]
        nb = [r["neighbor_error_final"] for r in rs if r["neighbor_error_final"] is not None]
        sh = [r["shape_error_final"] for r in rs if r["shape_error_final"] is not None]
        reached = sum(1 for r in rs if r["time_to_neighbors"] is not None)
        mid = [v for v in (_at(r, "neighbor_error", at) for r in rs) if v is not None]
        mid_text = f"at {at:g} s median {statistics.median(mid):.2f} m, " if mid else ""
        out.append(f"- **{ctl}** ({len(rs)} seed{'s' if len(rs) != 1 else ''}): neighbour-pair error {mid_text}final "
                   f"median {statistics.median(nb):.2f} m (range {min(nb):.2f}-{max(nb):.2f}), shape error median "
                   f"{statistics.median(sh):.2f} m; bonds within ε_r in {reached}/{len(rs)}; "
                   f"collisions {sum(r['collisions'] or 0 for r in rs)}, fallbacks {sum(r['fallbacks'] or 0 for r in rs)}.")
    return "\n".join(out)


def figure(rows: list[dict], path: Path) -> None:
    """Neighbour-pair and shape error against time, one line per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {}
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for r in sorted(rows, key=lambda r: (r["controller"], r["seed"] or 0)):
        first = r["controller"] not in colours
        c = colours.setdefault(r["controller"], f"C{len(colours)}")
        for ax, key in zip(axes, ("neighbor_error", "shape_error")):
            vals = [float("nan") if v is None else v for v in r[key]]
            ax.plot(r["t"][:len(vals)], vals, color=c, lw=1, label=r["controller"] if first else None)
    axes[0].set_title("mean |r − δ| over the lattice bonds")
    axes[1].set_title("RMS distance to the lattice after the best rigid motion")
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.set_ylabel("m")
        ax.set_yscale("log")
        ax.grid(True, which="both", lw=0.3)
    axes[0].legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.swarm_results", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="run directories")
    p.add_argument("--figure", help="write the error-against-time figure here (PNG)")
    p.add_argument("--section", help="write the RESULTS.md section here (Markdown; experiments.reproduce "
                                     "includes results/tables/swarm-100.md when present)")
    p.add_argument("--gif", help="an animation under results/figures/ to show in the section (launch animate)")
    p.add_argument("--gif-caption", default="", help="a sentence above the animation")
    p.add_argument("--at", type=float, default=20.0, help="also give the errors at this time, s (default 20)")
    p.add_argument("--runner", default="", help="a sentence on how the runs were made (into the section)")
    args = p.parse_args(argv)
    rows = []
    for d in args.runs:
        path = Path(d)
        if not (path / "trajectory.jsonl").exists():
            print(f"swarm_results: {d}: not a run directory (no trajectory.jsonl), skipped", file=sys.stderr)
            continue
        rows.append(row(path))
    if not rows:
        print("swarm_results: no run; give run directories (python -m experiments.inprocess / launch)",
              file=sys.stderr)
        return 2
    print(table(rows, args.at))
    if args.section:
        n, bonds = _sizes(Path(args.runs[0]))
        Path(args.section).write_text(SECTION.format(runner=args.runner, table=table(rows, args.at),
                                                     pairs=n * (n - 1) // 2, bonds=bonds,
                                                     gif=f"\n{args.gif_caption}\n\n![animation](figures/{args.gif})\n"
                                                     if args.gif else "",
                                                     verdict=verdict(rows, args.at)),
                                      encoding="utf-8")
    if args.figure:
        figure(rows, Path(args.figure))
        print(f"figure: {args.figure}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
