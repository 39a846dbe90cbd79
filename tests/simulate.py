"""In-process closed loop for controller tests: the world's integrator and
sensing with the controller called directly (no transport).

Experiments of the product run through the runtime's processes; this loop is
for unit-level questions about the controller (e.g. optimal enhancement with
common random numbers), where a process boundary adds nothing.
"""

from __future__ import annotations

import numpy as np

from agents.config import ControllerConfig
from agents.controller import compute_control
from agents.view import LocalView, Neighbor
from world import dynamics, sensing


def view_of(states: np.ndarray, i: int, deltas: np.ndarray) -> LocalView:
    """Robot i's body-frame view of every other robot (complete graph)."""
    others = [m for m in range(states.shape[0]) if m != i]
    own_speed, rows = sensing.observe(states, i, others)
    return LocalView(own_speed, tuple(Neighbor(m, (rx, ry), rh, vm, float(deltas[i, m]))
                                      for m, rx, ry, rh, vm in rows))


def discounted_cost(states: np.ndarray, i: int, deltas: np.ndarray, omega_corr: float,
                    accel_corr: float, config: ControllerConfig) -> float:
    """Running cost of (17) for robot i: ½ (k(x) + uᵀRu) with its own correction."""
    th, v = states[i, 2], states[i, 3]
    k = 0.0
    for m in range(states.shape[0]):
        if m == i:
            continue
        r = np.hypot(*(states[i, :2] - states[m, :2]))
        k += config.q_r * (r - deltas[i, m]) ** 2
        k += config.q_theta * (th - states[m, 2]) ** 2 + config.q_v * (v - states[m, 3]) ** 2
    penalty = config.lam * (omega_corr ** 2 / config.sigma_theta ** 2 + accel_corr ** 2 / config.sigma_v ** 2)
    return 0.5 * (k + penalty)


def run(start: np.ndarray, deltas: np.ndarray, mode: str, config: ControllerConfig, seed: int,
        duration: float, substeps: int = 10) -> float:
    """Total discounted cost (17) over all robots of one closed-loop episode.

    The noise stream depends only on the seed, so runs of different modes from
    the same start and seed use common random numbers.
    """
    rng = dynamics.noise_rng(seed)
    states = np.array(start, dtype=float)
    total = 0.0
    for k in range(round(duration / config.dt)):
        cmds = [compute_control(view_of(states, i, deltas), mode, config) for i in range(states.shape[0])]
        disc = np.exp(-config.beta * k * config.dt) * config.dt
        total += disc * sum(discounted_cost(states, i, deltas, c.omega_corr, c.accel_corr, config)
                            for i, c in enumerate(cmds))
        states = dynamics.step(states, np.array([c.omega for c in cmds]), np.array([c.accel for c in cmds]),
                               config.dt, substeps, config.sigma_theta, config.sigma_v, rng)
    return total
