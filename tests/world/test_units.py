"""World physics, sensing, slots, metrics and records, without any network."""

import math
import platform
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from protocol.scenario import FormationSpec, parse_scenario
from world import dynamics, formation, metrics, sensing
from world.record import RunWriter, read_record


# dynamics ------------------------------------------------------------------

def test_integration_is_bit_reproducible_from_the_seed():
    s0 = np.array([[0.0, 0.0, 0.3, 1.0], [5.0, 1.0, -0.2, 2.0]])
    runs = []
    for _ in range(2):
        rng, s = dynamics.noise_rng(42), s0
        for k in range(50):
            s = dynamics.step(s, np.array([0.1, -0.2]), np.array([0.0, 0.05]), 0.1, 10, 0.1, 0.1, rng)
        runs.append(s)
    assert np.array_equal(runs[0], runs[1])
    other, s = dynamics.noise_rng(43), s0
    assert not np.array_equal(dynamics.step(s, np.zeros(2), np.zeros(2), 0.1, 10, 0.1, 0.1, other),
                              dynamics.step(s, np.zeros(2), np.zeros(2), 0.1, 10, 0.1, 0.1, dynamics.noise_rng(42)))


def test_noiseless_straight_line_and_turn():
    s = np.array([[0.0, 0.0, 0.0, 2.0]])
    out = dynamics.step(s, np.zeros(1), np.zeros(1), 0.1, 10, 0.0, 0.0, dynamics.noise_rng(0))
    assert np.allclose(out, [[0.2, 0.0, 0.0, 2.0]])
    out = dynamics.step(s, np.array([1.0]), np.array([0.5]), 0.1, 10, 0.0, 0.0, dynamics.noise_rng(0))
    assert out[0, 2] == pytest.approx(0.1) and out[0, 3] == pytest.approx(2.05)


def test_heading_and_speed_variance_grow_as_sigma_squared_t():
    n, sig, steps, dt = 4000, 0.3, 20, 0.1
    s = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    rng = dynamics.noise_rng(7)
    for _ in range(steps):
        s = dynamics.step(s, np.zeros(n), np.zeros(n), dt, 10, sig, sig, rng)
    expected = sig ** 2 * steps * dt
    assert np.var(s[:, 2]) == pytest.approx(expected, rel=0.1)
    assert np.var(s[:, 3]) == pytest.approx(expected, rel=0.1)
    assert abs(np.mean(s[:, 2])) < 4 * math.sqrt(expected / n)


def test_initial_conditions_follow_the_scenario_seed():
    sc = parse_scenario("seed = 3\n[robots]\ncount = 5\nspeed = 2.5")
    a, b = dynamics.initial_states(sc), dynamics.initial_states(sc)
    assert np.array_equal(a, b) and a.shape == (5, 4)
    assert np.all(np.abs(a[:, :2]) <= 10) and np.all(np.abs(a[:, 2]) <= math.pi / 3)
    assert np.all(a[:, 3] == 2.5)
    d = sensing.distances(a)
    assert np.all(d[np.triu_indices(5, 1)] >= 2.0)
    assert not np.array_equal(a, dynamics.initial_states(sc.with_overrides(seed=4)))


def test_actuator_limits_clip():
    w, a = dynamics.clip_commands(np.array([2.0, -3.0]), np.array([0.5, -9.0]), 1.0, 2.0)
    assert w.tolist() == [1.0, -1.0] and a.tolist() == [0.5, -2.0]


# sensing -------------------------------------------------------------------

def test_observations_are_in_the_observer_body_frame():
    s = np.array([[1.0, 1.0, math.pi / 2, 2.0], [1.0, 4.0, math.pi, 3.0], [3.0, 1.0, -3.0, 1.0]])
    own, rows = sensing.observe(s, 0, [1, 2])
    assert own == 2.0
    (m1, x1, y1, h1, v1), (m2, x2, y2, h2, v2) = rows
    assert (m1, v1) == (1, 3.0) and x1 == pytest.approx(3.0) and y1 == pytest.approx(0.0, abs=1e-12)
    assert h1 == pytest.approx(math.pi / 2)
    assert x2 == pytest.approx(0.0, abs=1e-12) and y2 == pytest.approx(-2.0)
    assert h2 == pytest.approx(sensing.wrap(-3.0 - math.pi / 2))


def test_observations_are_invariant_under_a_common_rigid_motion():
    rng = np.random.default_rng(0)
    s = np.column_stack([rng.uniform(-5, 5, (4, 2)), rng.uniform(-3, 3, 4), rng.uniform(0, 2, 4)])
    a = 0.7
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    moved = s.copy()
    moved[:, :2] = s[:, :2] @ rot.T + [3.0, -2.0]
    moved[:, 2] += a
    for i in range(4):
        nbs = [j for j in range(4) if j != i]
        assert np.allclose(sensing.observe(s, i, nbs)[1], sensing.observe(moved, i, nbs)[1])


def test_sensing_graphs():
    s = np.array([[0.0, 0, 0, 1], [1.0, 0, 0, 1], [3.0, 0, 0, 1], [10.0, 0, 0, 1]])
    assert sensing.neighbor_sets(s)[0] == [1, 2, 3]
    assert sensing.neighbor_sets(s, "knearest", k=2) == [[1, 2], [0, 2], [0, 1], [1, 2]]
    assert sensing.neighbor_sets(s, "range", radius=2.5) == [[1], [0, 2], [1], []]


# formation slots -----------------------------------------------------------

def test_pentagon_and_line_deltas():
    v = formation.vertex_deltas("polygon", 5, side=5.0)
    assert v[0, 1] == pytest.approx(5.0) and v[0, 2] == pytest.approx(5 * (1 + math.sqrt(5)) / 2)
    assert np.allclose(v, v.T) and np.all(np.diag(v) == 0)
    assert formation.vertex_deltas("line", 4, spacing=5.0)[0].tolist() == [0, 5, 10, 15]


def test_assigned_slots_find_the_exact_optimum_of_a_small_case():
    v = formation.vertex_deltas("polygon", 5, side=5.0)
    rc = 5.0 / (2 * math.sin(math.pi / 5))
    ang = 2 * math.pi * np.arange(5) / 5
    verts = np.column_stack([rc * np.cos(ang), rc * np.sin(ang)])
    truth = np.array([3, 0, 4, 1, 2])  # robot i stands on vertex truth[i]
    positions = verts[truth] + 0.01
    perm = formation.assign_slots(positions, v, "assigned")
    assert formation.assignment_cost(positions, v, perm) == pytest.approx(0.0, abs=1e-9)
    assert np.allclose(formation.robot_deltas(v, perm), formation.robot_deltas(v, truth))
    rng = np.random.default_rng(1)
    p = rng.uniform(-10, 10, (5, 2))
    best = formation.assign_slots(p, v, "assigned")
    import itertools
    brute = min(formation.assignment_cost(p, v, q) for q in itertools.permutations(range(5)))
    assert formation.assignment_cost(p, v, best) == pytest.approx(brute)


def test_by_id_keeps_robot_i_on_vertex_i_and_heuristic_handles_large_teams():
    v = formation.vertex_deltas("line", 4)
    assert formation.assign_slots(np.zeros((4, 2)), v, "by_id").tolist() == [0, 1, 2, 3]
    d, perm = formation.formation_matrix(FormationSpec(shape="polygon", slots="by_id"), np.zeros((5, 2)))
    assert np.allclose(d, formation.vertex_deltas("polygon", 5))
    v12 = formation.vertex_deltas("polygon", 12)
    ang = 2 * math.pi * np.arange(12) / 12
    rc = 5.0 / (2 * math.sin(math.pi / 12))
    truth = np.random.default_rng(2).permutation(12)
    pos = np.column_stack([rc * np.cos(ang), rc * np.sin(ang)])[truth]
    perm = formation.assign_slots(pos, v12, "assigned")
    assert sorted(perm.tolist()) == list(range(12))
    assert formation.assignment_cost(pos, v12, perm) == pytest.approx(0.0, abs=1e-6)


# metrics -------------------------------------------------------------------

def test_metrics_on_a_hand_made_trajectory():
    # two robots on a line at distance 6, 5.05, 0.1 then 5.0; δ = 5
    xs = [6.0, 5.05, 0.1, 5.0]
    states = np.array([[[0.0, 0, 0, 1], [x, 0, 0, 1]] for x in xs])
    deltas = np.tile(np.array([[0.0, 5.0], [5.0, 0.0]]), (4, 1, 1))
    t = np.array([0.0, 0.1, 0.2, 0.3])
    assert np.allclose(metrics.formation_error(states, deltas), [1.0, 0.05, 4.9, 0.0])
    assert metrics.min_distance(states) == pytest.approx(0.1)
    assert metrics.collisions(states, radius=0.2) == 1
    mask = metrics.formation_mask(states, deltas, (0.1, 0.2, 0.1))
    assert mask.tolist() == [False, True, False, True]
    assert metrics.time_to_formation(t, mask) == pytest.approx(0.1)
    assert metrics.time_to_formation(t, np.zeros(4, bool)) is None
    commands = np.zeros((4, 2, 4))
    commands[0, 0, 2] = 0.1  # ω_corr of robot 0 at step 0
    cost = metrics.accumulated_cost(t, states, commands, deltas, {}, 0.1, discounted=False)
    k0 = 100 * 1.0 ** 2
    expected0 = 0.1 * 0.5 * ((k0 + 100 * 0.01 / 0.01) + 100 * 0.05 ** 2 + 100 * 4.9 ** 2 + 0)
    assert cost[0] == pytest.approx(expected0)
    assert cost[1] == pytest.approx(expected0 - 0.1 * 0.5 * 100)


# records -------------------------------------------------------------------

def test_record_round_trips_bit_exactly(tmp_path):
    w = RunWriter(tmp_path, "name = 'x'\n", {"seed": 1})
    w.event("formation", step=0, t=0.0, version=0, name="line", deltas=[[0.0, 5.0], [5.0, 0.0]])
    s = np.array([[0.1 + 0.2, 1 / 3, 2.0, 1.0], [math.pi, -1e-300, 0.0, 2.5]])
    w.step(0, 0.0, s, np.ones((2, 4)) / 7, np.ones((2, 2)), [1.5, None], [1], 0)
    w.final(1, 0.1, s * 2, 0)
    w.metrics({"completed": True})
    w.close()
    rec = read_record(tmp_path)
    assert np.array_equal(rec.states[0], s) and np.array_equal(rec.states[1], s * 2)
    assert np.array_equal(rec.commands[0], np.ones((2, 4)) / 7) and np.all(np.isnan(rec.commands[1]))
    assert rec.fallback[0].tolist() == [False, True] and np.isnan(rec.compute_ms[0, 1])
    assert rec.deltas.shape == (2, 2, 2) and rec.deltas[1, 0, 1] == 5.0
    assert rec.has_final and rec.completed_steps == 1 and rec.metrics == {"completed": True}
    assert rec.meta["seed"] == 1 and "numpy" in rec.meta["versions"]


def test_the_record_says_which_machine_and_math_environment_it_ran_on(tmp_path, monkeypatch):
    """meta.json's machine: what a run's rounding depends on besides the code (CPU, vector ISA,
    the BLAS/numba kernel variables as set), so runs from two machines can be told apart."""
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Haswell")
    monkeypatch.delenv("NUMBA_CPU_NAME", raising=False)
    w = RunWriter(tmp_path, "name = 'x'\n")
    w.close()
    machine = read_record(tmp_path).meta["machine"]
    assert machine["math_env"]["OPENBLAS_CORETYPE"] == "Haswell" and "NUMBA_CPU_NAME" not in machine["math_env"]
    assert isinstance(machine["cpus"], int) and 1 <= machine["usable_cpus"] <= machine["cpus"]
    assert machine["cpu"]
    if platform.machine() in ("x86_64", "AMD64"):
        assert machine["vector_isa"] in ("avx512", "avx2", "avx", "sse2")
        assert isinstance(machine["cpu_family"], int)


def test_record_is_readable_after_sigkill_of_the_writer(tmp_path):
    code = textwrap.dedent(f"""
        import numpy as np, time, sys
        from world.record import RunWriter
        w = RunWriter({str(tmp_path)!r}, "x = 1\\n")
        w.event("formation", version=0, name="p", deltas=[[0.0, 1.0], [1.0, 0.0]])
        for k in range(100000):
            w.step(k, k * 0.1, np.full((2, 4), float(k)), np.zeros((2, 4)), np.zeros((2, 2)), [0.1, 0.2], [], 0)
            if k == 20:
                print("go", flush=True)
            time.sleep(0.002)
    """)
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "go"
        time.sleep(0.1)
        p.send_signal(signal.SIGKILL)
        p.wait(5)
    finally:
        p.kill()
    with open(tmp_path / "trajectory.jsonl", "a") as f:
        f.write('{"step": 99999, "t"')  # a torn line, as a crash mid-write leaves
    rec = read_record(tmp_path)
    assert rec.completed_steps > 20 and not rec.has_final and rec.metrics is None
    assert np.array_equal(rec.steps, np.arange(len(rec.steps)))
    assert rec.states[-1, 0, 0] == rec.steps[-1]
