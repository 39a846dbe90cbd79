"""``python -m launch export RUN_DIR``: (re)write RUN_DIR/run.mcap from the JSON Lines record.

The world writes ``run.mcap`` as the run goes; a world that was SIGKILLed leaves
one without a summary, which readers reject. This rebuilds it from the record
(``trajectory.jsonl``, ``events.jsonl``, ``meta.json``, ``scenario.toml``), through
the same functions the world used (``world.foxglove_channels``), in the order the
world wrote the lines (``record_order``): the messages are the same.

A torn last line (the step in flight when the world died) is skipped, as
``world.record.read_record`` does. A missing or unreadable file, or a line that
is not a record line, is an ``ExportError`` naming the file (exit 2).
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path
from typing import Any, Sequence

EXIT_OK, EXIT_USAGE = 0, 2


class ExportError(ValueError):
    """The run directory cannot be exported; the message names the file."""


def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ExportError(f"{path}: missing (is this a run directory?)")
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ExportError(f"{path}: unreadable: {exc}") from None
    if not isinstance(value, dict):
        raise ExportError(f"{path}: expected a JSON object")
    return value


def _read_lines(path: Path, required: bool) -> list[dict[str, Any]]:
    if not path.is_file():
        if required:
            raise ExportError(f"{path}: missing (is this a run directory?)")
        return []
    out: list[dict[str, Any]] = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise ExportError(f"{path}: unreadable: {exc}") from None
    for n, text in enumerate(lines, 1):
        if not text.strip():
            continue
        try:
            obj = json.loads(text)
        except ValueError:
            if n == len(lines):
                break  # the line in flight when the world died
            raise ExportError(f"{path}: line {n} is not JSON") from None
        if not isinstance(obj, dict):
            raise ExportError(f"{path}: line {n} is not a JSON object")
        out.append(obj)
    return out


def _check_row(path: Path, n: int, row: dict[str, Any], robots: int | None) -> int:
    where = f"{path}: line {n}"
    if not isinstance(row.get("step"), int) or not isinstance(row.get("t"), (int, float)):
        raise ExportError(f"{where}: needs an integer step and a number t")
    states = row.get("states")
    if (not isinstance(states, list) or not states
            or any(not isinstance(s, list) or len(s) != 4 or not all(isinstance(v, (int, float)) for v in s)
                   for s in states)):
        raise ExportError(f"{where}: states must be a list of [x, y, theta, v]")
    if robots is not None and len(states) != robots:
        raise ExportError(f"{where}: {len(states)} robots, earlier lines have {robots}")
    if not row.get("final"):
        for name, width in (("commands", 4),):
            value = row.get(name)
            if (not isinstance(value, list) or len(value) != len(states)
                    or any(not isinstance(c, list) or len(c) != width for c in value)):
                raise ExportError(f"{where}: {name} must hold {width} numbers per robot")
    return len(states)


def load_run(run_dir: Path) -> tuple[list[dict], list[dict], str, dict, float]:
    """(rows, events, scenario text, meta, collision radius) of a run directory."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ExportError(f"{run_dir}: not a directory")
    meta = _read_json(run_dir / "meta.json")
    scen_path = run_dir / "scenario.toml"
    if not scen_path.is_file():
        raise ExportError(f"{scen_path}: missing (is this a run directory?)")
    try:
        scenario_text = scen_path.read_text(encoding="utf-8")
        table = tomllib.loads(scenario_text)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ExportError(f"{scen_path}: unreadable: {exc}") from None
    radius = (table.get("world") or {}).get("collision_radius", 0.2)
    if not isinstance(radius, (int, float)) or radius < 0:
        raise ExportError(f"{scen_path}: world.collision_radius must be a number >= 0")
    traj = run_dir / "trajectory.jsonl"
    rows = _read_lines(traj, required=True)
    if not rows:
        raise ExportError(f"{traj}: no complete line (the world stopped before step 0?)")
    robots = None
    for n, row in enumerate(rows, 1):
        robots = _check_row(traj, n, row, robots)
    events = _read_lines(run_dir / "events.jsonl", required=False)
    if "log_time_origin_ns" not in meta and "start_unix" not in meta:
        raise ExportError(f"{run_dir / 'meta.json'}: no log_time_origin_ns (nor start_unix)")
    return rows, events, scenario_text, meta, float(radius)


def export(run_dir: Path, out: Path | None = None) -> Path:
    """Write the MCAP of ``run_dir`` to ``out`` (default RUN_DIR/run.mcap); returns its path."""
    from protocol.scenario import ScenarioError
    from world.foxglove_channels import McapRecord, record_order
    from world.record import scenario_obstacles

    rows, events, scenario_text, meta, radius = load_run(Path(run_dir))
    try:
        obstacles = scenario_obstacles(scenario_text)
    except ScenarioError as exc:
        raise ExportError(f"{Path(run_dir) / 'scenario.toml'}: {exc}") from None
    out = Path(out) if out is not None else Path(run_dir) / "run.mcap"
    tmp = out.with_name(out.name + ".tmp")
    try:
        with McapRecord(tmp, scenario_text, meta, radius, obstacles) as record:
            for stream, line in record_order(rows, events):
                record.line(stream, line)
    except (KeyError, TypeError, ValueError) as exc:
        tmp.unlink(missing_ok=True)
        raise ExportError(f"{run_dir}: a record line cannot be drawn: {exc!r}") from None
    tmp.replace(out)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m launch export",
        description="(Re)write RUN_DIR/run.mcap from the run's JSON Lines record (e.g. after the "
                    "world was killed), with the same channels the world writes.",
        epilog="Exit status: 0 written, 2 the run directory is unreadable or partial (the message "
               "names the file).")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    p.add_argument("--out", type=Path, metavar="FILE", help="where to write (default RUN_DIR/run.mcap)")
    args = p.parse_args(argv)
    try:
        path = export(args.run_dir, args.out)
    except ExportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(path)
    print(f"next: open {path} in Foxglove or Lichtblick (layout: {layout_hint()})", file=sys.stderr)
    return EXIT_OK


def layout_hint() -> str:
    return str(Path(__file__).resolve().parent / "foxglove_layout.json")


if __name__ == "__main__":
    sys.exit(main())
