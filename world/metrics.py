"""Metrics of a run, computed from its record (arrays of ``world.record.read_record``).

    formation error   E(t_k) = Σ_{i<j} |r_ij − δ_ij|  over all pairs, m (r from
                      scipy.spatial.distance.pdist, condensed i<j order)
    neighbour error   E_nb(t_k) = (1/|P|) Σ_{(i,j)∈P} |r_ij − δ_ij|, m: the mean
                      over the target shape's neighbour pairs P
                      (``world.formation.target_pairs``: lattice bonds, polygon
                      sides, line neighbours, Delaunay edges of points)
    shape error       S(t_k) = min_{R,t} sqrt((1/R) Σ_i |p_i − (R q_i + t)|²), m: the
                      RMS distance from each robot to its target q_i (slot) after
                      the best rotation-or-reflection R and translation t, no
                      scaling (orthogonal Procrustes by a 2×2 SVD in numpy, as
                      scipy.linalg.orthogonal_procrustes; reflections are allowed
                      because the distances the agents track cannot tell a shape
                      from its mirror image, and the slot assignment searches both)
    time to shape     first t_k with S ≤ ε_r (resp. E_nb ≤ ε_r: time to neighbours), or None
    min distance      min over steps and pairs of r_ij, m
    collisions        contact episodes: a pair counts once each time its
                      distance drops below ``radius`` (default 0.2 m) at a
                      recorded step (sub-steps are not inspected)
    obstacle contacts robot-steps in contact with an obstacle: at every recorded row (the
                      final state included, as for ``collisions``), every robot whose
                      disc overlaps some obstacle, d_io = |p_i − c_o| − r_o −
                      collision_radius < 0 (``world.sensing.obstacle_clearance``); a
                      robot touching two obstacles at once counts once
    obstacle clearance min over rows, robots and obstacles of d_io, m (negative while
                      overlapping); None when the scenario has no obstacle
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
from scipy.spatial.distance import pdist

from .sensing import neighbor_pairs, neighbor_sets, obstacle_array, obstacle_clearance, wrap

from protocol.paper import COST_PARAMETERS as DEFAULTS  # noqa: E402  (the paper's values, one place)
from protocol.messages import CONVERGED_STATUSES  # noqa: E402


def pairwise(states: np.ndarray) -> np.ndarray:
    """(K, R, R) distances of (K, R, 4) states."""
    p = states[:, :, :2]
    return np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)


CHUNK_PAIRS = 1 << 22   # pair distances held at once by the per-run metrics (rows × pairs), ≈ 32 MB


def _pair_rows(states: np.ndarray):
    """Yield (first row, (rows, P) distances r_ij of the condensed i<j pairs) in chunks of rows.

    The same arithmetic as ``scipy.spatial.distance.pdist`` (sqrt of the summed squared
    differences, in pdist's i<j order), vectorised over the rows of a run.
    """
    p = np.asarray(states, dtype=float)[:, :, :2]
    k, n = p.shape[:2]
    iu, ju = np.triu_indices(n, 1)
    step = max(1, CHUNK_PAIRS // max(1, len(iu)))
    for a in range(0, k, step):
        d = p[a:a + step, iu] - p[a:a + step, ju]
        yield a, np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])


def formation_error(states: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """(K,) Σ_{i<j} |r_ij − δ_ij|; states (K, R, ≥2), deltas (K, R, R) or (R, R)."""
    states = np.asarray(states, dtype=float)
    k, n = states.shape[:2]
    iu, ju = np.triu_indices(n, 1)
    out = np.zeros(k)
    for a, r in _pair_rows(states):
        d = deltas[iu, ju][None] if deltas.ndim == 2 else deltas[a:a + len(r), iu, ju]
        # C order: each row is then summed as pdist's 1-D row was (numpy's pairwise sum), bit for bit
        out[a:a + len(r)] = np.sum(np.ascontiguousarray(np.abs(r - d)), axis=1)
    return out


def neighbor_error(states: np.ndarray, deltas: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(K,) mean |r_ij − δ_ij| over the target neighbour pairs (E, 2); deltas (R, R) or (K, R, R)."""
    states = np.asarray(states, dtype=float)
    i, j = pairs[:, 0], pairs[:, 1]
    p = states[:, :, :2]
    r = np.linalg.norm(p[:, i] - p[:, j], axis=-1)
    d = deltas[i, j][None] if deltas.ndim == 2 else deltas[:, i, j]
    return np.mean(np.abs(r - d), axis=1)


def shape_error(states: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(K,) RMS distance to the targets (R, 2) after the best rotation/reflection and translation, m.

    min over orthogonal R of |P − Q Rᵀ|² with centred P, Q: with the SVD
    Qᵀ P = U Σ Vᵀ the minimiser is R = (U Vᵀ)ᵀ (orthogonal Procrustes); the
    residual is evaluated explicitly (no cancellation at large coordinates).
    """
    p = np.asarray(states, dtype=float)[:, :, :2]
    p = p - p.mean(axis=1, keepdims=True)
    q = np.asarray(targets, dtype=float)
    q = q - q.mean(axis=0)
    u, _, vt = np.linalg.svd(np.einsum("ra,krb->kab", q, p))
    rot = u @ vt                      # (K, 2, 2): q @ rot ≈ p
    resid = p - np.einsum("ra,kab->krb", q, rot)
    return np.sqrt(np.mean(np.sum(resid * resid, axis=-1), axis=1))


def min_distance(states: np.ndarray) -> float:
    """Smallest pairwise distance over the run, m."""
    states = np.asarray(states, dtype=float)
    if states.shape[1] < 2 or not len(states):
        return math.inf
    return float(min(np.min(r) for _, r in _pair_rows(states)))


def collisions(states: np.ndarray, radius: float = 0.2) -> int:
    """Number of contact episodes (pair distance falling below ``radius``)."""
    states = np.asarray(states, dtype=float)
    onsets, prev = 0, None
    for _, r in _pair_rows(states):
        close = r < radius
        before = np.concatenate([close[:1] & False if prev is None else prev[None], close[:-1]])
        onsets += int(np.sum(close & ~before))
        prev = close[-1]
    return onsets


def obstacle_contacts(states: np.ndarray, obstacles: np.ndarray, radius: float = 0.2
                      ) -> tuple[int, float | None]:
    """(robot-steps in contact with some obstacle, smallest clearance d_io in m or None) of states
    (K, R, ≥2) and obstacles (M, 3) [x, y, radius]; vectorised, in chunks of rows."""
    states = np.asarray(states, dtype=float)
    ob = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    if not len(ob) or not states.size:
        return 0, None
    k, n = states.shape[:2]
    step = max(1, CHUNK_PAIRS // max(1, n * len(ob)))
    contacts, least = 0, math.inf
    for a in range(0, k, step):
        gap = obstacle_clearance(states[a:a + step], ob, radius)       # (rows, R, M)
        contacts += int(np.count_nonzero(np.any(gap < 0, axis=-1)))
        least = min(least, float(gap.min()))
    return contacts, least


def team_in_formation(state: np.ndarray, delta: np.ndarray, neighbors: list[list[int]],
                      eps: tuple[float, float, float]) -> bool:
    """Every robot's own view is in F (63) at one instant; state (R, 4), delta (R, R)."""
    eps_r, eps_th, eps_v = eps
    ii, mm = neighbor_pairs(neighbors)
    if not len(ii):
        return True
    s = np.asarray(state, dtype=float)
    d = np.linalg.norm(s[mm, :2] - s[ii, :2], axis=-1)
    return bool(np.all(np.abs(d - delta[ii, mm]) <= eps_r)
                and np.all(np.abs(wrap(s[ii, 2] - s[mm, 2])) <= eps_th)
                and np.all(np.abs(s[ii, 3] - s[mm, 3]) <= eps_v))


def formation_mask(states: np.ndarray, deltas: np.ndarray, eps: tuple[float, float, float],
                   graph=None) -> np.ndarray:
    """(K,) team-in-F flags; graph as in ``accumulated_cost`` (complete by default)."""
    if graph is None and len(states):      # one pair set for every row: vectorised over the rows
        ii, mm = neighbor_pairs(neighbor_sets(states[0]))
        if not len(ii):
            return np.ones(len(states), dtype=bool)
        eps_r, eps_th, eps_v = eps
        s = np.asarray(states, dtype=float)
        dd = s[:, mm, :2] - s[:, ii, :2]
        d = np.sqrt(dd[..., 0] * dd[..., 0] + dd[..., 1] * dd[..., 1])
        return (np.all(np.abs(d - deltas[:, ii, mm]) <= eps_r, axis=1)
                & np.all(np.abs(wrap(s[:, ii, 2] - s[:, mm, 2])) <= eps_th, axis=1)
                & np.all(np.abs(s[:, ii, 3] - s[:, mm, 3]) <= eps_v, axis=1))
    graph = _graph_of(graph)
    return np.array([team_in_formation(states[k], deltas[k], graph(k, states[k]), eps)
                     for k in range(len(states))], dtype=bool)


def _graph_of(graph) -> Callable[[int, np.ndarray], list[list[int]]]:
    """(row, state) -> neighbour sets, from None (complete), a callable of the state, or a list per row."""
    if graph is None:
        return lambda k, s: neighbor_sets(s)
    if callable(graph):
        return lambda k, s: graph(s)
    return lambda k, s: graph[k]


def time_to_formation(t: np.ndarray, mask: np.ndarray) -> float | None:
    """First t_k with the team in F, or None."""
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if len(idx) else None


def accumulated_cost(t: np.ndarray, states: np.ndarray, commands: np.ndarray, deltas: np.ndarray,
                     params: Mapping[str, Any], dt: float, discounted: bool, graph=None) -> np.ndarray:
    """(R,) per-robot cost (13)/(17) over the rows that carry a command.

    graph: None (complete), ``graph(state) -> neighbour sets``, or a list of
    neighbour sets per row.
    """
    p = {**DEFAULTS, **{k: v for k, v in params.items() if k in DEFAULTS}}
    r_w = p["lam"] * np.array([p["sigma_theta"] ** -2, p["sigma_v"] ** -2])
    n = states.shape[1]
    total = np.zeros(n)
    if graph is None and len(t):     # one pair set for every row: the rows' terms vectorised,
        ii, mm = neighbor_pairs(neighbor_sets(states[0]))   # summed row by row as below
        s = np.asarray(states, dtype=float)
        dd = s[:, ii, :2] - s[:, mm, :2]
        d = np.sqrt(dd[..., 0] * dd[..., 0] + dd[..., 1] * dd[..., 1])
        terms = (p["q_r"] * (d - deltas[:, ii, mm]) ** 2 + p["q_theta"] * wrap(s[:, ii, 2] - s[:, mm, 2]) ** 2
                 + p["q_v"] * (s[:, ii, 3] - s[:, mm, 3]) ** 2)
        for k in range(len(t)):
            u = commands[k, :, 2:4]
            if not np.all(np.isfinite(u)):
                continue
            kx = np.bincount(ii, weights=terms[k], minlength=n)
            w = math.exp(-p["beta"] * t[k]) if discounted else 1.0
            total += w * dt * 0.5 * (kx + np.einsum("ij,j,ij->i", u, r_w, u))
        return total
    graph = _graph_of(graph)
    for k in range(len(t)):
        u = commands[k, :, 2:4]
        if not np.all(np.isfinite(u)):
            continue
        s = states[k]
        ii, mm = neighbor_pairs(graph(k, s))
        d = np.linalg.norm(s[ii, :2] - s[mm, :2], axis=-1)
        terms = (p["q_r"] * (d - deltas[k, ii, mm]) ** 2 + p["q_theta"] * wrap(s[ii, 2] - s[mm, 2]) ** 2
                 + p["q_v"] * (s[ii, 3] - s[mm, 3]) ** 2) if len(ii) else np.zeros(0)
        kx = np.bincount(ii, weights=terms, minlength=n)
        w = math.exp(-p["beta"] * t[k]) if discounted else 1.0
        total += w * dt * 0.5 * (kx + np.einsum("ij,j,ij->i", u, r_w, u))
    return total


def percentile(values: np.ndarray, q: float) -> float | None:
    """q-th percentile of the finite values, or None."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else None


def shape_targets(events: list[Mapping[str, Any]]) -> dict[int, tuple[np.ndarray | None, np.ndarray | None]]:
    """{formation version: (robot-indexed targets (R, 2) or None, target pairs (E, 2) or None)} of a record."""
    out = {}
    for e in events:
        if e.get("kind") == "formation":
            pts, pairs = e.get("points"), e.get("pairs")
            out[int(e["version"])] = (None if pts is None else np.array(pts, dtype=float).reshape(-1, 2),
                                      None if pairs is None else np.array(pairs, dtype=np.int64).reshape(-1, 2))
    return out


def shape_series(states: np.ndarray, deltas: np.ndarray, versions: np.ndarray,
                 targets: Mapping[int, tuple[np.ndarray | None, np.ndarray | None]]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(K,) neighbour error and (K,) shape error per row (NaN where the formation has no coordinates)."""
    nb, sh = np.full(len(states), np.nan), np.full(len(states), np.nan)
    for v in np.unique(versions):
        rows = np.flatnonzero(versions == v)
        pts, pairs = targets.get(int(v), (None, None))
        if pairs is not None and len(pairs):
            nb[rows] = neighbor_error(states[rows], deltas[rows[0]], pairs)
        if pts is not None:
            sh[rows] = shape_error(states[rows], pts)
    return nb, sh


def _first_below(t: np.ndarray, values: np.ndarray, limit: float) -> float | None:
    idx = np.flatnonzero(values <= limit)
    return float(t[idx[0]]) if len(idx) else None


def _final(values: np.ndarray) -> float | None:
    return float(values[-1]) if len(values) and np.isfinite(values[-1]) else None


def run_metrics(rec, scenario, *, completed: bool, rejected: Mapping[str, int],
                missed_steps: int, fallbacks: int, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """metrics.json of a run from its ``world.record.Record`` and scenario.

    Keys: time_to_formation (s or None), min_distance, collisions,
    completed_steps, formation_error_final, formation_error (per row),
    neighbor_error / shape_error (per row, None without coordinates) with
    their _final values, time_to_neighbors / time_to_shape (first t_k with the
    error ≤ ε_r, or None), completed, rejected (counts by reason),
    missed_steps, fallbacks, compute_ms_median, compute_ms_p99, cost (per
    robot), cost_total, obstacle_collisions (robot-steps in contact with an
    obstacle, 0 without obstacles), min_obstacle_clearance (m, None without
    obstacles), solver_status_counts (commands per reported solver status, {}
    without a solver) and solver_not_converged (commands whose status is not in
    ``protocol.messages.CONVERGED_STATUSES``: the solver's best iterate was sent).
    """
    sens = scenario.sensing
    have = np.all(np.isfinite(rec.deltas.reshape(len(rec.t), -1)), axis=1) if len(rec.t) else np.zeros(0, bool)
    states, deltas, t = rec.states[have], rec.deltas[have], rec.t[have]
    # The complete graph is the same at every row (None: the vectorised paths); others per row.
    graphs = None if sens.graph == "complete" else [
        neighbor_sets(s, sens.graph, sens.k, sens.radius, sens.max_neighbors) for s in states]
    err = formation_error(states, deltas) if len(t) else np.zeros(0)
    mask = formation_mask(states, deltas, scenario.eps(), graphs) if len(t) else np.zeros(0, bool)
    cost = accumulated_cost(t, states, rec.commands[have], deltas, scenario.controller_params,
                            scenario.world.dt, scenario.controller == "infinite", graphs)
    nb, sh = shape_series(states, deltas, rec.formation_version[have], shape_targets(rec.events))
    eps_r = scenario.eps()[0]
    contacts, clearance = obstacle_contacts(rec.states, obstacle_array(scenario.obstacles),
                                            scenario.world.collision_radius)
    statuses: dict[str, int] = {}
    for row in rec.solver_status:
        for st in row:
            if st:
                statuses[st] = statuses.get(st, 0) + 1
    statuses = dict(sorted(statuses.items()))
    out = {
        "time_to_formation": time_to_formation(t, mask),
        "time_to_neighbors": _first_below(t, nb, eps_r),
        "time_to_shape": _first_below(t, sh, eps_r),
        "min_distance": min_distance(rec.states) if len(rec.t) else None,
        "collisions": collisions(rec.states, scenario.world.collision_radius) if len(rec.t) else 0,
        "obstacle_collisions": contacts,
        "min_obstacle_clearance": clearance,
        "completed_steps": rec.completed_steps,
        "formation_error_final": float(err[-1]) if len(err) else None,
        "neighbor_error_final": _final(nb),
        "shape_error_final": _final(sh),
        "completed": bool(completed),
        "rejected": dict(sorted(rejected.items())),
        "rejected_total": int(sum(rejected.values())),
        "missed_steps": int(missed_steps),
        "fallbacks": int(fallbacks),
        "compute_ms_median": percentile(rec.compute_ms, 50),
        "compute_ms_p99": percentile(rec.compute_ms, 99),
        "solver_status_counts": statuses,
        "solver_not_converged": int(sum(c for st, c in statuses.items() if st not in CONVERGED_STATUSES)),
        "cost": cost.tolist(),
        "cost_total": float(cost.sum()),
        "duration_simulated": float(rec.t[-1]) if len(rec.t) else 0.0,
        "formation_error": err.tolist(),
        "neighbor_error": nb.tolist(),
        "shape_error": sh.tolist(),
    }
    out.update(extra or {})
    return out


class StepMetrics:
    """The per-step metrics of the formation in force, for the record row of each step.

    ``set_target(target)`` at every formation change (a ``world.formation.Target``);
    ``row(states)`` -> {"formation_error", "neighbor_error", "shape_error"}
    (None where undefined), the same functions as ``run_metrics``.
    """

    def __init__(self) -> None:
        self._target = None
        self._iu = None

    def set_target(self, target) -> None:
        self._target = target
        n = len(target.perm)
        iu, ju = np.triu_indices(n, 1)
        self._iu = (iu, ju, target.deltas[iu, ju])

    def row(self, states: np.ndarray) -> dict[str, float | None]:
        tg = self._target
        s = np.asarray(states, dtype=float)[None]
        iu, ju, d = self._iu
        out = {"formation_error": float(np.sum(np.abs(pdist(s[0, :, :2]) - d)))}
        out["neighbor_error"] = (float(neighbor_error(s, tg.deltas, tg.pairs)[0])
                                 if tg.pairs is not None and len(tg.pairs) else None)
        out["shape_error"] = float(shape_error(s, tg.points)[0]) if tg.points is not None else None
        return out
