"""The probe: JSON Lines in, one JSON answer per line out, bad lines answered with errors."""

from __future__ import annotations

import json
import subprocess
import sys

GOOD = {"mode": "infinite", "own_speed": 1.0,
        "neighbors": [{"id": 1, "rel_pos": [8.0, 2.0], "rel_heading": 0.2, "speed": 1.2, "delta": 5.0}]}


def _probe(lines: list[str]) -> tuple[int, list[dict]]:
    proc = subprocess.run([sys.executable, "-m", "agents.probe"], input="\n".join(lines) + "\n",
                          capture_output=True, text=True, timeout=300)
    return proc.returncode, [json.loads(line) for line in proc.stdout.splitlines()]


def _with(**changes):
    q = json.loads(json.dumps(GOOD))
    q.update(changes)
    return json.dumps(q)


def _neighbor(**changes):
    q = json.loads(json.dumps(GOOD))
    q["neighbors"][0].update(changes)
    return json.dumps(q)


def test_probe_answers_each_query_in_order_and_exits_zero():
    cuf = _with(mode="cuf", params={"taus": [1.0, 2.0]})
    code, out = _probe([json.dumps(GOOD), cuf, _with(mode="reference")])
    assert code == 0 and len(out) == 3
    for ans in out:
        assert set(ans) >= {"omega_ref", "accel_ref", "omega_corr", "accel_corr", "neighbors", "compute_ms"}
        assert ans["neighbors"][0]["id"] == 1
    assert out[2]["omega_corr"] == 0.0 and out[0]["omega_corr"] != 0.0
    assert out[0]["omega_ref"] == out[2]["omega_ref"]


BAD = [
    ("not json", "not valid JSON"),
    (_with(colour="red"), "colour"),
    (_with(mode="mpc-typo"), "mode"),
    (_with(own_speed="fast"), "own_speed"),
    ('{"mode": "infinite", "own_speed": NaN, "neighbors": []}', "NaN"),
    (_with(neighbors=[]), "neighbour"),
    (_neighbor(rel_pos=[0.0, 0.0]), "coincides"),
    (_neighbor(rel_pos=[1.0]), "rel_pos"),
    (_neighbor(delta=-1.0), "delta"),
    (_neighbor(colour=1), "colour"),
    (_with(params={"lamda": 1.0}), "lamda"),
    (_with(params={"lam": -1.0}), "lam"),
]


def test_each_bad_query_answers_an_error_on_its_line_and_the_probe_goes_on():
    lines = []
    for line, _ in BAD:
        lines += [line, json.dumps(GOOD)]
    code, out = _probe(lines)
    assert code == 1 and len(out) == 2 * len(BAD)
    for k, (line, where) in enumerate(BAD):
        assert where in out[2 * k].get("error", ""), (line, out[2 * k])
        assert "error" not in out[2 * k + 1]


def test_probe_has_help():
    proc = subprocess.run([sys.executable, "-m", "agents.probe", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "JSON Lines" in proc.stdout


def test_probe_accepts_a_reference_law_and_names_a_bad_one():
    law = _with(params={"reference": "agents.reference:consensus"})
    bad = _with(params={"reference": "agents.reference:no_such_law"})
    code, out = _probe([json.dumps(GOOD), law, bad])
    assert code == 1 and len(out) == 3
    assert out[1]["omega_ref"] != out[0]["omega_ref"]     # another law, another reference
    assert out[2]["error"].startswith("reference: ")


def test_probe_takes_obstacles_in_the_body_frame_and_they_move_the_correction():
    from agents.config import ControllerConfig
    from agents.controller import compute_control
    from agents.view import LocalView, Neighbor, Obstacle

    with_obstacle = _with(obstacles=[[4.0, 0.5, 1.0]])
    code, out = _probe([json.dumps(GOOD), with_obstacle])
    assert code == 0
    assert out[1]["omega_corr"] != out[0]["omega_corr"]
    view = LocalView(1.0, (Neighbor(1, (8.0, 2.0), 0.2, 1.2, 5.0),), (Obstacle((4.0, 0.5), 1.0),))
    assert out[1]["omega_corr"] == compute_control(view, "infinite", ControllerConfig()).omega_corr


def test_probe_answers_a_bad_obstacle_with_an_error_naming_it():
    code, out = _probe([_with(obstacles=[[4.0, 0.5, -1.0]]), _with(obstacles=[[4.0, 0.5]])])
    assert code == 1
    assert "obstacles[0]" in out[0]["error"] and "radius" in out[0]["error"]
    assert "obstacles[0]" in out[1]["error"] and "[x, y, radius]" in out[1]["error"]
