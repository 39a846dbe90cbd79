"""Adapters between the wire and the controller: pure functions, no zenoh, no msgpack.

    Observation + Formation  --view_of-->     LocalView      (the controller's input)
    ControlResult            --command_of-->  Command        (what goes on the wire)

A neighbour keeps one shape from the wire to the model: the world's
``ObservedNeighbor`` (id, rel_pos, rel_heading, speed; types and finiteness
validated once, when it was decoded) becomes the controller's ``Neighbor``
with the same fields plus δ_im from the formation in force, which is what the
model reads into its state vector (``agents.model``). Only what the wire cannot
know is checked here: a neighbour at distance 0 (a collision) and δ_im > 0.
"""

from __future__ import annotations

from protocol.messages import Command, Formation, NeighborCorrection, Observation

from .view import ControlResult, LocalView, Neighbor, Obstacle, ViewError


def covers(formation: Formation, agent_id: int, obs: Observation) -> bool:
    """The formation has a slot for the agent and every robot it observes."""
    return agent_id < formation.size and all(nb.id < formation.size for nb in obs.neighbors)


def view_of(obs: Observation, formation: Formation) -> LocalView:
    """Agent ``obs.agent_id``'s local view: its observation with δ_im from ``formation``, and the
    obstacles it senses (body frame, nearest first, as the world sent them).

    Raises ``ViewError`` when the formation does not cover a robot, or a
    neighbour is unusable (distance 0).
    """
    i = obs.agent_id
    if not covers(formation, i, obs):
        raise ViewError(f"formation v{formation.version} ({formation.size} robots) does not cover agent {i} "
                        f"and neighbours {[nb.id for nb in obs.neighbors]}")
    return LocalView(obs.own_speed, tuple(Neighbor.from_observed(nb.id, nb.rel_pos, nb.rel_heading, nb.speed,
                                                                 formation.delta(i, nb.id)) for nb in obs.neighbors),
                     tuple(Obstacle(ob.rel_pos, ob.radius) for ob in obs.obstacles))


def command_of(agent_id: int, step: int, result: ControlResult, clamped: tuple[int, ...] = ()) -> Command:
    """The wire command of the controller's result for observation ``step`` (totals
    ω = ω_R + ω_corr, a = a_R + a_corr; the expected neighbour corrections for viewers;
    ``clamped``: the neighbours the agent's envelope clamped, ``agents.envelope``).
    Raises ``protocol.messages.ProtocolError`` for a value the wire refuses (e.g. NaN)."""
    return Command(agent_id, step, result.omega, result.accel, result.omega_ref, result.accel_ref,
                   result.omega_corr, result.accel_corr,
                   tuple(NeighborCorrection(n.id, n.omega_corr, n.accel_corr) for n in result.neighbors),
                   max(0.0, result.compute_ms), bool(result.in_formation), result.solver_status,
                   result.solver_iters, tuple(clamped))
