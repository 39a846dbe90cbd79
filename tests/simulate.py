"""Closed-loop episodes for controller tests, on the runtime's own loop.

An episode from a given start with a given matrix of desired distances is a
scenario (``robots.initial``, an ``explicit`` formation with slots by id, the
world's noise and Δt from the config) run by ``analysis.closedloop.run_recorded``:
the world's ``Stepper`` and plant with every robot answered in process by the
agent's ``Decider``, the record kept in memory. The cost is the world's
(``world.metrics.accumulated_cost``, (17) discounted) of the record. For
unit-level questions about the controller (e.g. optimal enhancement with common
random numbers), where a process boundary adds nothing.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from agents.config import ControllerConfig
from analysis.closedloop import run_recorded
from protocol.scenario import FormationSpec, RobotsSpec, Scenario, WorldSpec
from world import metrics


def scenario_of(start: np.ndarray, deltas: np.ndarray, mode: str, config: ControllerConfig, seed: int,
                duration: float, substeps: int = 10) -> Scenario:
    """The scenario of an episode from ``start`` (R, 4) towards ``deltas`` (R, R), robot i on vertex i."""
    start, deltas = np.asarray(start, dtype=float), np.asarray(deltas, dtype=float)
    base = Scenario()
    return base.with_overrides(
        name="simulate", seed=seed, duration=duration, controller=mode,
        robots=RobotsSpec(count=len(start), initial=tuple(tuple(float(v) for v in row) for row in start)),
        formation=FormationSpec(shape="explicit", deltas=tuple(tuple(float(v) for v in row) for row in deltas),
                                slots="by_id"),
        sensing=dataclasses.replace(base.sensing, k=min(base.sensing.k, len(start) - 1)),   # complete graph
        world=dataclasses.replace(WorldSpec(), dt=config.dt, substeps=substeps,
                                  sigma_theta=config.sigma_theta, sigma_v=config.sigma_v))


def run(start: np.ndarray, deltas: np.ndarray, mode: str, config: ControllerConfig, seed: int,
        duration: float, substeps: int = 10) -> float:
    """Total discounted cost (17) over all robots of one closed-loop episode.

    The noise stream depends only on the seed, so runs of different modes from
    the same start and seed use common random numbers.
    """
    sc = scenario_of(start, deltas, mode, config, seed, duration, substeps)
    _, rec = run_recorded(sc, config)
    params = {k: getattr(config, k) for k in ("lam", "sigma_theta", "sigma_v", "q_r", "q_theta", "q_v", "beta")}
    return float(metrics.accumulated_cost(rec.t, rec.states, rec.commands, rec.deltas, params, config.dt,
                                          True).sum())
