"""Static disc obstacles in the world: sensing, observations, drawn starts, metrics and the record."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from protocol.messages import Observation
from protocol.scenario import ScenarioError, dump_scenario, parse_scenario
from world import dynamics, metrics, sensing
from world.record import RunWriter, read_record
from world.stepping import Stepper

from tests.support import FakeClock, FakeLink, coast

OBSTACLES = np.array([[10.0, 0.0, 1.0], [0.0, 5.0, 0.5], [-4.0, -4.0, 2.0]])


def _rot(th):
    return np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])


# sensing --------------------------------------------------------------------

def test_sensed_obstacles_are_in_the_body_frame_nearest_first():
    s = np.array([[0.0, 0.0, math.pi / 2, 1.0]])   # facing +y
    rows = sensing.sense_obstacles(s, OBSTACLES, 20.0, 8)[0]
    # surface distances: 9, 4.5, 4√2 − 2 ≈ 3.66: obstacle 2, then 1, then 0
    assert [r for _, _, r in rows] == [2.0, 0.5, 1.0]
    # facing +y, a centre at world (0, 5) is straight ahead (body x), (10, 0) on the right (body −y)
    assert rows[1][:2] == pytest.approx((5.0, 0.0), abs=1e-12)
    assert rows[2][:2] == pytest.approx((0.0, -10.0), abs=1e-12)
    assert rows[0][:2] == pytest.approx((-4.0, 4.0), abs=1e-12)


def test_sensing_is_invariant_under_a_common_rigid_motion():
    rng = np.random.default_rng(5)
    s = np.column_stack([rng.uniform(-8, 8, (6, 2)), rng.uniform(-3, 3, 6), np.ones(6)])
    th, shift = 0.7, np.array([3.0, -11.0])
    moved = s.copy()
    moved[:, :2] = s[:, :2] @ _rot(th).T + shift
    moved[:, 2] += th
    ob_moved = OBSTACLES.copy()
    ob_moved[:, :2] = OBSTACLES[:, :2] @ _rot(th).T + shift
    a = sensing.sense_obstacles(s, OBSTACLES, 6.0, 2)
    b = sensing.sense_obstacles(moved, ob_moved, 6.0, 2)
    assert [len(r) for r in a] == [len(r) for r in b] and any(a)
    for ra, rb in zip(a, b):
        assert np.allclose(np.array(ra).reshape(-1, 3), np.array(rb).reshape(-1, 3), atol=1e-9)


def test_sensing_keeps_the_nearest_within_range_with_ties_by_index():
    s = np.array([[0.0, 0.0, 0.0, 1.0]])
    ring = np.array([[3.0, 0.0, 1.0], [0.0, 3.0, 1.0], [-3.0, 0.0, 1.0], [0.0, -2.5, 0.5], [30.0, 0.0, 1.0]])
    # surface distances 2, 2, 2, 2, 29
    assert [r[2] for r in sensing.sense_obstacles(s, ring, 5.0, 8)[0]] == [1.0, 1.0, 1.0, 0.5]
    two = sensing.sense_obstacles(s, ring, 5.0, 2)[0]
    assert [tuple(np.round(r[:2], 12)) for r in two] == [(3.0, 0.0), (0.0, 3.0)]   # ties: lower index first
    assert sensing.sense_obstacles(s, ring, 1.9, 8) == [[]]                         # range is to the surface
    assert len(sensing.sense_obstacles(s, ring, 2.0, 8)[0]) == 4                    # inclusive bound
    assert len(sensing.sense_obstacles(s, ring, 29.0, 8)[0]) == 5
    assert sensing.sense_obstacles(s, ring, 50.0, 0) == [[]]
    assert sensing.sense_obstacles(np.zeros((3, 4)), np.zeros((0, 3)), 50.0, 8) == [[], [], []]


def test_sensing_one_robot_is_that_robots_row_of_all():
    rng = np.random.default_rng(1)
    s = np.column_stack([rng.uniform(-20, 20, (100, 2)), rng.uniform(-3, 3, 100), np.ones(100)])
    ob = np.column_stack([rng.uniform(-20, 20, (100, 2)), rng.uniform(0.2, 2.0, 100)])
    noise = sensing.obstacle_noise(np.random.default_rng(3), 100, 100, 0.1)
    every = sensing.sense_obstacles(s, ob, 5.0, 8, noise)
    assert all(len(r) <= 8 for r in every) and any(len(r) == 8 for r in every)
    for i in (0, 17, 99):
        assert sensing.sense_obstacles(s, ob, 5.0, 8, noise, robots=[i]) == [every[i]]


# the world's observations ----------------------------------------------------

def _scenario(top="", body=""):
    return parse_scenario('name = "u"\nseed = 2\nduration = 0.5\n' + top
                          + '[robots]\ncount = 2\ninitial = [[0.0, 0.0, 0.0, 1.0], [0.0, 6.0, 0.0, 1.0]]\n'
                          + '[world]\ncommand_timeout = 0.05\n' + body
                          + '[[obstacles]]\nx = 4.0\ny = 0.0\nradius = 1.0\n'
                          + '[[obstacles]]\nx = 0.0\ny = 30.0\nradius = 1.0\n')


def _run(tmp_path, sc, name="run"):
    clock = FakeClock()
    seen: list[Observation] = []

    def answer(obs):
        seen.append(obs)
        return coast(obs)

    w = RunWriter(tmp_path / name, dump_scenario(sc))
    st = Stepper(sc, FakeLink(sc.network.namespace, sc.robots.count, answer, clock), w, wait_agents=1.0, clock=clock)
    w.metrics(st.metrics(st.run()))
    w.close()
    return read_record(tmp_path / name), seen


def test_observations_carry_the_obstacles_each_robot_senses(tmp_path):
    sc = _scenario(body='[sensing]\nobstacle_range = 5.0\n')
    rec, seen = _run(tmp_path, sc)
    first = {obs.agent_id: obs for obs in seen if obs.step == 0}
    # robot 0 at the origin heading +x: the disc at (4, 0) dead ahead (surface 3 m); robot 1 at (0, 6):
    # surface distance √52 − 1 ≈ 6.2 m to it, 23 m to the other: beyond 5 m, it senses nothing
    assert [(ob.rel_pos, ob.radius) for ob in first[0].obstacles] == [((4.0, 0.0), 1.0)]
    assert first[1].obstacles == ()
    for obs in seen:  # every step: the sensed centre is the truth's, in the body frame
        s = rec.states[obs.step, obs.agent_id]
        for ob, row in zip(obs.obstacles, sensing.sense_obstacles(rec.states[obs.step], rec.obstacles, 5.0, 8)
                           [obs.agent_id]):
            assert ob.rel_pos == row[:2] and ob.radius == row[2]
        assert np.isfinite(s).all()


def test_obstacle_noise_is_seeded_and_leaves_the_neighbour_noise_as_it_was(tmp_path):
    noisy = '[faults]\nobs_noise_pos = 0.05\n'
    a, seen_a = _run(tmp_path, _scenario(top=""), "clean")
    b, seen_b = _run(tmp_path, _scenario(body=noisy), "noisy")
    c, seen_c = _run(tmp_path, _scenario(body=noisy), "again")
    nb = lambda seen: [(o.step, o.agent_id, o.neighbors) for o in seen]  # noqa: E731
    ob = lambda seen: [(o.step, o.agent_id, o.obstacles) for o in seen]  # noqa: E731
    assert ob(seen_b) == ob(seen_c) and nb(seen_b) == nb(seen_c)          # deterministic
    assert ob(seen_b) != ob(seen_a)                                       # perturbed
    # the neighbours' noise of a run with obstacles is the one of the same run without them
    plain = dataclasses.replace(_scenario(body=noisy), obstacles=())
    _, seen_p = _run(tmp_path, plain, "plain")
    assert nb(seen_p) == nb(seen_b) and all(o.obstacles == () for o in seen_p)


def test_meta_and_record_list_the_obstacles_and_the_scenario_round_trips(tmp_path):
    sc = _scenario()
    rec, _ = _run(tmp_path, sc)
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["obstacles"] == [[4.0, 0.0, 1.0], [0.0, 30.0, 1.0]]
    assert rec.obstacles.shape == (2, 3) and rec.obstacles.tolist() == meta["obstacles"]
    assert parse_scenario((tmp_path / "run" / "scenario.toml").read_text()) == sc
    none = parse_scenario('[robots]\ncount = 2\n')
    assert read_record(tmp_path / "run").obstacles.dtype == float
    assert sensing.obstacle_array(none.obstacles).shape == (0, 3)


# drawn starts ------------------------------------------------------------------

def test_a_drawn_start_inside_an_obstacle_is_refused_naming_both():
    base = parse_scenario('seed = 4\n[robots]\ncount = 4\n')
    p = dynamics.initial_states(base).tolist()
    text = dump_scenario(base) + f"[[obstacles]]\nx = 40.0\ny = 40.0\nradius = 1.0\n\n" \
                                 f"[[obstacles]]\nx = {p[2][0]!r}\ny = {p[2][1]!r}\nradius = 0.5\n"
    sc = parse_scenario(text)   # the parser cannot know the draw
    with pytest.raises(ScenarioError, match=r"obstacles\[1\]: robot 2's drawn start \(seed 4"):
        dynamics.initial_states(sc)
    clear = parse_scenario(text.replace(f"x = {p[2][0]!r}", "x = -40.0"))
    assert dynamics.initial_states(clear).tolist() == p   # no re-draw: the same starts


# metrics --------------------------------------------------------------------

def test_obstacle_contacts_and_clearance_on_a_hand_made_trajectory():
    # robot 0 drives along x through a disc at (5, 0), r = 1, collision radius 0.2: contact while |x − 5| < 1.2
    xs = [3.0, 3.9, 4.5, 5.0, 6.1, 6.3, 8.0]
    states = np.array([[[x, 0.0, 0.0, 1.0], [x, 10.0, 0.0, 1.0]] for x in xs])
    ob = np.array([[5.0, 0.0, 1.0], [5.0, 11.5, 0.5]])
    contacts, least = metrics.obstacle_contacts(states, ob, 0.2)
    # robot 0 in contact at x = 3.9, 4.5, 5.0, 6.1 (4 rows); robot 1 passes the second disc at
    # clearance 1.5 − 0.5 − 0.2 = 0.8 m at best: never in contact
    assert contacts == 4
    assert least == pytest.approx(-1.2)                  # robot 0 over the centre
    assert metrics.obstacle_contacts(states, np.zeros((0, 3)), 0.2) == (0, None)
    # two obstacles overlapping the same robot at the same step count once
    twice = np.array([[5.0, 0.0, 1.0], [5.0, 0.5, 1.0]])
    assert metrics.obstacle_contacts(states, twice, 0.2)[0] == 4


def test_run_metrics_report_obstacle_contacts(tmp_path):
    rec, _ = _run(tmp_path, _scenario())
    m = rec.metrics
    # robot 0 coasts straight at (4, 0) from 3 m away at 1 m/s; 0.5 s of run: clearance 3 − 0.2 − ~0.5
    assert m["obstacle_collisions"] == 0 and 2.0 < m["min_obstacle_clearance"] < 2.8
    none = parse_scenario('name = "u"\nseed = 2\nduration = 0.3\n[robots]\ncount = 2\n'
                          '[world]\ncommand_timeout = 0.05\n')
    rec2, _ = _run(tmp_path, none, "none")
    assert rec2.metrics["obstacle_collisions"] == 0 and rec2.metrics["min_obstacle_clearance"] is None
