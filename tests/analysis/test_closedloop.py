"""One owner of the in-process loop and of "world state -> LocalView" (analysis/closedloop.py):
a study's episode is the runtime's, its record in memory is the record on disk, and a
study's view is the view an agent builds from the world's own Observation."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from agents.recipe import run_config
from agents.wire import view_of
from analysis import sweep
from analysis.closedloop import InProcessAgents, local_view, run_recorded
from experiments import inprocess
from protocol.codec import decode
from protocol.messages import Observation
from protocol.scenario import dump_scenario, parse_scenario
from world import sensing
from world.record import MemoryWriter, RunWriter, read_record
from world.stepping import Stepper

TIMING = ("wall_s", "stepping_wall_s", "compute_ms_median", "compute_ms_p99", "wall_per_step_ms_median",
          "wall_per_step_ms_p99", "step_phases_ms_median")


def test_a_sweep_episode_is_the_in_process_runners_episode_bit_for_bit(tmp_path):
    cell = sweep.Cell("infinite", 1.0, 0.3, 3, 1.0, 2)
    sc = sweep.scenario_for(cell, 1.5)
    path = tmp_path / "cell.toml"
    path.write_text(dump_scenario(sc), encoding="utf-8")
    assert inprocess.main([str(path), "--out", str(tmp_path / "run")]) == 0
    disk = read_record(tmp_path / "run")
    config = sweep.config_for(cell, sc)
    _, mem = run_recorded(sc, config)
    for name in ("t", "states", "commands", "applied", "deltas", "fallback"):
        assert np.array_equal(getattr(mem, name), getattr(disk, name), equal_nan=True), name
    ep = sweep.episode(sc, cell.mode, config)
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert (ep["time_to_formation"], ep["formation_error_final"], ep["min_distance"], ep["collisions"],
            ep["steps"]) == (m["time_to_formation"], m["formation_error_final"], m["min_distance"],
                             m["collisions"], m["completed_steps"])
    assert (ep["state_cost"], ep["control_effort"]) == sweep.costs(disk, sc, config)
    assert ep["control_effort"] > 0


def _same_record(mem, disk):
    for f in dataclasses.fields(mem):
        a, b = getattr(mem, f.name), getattr(disk, f.name)
        if f.name in ("run_dir", "compute_ms", "events", "meta", "metrics"):
            continue
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b, equal_nan=True), f.name
        elif isinstance(a, dict) and a and isinstance(next(iter(a.values())), np.ndarray):
            assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a), f.name
        else:
            assert a == b, f.name
    assert [{k: v for k, v in e.items() if k != "wall"} for e in mem.events] == \
        [{k: v for k, v in e.items() if k != "wall"} for e in disk.events]


def test_the_record_kept_in_memory_is_the_record_on_disk(tmp_path):
    sc = sweep.scenario_for(sweep.Cell("cuf", 100.0, 0.1, 3, 2.5, 1), 1.0)
    config = run_config(sc)
    m_mem, mem = run_recorded(sc, config)
    m_disk, disk = run_recorded(sc, config, tmp_path / "run")
    _same_record(mem, disk)
    assert {k: v for k, v in m_mem.items() if k not in TIMING} == {k: v for k, v in m_disk.items() if k not in TIMING}
    assert mem.run_dir is None and not list(tmp_path.glob("*.jsonl"))


def test_a_run_writers_kept_lines_are_its_files(tmp_path):
    """The world's metrics at the end parse the lines its RunWriter kept, not the files read back."""
    sc = sweep.scenario_for(sweep.Cell("infinite", 100.0, 0.1, 3, 1.0, 2), 1.0)
    writer = RunWriter(tmp_path / "run", dump_scenario(sc), {"seed": sc.seed})
    stepper = Stepper(sc, InProcessAgents(sc, sc.controller, run_config(sc)), writer, wait_agents=1.0)
    stepper.run()
    kept = writer.record()
    writer.close()
    _same_record(kept, read_record(tmp_path / "run"))


class _Capture(InProcessAgents):
    """The in-process agents, keeping every observation the world published."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.seen: dict[int, list[Observation]] = {}

    def publish_observation(self, i, payload):
        self.seen.setdefault(i, []).append(decode(payload, expect=Observation))
        super().publish_observation(i, payload)


def test_local_view_is_the_agents_view_of_the_worlds_own_observation():
    sc = sweep.scenario_for(sweep.Cell("reference", None, 0.3, 5, 1.0, 3), 0.5)
    sc = sc.with_overrides(sensing=dataclasses.replace(sc.sensing, graph="knearest", k=2))
    states = []
    link = _Capture(sc, "reference", run_config(sc))
    Stepper(sc, link, MemoryWriter(dump_scenario(sc)), wait_agents=1.0,
            on_step=lambda k, t, s, c, a: states.append(s.copy())).run()
    g = sc.sensing
    for k, s in enumerate(states):
        graph = sensing.neighbor_sets(s, g.graph, g.k, g.radius, g.max_neighbors)
        for i in range(sc.robots.count):
            assert local_view(s, i, graph[i], link.formation) == view_of(link.seen[i][k], link.formation)
    # the complete graph and a δ matrix: the analyses' short form
    full = [m for m in range(sc.robots.count) if m != 0]
    deltas = np.array(link.formation.deltas)
    assert local_view(states[0], 0, None, deltas) == local_view(states[0], 0, full, link.formation)


OBSTACLE_RUN = """name = "obstacle-in-the-way"
seed = 3
duration = 5.0
controller = "reference"
[robots]
count = 3
initial = [[0.0, 0.0, 0.0, 1.0], [0.0, 5.0, 0.0, 1.0], [-4.0, 2.5, 0.0, 1.0]]
[formation]
shape = "polygon"
side = 5.0
[sensing]
obstacle_range = 6.0
max_obstacles = 2
[[obstacles]]
x = 3.0
y = 0.0
radius = 0.6
[[obstacles]]
x = 30.0
y = -20.0
radius = 1.0
"""


def test_a_reference_run_through_an_obstacle_counts_its_contacts(tmp_path):
    sc = parse_scenario(OBSTACLE_RUN)
    m, rec = run_recorded(sc, run_config(sc), tmp_path / "run")
    assert m["completed"] and m["obstacle_collisions"] > 0 and m["min_obstacle_clearance"] < 0
    gap = sensing.obstacle_clearance(rec.states, rec.obstacles, sc.world.collision_radius)
    assert m["obstacle_collisions"] == int(np.count_nonzero(np.any(gap < 0, axis=-1)))
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["obstacle_collisions"] == \
        m["obstacle_collisions"]
    assert json.loads((tmp_path / "run" / "meta.json").read_text())["obstacles"] == rec.obstacles.tolist()
    assert parse_scenario((tmp_path / "run" / "scenario.toml").read_text()) == sc


def test_local_view_senses_the_obstacles_as_the_world_does():
    sc = parse_scenario(OBSTACLE_RUN)
    states = []
    link = _Capture(sc, "reference", run_config(sc))
    Stepper(sc, link, MemoryWriter(dump_scenario(sc)), wait_agents=1.0,
            on_step=lambda k, t, s, c, a: states.append(s.copy())).run()
    g, ob = sc.sensing, sensing.obstacle_array(sc.obstacles)
    sensed = 0
    for k, s in enumerate(states):
        for i in range(sc.robots.count):
            view = local_view(s, i, None, link.formation, obstacles=ob, obstacle_range=g.obstacle_range,
                              max_obstacles=g.max_obstacles)
            assert view == view_of(link.seen[i][k], link.formation)
            sensed += len(view.obstacles)
    assert sensed > 0
    assert local_view(states[0], 0, None, link.formation).obstacles == ()
