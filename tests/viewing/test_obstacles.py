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
    # every row's update: a Foxglove client that connects, or a player that seeks, gets them at once
    assert len(scenes) == len(trajectory_rows(runs["with"]))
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


# ----------------------------------------------------------------- GIF/MP4 and plots
def _discs(ax) -> list[tuple[float, float, float]]:
    from matplotlib.patches import Circle

    return [(*p.center, p.radius) for p in ax.patches if isinstance(p, Circle)]


def _inside(ax, obstacles) -> bool:
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    return all(x0 <= x - r and x + r <= x1 and y0 <= y - r and y + r <= y1 for x, y, r in obstacles)


def test_the_animation_draws_each_obstacle_as_a_grey_disc_of_its_radius_inside_the_axes(runs, tmp_path):
    import matplotlib.pyplot as plt
    from PIL import Image

    from viewing import animate
    from world.record import read_record

    rec = read_record(runs["with"])
    frames = animate.describe_frames(rec, 5, 3)
    fig, draw = animate.figure(rec, frames, "with", dpi=50)
    draw(0)
    fig.canvas.draw()
    ax = fig.axes[0]
    assert _discs(ax) == list(OBSTACLES) and ax.get_aspect() == 1.0 and _inside(ax, OBSTACLES)
    centres = ax.transData.transform([(x, y) for x, y, _ in OBSTACLES])   # pixels from bottom left
    height = fig.canvas.get_width_height()[1]
    plt.close(fig)
    out, count = animate.animate(runs["with"], tmp_path / "run.gif", fps=5, speed=3, dpi=50)
    assert count == len(frames)
    with Image.open(out) as im:
        rgb = np.asarray(im.convert("RGB"), dtype=int)
    for px, py in centres:   # the GIF, read back: grey where the obstacles are
        r, g, b = rgb[int(round(height - py)), int(round(px))]
        assert max(r, g, b) - min(r, g, b) < 12 and 100 < r < 180


def test_the_animation_of_a_run_without_obstacles_has_no_discs(runs, tmp_path):
    import matplotlib.pyplot as plt

    from viewing import animate
    from world.record import read_record

    rec = read_record(runs["without"])
    fig, draw = animate.figure(rec, animate.describe_frames(rec, 5, 3), "without", dpi=50)
    draw(0)
    assert _discs(fig.axes[0]) == []
    plt.close(fig)
    assert animate.animate(runs["without"], tmp_path / "run.gif", fps=5, speed=3, dpi=50)[1] > 1


def test_the_trajectory_plot_draws_the_obstacles_as_grey_discs_inside_its_limits(runs):
    import matplotlib.pyplot as plt

    from viewing import plots

    run = plots.load_run(runs["with"])
    fig = plots.trajectories_figure(run)
    fig.canvas.draw()
    ax = fig.axes[0]
    assert _discs(ax) == list(OBSTACLES) and ax.get_aspect() == 1.0 and _inside(ax, OBSTACLES)
    assert all(p.get_facecolor()[:3] == plots.OBSTACLE_FACE for p in ax.patches if p.get_label() == "obstacle")
    plt.close(fig)
    fig = plots.trajectories_figure(plots.load_run(runs["without"]))
    assert _discs(fig.axes[0]) == []
    plt.close(fig)


# ----------------------------------------------------------------- the overlay's errors
POINTS = 'shape = "points"\npoints = [[0.0, 0.0], [5.0, 0.0], [2.5, 4.0]]'
LATTICE = 'shape = "lattice"\nlattice = "square"\nspacing = 4.0'


@pytest.mark.parametrize("formation, name", [(POINTS, "points"), (LATTICE, "lattice")])
def test_the_overlay_of_a_lattice_or_point_set_shows_the_summarys_pair_and_shape_errors(tmp_path, formation,
                                                                                     name):
    from viewing import animate
    from world.record import read_record

    rec = read_record(_record(tmp_path / name, formation, obstacles=False))
    frames = animate.describe_frames(rec, 5, 3)
    steps = [f for f in frames if f.row < rec.completed_steps]   # rows the world wrote its metrics on
    assert frames and steps and all(f.formation_name == name for f in frames)
    for f in steps:   # the world's own per-row metrics (world.metrics.StepMetrics, trajectory.jsonl)
        assert f.neighbor_error == pytest.approx(rec.step_metrics["neighbor_error"][f.row], rel=1e-9)
        assert f.shape_error == pytest.approx(rec.step_metrics["shape_error"][f.row], rel=1e-9, abs=1e-12)
    text = frames[0].overlay()
    assert "E_pair" in text and "E_shape" in text and "E =" not in text
    assert f"{frames[0].neighbor_error:7.2f} m" in text and f"{frames[0].shape_error:7.2f} m" in text


def test_the_overlay_of_a_polygon_shows_the_all_pairs_error(runs):
    from viewing import animate
    from world.record import read_record

    rec = read_record(runs["with"])
    frames = animate.describe_frames(rec, 5, 3)
    assert all(f.formation_name == "polygon" for f in frames)
    for f in frames:
        if f.row < rec.completed_steps:
            assert f.error == pytest.approx(rec.step_metrics["formation_error"][f.row], rel=1e-9)
    text = frames[0].overlay()
    assert f"E = {frames[0].error:7.2f} m" in text and "E_pair" not in text


# ----------------------------------------------------------------- the shipped layout
def test_the_layouts_3d_panel_shows_every_scene_entity_in_its_own_colour():
    import json

    from viewing import layout

    def panels(node):
        if isinstance(node, dict):
            if node.get("type") == "panel":
                yield node
            for v in node.values():
                yield from panels(v)
        elif isinstance(node, list):
            for v in node:
                yield from panels(v)

    (scene,) = [p for p in panels(json.loads(layout.LAYOUT_FILE.read_text())) if p["panelType"] == "ThreeDee"]
    config = scene["config"]
    assert config["fixedFrame"] == "world" and config["cameraState"]["perspective"] is False   # top-down
    # /scene whole: no colour override (grey stays grey), no conversion, no per-entity settings
    assert config["topics"]["/scene"] == {"visible": True}
    assert "namespaces" not in json.dumps(config)


def test_the_worlds_own_run_mcap_draws_the_obstacles_as_the_export_does(tmp_path):
    """The distributed runtime (world and agent processes): the world's RunWriter writes them too."""
    from tests.support import free_port, kill_group, launch_argv, start
    from viewing.export import export

    path = tmp_path / "obstacles.toml"
    path.write_text(ROBOTS.format(name="obstacles", formation=TRIANGLE) + TABLES)
    p = start(launch_argv(str(path), "--out", str(tmp_path / "run"), "--port", str(free_port()), "--quiet"),
              tmp_path / "launch.log")
    try:
        assert p.wait(120) == 0, (tmp_path / "launch.log").read_text()[-3000:]
    finally:
        kill_group(p)
    world = _scenes(tmp_path / "run" / "run.mcap")
    ids = [sorted(e.id for e in s.entities if e.id.startswith("obstacle/")) for s in world]
    assert world and all(i == ["obstacle/0", "obstacle/1"] for i in ids)
    exported = _scenes(export(tmp_path / "run", tmp_path / "exported.mcap"))
    assert [s.SerializeToString() for s in world] == [s.SerializeToString() for s in exported]


def test_a_record_whose_obstacle_does_not_parse_is_named_by_animate_and_skipped_by_plot(runs, tmp_path, capsys):
    import shutil

    from viewing import animate, plots

    run = tmp_path / "run"
    shutil.copytree(runs["with"], run)
    text = (run / "scenario.toml").read_text()
    (run / "scenario.toml").write_text(text.replace("radius = 0.75", "radius = -0.75"))
    assert animate.main([str(run), "--out", str(tmp_path / "run.gif")]) == 2
    err = capsys.readouterr().err
    assert "scenario.toml" in err and "obstacles[1].radius" in err
    assert plots.load_run(run).obstacles.shape == (0, 3)
    assert "the obstacles are not drawn" in capsys.readouterr().out
