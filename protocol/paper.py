"""The paper's section-5 parameters: the one place they are written down.

Anderson & Milutinović, section 5 (``docs/controller.md`` §5).
``agents.config.ControllerConfig`` takes its defaults from here, and the world
prices a run's cost (13)/(17) with them where the scenario's ``[controller]``
table does not override them (``world.metrics``, which may not import the
agents). Units: metres, seconds, radians.
"""

from __future__ import annotations

import math

LAM = 100.0                    # λ of (23)-(24): noise/control-penalty ratio
SIGMA_THETA = 0.1              # σ_θ, heading noise intensity, rad/√s (own and neighbours')
SIGMA_V = 0.1                  # σ_v, speed noise intensity, m/s/√s (own and neighbours')
Q_R = Q_THETA = Q_V = 100.0    # Q = 100 I in (14)
DT = 0.1                       # Δt, control period, s
HORIZON_T = 10.0               # T of the infinite-horizon smoother, s
BETA = 0.5                     # β, discount rate of (17), 1/s
TAUS = tuple(float(t) for t in range(1, 11))   # CUF horizons τ_i = 1..10 s
EPS_R, EPS_THETA, EPS_V = 0.1, math.radians(10.0), 0.1   # tolerances of F (63)

# What the world's cost (13)/(17) and formation set need, by ControllerConfig field name.
COST_PARAMETERS = {"lam": LAM, "sigma_theta": SIGMA_THETA, "sigma_v": SIGMA_V, "q_r": Q_R, "q_theta": Q_THETA,
                   "q_v": Q_V, "beta": BETA, "eps_r": EPS_R, "eps_theta": EPS_THETA, "eps_v": EPS_V}
