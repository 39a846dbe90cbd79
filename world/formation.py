"""Formations and slot assignment (CONTROL.md section 5, "Formation slots").

A formation is a vertex-indexed matrix V (n, n) of nominal distances:
    polygon   regular n-gon of side s: V_ab = chord = 2 R_c sin(π|a−b|/n),
              R_c = s / (2 sin(π/n)) (pentagon: side 5, diagonal 5φ ≈ 8.09);
    line      V_ab = spacing·|a − b| (Fig. 9);
    explicit  the matrix given.
A slot assignment π (robot i sits on vertex π(i)) turns it into the
robot-indexed matrix D_ij = V_π(i)π(j) that the Formation message carries.

    by_id     π = identity (the paper's literal labels);
    assigned  π minimising  Σ_{i<j} (|p_i − p_j| − V_π(i)π(j))²  over positions p:
              exact search over all permutations for n ≤ EXACT_MAX (ties: the
              first permutation in lexicographic order); above, a heuristic:
              embed V in the plane (classical MDS), for 72 rotations × 2
              reflections of the centred, scale-matched embedding solve the
              linear assignment of vertices to robots by squared distance
              (scipy.optimize.linear_sum_assignment), keep the best by the
              cost above, then improve by pairwise swaps until none helps.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.optimize import linear_sum_assignment

EXACT_MAX = 8


def vertex_deltas(shape: str, n: int, side: float = 5.0, spacing: float = 5.0,
                  deltas=None) -> np.ndarray:
    """(n, n) vertex-indexed nominal distances of a formation spec."""
    a = np.arange(n)
    gap = np.abs(a[:, None] - a[None, :])
    if shape == "polygon":
        rc = side / (2.0 * math.sin(math.pi / n))
        return 2.0 * rc * np.sin(np.pi * gap / n)
    if shape == "line":
        return spacing * gap.astype(float)
    if shape == "explicit":
        return np.array(deltas, dtype=float)
    raise ValueError(f"formation.shape: unknown shape {shape!r}")


def assignment_cost(positions: np.ndarray, vertex: np.ndarray, perm) -> float:
    """Σ_{i<j} (|p_i − p_j| − V_π(i)π(j))²."""
    d = np.linalg.norm(positions[:, None, :2] - positions[None, :, :2], axis=-1)
    perm = np.asarray(perm)
    iu = np.triu_indices(len(perm), 1)
    return float(np.sum((d[iu] - vertex[perm[:, None], perm[None, :]][iu]) ** 2))


def assign_slots(positions: np.ndarray, vertex: np.ndarray, method: str = "assigned") -> np.ndarray:
    """π as an (n,) int array: robot i takes vertex π[i]."""
    n = len(vertex)
    if method == "by_id":
        return np.arange(n)
    if method != "assigned":
        raise ValueError(f"formation.slots: unknown method {method!r}")
    if n <= EXACT_MAX:
        return _exact(positions, vertex)
    return _heuristic(positions, vertex)


def robot_deltas(vertex: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """D_ij = V_π(i)π(j), the robot-indexed matrix."""
    perm = np.asarray(perm)
    return vertex[perm[:, None], perm[None, :]]


def _exact(positions: np.ndarray, vertex: np.ndarray) -> np.ndarray:
    n = len(vertex)
    d = np.linalg.norm(positions[:, None, :2] - positions[None, :, :2], axis=-1)
    iu, ju = np.triu_indices(n, 1)
    perms = np.array(list(itertools.permutations(range(n))), dtype=np.int64)
    cost = np.sum((d[iu, ju][None, :] - vertex[perms[:, iu], perms[:, ju]]) ** 2, axis=1)
    return perms[int(np.argmin(cost))]


def _embed(vertex: np.ndarray) -> np.ndarray:
    """Planar coordinates (n, 2) whose distances approximate V (classical MDS)."""
    n = len(vertex)
    j = np.eye(n) - 1.0 / n
    b = -0.5 * j @ (vertex ** 2) @ j
    w, u = np.linalg.eigh(b)
    top = np.argsort(w)[::-1][:2]
    return u[:, top] * np.sqrt(np.maximum(w[top], 0.0))


def _heuristic(positions: np.ndarray, vertex: np.ndarray) -> np.ndarray:
    n = len(vertex)
    p = positions[:, :2] - positions[:, :2].mean(axis=0)
    q = _embed(vertex)
    best, best_cost = np.arange(n), assignment_cost(positions, vertex, np.arange(n))
    for flip in (1.0, -1.0):
        qf = q * np.array([1.0, flip])
        for ang in np.linspace(0, 2 * np.pi, 72, endpoint=False):
            c, s = math.cos(ang), math.sin(ang)
            qr = qf @ np.array([[c, s], [-s, c]])
            cost_matrix = np.sum((p[:, None, :] - qr[None, :, :]) ** 2, axis=-1)
            _, cols = linear_sum_assignment(cost_matrix)
            cost = assignment_cost(positions, vertex, cols)
            if cost < best_cost:
                best, best_cost = cols.astype(np.int64), cost
    improved = True
    while improved:
        improved = False
        for a in range(n):
            for b in range(a + 1, n):
                trial = best.copy()
                trial[a], trial[b] = trial[b], trial[a]
                cost = assignment_cost(positions, vertex, trial)
                if cost < best_cost - 1e-12:
                    best, best_cost, improved = trial, cost, True
    return best


def formation_matrix(spec, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(robot-indexed D (n, n), π) for a ``protocol.scenario.FormationSpec`` and positions (n, ≥2)."""
    n = len(positions)
    vertex = vertex_deltas(spec.shape, n, spec.side, spec.spacing, spec.deltas)
    perm = assign_slots(np.asarray(positions, dtype=float), vertex, spec.slots)
    return robot_deltas(vertex, perm), perm
