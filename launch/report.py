"""What a run's end looks like to a person and to a shell: the launcher's exit
codes, the metrics file, and the summary table. A leaf module: ``launch.cli``,
``launch.runner`` and the experiments all import it; it imports nothing of theirs.
"""

from __future__ import annotations

import json
from pathlib import Path

EXIT_OK, EXIT_INCOMPLETE, EXIT_USAGE, EXIT_NOT_UP = 0, 1, 2, 3


def _fmt(value, unit: str = "", digits: int = 3) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}f} {unit}".strip()
    return f"{value} {unit}".strip()


def summary_table(metrics: dict, plan=None) -> str:
    """The run's metrics as a small aligned table; ``plan`` (a ``launch.catalog.Plan``) adds a heading."""
    ttf = metrics.get("time_to_formation")
    fallbacks = metrics.get("fallbacks", metrics.get("fallback_steps"))
    missed = metrics.get("missed_steps", metrics.get("deadline_misses"))
    rows = [
        ("completed", _fmt(metrics.get("completed"))),
        ("steps", _fmt(metrics.get("completed_steps"))),
        ("time to formation", "not reached" if ttf is None else f"{ttf:.1f} s"),
        ("min pairwise distance", _fmt(metrics.get("min_distance"), "m")),
        ("collisions", _fmt(metrics.get("collisions"))),
    ]
    if metrics.get("min_obstacle_clearance") is not None:   # a scenario with [[obstacles]]
        rows += [("obstacle contacts (robot-steps)", _fmt(metrics.get("obstacle_collisions"))),
                 ("min obstacle clearance", _fmt(metrics["min_obstacle_clearance"], "m"))]
    rows += [
        ("final formation error", _fmt(metrics.get("formation_error_final"), "m")),
    ]
    if metrics.get("neighbor_error_final") is not None:   # large teams: the errors that mean something
        rows += [("final neighbour-pair error", _fmt(metrics["neighbor_error_final"], "m") + " (mean)"),
                 ("final shape error", _fmt(metrics.get("shape_error_final"), "m") + " (Procrustes)")]
    rows += [
        ("compute median", _fmt(metrics.get("compute_ms_median"), "ms", 2)),
        ("compute p99", _fmt(metrics.get("compute_ms_p99"), "ms", 2)),
        ("missed steps / fallbacks", f"{_fmt(missed)} / {_fmt(fallbacks)}"),
    ]
    if metrics.get("wall_per_step_ms_median") is not None:
        rows.append(("wall per step (median)", _fmt(metrics["wall_per_step_ms_median"], "ms", 2)))
    phases = metrics.get("step_phases_ms_median")
    if isinstance(phases, dict) and phases:      # where the world's step goes (docs/runtime.md)
        rows.append(("  of which (medians)", ", ".join(f"{k} {_fmt(v, 'ms', 2)}" for k, v in phases.items())))
    if metrics.get("ros2_pose_to_cmd_ms_median") is not None:  # the ROS 2 backend (world.ros2plant)
        rows.append(("pose -> cmd_vel (median)", _fmt(metrics["ros2_pose_to_cmd_ms_median"], "ms", 2)))
    for key, label in (("clipped", "commands clipped (limits)"), ("speed_limited", "speeds held at a limit"),
                       ("clamped_neighbors", "neighbours clamped (agents)")):
        counts = metrics.get(key)
        if isinstance(counts, list) and sum(counts):   # robot-steps per robot id (docs/actuation.md)
            per = ", ".join(f"{i}: {c}" for i, c in enumerate(counts) if c)
            rows.append((label, f"{sum(counts)} (robot {per})" if len(per) <= 60 else str(sum(counts))))
    rejected = metrics.get("rejected")
    if isinstance(rejected, dict):
        rows.append(("rejected messages", str(sum(v for v in rejected.values() if isinstance(v, int)))))
    elif rejected is not None:
        rows.append(("rejected messages", _fmt(rejected)))
    width = max(len(k) for k, _ in rows)
    head = ""
    if plan is not None:
        head = (f"{plan.name}  controller={plan.controller}  seed={plan.seed}  "
                f"stepping={plan.stepping}  robots={plan.robots}\n")
    return head + "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def read_metrics(run_dir: Path) -> dict | None:
    try:
        return json.loads((run_dir / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
