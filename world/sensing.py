"""Who observes whom, and what each robot observes, in its body frame.

Sensing graphs (``protocol.scenario.SensingSpec``):
    complete   every other robot (the paper's setting);
    knearest   the k nearest robots (ties by lower id);
    range      every robot within ``radius`` metres.
The graph is directed (i may see j without j seeing i under knearest).

Observation of m by i (CONTROL.md section 6): rel_pos = Rot(−θ_i)(p_m − p_i),
rel_heading = wrap(θ_m − θ_i), speed v_m, own speed v_i. Optional noise (a
fault): Gaussian on rel_pos (std ``pos_std`` per axis) and rel_heading
(``heading_std``), drawn as one (R, R, 3) block per step so the stream does not
depend on who observes whom.
"""

from __future__ import annotations

import math

import numpy as np


def wrap(a):
    """Angles wrapped to (−π, π] (scalar or array)."""
    w = np.remainder(np.asarray(a, dtype=float) + np.pi, 2 * np.pi) - np.pi
    w = np.where(w == -np.pi, np.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def distances(states: np.ndarray) -> np.ndarray:
    """(R, R) pairwise distances of (R, ≥2) states."""
    p = np.asarray(states)[:, :2]
    return np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)


def neighbor_sets(states: np.ndarray, graph: str = "complete", k: int = 2, radius: float = 10.0
                  ) -> list[list[int]]:
    """For each robot i, the sorted ids it observes."""
    n = len(states)
    if graph == "complete":
        return [[j for j in range(n) if j != i] for i in range(n)]
    d = distances(states)
    out = []
    for i in range(n):
        others = [j for j in range(n) if j != i]
        if graph == "knearest":
            chosen = sorted(others, key=lambda j: (d[i, j], j))[:k]
        elif graph == "range":
            chosen = [j for j in others if d[i, j] <= radius]
        else:
            raise ValueError(f"sensing.graph: unknown graph {graph!r}")
        out.append(sorted(chosen))
    return out


def observe(states: np.ndarray, i: int, neighbors: list[int], noise: np.ndarray | None = None
            ) -> tuple[float, list[tuple[int, float, float, float, float]]]:
    """(own_speed, [(m, rel_x, rel_y, rel_heading, speed_m), ...]) of robot i.

    noise: optional (R, R, 3) block of additive (x, y, heading) noise for
    pairs (i, m), already scaled.
    """
    s = np.asarray(states, dtype=float)
    xi, yi, thi, vi = s[i]
    c, sn = math.cos(thi), math.sin(thi)
    rows = []
    for m in neighbors:
        dx, dy = s[m, 0] - xi, s[m, 1] - yi
        rx, ry = c * dx + sn * dy, -sn * dx + c * dy
        rh = s[m, 2] - thi
        if noise is not None:
            rx, ry, rh = rx + noise[i, m, 0], ry + noise[i, m, 1], rh + noise[i, m, 2]
        rows.append((int(m), float(rx), float(ry), wrap(rh), float(s[m, 3])))
    return float(vi), rows


def observation_noise(rng: np.random.Generator, n: int, pos_std: float, heading_std: float
                      ) -> np.ndarray | None:
    """One step's (R, R, 3) observation-noise block, or None when both stds are 0."""
    if pos_std <= 0 and heading_std <= 0:
        return None
    z = rng.standard_normal((n, n, 3))
    return z * np.array([pos_std, pos_std, heading_std])
