"""The pure adapters between the wire and the controller (agents.wire), without Zenoh."""

from __future__ import annotations

import math

import pytest

from agents.config import ControllerConfig
from agents.controller import compute_control
from agents.view import LocalView, Neighbor, Obstacle, ViewError
from agents.wire import command_of, covers, view_of
from protocol.codec import decode, encode
from protocol.messages import Command, Formation, ObservedNeighbor, ObservedObstacle, Observation, ProtocolError

FORMATION = Formation(3, "line", ((0.0, 4.0, 8.0), (4.0, 0.0, 4.0), (8.0, 4.0, 0.0)))


def observation(agent_id=1, neighbors=((0, (3.0, 1.0), 0.2, 1.1), (2, (-2.0, 5.0), -3.0, 0.9))):
    return Observation(agent_id, 7, 0.7, 1.3, tuple(ObservedNeighbor(*nb) for nb in neighbors), 3)


def test_view_carries_the_observed_neighbours_unchanged_with_delta_from_the_formation_row():
    view = view_of(observation(), FORMATION)
    assert view.own_speed == 1.3
    assert [(nb.id, nb.rel_pos, nb.speed, nb.delta) for nb in view.neighbors] == \
        [(0, (3.0, 1.0), 1.1, 4.0), (2, (-2.0, 5.0), 0.9, 4.0)]
    assert view.neighbors[1].rel_heading == -3.0


def test_view_equals_the_validated_constructor():
    fast = view_of(observation(), FORMATION)
    slow = LocalView(1.3, (Neighbor(0, (3.0, 1.0), 0.2, 1.1, 4.0), Neighbor(2, (-2.0, 5.0), -3.0, 0.9, 4.0)))
    assert fast == slow


def test_view_wraps_a_heading_outside_minus_pi_pi():
    view = view_of(observation(neighbors=((0, (3.0, 1.0), 4.0, 1.0),)), FORMATION)
    assert view.neighbors[0].rel_heading == pytest.approx(4.0 - 2 * math.pi)


def test_a_neighbour_at_distance_zero_is_an_unusable_view():
    with pytest.raises(ViewError, match="distance 0"):
        view_of(observation(neighbors=((0, (0.0, 0.0), 0.0, 1.0),)), FORMATION)


def test_a_formation_that_does_not_cover_the_neighbours_is_refused():
    small = Formation(0, "pair", ((0.0, 5.0), (5.0, 0.0)))
    obs = observation()
    assert not covers(small, 1, obs) and covers(FORMATION, 1, obs)
    with pytest.raises(ViewError, match="does not cover"):
        view_of(obs, small)


def test_command_of_sums_reference_and_correction_and_survives_the_codec():
    result = compute_control(view_of(observation(), FORMATION), "infinite", ControllerConfig())
    cmd = command_of(1, 7, result)
    assert (cmd.agent_id, cmd.step) == (1, 7)
    assert cmd.omega == result.omega_ref + result.omega_corr and cmd.accel == result.accel_ref + result.accel_corr
    assert [nc.id for nc in cmd.neighbor_corrections] == [0, 2]
    assert decode(encode(cmd), expect=Command) == cmd


def test_a_non_finite_result_is_refused_by_the_wire():
    result = compute_control(view_of(observation(), FORMATION), "reference", ControllerConfig())
    bad = type(result)(float("nan"), 0.0, 0.0, 0.0)
    with pytest.raises(ProtocolError):
        command_of(1, 7, bad)


def test_view_carries_the_sensed_obstacles_in_order_and_none_when_there_are_none():
    obs = Observation(1, 7, 0.7, 1.3, observation().neighbors, 3,
                      (ObservedObstacle((2.0, -1.0), 0.5), ObservedObstacle((-7.0, 0.0), 2.0)))
    view = view_of(obs, FORMATION)
    assert view.obstacles == (Obstacle((2.0, -1.0), 0.5), Obstacle((-7.0, 0.0), 2.0))
    assert view.neighbors == view_of(observation(), FORMATION).neighbors
    assert view_of(observation(), FORMATION).obstacles == ()
    assert view_of(decode(encode(obs)), FORMATION) == view
