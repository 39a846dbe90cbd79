"""What the world drives: a *plant* is measured, then actuated, once per control step.

The stepper (``world.stepping``) does the same work whatever the plant is
(sensing graph, formation slots and events, observations, commands, record,
metrics); only these three calls differ:

    measure()                       -> (states (R, 4) [x, y, θ, v], unseen: frozenset of robot ids)
        the state at the current step; ``unseen`` robots have no usable
        measurement (they get no observation, are no one's neighbour, and are
        sent the plant's fallback).
    actuate(omega, accel, idle)     -> applied (R, 2) [ω, a]
        apply the agents' totals (R,) over [t_k, t_k+1), within the run's actuation
        limits (``Scenario.limits()``); robots in ``idle`` (no usable command, or
        unseen) get the plant's fallback. Afterwards ``clipped`` (R,) bool: the limits
        changed the robot's command; ``speed_limited`` (R,) bool: its speed was held at
        a bound.
    ready(i, omega, accel)          real time: robot i's command for the current step has
        arrived (a real plant may send it at once instead of at the step's end).
    fallback                        what an idle robot gets, for the record's events.
    rejected                        {reason: count} of the plant's own rejected input.
    summary()                       extra metrics.

``SimPlant`` (the default) integrates the stochastic unicycles (``world.dynamics``,
Euler–Maruyama (1)-(3)) and its fallback is to coast (ω = 0, a = 0). The ROS 2
plant (``world.ros2plant``) reads the robots' poses and sends them velocity
commands; its fallback is to stop.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import dynamics

COAST = (0.0, 0.0)  # (ω, a) of an idle simulated robot: straight on at constant speed


class SimPlant:
    """The simulated robots: ``dynamics.step`` with the world's seeded noise, within the run's limits."""

    fallback = list(COAST)

    def __init__(self, scenario) -> None:
        self.states = dynamics.initial_states(scenario)
        self._noise = dynamics.noise_rng(scenario.seed)
        self._world, self.limits = scenario.world, scenario.limits()
        self.rejected: dict[str, int] = {}
        n = len(self.states)
        self.clipped, self.speed_limited = np.zeros(n, bool), np.zeros(n, bool)

    def measure(self) -> tuple[np.ndarray, frozenset[int]]:
        return self.states, frozenset()

    def actuate(self, omega: np.ndarray, accel: np.ndarray, idle: list[int]) -> np.ndarray:
        omega, accel = np.array(omega, dtype=float), np.array(accel, dtype=float)
        omega[idle], accel[idle] = COAST
        w, lim = self._world, self.limits
        received = omega, accel
        omega, accel = dynamics.clip_commands(omega, accel, lim.max_omega, lim.max_accel)
        self.clipped = (omega != received[0]) | (accel != received[1])
        self.speed_limited = np.zeros(len(omega), bool)
        # one noise block per step whatever arrives: the trajectory depends on seed + commands only
        self.states = dynamics.step(self.states, omega, accel, w.dt, w.substeps, w.sigma_theta,
                                    w.sigma_v, self._noise, (lim.min_speed, lim.max_speed), self.speed_limited)
        return np.column_stack([omega, accel])

    def ready(self, i: int, omega: float, accel: float) -> None:
        """Nothing: the simulator applies every command at the step's end (zero-order hold)."""

    def summary(self) -> dict[str, Any]:
        return {}


def open_plant(scenario, wait: float = 60.0, should_stop=lambda: False):
    """A context manager yielding the scenario's plant: ``SimPlant``, or the ROS 2 plant
    (``world.ros2plant.ros2_plant``: its own session; zero to every robot on the way out)."""
    import contextlib

    if scenario.backend.kind == "ros2":
        from .ros2plant import ros2_plant

        return ros2_plant(scenario, wait, should_stop)
    return contextlib.nullcontext(SimPlant(scenario))
