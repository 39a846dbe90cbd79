"""Who observes whom, and what each robot observes, in its body frame.

Sensing graphs (``protocol.scenario.SensingSpec``):
    complete   every other robot (the paper's setting);
    knearest   the k nearest robots (ties by lower id);
    range      every robot within ``radius`` metres, at most ``max_neighbors``
               of them (the nearest, ties by lower id).
The graph is directed (i may see j without j seeing i under knearest).
knearest and range query a KD-tree (scipy.spatial.cKDTree, O(R log R) per
step); the candidates' distances are then recomputed exactly as
|p_m − p_i| (numpy) and ordered by (distance, id), and a row whose k-th and
(k+1)-th candidates are tied within 1e-9 relative is resolved by the exact
all-robots rule, so the sets equal the brute-force definition above.

Observation of m by i (docs/controller.md §6): rel_pos = Rot(−θ_i)(p_m − p_i),
rel_heading = wrap(θ_m − θ_i), speed v_m, own speed v_i. Optional noise (a
fault): Gaussian on rel_pos (std ``pos_std`` per axis) and rel_heading
(``heading_std``), drawn as one (R, R, 3) block per step so the stream does not
depend on who observes whom.

Obstacles (``protocol.scenario.ObstacleSpec``, static discs centre c_o, radius
r_o): robot i senses obstacle o when its surface distance |p_i − c_o| − r_o is
at most ``sensing.obstacle_range``; it gets the ``sensing.max_obstacles``
nearest of those by surface distance (ties by lower obstacle index), nearest
first, as rel_pos = Rot(−θ_i)(c_o − p_i) and r_o (``sense_obstacles``). With
``faults.obs_noise_pos`` the sensed centres get the same Gaussian body-frame
noise as neighbours' positions, from a stream of their own (``obstacle_noise``:
one (R, K, 2) block per step, drawn only when there are obstacles), so the
neighbours' noise stream, and every run without obstacles, is unchanged. The
radius is sensed without noise. Contact and clearance (``obstacle_clearance``):
d_io = |p_i − c_o| − r_o − collision_radius, in contact when d_io < 0.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree


def wrap(a):
    """Angles wrapped to (−π, π] (scalar or array)."""
    w = np.remainder(np.asarray(a, dtype=float) + np.pi, 2 * np.pi) - np.pi
    w = np.where(w == -np.pi, np.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def distances(states: np.ndarray) -> np.ndarray:
    """(R, R) pairwise distances of (R, ≥2) states."""
    p = np.asarray(states)[:, :2]
    return np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1)


def neighbor_sets(states: np.ndarray, graph: str = "complete", k: int = 2, radius: float = 10.0,
                  max_neighbors: int | None = None) -> list[list[int]]:
    """For each robot i, the sorted ids it observes (max_neighbors caps range sensing)."""
    s = np.asarray(states, dtype=float)
    n = len(s)
    if graph == "complete":
        ids = list(range(n))
        return [ids[:i] + ids[i + 1:] for i in range(n)]
    if graph not in ("knearest", "range"):
        raise ValueError(f"sensing.graph: unknown graph {graph!r}")
    p = s[:, :2]
    tree = cKDTree(p)
    if graph == "knearest":
        return _knearest(p, tree, min(k, n - 1))
    cap = n - 1 if max_neighbors is None else max_neighbors
    balls = tree.query_ball_point(p, radius * (1 + 1e-9))
    out = []
    for i in range(n):
        cand = np.array([j for j in balls[i] if j != i], dtype=np.int64)
        d = _dist(p, i, cand)
        inside = cand[d <= radius]
        out.append(sorted(inside.tolist()) if len(inside) <= cap else _nearest(p, i, inside, cap, exact=True))
    return out


def _knearest(p: np.ndarray, tree: cKDTree, want: int) -> list[list[int]]:
    """k-nearest sets, vectorised over the robots; rows with a boundary tie go to ``_nearest``."""
    n = len(p)
    fetch = min(n, want + 2)
    _, cand = tree.query(p, fetch)
    cand = np.asarray(cand, dtype=np.int64).reshape(n, fetch)
    rows = np.arange(n)
    d = np.linalg.norm(p[cand] - p[:, None, :], axis=-1)
    d = np.where(cand == rows[:, None], -1.0, d)  # the robot itself sorts first
    flat = np.lexsort((cand.ravel(), d.ravel(), np.repeat(rows, fetch)))
    order = flat.reshape(n, fetch) - (rows * fetch)[:, None]
    cand_s, d_s = np.take_along_axis(cand, order, 1), np.take_along_axis(d, order, 1)
    has_self = cand_s[:, 0] == rows
    chosen = np.sort(cand_s[:, 1:want + 1], axis=1)
    out = chosen.tolist()
    if fetch < n:
        a, b = d_s[:, want], d_s[:, want + 1]
        redo = (b - a <= 1e-9 * np.maximum(1.0, b)) | ~has_self
    else:
        redo = ~has_self
    for i in np.flatnonzero(redo):
        out[i] = _nearest(p, i, np.delete(np.arange(n), i), want, exact=True)
    return out


def _dist(p: np.ndarray, i: int, cand: np.ndarray) -> np.ndarray:
    """|p_m − p_i| for the candidates, as ``distances`` computes them."""
    return np.linalg.norm(p[cand] - p[i], axis=-1)


def _nearest(p: np.ndarray, i: int, cand: np.ndarray, want: int, exact: bool) -> list[int]:
    """The ``want`` nearest of the candidates by (distance, id), sorted by id; brute force on a boundary tie."""
    cand = cand[cand != i]
    d = _dist(p, i, cand)
    order = np.lexsort((cand, d))
    if not exact and len(order) > want:
        a, b = d[order[want - 1]], d[order[want]]
        if b - a <= 1e-9 * max(1.0, b):  # the set may continue beyond the fetched candidates
            others = np.delete(np.arange(len(p)), i)
            return _nearest(p, i, others, want, exact=True)
    return sorted(cand[order[:want]].tolist())


def neighbor_pairs(graph: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """(observer ids, observed ids) of a sensing graph as two (E,) int arrays, by observer then id."""
    sizes = [len(nbs) for nbs in graph]
    ii = np.repeat(np.arange(len(graph), dtype=np.int64), sizes)
    mm = np.fromiter((m for nbs in graph for m in nbs), dtype=np.int64, count=sum(sizes))
    return ii, mm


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


def observe_all(states: np.ndarray, graph: list[list[int]], noise: np.ndarray | None = None
                ) -> list[tuple[float, list[tuple[int, float, float, float, float]]]]:
    """``observe(states, i, graph[i], noise)`` for every robot i, vectorised over the pairs.

    The same arithmetic in the same order (math.cos/sin of θ_i, float64
    products and sums, ``wrap``), so the values equal ``observe``'s bit for bit.
    """
    s = np.asarray(states, dtype=float)
    ii, mm = neighbor_pairs(graph)
    c = np.array([math.cos(th) for th in s[:, 2].tolist()])
    sn = np.array([math.sin(th) for th in s[:, 2].tolist()])
    dx, dy = s[mm, 0] - s[ii, 0], s[mm, 1] - s[ii, 1]
    rx, ry = c[ii] * dx + sn[ii] * dy, -sn[ii] * dx + c[ii] * dy
    rh = s[mm, 2] - s[ii, 2]
    if noise is not None:
        rx, ry, rh = rx + noise[ii, mm, 0], ry + noise[ii, mm, 1], rh + noise[ii, mm, 2]
    rh = np.atleast_1d(wrap(rh))
    rows = list(zip(mm.tolist(), rx.tolist(), ry.tolist(), rh.tolist(), s[mm, 3].tolist()))
    out, start = [], 0
    speeds = s[:, 3].tolist()
    for i, nbs in enumerate(graph):
        out.append((speeds[i], rows[start:start + len(nbs)]))
        start += len(nbs)
    return out


def observation_noise(rng: np.random.Generator, n: int, pos_std: float, heading_std: float
                      ) -> np.ndarray | None:
    """One step's (R, R, 3) observation-noise block, or None when both stds are 0."""
    if pos_std <= 0 and heading_std <= 0:
        return None
    z = rng.standard_normal((n, n, 3))
    return z * np.array([pos_std, pos_std, heading_std])



def obstacle_array(obstacles) -> np.ndarray:
    """(K, 3) float array [x, y, radius] of a scenario's ``obstacles`` (ObstacleSpec records or rows)."""
    rows = [(o.x, o.y, o.radius) if hasattr(o, "radius") else tuple(o) for o in obstacles]
    return np.array(rows, dtype=float).reshape(len(rows), 3)


def obstacle_clearance(states: np.ndarray, obstacles: np.ndarray, collision_radius: float) -> np.ndarray:
    """(..., R, K) clearances d_io = |p_i − c_o| − r_o − collision_radius, m, of states (..., R, ≥2)
    and obstacles (K, 3); negative while robot i's disc overlaps obstacle o."""
    p = np.asarray(states, dtype=float)[..., :2]
    ob = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    dx, dy = ob[:, 0] - p[..., 0, None], ob[:, 1] - p[..., 1, None]
    return np.sqrt(dx * dx + dy * dy) - ob[:, 2] - collision_radius


def sense_obstacles(states: np.ndarray, obstacles: np.ndarray, obstacle_range: float, max_obstacles: int,
                    noise: np.ndarray | None = None, robots=None) -> list[list[tuple[float, float, float]]]:
    """For each robot i (all, or those in ``robots``), [(rel_x, rel_y, radius), ...] of the obstacles it
    senses, nearest first: surface distance |p_i − c_o| − r_o ≤ obstacle_range, the max_obstacles
    nearest (ties by lower obstacle index), rel = Rot(−θ_i)(c_o − p_i).

    states (R, ≥3) [x, y, θ, ...]; obstacles (K, 3) [x, y, radius]; noise: optional (R, K, 2) block
    of additive body-frame (x, y) noise for pairs (i, o), already scaled (``obstacle_noise``).
    Vectorised over robots × obstacles (100 × 100: well under a millisecond).
    """
    s = np.asarray(states, dtype=float)
    ob = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    rows = np.arange(len(s)) if robots is None else np.asarray(robots, dtype=np.int64).reshape(-1)
    want = min(int(max_obstacles), len(ob))
    if want <= 0 or not len(rows):
        return [[] for _ in rows]
    p = s[rows]
    dx, dy = ob[:, 0] - p[:, 0, None], ob[:, 1] - p[:, 1, None]            # (n, K), world frame
    surface = np.sqrt(dx * dx + dy * dy) - ob[:, 2]
    key = np.where(surface <= obstacle_range, surface, np.inf)
    order = np.argsort(key, axis=1, kind="stable")[:, :want]              # stable: ties by index
    count = np.minimum(np.sum(np.isfinite(key), axis=1), want)
    c = np.array([math.cos(th) for th in p[:, 2].tolist()])[:, None]
    sn = np.array([math.sin(th) for th in p[:, 2].tolist()])[:, None]
    dx, dy = np.take_along_axis(dx, order, 1), np.take_along_axis(dy, order, 1)
    rx, ry = c * dx + sn * dy, -sn * dx + c * dy
    if noise is not None:
        rx = rx + noise[rows[:, None], order, 0]
        ry = ry + noise[rows[:, None], order, 1]
    radius = ob[order, 2]
    return [list(zip(rx[j, :m].tolist(), ry[j, :m].tolist(), radius[j, :m].tolist()))
            for j, m in enumerate(count.tolist())]


def obstacle_noise(rng: np.random.Generator, n: int, k: int, pos_std: float) -> np.ndarray | None:
    """One step's (R, K, 2) body-frame noise on the sensed obstacle centres, or None (no obstacle, or
    pos_std 0)."""
    if k == 0 or pos_std <= 0:
        return None
    return rng.standard_normal((n, k, 2)) * pos_std
