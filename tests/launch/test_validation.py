"""A bad scenario or option is refused before anything starts, naming the field."""

from __future__ import annotations

import subprocess
import sys

import pytest

from launch import catalog
from tests.support import REPO, env

GOOD = (REPO / "launch" / "scenarios" / "pentagon-cuf.toml").read_text()


def _launch(tmp_path, *args):
    out = tmp_path / "run"
    done = subprocess.run([sys.executable, "-m", "launch", *args, "--out", str(out)],
                          capture_output=True, text=True, cwd=REPO, env=env(), timeout=60)
    return done, out


@pytest.mark.parametrize("edit, field", [
    (lambda s: s.replace("count = 5", "count = 1"), "robots.count"),
    (lambda s: s.replace("speed = 2.5", "speed = -2.5"), "robots.speed"),
    (lambda s: s.replace('shape = "polygon"', 'shape = "star"'), "formation.shape"),
    (lambda s: s.replace("dt = 0.1", 'dt = "fast"'), "world.dt"),
    (lambda s: s.replace("[sensing]", "[sensing]\nwhatever = 1"), "sensing.whatever"),
    (lambda s: s.replace("lam = 100.0", "lam = -1.0"), "lam"),
    (lambda s: s.replace("lam = 100.0", "lamda = 1.0"), "lamda"),
    (lambda s: s.replace('mode = "cuf"', 'mode = "mpc-typo"'), "mode"),
])
def test_invalid_scenario_names_the_field_and_starts_nothing(tmp_path, edit, field):
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(GOOD))
    done, out = _launch(tmp_path, str(bad))
    assert done.returncode == 2, done.stderr
    assert field in done.stderr
    assert "started" not in done.stderr and not out.exists()


@pytest.mark.parametrize("args, field", [
    (["--agents", "0,7"], "--agents"),
    (["--param", "beta=-3"], "beta"),
    (["--duration", "-1"], "--duration"),
    (["--port", "70000"], "--port"),
])
def test_invalid_option_names_it_and_starts_nothing(tmp_path, args, field):
    done, out = _launch(tmp_path, "pentagon-cuf", *args)
    assert done.returncode == 2, done.stderr
    assert field in done.stderr
    assert "started" not in done.stderr and not out.exists()


def test_unknown_scenario_lists_the_shipped_ones(tmp_path):
    done, _ = _launch(tmp_path, "hexagon")
    assert done.returncode == 2
    assert "pentagon-cuf" in done.stderr and "pentagon-infinite" in done.stderr


def test_not_toml_is_refused(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = = 3\n")
    done, out = _launch(tmp_path, str(bad))
    assert done.returncode == 2 and "TOML" in done.stderr and not out.exists()


def test_shipped_scenarios_are_the_papers_setups():
    cuf = catalog.plan("pentagon-cuf").scenario
    inf = catalog.plan("pentagon-infinite").scenario
    assert (cuf.controller, cuf.robots.speed, cuf.stop_when_formed, cuf.duration) == ("cuf", 2.5, True, 60.0)
    assert (inf.controller, inf.robots.speed, inf.stop_when_formed, inf.duration) == ("infinite", 1.0, False, 60.0)
    for s in (cuf, inf):
        assert (s.robots.count, s.formation.shape, s.formation.side, s.world.dt) == (5, "polygon", 5.0, 0.1)


def test_controller_override_gives_the_baseline():
    assert catalog.plan("pentagon-cuf", controller="reference").controller == "reference"


@pytest.mark.parametrize("argv", [[], ["plot"], ["router"]])
def test_help_everywhere(argv):
    done = subprocess.run([sys.executable, "-m", "launch", *argv, "--help"], capture_output=True,
                          text=True, cwd=REPO, env=env(), timeout=60)
    assert done.returncode == 0 and "usage: python -m launch" in done.stdout


@pytest.mark.parametrize("name", catalog.shipped())
def test_every_shipped_scenario_validates(name):
    assert catalog.plan(name).name == name


def test_pentagon_to_line_switches_to_the_line_of_fig_9():
    s = catalog.plan("pentagon-to-line").scenario
    (event,) = s.events
    assert event.t == 60.0 and s.duration == 120.0
    assert (event.formation.shape, event.formation.spacing, event.formation.use_reference,
            event.formation.slots) == ("line", 5.0, False, "by_id")


def test_a_world_that_cannot_listen_is_reported_and_nothing_is_left(tmp_path):
    import socket

    from tests.support import pids_with, wait_for

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        done, _ = _launch(tmp_path, "pentagon-cuf", "--controller", "reference", "--port", str(port),
                          "--quiet")
    assert done.returncode == 3, done.stderr
    assert "world exited with status 1 before the run started" in done.stderr
    assert "Address already in use" in done.stderr
    assert wait_for(lambda: not pids_with(f"tcp/127.0.0.1:{port}"), 10)


def test_a_drawn_start_inside_an_obstacle_is_refused_before_anything_starts(tmp_path):
    from world.dynamics import initial_states

    x, y = initial_states(catalog.plan("pentagon-cuf").scenario)[3, :2].tolist()
    bad = tmp_path / "blocked.toml"
    bad.write_text(GOOD + f"\n[[obstacles]]\nx = {x!r}\ny = {y!r}\nradius = 0.5\n")
    done, out = _launch(tmp_path, str(bad))
    assert done.returncode == 2, done.stderr
    assert "obstacles[0]: robot 3's drawn start" in done.stderr and "blocked.toml" in done.stderr
    assert "started" not in done.stderr and not out.exists()
    with pytest.raises(catalog.ScenarioError, match=r"obstacles\[0\]"):
        catalog.plan(str(bad))
    assert catalog.plan(str(bad), seed=2).scenario.obstacles    # another seed draws elsewhere
