"""Large teams on the world side: limits, lattice and points formations,
KD-tree sensing, slot assignment at scale, shape metrics, and their place in the record."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from protocol.codec import MAX_PAYLOAD_BYTES, decode, encode
from protocol.messages import (MAX_MATRIX_ROBOTS, MAX_NEIGHBORS, MAX_OBSTACLES, MAX_ROBOTS, Formation,
                               ObservedNeighbor, ObservedObstacle, Observation, ProtocolError, WorldState)
from protocol.scenario import FormationSpec, ScenarioError, parse_scenario
from world import formation, metrics, sensing
from world.record import RunWriter, read_record
from world.stepping import Stepper

from protocol.messages import Command
from tests.support import FakeClock, FakeLink, coast


def _rigid(q: np.ndarray, angle: float, shift, mirror: bool = False) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    q = q * np.array([1.0, -1.0]) if mirror else q
    return q @ np.array([[c, -s], [s, c]]).T + np.asarray(shift)


def _states(p: np.ndarray) -> np.ndarray:
    return np.column_stack([p, np.zeros(len(p)), np.ones(len(p))])


# protocol limits -----------------------------------------------------------

def test_the_largest_valid_messages_fit_the_payload_limit_and_round_trip():
    big = 1e6 + 1 / 3  # a float64 that needs all 9 msgpack bytes
    ws = WorldState(2 ** 40, big, tuple(range(MAX_ROBOTS)), ((big, -big, big, big),) * MAX_ROBOTS)
    obs = Observation(0, 2 ** 40, big, big, tuple(ObservedNeighbor(m, (big, big), big, big)
                                                  for m in range(1, MAX_NEIGHBORS + 1)), 2 ** 40,
                      tuple(ObservedObstacle((big, big), big) for _ in range(MAX_OBSTACLES)))
    pts = Formation(2 ** 40, "lattice", (), True, tuple((big + i, -big) for i in range(MAX_ROBOTS)))
    n = MAX_MATRIX_ROBOTS
    mat = Formation(1, "explicit", tuple(tuple(0.0 if a == b else big for b in range(n)) for a in range(n)))
    for msg in (ws, obs, pts, mat):
        data = encode(msg)
        assert len(data) < MAX_PAYLOAD_BYTES
        assert decode(data) == msg


def test_a_formation_matrix_beyond_the_limit_and_duplicate_points_are_refused():
    n = MAX_MATRIX_ROBOTS + 1
    with pytest.raises(ProtocolError, match="formation.deltas: at most"):
        Formation(0, "x", tuple(tuple(0.0 if a == b else 1.0 for b in range(n)) for a in range(n)))
    with pytest.raises(ProtocolError, match=r"formation.points\[2\]: duplicates point 0"):
        Formation(0, "points", (), True, ((0.0, 0.0), (1.0, 0.0), (0.0, 0.0)))
    with pytest.raises(ProtocolError, match="exactly one of deltas and points"):
        Formation(0, "points", ((0.0, 1.0), (1.0, 0.0)), True, ((0.0, 0.0), (1.0, 0.0)))
    with pytest.raises(ProtocolError, match=r"observation.neighbors: at most 1023"):
        Observation(0, 0, 0.0, 1.0, tuple(ObservedNeighbor(m, (1.0, 0.0), 0.0, 1.0) for m in range(1, 1025)))


def test_a_formation_of_points_gives_the_distances_between_them():
    f = Formation(0, "points", (), True, ((0.0, 0.0), (3.0, 4.0), (-1.0, 0.0)))
    assert f.size == 3 and f.delta(0, 1) == 5.0 and f.delta(1, 0) == 5.0 and f.delta(0, 2) == 1.0


# scenario validation -------------------------------------------------------

@pytest.mark.parametrize("body, field", [
    ("[robots]\ncount = 1025", "robots.count"),
    ("[robots]\ncount = 100\nbox = 30\n[formation]\nshape = 'lattice'\nradius = 20.0", "formation.radius"),
    ("[robots]\ncount = 12\n[formation]\nshape = 'lattice'\nlattice = 'square'\nregion = 'rect'\n"
     "size = [10.0, 10.0]", "formation.size"),
    ("[robots]\ncount = 3\n[formation]\nshape = 'points'\npoints = [[0.0, 0.0], [1.0, 1.0]]", "formation.points"),
    ("[robots]\ncount = 3\n[formation]\nshape = 'points'\npoints = [[0, 0], [1, 1], [0, 0]]",
     "formation.points[2]"),
    ("[robots]\ncount = 3\n[formation]\nshape = 'points'\npoints = [[0, 0], [1, 1], [1, 1.0000000001]]",
     "formation.points[2]"),
    ("[robots]\ncount = 3\n[formation]\nshape = 'polygon'\npoints = [[0, 0], [1, 1], [2, 2]]",
     "formation.points"),
    ("[robots]\ncount = 5\n[formation]\nshape = 'lattice'\nregion = 'rect'\nradius = 5.0", "formation.radius"),
    ("[robots]\ncount = 100\nbox = 30", "sensing.max_neighbors"),
    ("[robots]\ncount = 100\nbox = 30\n[sensing]\ngraph = 'knearest'\nk = 70", "sensing.k"),
    ("[robots]\ncount = 129\nbox = 40\n[formation]\nshape = 'explicit'\ndeltas = []\n"
     "[sensing]\ngraph = 'knearest'", "formation.deltas"),
])
def test_bad_swarm_input_names_the_field(body, field):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(body)
    assert str(info.value).startswith(field), str(info.value)


def test_a_1024_robot_lattice_scenario_with_knearest_sensing_is_valid():
    sc = parse_scenario("[robots]\ncount = 1024\nbox = 80\n[formation]\nshape = 'lattice'\n"
                        "[sensing]\ngraph = 'knearest'\nk = 6")
    assert sc.robots.count == 1024 and sc.formation.shape == "lattice"
    assert parse_scenario("[robots]\ncount = 100\nbox = 30\n[sensing]\nmax_neighbors = 99").sensing.max_neighbors == 99


# lattice generation --------------------------------------------------------

@pytest.mark.parametrize("kind, bonds", [("hex", 6), ("square", 4)])
def test_lattice_sites_are_count_distinct_points_at_the_spacing(kind, bonds):
    q = formation.lattice_points(kind, 5.0, 100)
    assert q.shape == (100, 2) and len(np.unique(q.round(9), axis=0)) == 100
    d = formation.pairwise_distances(q) + np.eye(100) * 1e9
    assert d.min() == pytest.approx(5.0)
    assert np.max(np.sum(np.abs(d - 5.0) < 1e-9, axis=1)) == bonds  # an interior site's lattice neighbours


def test_the_hex_lattice_fills_shells_around_the_centre_and_respects_its_region():
    q = formation.lattice_points("hex", 2.0, 7)
    assert np.allclose(q[0], 0.0) and np.allclose(np.hypot(*q[1:].T), 2.0)
    disc = formation.lattice_points("hex", 5.0, 100, "disc", radius=30.0)
    assert np.all(np.hypot(*disc.T) <= 30.0 + 1e-9)
    rect = formation.lattice_points("square", 1.0, 15, "rect", size=(4.0, 2.0))
    assert np.all(np.abs(rect[:, 0]) <= 2.0) and np.all(np.abs(rect[:, 1]) <= 1.0)
    with pytest.raises(ValueError, match="formation.size"):
        formation.lattice_points("square", 1.0, 16, "rect", size=(4.0, 2.0))


def _capacity(kind: str, radius: float) -> int:
    n = 1
    while True:
        try:
            formation.lattice_points(kind, 5.0, n + 1, "disc", radius=radius)
        except ValueError:
            return n
        n += 1


@pytest.mark.parametrize("kind", ["hex", "square"])
def test_the_scenario_capacity_check_agrees_with_the_generated_lattice(kind):
    for radius in (5.0, 12.5, 17.3):
        n = _capacity(kind, radius)
        text = f"[robots]\ncount = {n}\nbox = 100\n[formation]\nshape = 'lattice'\nlattice = '{kind}'\nradius = {radius}"
        assert parse_scenario(text).robots.count == n
        with pytest.raises(ScenarioError, match=f"holds only {n} sites"):
            parse_scenario(text.replace(f"count = {n}", f"count = {n + 1}"))


# sensing -------------------------------------------------------------------

def _brute(s, graph, k=2, radius=10.0, cap=None):
    d, n, out = sensing.distances(s), len(s), []
    for i in range(n):
        others = [j for j in range(n) if j != i]
        if graph == "knearest":
            chosen = sorted(others, key=lambda j: (d[i, j], j))[:k]
        else:
            chosen = [j for j in others if d[i, j] <= radius]
            if cap is not None and len(chosen) > cap:
                chosen = sorted(chosen, key=lambda j: (d[i, j], j))[:cap]
        out.append(sorted(chosen))
    return out


@pytest.mark.parametrize("n", [3, 40, 300])
def test_kdtree_sensing_equals_the_all_pairs_definition_ties_included(n):
    rng = np.random.default_rng(n)
    s = _states(rng.uniform(-20, 20, (n, 2)))
    s[: n // 3, :2] = np.round(s[: n // 3, :2] / 5) * 5  # ties and coincident robots
    for k in (1, 2, 6):
        k = min(k, n - 1)
        assert sensing.neighbor_sets(s, "knearest", k=k) == _brute(s, "knearest", k=k)
    assert sensing.neighbor_sets(s, "range", radius=7.0) == _brute(s, "range", radius=7.0)
    assert sensing.neighbor_sets(s, "range", radius=7.0, max_neighbors=2) == _brute(s, "range", radius=7.0, cap=2)


def test_vectorised_observations_equal_the_per_robot_ones_bit_for_bit():
    rng = np.random.default_rng(3)
    s = np.column_stack([rng.uniform(-9, 9, (30, 2)), rng.uniform(-7, 7, 30), rng.uniform(0, 2, 30)])
    graph = sensing.neighbor_sets(s, "knearest", k=5)
    noise = sensing.observation_noise(rng, 30, 0.1, 0.05)
    for nz in (None, noise):
        assert sensing.observe_all(s, graph, nz) == [sensing.observe(s, i, graph[i], nz) for i in range(30)]


# slot assignment -----------------------------------------------------------

@pytest.mark.parametrize("n", [100, 300])
def test_slots_recover_a_permuted_rotated_translated_lattice(n):
    spec = FormationSpec(shape="lattice", spacing=5.0)
    q = formation.vertex_points(spec, n)
    truth = np.random.default_rng(n).permutation(n)  # robot i on vertex truth[i]
    p = _rigid(q[truth], 0.4, (30.0, -12.0)) + np.random.default_rng(1).normal(0, 0.3, (n, 2))
    target = formation.formation_target(spec, p)
    assert np.array_equal(target.perm, truth)
    assert np.allclose(target.points, q[truth]) and np.allclose(target.deltas, formation.pairwise_distances(q[truth]))


def test_target_pairs_are_lattice_bonds_polygon_sides_and_delaunay_edges():
    hexq = formation.lattice_points("hex", 1.0, 7)
    pairs = formation.target_pairs(FormationSpec(shape="lattice", spacing=1.0), hexq)
    assert len(pairs) == 12  # 6 spokes + 6 rim bonds
    assert formation.target_pairs(FormationSpec(shape="polygon"), np.zeros((5, 2))).tolist() == \
        [[0, 1], [0, 4], [1, 2], [2, 3], [3, 4]]
    tri = formation.target_pairs(FormationSpec(shape="points"), np.array([[0.0, 0], [1, 0], [0, 1], [3, 3]]))
    assert tri.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]
    line = formation.target_pairs(FormationSpec(shape="points"), np.array([[2.0, 2], [0, 0], [1, 1]]))
    assert line.tolist() == [[0, 2], [1, 2]]


# shape metrics -------------------------------------------------------------

def test_a_rotated_translated_copy_of_the_target_has_zero_shape_error():
    q = formation.lattice_points("hex", 5.0, 50)
    states = np.stack([_states(_rigid(q, a, (a * 10, -7.0))) for a in (0.0, 1.0, -2.5)]
                      + [_states(_rigid(q, 0.3, (1.0, 2.0), mirror=True))])  # distances cannot tell a mirror
    assert np.allclose(metrics.shape_error(states, q), 0.0, atol=1e-9)
    pairs = formation.target_pairs(FormationSpec(shape="lattice"), q)
    d = formation.pairwise_distances(q)
    assert np.allclose(metrics.neighbor_error(states, d, pairs), 0.0, atol=1e-9)
    assert np.allclose(metrics.formation_error(states, d), 0.0, atol=1e-7)


def test_a_scaled_square_lattice_gives_the_known_errors():
    q = formation.lattice_points("square", 1.0, 9)  # 3 × 3, spacing 1: mean |q|² = 4/3
    s = 1.1
    states = _states(_rigid(q * s, 0.7, (4.0, 5.0)))[None]
    assert metrics.shape_error(states, q)[0] == pytest.approx(0.1 * math.sqrt(4 / 3))
    pairs = formation.target_pairs(FormationSpec(shape="lattice", spacing=1.0), q)
    assert len(pairs) == 12
    d = formation.pairwise_distances(q)
    assert metrics.neighbor_error(states, d, pairs)[0] == pytest.approx(0.1)
    assert metrics.formation_error(states, d)[0] == pytest.approx(0.1 * np.sum(np.triu(d, 1)))


# in the world's loop and record ------------------------------------------

LATTICE_RUN = ('name = "u"\nseed = 2\nduration = 0.5\n[robots]\ncount = 12\nbox = 12\n'
               '[formation]\nshape = "lattice"\n[sensing]\ngraph = "knearest"\nk = 3\n'
               '[world]\ncommand_timeout = 0.05\n')


def test_the_lattice_run_records_targets_pairs_and_per_step_shape_metrics(tmp_path, monkeypatch):
    sc = parse_scenario(LATTICE_RUN)
    clock = FakeClock()
    link = FakeLink(sc.network.namespace, sc.robots.count, coast, clock)
    calls = []
    real = sensing.neighbor_sets
    monkeypatch.setattr(sensing, "neighbor_sets", lambda *a, **k: calls.append(1) or real(*a, **k))
    w = RunWriter(tmp_path / "run", "x = 1\n")
    st = Stepper(sc, link, w, wait_agents=1.0, clock=clock)
    completed = st.run()
    assert len(calls) == sc.steps  # the sensing graph once per step
    w.metrics(st.metrics(completed))
    w.close()
    rec = read_record(tmp_path / "run")
    (ev,) = [e for e in rec.events if e["kind"] == "formation"]
    assert len(ev["points"]) == 12 and ev["pairs"] and link.formations[0].points and not link.formations[0].deltas
    m = rec.metrics
    assert len(m["shape_error"]) == len(rec.t) and m["shape_error_final"] == pytest.approx(m["shape_error"][-1])
    assert np.allclose(rec.step_metrics["shape_error"][:-1], m["shape_error"][:-1])
    assert np.allclose(rec.step_metrics["neighbor_error"][:-1], m["neighbor_error"][:-1])
    assert np.allclose(rec.step_metrics["formation_error"][:-1], m["formation_error"][:-1])
    assert np.isnan(rec.step_metrics["shape_error"][-1])  # the final row carries no step metrics
    assert m["time_to_shape"] is None and m["time_to_neighbors"] is None


def test_the_world_bench_prints_per_step_figures(capsys):
    from experiments.bench import world_step as bench_world

    assert bench_world.main(["--robots", "12", "--steps", "3", "--reps", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    row = out["sizes"]["12"]
    assert out["baseline_5_robots_step_s"] > 0
    assert {"step", "slots", "sensing", "observations", "metrics", "integration", "record"} <= set(row)


@pytest.mark.slow  # 7 processes: ≈ 15 s idle, 50 s on the loaded 2-core machine
def test_the_in_process_runner_writes_the_record_of_the_distributed_runtime(tmp_path):
    import subprocess
    import sys

    from experiments import inprocess
    from launch import catalog

    from tests.support import REPO, env

    scenario = tmp_path / "lattice.toml"
    scenario.write_text('name = "lattice-6"\nseed = 4\nduration = 1.0\n[robots]\ncount = 6\nbox = 8.0\n'
                        '[formation]\nshape = "lattice"\n[sensing]\ngraph = "knearest"\nk = 3\n')
    done = subprocess.run([sys.executable, "-m", "launch", str(scenario), "--controller", "reference",
                           "--out", str(tmp_path / "runtime"), "--quiet", "--no-warmup"],
                          capture_output=True, text=True, cwd=REPO, env=env(), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    plan = catalog.plan(str(scenario), controller="reference")
    inprocess.run_episode(plan, tmp_path / "inprocess")
    a, b = read_record(tmp_path / "runtime"), read_record(tmp_path / "inprocess")
    assert a.completed_steps == b.completed_steps == 10
    assert np.array_equal(a.states, b.states) and np.array_equal(a.applied[:-1], b.applied[:-1])
    assert a.metrics["shape_error"] == b.metrics["shape_error"]
