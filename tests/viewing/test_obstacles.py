"""Static disc obstacles (scenario ``[[obstacles]]``) in every viewer: the /scene entities of
run.mcap (read back with the mcap reader), the shipped Foxglove layout, the GIF/MP4 frames
and the trajectory plot; and the overlay's formation errors per formation shape."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from agents.recipe import run_config
from analysis.closedloop import run_recorded
from protocol.scenario import parse_scenario
from tests.support import trajectory_rows

OBSTACLES = ((6.0, -4.0, 1.5), (-7.5, 3.0, 0.75))
ROBOTS = """
name = "{name}"
seed = 2
duration = 2.0
stepping = "lockstep"

[robots]
count = 3
initial = [[0.0, 0.0, 0.0, 1.0], [3.0, 1.0, 0.5, 1.0], [1.0, 4.0, -0.5, 1.0]]

[formation]
{formation}

[controller]
mode = "reference"
"""
TRIANGLE = 'shape = "polygon"\nside = 5.0'
TABLES = "".join(f"\n[[obstacles]]\nx = {x}\ny = {y}\nradius = {r}\n" for x, y, r in OBSTACLES)


def _record(out: Path, formation: str = TRIANGLE, obstacles: bool = True) -> Path:
    """A short in-process run of three robots (the reference law) into the run directory ``out``."""
    sc = parse_scenario(ROBOTS.format(name=out.name, formation=formation) + (TABLES if obstacles else ""))
    run_recorded(sc, run_config(sc), out)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    from viewing.export import export

    tmp = tmp_path_factory.mktemp("obstacles")
    out = {"with": _record(tmp / "with"), "without": _record(tmp / "without", obstacles=False)}
    for run in out.values():
        export(run)   # run.mcap through the world's McapRecord
    return out


def _scenes(path: Path) -> list:
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    with open(path, "rb") as f:
        return [SceneUpdate.FromString(m.data)
                for _s, _c, m in make_reader(f, validate_crcs=True).iter_messages(topics=["/scene"])]


# ----------------------------------------------------------------- record and MCAP
def test_a_record_gives_its_scenarios_obstacles_in_file_order(runs):
    from world.record import read_record

    assert np.array_equal(read_record(runs["with"]).obstacles, np.array(OBSTACLES))
    assert read_record(runs["without"]).obstacles.shape == (0, 3)


def test_every_scene_update_holds_one_grey_disc_per_obstacle_at_its_centre_with_its_radius(runs):
    scenes = _scenes(runs["with"] / "run.mcap")
    assert len(scenes) == len(trajectory_rows(runs["with"]))   # a Foxglove client that connects or seeks later gets them at once
    for scene in scenes:
        found = {e.id: e for e in scene.entities if e.id.startswith("obstacle/")}
        assert sorted(found) == ["obstacle/0", "obstacle/1"]
        for k, (x, y, r) in enumerate(OBSTACLES):
            e = found[f"obstacle/{k}"]
            assert e.frame_id == "world" and e.lifetime.ToNanoseconds() == 0
            (disc,) = e.cylinders
            p = disc.pose.position
            assert (p.x, p.y) == (x, y) and p.z < 0          # under the robots' glyphs
            assert (disc.size.x, disc.size.y) == (2 * r, 2 * r) and 0 < disc.size.z < 0.1
            c = disc.color
            assert c.r == c.g == c.b and 0.2 < c.r < 0.8 and c.a > 0.5   # grey, visible
            assert {kv.key: float(kv.value) for kv in e.metadata} == {"x": x, "y": y, "radius": r}


def test_a_run_without_obstacles_has_no_obstacle_entities(runs):
    scenes = _scenes(runs["without"] / "run.mcap")
    assert scenes and not [e.id for s in scenes for e in s.entities if e.id.startswith("obstacle")]
    assert {e.id for e in scenes[0].entities} == {"robots", "edges", "trails"}
