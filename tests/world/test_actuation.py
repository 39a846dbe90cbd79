"""Bounded actuation (docs/actuation.md): the world's limits, the agents' envelope, and a
rogue agent (its own key, absurd commands) beside an honest team, plain and ``--secure``."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from agents.config import ControllerConfig
from agents.controller import Decider
from agents.envelope import Envelope
from agents.recipe import run_config
from agents.view import LocalView, Neighbor, Obstacle
from protocol.codec import decode, encode
from protocol.messages import Command, ProtocolError
from protocol.scenario import ScenarioError, parse_scenario
from world import dynamics
from world.plant import SimPlant
from world.record import read_record

LIMIT = 10.0


# the world's limits --------------------------------------------------------

def test_the_world_limits_are_on_by_default_and_validated_naming_the_field():
    lim = parse_scenario("").limits()
    assert (lim.max_speed, lim.max_omega, lim.max_accel, lim.min_speed) == (10.0, 10.0, 10.0, -10.0)
    assert parse_scenario("[world]\nreverse = false").limits().min_speed == 0.0
    for text, message in (("[world]\nmax_speed = 0", "world.max_speed: must be > 0"),
                          ("[world]\nmax_omega = -1", "world.max_omega: must be > 0"),
                          ("[world]\nmax_accel = inf", "world.max_accel: must be finite"),
                          ("[world]\nreverse = 1", "world.reverse: expected true or false"),
                          ("[robots]\nspeed = 12", "robots.speed: 12.0 m/s exceeds"),
                          ('[robots]\ncount = 2\ninitial = [[0, 0, 0, 1], [5, 0, 0, -1]]\n[world]\nreverse = false',
                           "robots.initial[1][3]"),
                          ('stepping = "realtime"\n[robots]\ncount = 2\n[backend]\nkind = "ros2"\n'
                           'namespaces = ["a", "b"]\nmax_speed = 11', "backend.max_speed: 11.0 exceeds world.max_speed")):
        with pytest.raises(ScenarioError, match=message.replace("[", r"\[").replace("]", r"\]")):
            parse_scenario(text)


def test_faults_and_the_ros2_backend_tighten_the_one_envelope():
    lim = parse_scenario("[faults]\nomega_limit = 2.0\naccel_limit = 30.0").limits()
    assert (lim.max_omega, lim.max_accel) == (2.0, 10.0)
    ros = parse_scenario('stepping = "realtime"\n[robots]\ncount = 2\n[backend]\nkind = "ros2"\n'
                         'namespaces = ["a", "b"]\nmax_speed = 0.5').limits()
    assert (ros.max_speed, ros.max_omega, ros.min_speed) == (0.5, 2.84, 0.0)   # never reverses, as before


def test_the_plant_clips_commands_and_holds_the_speed_even_against_noise():
    sc = parse_scenario("[robots]\ncount = 3\n[world]\nsigma_v = 5.0\nreverse = false")
    plant = SimPlant(sc)
    for _ in range(30):
        applied = plant.actuate(np.array([1e9, -3.0, 0.5]), np.array([1e9, -1e9, 0.1]), [])
        assert np.all(np.abs(applied) <= LIMIT)
        assert np.all((plant.states[:, 3] >= 0.0) & (plant.states[:, 3] <= LIMIT))
    assert plant.clipped.tolist() == [True, True, False]
    assert plant.speed_limited[0] and plant.speed_limited[1]


def test_inside_the_limits_the_dynamics_are_unchanged_bit_for_bit():
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    s0 = np.array([[0.0, 0.0, 0.3, 1.0], [4.0, 1.0, -0.2, 0.8]])
    w, a = np.array([0.7, -1.1]), np.array([0.3, -0.4])
    free = dynamics.step(s0, w, a, 0.1, 10, 0.1, 0.1, rng_a)
    held = dynamics.step(s0, w, a, 0.1, 10, 0.1, 0.1, rng_b, (-10.0, 10.0))
    assert np.array_equal(free, held)


# the agents' envelope --------------------------------------------------------

def _view(speed, nb_speed, x=5.0):
    return LocalView(speed, (Neighbor(1, (x, 0.0), 0.0, nb_speed, 5.0),))


def test_run_config_maps_the_world_limits_and_refuses_to_widen_them():
    sc = parse_scenario("[world]\nmax_omega = 4.0\nreverse = false")
    c = run_config(sc)
    assert (c.max_speed, c.max_omega, c.max_accel, c.reverse) == (10.0, 4.0, 10.0, False)
    assert run_config(sc, ["max_accel=2"]).max_accel == 2.0
    with pytest.raises(Exception, match="controller.max_omega: 5.0 exceeds the world's limit 4.0"):
        run_config(sc, ["max_omega=5"])
    with pytest.raises(Exception, match="controller.reverse"):
        run_config(sc, ["reverse=true"])


def test_a_neighbour_outside_the_envelope_is_clamped_and_reported():
    env = Envelope(ControllerConfig())
    view, clamped = env.admit(_view(1.0, 1.0), 0.0)
    assert clamped == () and view.neighbors[0].speed == 1.0
    same = _view(1.0, 1.1)
    assert env.admit(same, 0.1) == (same, ())       # inside: the very same view object
    view, clamped = env.admit(_view(1.0, 1e6), 0.2)  # beyond the speed limit and the reachable change
    assert clamped == (1,) and view.neighbors[0].speed == pytest.approx(1.1 + 10 * 0.1 + 6 * 0.1 * math.sqrt(0.1))
    view, clamped = env.admit(_view(1.0, 2.0, x=500.0), 0.3)   # a jump in position: kept, flagged
    assert clamped == (1,) and view.neighbors[0].rel_pos == (500.0, 0.0)


def test_a_clamped_view_keeps_the_sensed_obstacles():
    env = Envelope(ControllerConfig())
    seen = (Obstacle((4.0, -1.0), 0.5),)
    view, clamped = env.admit(LocalView(1e6, (Neighbor(1, (5.0, 0.0), 0.0, 1e6, 5.0),), seen), 0.0)
    assert clamped == (1,) and view.own_speed == 10.0 and view.obstacles == seen


def test_the_decider_never_outputs_a_command_outside_the_limits():
    config = ControllerConfig(max_omega=0.5, max_accel=0.2)
    d = Decider("reference", config)
    decision = d(LocalView(1.0, (Neighbor(1, (0.5, 0.4), 2.5, 9.0, 5.0),)), t=0.0)
    r = decision.result
    assert decision.clipped and abs(r.omega) <= 0.5 and abs(r.accel) <= 0.2
    cmd = decode(encode(Command(0, 0, r.omega, r.accel, r.omega_ref, r.accel_ref, r.omega_corr, r.accel_corr)))
    assert abs(cmd.omega) <= 0.5 and abs(cmd.accel) <= 0.2
    # the speed stays in range one step ahead
    d2 = Decider("reference", ControllerConfig(reverse=False))
    r2 = d2(LocalView(0.05, (Neighbor(1, (-6.0, 0.0), 0.0, 0.0, 5.0),)), t=0.0).result
    assert 0.05 + r2.accel * 0.1 >= 0.0


def test_a_non_finite_result_falls_back_to_the_reference_law(monkeypatch):
    from agents import controller
    from agents.view import ControlResult

    real = controller.compute_control

    def broken(view, mode, config, *rest):
        if mode == "cuf":
            return ControlResult(0.1, 0.0, math.inf, 0.0)
        return real(view, mode, config, *rest)

    monkeypatch.setattr(controller, "compute_control", broken)
    decision = Decider("cuf", ControllerConfig())(_view(1.0, 1.0), t=0.0)
    assert decision.fell_back and "non-finite" in decision.fault and math.isfinite(decision.result.omega)


def test_clamped_neighbours_travel_on_the_command_and_old_commands_still_decode():
    import msgpack

    cmd = Command(2, 7, 0.1, 0.2, clamped_neighbors=(1, 4))
    assert decode(encode(cmd)).clamped_neighbors == (1, 4)
    body = msgpack.unpackb(encode(Command(2, 7, 0.1, 0.2)), raw=False)
    assert "clamped_neighbors" not in body                      # the bytes of before
    assert decode(msgpack.packb(body)).clamped_neighbors == ()  # a command of an older agent
    body["clamped_neighbors"] = [3, 3]
    with pytest.raises(ProtocolError, match="command.clamped_neighbors"):
        decode(msgpack.packb(body))


# default limits change no shipped run ------------------------------------------

@pytest.mark.parametrize("name", ["pentagon-cuf", "pentagon-infinite", "pentagon-to-line"])
def test_the_default_limits_leave_the_shipped_runs_unchanged(tmp_path, name):
    from analysis.closedloop import run_episode
    from launch import catalog

    plan = catalog.plan(name, seed=1, duration=5.0)
    sc = plan.scenario
    unlimited = parse_scenario(_with_world(sc, max_speed=1e12, max_omega=1e12, max_accel=1e12))
    run_episode(sc, plan.config, tmp_path / "a")
    run_episode(unlimited, run_config(unlimited), tmp_path / "b")
    a, b = read_record(tmp_path / "a"), read_record(tmp_path / "b")
    assert np.array_equal(a.states, b.states) and np.array_equal(a.applied, b.applied, equal_nan=True)
    assert json.loads((tmp_path / "a" / "metrics.json").read_text())["clipped_total"] == 0


def _with_world(sc, **world):
    import dataclasses

    from protocol.scenario import dump_scenario
    return dump_scenario(dataclasses.replace(sc, world=dataclasses.replace(sc.world, **world)))


# a rogue agent beside the team ---------------------------------------------------

STEPS = 200


def _rogue_run(tmp, name, *, secure=False):
    from experiments.rogue import run

    certs = None
    if secure:
        from launch.secure import identities, make_pki
        certs = make_pki(tmp / "certs", identities(5))
    run_dir, report = run(tmp, name, "pentagon-infinite", seed=3, duration=STEPS / 10, certs=certs, timeout=400)
    return read_record(run_dir), report


def _assert_bounded(rec):
    metrics = rec.metrics
    assert metrics["completed"] and metrics["completed_steps"] == STEPS
    rows = slice(0, rec.completed_steps)
    for name, values in (("states", rec.states), ("applied", rec.applied[rows]), ("commands", rec.commands[rows]),
                         ("received", rec.received[rows])):
        assert not np.isnan(values).any(), name
    assert np.all(np.abs(rec.states[:, :, 3]) <= LIMIT)
    assert np.all(np.abs(rec.applied[rows]) <= LIMIT)
    return metrics


@pytest.mark.slow
def test_a_rogue_agent_on_its_own_key_cannot_push_any_robot_past_the_limits(tmp_path):
    rec, report = _rogue_run(tmp_path, "rogue")
    assert report["answered"] >= STEPS - 5, report
    metrics = _assert_bounded(rec)
    assert np.abs(rec.received[: rec.completed_steps, 1]).max() >= 1e6        # what it asked for
    assert metrics["clipped"][1] >= STEPS - 5 and metrics["fallbacks"] == 0
    assert [metrics["clipped"][i] for i in (0, 2, 3, 4)] == [0, 0, 0, 0]  # the honest agents bound themselves
    first = [e for e in rec.events if e["kind"] == "actuation_clipped"]
    assert [e["robot"] for e in first] == [1]
    from experiments.rogue import others_error
    print("ROGUE", json.dumps({"others_error_final": float(others_error(rec)[-1]),
                               "robot1_speed_max": float(np.abs(rec.states[:, 1, 3]).max()),
                               "clamped_neighbors": metrics["clamped_neighbors"]}), file=sys.stderr)


@pytest.mark.slow
def test_under_secure_a_stolen_agents_key_cannot_push_any_robot_past_the_limits(tmp_path):
    rec, report = _rogue_run(tmp_path, "secure-rogue", secure=True)
    assert report["connected"] and report["answered"] >= STEPS - 5, report
    metrics = _assert_bounded(rec)
    assert metrics["clipped"][1] >= STEPS - 5
    assert [metrics["clipped"][i] for i in (0, 2, 3, 4)] == [0, 0, 0, 0]
