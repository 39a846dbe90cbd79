"""Metrics of a run, computed from its record (arrays of ``world.record.read_record``).

    formation error   E(t_k) = Σ_{i<j} |r_ij − δ_ij|  over all pairs, m
    min distance      min over steps and pairs of r_ij, m
    collisions        contact episodes: a pair counts once each time its
                      distance drops below ``radius`` (default 0.2 m) at a
                      recorded step (sub-steps are not inspected)
    in F (63)         every robot's own view is in F: for each i and each m it
                      observes (sensing graph), |r_im − δ_im| ≤ ε_r,
                      |wrap(θ_i − θ_m)| ≤ ε_θ, |v_i − v_m| ≤ ε_v (truth states)
    time to formation first t_k at which the team is in F, or None
    cost              per robot, Σ_k Δt ½ (k_i(x_k) + u_kᵀ R u_k) of (13)/(14),
                      u = the robot's own correction (ω, a), R = λ diag(σ_θ⁻², σ_v⁻²),
                      k_i = Σ_m q_r (r−δ)² + q_θ wrap(θ_i−θ_m)² + q_v (v_i−v_m)²;
                      with the infinite-horizon controller weighted by e^{−β t_k} (17)
"""

from __future__ import annotations

import math
from typing import Any, Callable, Mapping

import numpy as np

from .sensing import distances, neighbor_sets, wrap

from protocol.paper import COST_PARAMETERS as DEFAULTS  # noqa: E402  (the paper's values, one place)


def pairwise(states: np.ndarray) -> np.ndarray:
    """(K, R, R) distances of (K, R, 4) states."""
    p = states[:, :, :2]
    return np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)


def formation_error(states: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """(K,) Σ_{i<j} |r_ij − δ_ij|."""
    r = pairwise(states)
    iu = np.triu_indices(states.shape[1], 1)
    return np.sum(np.abs(r[:, iu[0], iu[1]] - deltas[:, iu[0], iu[1]]), axis=1)


def min_distance(states: np.ndarray) -> float:
    """Smallest pairwise distance over the run, m."""
    r = pairwise(states)
    iu = np.triu_indices(states.shape[1], 1)
    return float(np.min(r[:, iu[0], iu[1]])) if len(iu[0]) and len(states) else math.inf


def collisions(states: np.ndarray, radius: float = 0.2) -> int:
    """Number of contact episodes (pair distance falling below ``radius``)."""
    r = pairwise(states)
    iu = np.triu_indices(states.shape[1], 1)
    close = r[:, iu[0], iu[1]] < radius
    onsets = close[:1].sum() + np.sum(close[1:] & ~close[:-1])
    return int(onsets)


def team_in_formation(state: np.ndarray, delta: np.ndarray, neighbors: list[list[int]],
                      eps: tuple[float, float, float]) -> bool:
    """Every robot's own view is in F (63) at one instant; state (R, 4), delta (R, R)."""
    eps_r, eps_th, eps_v = eps
    d = distances(state)
    for i, nbs in enumerate(neighbors):
        for m in nbs:
            if (abs(d[i, m] - delta[i, m]) > eps_r or abs(wrap(state[i, 2] - state[m, 2])) > eps_th
                    or abs(state[i, 3] - state[m, 3]) > eps_v):
                return False
    return True


def formation_mask(states: np.ndarray, deltas: np.ndarray, eps: tuple[float, float, float],
                   graph: Callable[[np.ndarray], list[list[int]]] | None = None) -> np.ndarray:
    """(K,) team-in-F flags; ``graph(state) -> neighbour sets`` (complete by default)."""
    graph = graph or (lambda s: neighbor_sets(s))
    return np.array([team_in_formation(states[k], deltas[k], graph(states[k]), eps)
                     for k in range(len(states))], dtype=bool)


def time_to_formation(t: np.ndarray, mask: np.ndarray) -> float | None:
    """First t_k with the team in F, or None."""
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if len(idx) else None


def accumulated_cost(t: np.ndarray, states: np.ndarray, commands: np.ndarray, deltas: np.ndarray,
                     params: Mapping[str, Any], dt: float, discounted: bool,
                     graph: Callable[[np.ndarray], list[list[int]]] | None = None) -> np.ndarray:
    """(R,) per-robot cost (13)/(17) over the rows that carry a command."""
    p = {**DEFAULTS, **{k: v for k, v in params.items() if k in DEFAULTS}}
    graph = graph or (lambda s: neighbor_sets(s))
    r_w = p["lam"] * np.array([p["sigma_theta"] ** -2, p["sigma_v"] ** -2])
    n = states.shape[1]
    total = np.zeros(n)
    for k in range(len(t)):
        u = commands[k, :, 2:4]
        if not np.all(np.isfinite(u)):
            continue
        s, d = states[k], pairwise(states[k:k + 1])[0]
        w = math.exp(-p["beta"] * t[k]) if discounted else 1.0
        for i, nbs in enumerate(graph(s)):
            kx = sum(p["q_r"] * (d[i, m] - deltas[k, i, m]) ** 2
                     + p["q_theta"] * wrap(s[i, 2] - s[m, 2]) ** 2
                     + p["q_v"] * (s[i, 3] - s[m, 3]) ** 2 for m in nbs)
            total[i] += w * dt * 0.5 * (kx + float(u[i] @ (r_w * u[i])))
    return total


def percentile(values: np.ndarray, q: float) -> float | None:
    """q-th percentile of the finite values, or None."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else None


def run_metrics(rec, scenario, *, completed: bool, rejected: Mapping[str, int],
                missed_steps: int, fallbacks: int, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """metrics.json of a run from its ``world.record.Record`` and scenario.

    Keys: time_to_formation (s or None), min_distance, collisions,
    completed_steps, formation_error_final, formation_error (per row),
    completed, rejected (counts by reason), missed_steps, fallbacks,
    compute_ms_median, compute_ms_p99, cost (per robot), cost_total.
    """
    sens = scenario.sensing
    graph = lambda s: neighbor_sets(s, sens.graph, sens.k, sens.radius)  # noqa: E731
    have = np.all(np.isfinite(rec.deltas.reshape(len(rec.t), -1)), axis=1) if len(rec.t) else np.zeros(0, bool)
    states, deltas, t = rec.states[have], rec.deltas[have], rec.t[have]
    err = formation_error(states, deltas) if len(t) else np.zeros(0)
    mask = formation_mask(states, deltas, scenario.eps(), graph) if len(t) else np.zeros(0, bool)
    cost = accumulated_cost(t, states, rec.commands[have], deltas, scenario.controller_params,
                            scenario.world.dt, scenario.controller == "infinite", graph)
    out = {
        "time_to_formation": time_to_formation(t, mask),
        "min_distance": min_distance(rec.states) if len(rec.t) else None,
        "collisions": collisions(rec.states, scenario.world.collision_radius) if len(rec.t) else 0,
        "completed_steps": rec.completed_steps,
        "formation_error_final": float(err[-1]) if len(err) else None,
        "completed": bool(completed),
        "rejected": dict(sorted(rejected.items())),
        "rejected_total": int(sum(rejected.values())),
        "missed_steps": int(missed_steps),
        "fallbacks": int(fallbacks),
        "compute_ms_median": percentile(rec.compute_ms, 50),
        "compute_ms_p99": percentile(rec.compute_ms, 99),
        "cost": cost.tolist(),
        "cost_total": float(cost.sum()),
        "duration_simulated": float(rec.t[-1]) if len(rec.t) else 0.0,
        "formation_error": err.tolist(),
    }
    out.update(extra or {})
    return out
