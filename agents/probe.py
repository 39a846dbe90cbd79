"""The controller as a tool for control designers: evaluate the correction pointwise.

The paper proposes its method for testing, pointwise in state space, where a
reference law falls short (section 5, Fig. 3). ``python -m agents.probe`` reads
JSON Lines on stdin, one query a line, and writes one JSON line per query, in
order::

    {"mode": "cuf", "own_speed": 2.5,
     "neighbors": [{"id": 1, "rel_pos": [6.0, 2.0], "rel_heading": 0.2, "speed": 2.4, "delta": 5.0}],
     "params": {"ut_alpha": 1.0}}
    → {"omega_ref": …, "accel_ref": …, "omega_corr": …, "accel_corr": …,
       "neighbors": [{"id": 1, "omega_corr": …, "accel_corr": …}],
       "in_formation": false, "compute_ms": …}

An optional ``"obstacles": [[x, y, radius], ...]`` lists sensed disc obstacles, centre in the
body frame, nearest first (docs/controller.md §11). All quantities are in the agent's body
frame (docs/controller.md §6); ``params``
takes any controller config field by name, among them the reference law under
test: ``"params": {"reference": "mypackage.laws:my_law"}`` (signature in
``agents.reference``; the paper's closing proposal: test your own law). A bad query answers
``{"error": "<what is wrong and where>"}`` on its line and the probe goes on;
the exit status is 1 if any line failed, else 0. Blank lines are skipped.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any, TextIO

from .config import CONTROLLERS, ConfigError
from .recipe import run_config
from .controller import compute_control
from .view import LocalView, Neighbor, Obstacle, ViewError

QUERY_FIELDS = {"mode", "own_speed", "neighbors", "params", "obstacles"}
NEIGHBOR_FIELDS = {"id", "rel_pos", "rel_heading", "speed", "delta"}


class QueryError(ValueError):
    """A query line is unusable; the message says where."""


def _reject_constant(name: str) -> Any:
    raise QueryError(f"{name} is not a number JSON allows (NaN and infinities are rejected)")


def parse_query(line: str) -> tuple[LocalView, str, dict]:
    """(view, mode, params) of one query line; raises QueryError/ViewError."""
    try:
        query = json.loads(line, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise QueryError(f"not valid JSON: {exc.msg} at column {exc.colno}") from None
    if not isinstance(query, dict):
        raise QueryError("a query must be a JSON object")
    unknown = sorted(set(query) - QUERY_FIELDS)
    if unknown:
        raise QueryError(f"unknown field(s) {', '.join(unknown)}; known: {', '.join(sorted(QUERY_FIELDS))}")
    for name in ("mode", "own_speed", "neighbors"):
        if name not in query:
            raise QueryError(f"{name}: missing")
    mode = query["mode"]
    if mode not in CONTROLLERS:
        raise QueryError(f"mode: expected one of {', '.join(CONTROLLERS)}, got {mode!r}")
    params = query.get("params", {})
    if not isinstance(params, dict):
        raise QueryError("params: expected an object of config fields")
    raw = query["neighbors"]
    if not isinstance(raw, list):
        raise QueryError("neighbors: expected a list")
    neighbors = []
    for k, nb in enumerate(raw):
        where = f"neighbors[{k}]"
        if not isinstance(nb, dict):
            raise QueryError(f"{where}: expected an object")
        unknown = sorted(set(nb) - NEIGHBOR_FIELDS)
        missing = sorted(NEIGHBOR_FIELDS - set(nb))
        if unknown:
            raise QueryError(f"{where}: unknown field(s) {', '.join(unknown)}")
        if missing:
            raise QueryError(f"{where}: missing field(s) {', '.join(missing)}")
        pos = nb["rel_pos"]
        if not isinstance(pos, list) or len(pos) != 2:
            raise QueryError(f"{where}.rel_pos: expected [x, y]")
        try:
            neighbors.append(Neighbor(nb["id"], tuple(pos), nb["rel_heading"], nb["speed"], nb["delta"]))
        except ViewError as exc:
            raise QueryError(f"{where}: {exc}") from None
    raw = query.get("obstacles", [])
    if not isinstance(raw, list):
        raise QueryError("obstacles: expected a list of [x, y, radius]")
    obstacles = []
    for k, ob in enumerate(raw):
        if not isinstance(ob, list) or len(ob) != 3:
            raise QueryError(f"obstacles[{k}]: expected [x, y, radius]")
        try:
            obstacles.append(Obstacle((ob[0], ob[1]), ob[2]))
        except ViewError as exc:
            raise QueryError(f"obstacles[{k}]: {exc}") from None
    return LocalView(query["own_speed"], tuple(neighbors), tuple(obstacles)), mode, params


def answer(line: str, configs: dict) -> dict:
    """The JSON answer to one query line (an {"error": …} object on failure)."""
    try:
        view, mode, params = parse_query(line)
        key = json.dumps(params, sort_keys=True)
        if key not in configs:
            configs[key] = run_config(None, params)
        cmd = compute_control(view, mode, configs[key])
    except (QueryError, ViewError, ConfigError) as exc:
        return {"error": str(exc)}
    except FloatingPointError as exc:
        return {"error": f"numerical failure: {exc}"}
    return {"omega_ref": cmd.omega_ref, "accel_ref": cmd.accel_ref,
            "omega_corr": cmd.omega_corr, "accel_corr": cmd.accel_corr,
            "neighbors": [{"id": nb.id, "omega_corr": nb.omega_corr, "accel_corr": nb.accel_corr}
                          for nb in cmd.neighbors],
            "in_formation": cmd.in_formation, "compute_ms": cmd.compute_ms}


def run(stdin: TextIO, stdout: TextIO) -> int:
    """Answer every line of stdin; 1 if any failed."""
    configs: dict = {}
    failed = False
    for line in stdin:
        if not line.strip():
            continue
        out = answer(line, configs)
        failed |= "error" in out
        stdout.write(json.dumps(out) + "\n")
        stdout.flush()
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m agents.probe",
        description="Evaluate the controller's correction pointwise: JSON Lines queries on stdin, "
                    "one JSON answer per line on stdout (see the module docstring or docs/controller.md §10).",
        epilog='example: echo \'{"mode": "infinite", "own_speed": 1.0, "neighbors": [{"id": 1, '
               '"rel_pos": [8.0, 0.0], "rel_heading": 0.0, "speed": 1.0, "delta": 5.0}]}\' '
               "| python -m agents.probe")
    parser.parse_args(argv)
    return run(sys.stdin, sys.stdout)


if __name__ == "__main__":
    sys.exit(main())
