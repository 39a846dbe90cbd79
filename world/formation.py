"""Formations and slot assignment (docs/controller.md §5, "Formation slots").

A formation is a vertex-indexed matrix V (n, n) of nominal distances and, for
every shape but ``explicit``, the vertices' target coordinates Q (n, 2):
    polygon   regular n-gon of side s: V_ab = chord = 2 R_c sin(π|a−b|/n),
              R_c = s / (2 sin(π/n)) (pentagon: side 5, diagonal 5φ ≈ 8.09);
              q_a = R_c (cos 2πa/n, sin 2πa/n);
    line      V_ab = spacing·|a − b| (Fig. 9); q_a = (spacing·a, 0);
    explicit  the matrix given (no coordinates);
    lattice   the n sites of a hexagonal (triangular: 6 neighbours at
              ``spacing``) or square (4) lattice with a site at the origin,
              inside a disc of ``radius`` or a ``size`` = [w, h] rectangle
              centred at the origin, nearest the centre first (ties: by angle
              from +x, counter-clockwise): ``lattice_points``; V_ab = |q_a − q_b|;
    points    the coordinates given; V_ab = |q_a − q_b|.
A slot assignment π (robot i sits on vertex π(i)) turns them into the
robot-indexed matrix D_ij = V_π(i)π(j) and targets q_π(i) that the Formation
message carries (``formation_message``: ``deltas`` for polygon, line and
explicit up to ``protocol.messages.MAX_MATRIX_ROBOTS`` robots, bit-identical to
before; ``points`` for lattice, points and larger polygons/lines, O(n) bytes).

    by_id     π = identity (the paper's literal labels);
    assigned  n ≤ EXACT_MAX: π minimising the stress
                  Σ_{i<j} (|p_i − p_j| − V_π(i)π(j))²
              by exact search over all permutations (ties: the first
              permutation in lexicographic order).
              Above, with coordinates (every shape but explicit): π minimising
              the rigid matching cost  min_{R,t} Σ_i |p_i − (R q_π(i) + t)|²
              (R a rotation, or a rotation after a reflection: distances do not
              see handedness), a heuristic in the pose, exact in the
              assignment for a given pose: the centred targets are rotated by
              ANGLES_SMALL angles, each with and without a reflection; up to
              SEEDS_SMALL_MAX robots the assignment of each pose is solved
              exactly by the Hungarian method (scipy.optimize.
              linear_sum_assignment on squared distances, O(n³)) and the REFINE
              best poses are refined by alternating the best rigid motion for
              the assignment (2-D Procrustes) and the Hungarian assignment for
              the motion until it is unchanged (at most REFINE_ITERS rounds).
              Above SEEDS_SMALL_MAX (a Hungarian solve is ≈ 0.5 s at 1,000),
              ANGLES_LARGE × 2 poses are ranked by a proxy, Σ_j min_i
              |p_i − R q_j|² (each target's nearest robot, a KD-tree query),
              and only the REFINE_LARGE best get the Hungarian assignment and
              at most REFINE_ITERS_LARGE refinement rounds. The lowest matching
              cost wins (ties: the first pose). Measured by
              ``python -m experiments.bench.world_step`` (slots row).
              Explicit matrices (no coordinates, n ≤ 128): the centred,
              scale-matched classical-MDS embedding of V in the same rotation
              search (72 × 2), the best by the stress, then pairwise swaps
              until none lowers the stress.

Slots are assigned once per formation (at the start and at each formation
event), not reassigned on a schedule: each agent's smoother predicts its
neighbours over a horizon with the δ it holds, and a reassignment would move
every agent's targets under it mid-horizon (a jump in the cost (13)), while the
assignment from the positions at the change already minimises the travel to
the shape. With k-nearest or range sensing each agent tracks, for whichever
robots it senses at a step, δ_im of the assigned target shape (D above), so
the nominal distances of the sensed pairs are always those of the target.

Target neighbour pairs (``target_pairs``; the pairs of the shape-local metric
in ``world.metrics``): lattice: sites at the lattice spacing (bonds);
polygon: the sides; line: consecutive vertices; points: the edges of the
Delaunay triangulation of the targets (scipy.spatial.Delaunay; collinear
targets: consecutive along the line); explicit: none.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import Delaunay, cKDTree

from protocol.messages import MAX_MATRIX_ROBOTS, Formation

EXACT_MAX = 8
ANGLES_SMALL = 36        # poses (× 2 reflections) solved exactly, n ≤ SEEDS_SMALL_MAX
ANGLES_LARGE = 72        # poses (× 2) ranked by the KD-tree proxy, n > SEEDS_SMALL_MAX
SEEDS_SMALL_MAX = 256
REFINE, REFINE_ITERS = 3, 20              # best poses refined, rounds at most (n ≤ 256)
REFINE_LARGE, REFINE_ITERS_LARGE = 2, 4   # (n > 256: each round is one O(n³) Hungarian solve)
SITE_TOL = 1e-9  # relative: a lattice site on the region's boundary is inside


@dataclass(frozen=True)
class Target:
    """A formation after slot assignment, robot-indexed.

    deltas  (n, n) D_ij = V_π(i)π(j), m.
    perm    (n,) π: robot i on vertex perm[i].
    points  (n, 2) robot i's target q_π(i), m, or None (explicit).
    pairs   (E, 2) robot pairs (i < j) that are target neighbours, or None.
    """

    deltas: np.ndarray
    perm: np.ndarray
    points: np.ndarray | None
    pairs: np.ndarray | None


# shapes --------------------------------------------------------------------

def lattice_points(kind: str, spacing: float, count: int, region: str = "disc",
                   radius: float | None = None, size: tuple[float, float] | None = None) -> np.ndarray:
    """(count, 2) lattice sites inside the region, nearest its centre first.

    kind "hex" (sites (i + j/2, j√3/2)·spacing) or "square" ((i, j)·spacing);
    region "disc" of ``radius`` or "rect" of ``size`` = (w, h), centred at 0;
    None: as large as needed. Order: by Euclidean distance from 0 (disc) or by
    max(|x|/w, |y|/h) then distance (rect; a square when size is None), ties by
    angle in [0, 2π). Raises ValueError naming formation.radius / .size when the
    region holds fewer than ``count`` sites (the scenario checks it first).
    """
    cell = spacing ** 2 * (math.sqrt(3) / 2 if kind == "hex" else 1.0)
    need = math.sqrt(count * cell / math.pi) + 2 * spacing
    if region == "disc":
        ext = radius if radius is not None else need
    else:
        ext = max(size) / 2 if size is not None else need * math.sqrt(math.pi) / 2 + spacing
    m = int(math.ceil(2 * ext / spacing)) + 2
    i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="xy")
    i, j = i.ravel().astype(float), j.ravel().astype(float)
    if kind == "hex":
        x, y = (i + 0.5 * j) * spacing, j * (math.sqrt(3) / 2) * spacing
    elif kind == "square":
        x, y = i * spacing, j * spacing
    else:
        raise ValueError(f"formation.lattice: unknown lattice {kind!r}")
    r = np.hypot(x, y)
    tol = SITE_TOL * max(1.0, ext)
    if region == "disc":
        inside = r <= ext + tol
        key = r
    elif region == "rect":
        w, h = size if size is not None else (2 * ext, 2 * ext)
        inside = (np.abs(x) <= w / 2 + tol) & (np.abs(y) <= h / 2 + tol)
        key = np.maximum(np.abs(x) / w, np.abs(y) / h)
    else:
        raise ValueError(f"formation.region: unknown region {region!r}")
    if inside.sum() < count:
        field = "radius" if region == "disc" else "size"
        raise ValueError(f"formation.{field}: the {region} holds {int(inside.sum())} sites of the {kind} "
                         f"lattice, fewer than {count} robots")
    ang = np.mod(np.arctan2(y, x), 2 * np.pi)
    x, y, key, r, ang = x[inside], y[inside], key[inside], r[inside], ang[inside]
    order = np.lexsort((np.round(ang, 9), np.round(r, 9), np.round(key, 9)))[:count]
    return np.column_stack([x[order], y[order]]) + 0.0  # no negative zeros


def vertex_points(spec, n: int) -> np.ndarray | None:
    """(n, 2) vertex coordinates Q of a ``protocol.scenario.FormationSpec``, or None (explicit)."""
    a = np.arange(n)
    if spec.shape == "polygon":
        rc = spec.side / (2.0 * math.sin(math.pi / n))
        ang = 2.0 * np.pi * a / n
        return np.column_stack([rc * np.cos(ang), rc * np.sin(ang)])
    if spec.shape == "line":
        return np.column_stack([spec.spacing * a.astype(float), np.zeros(n)])
    if spec.shape == "lattice":
        return lattice_points(spec.lattice, spec.spacing, n, spec.region, spec.radius, spec.size)
    if spec.shape == "points":
        return np.array(spec.points, dtype=float).reshape(n, 2)
    if spec.shape == "explicit":
        return None
    raise ValueError(f"formation.shape: unknown shape {spec.shape!r}")


def pairwise_distances(points: np.ndarray) -> np.ndarray:
    """(n, n) |q_a − q_b| of (n, 2) points."""
    d = points[:, None, :] - points[None, :, :]
    return np.hypot(d[..., 0], d[..., 1])


def vertex_deltas(shape: str, n: int, side: float = 5.0, spacing: float = 5.0,
                  deltas=None, points=None) -> np.ndarray:
    """(n, n) vertex-indexed nominal distances of a formation spec (points: lattice/points shapes)."""
    a = np.arange(n)
    gap = np.abs(a[:, None] - a[None, :])
    if shape == "polygon":
        rc = side / (2.0 * math.sin(math.pi / n))
        return 2.0 * rc * np.sin(np.pi * gap / n)
    if shape == "line":
        return spacing * gap.astype(float)
    if shape == "explicit":
        return np.array(deltas, dtype=float)
    if shape in ("lattice", "points"):
        return pairwise_distances(np.asarray(points, dtype=float))
    raise ValueError(f"formation.shape: unknown shape {shape!r}")


def target_pairs(spec, points: np.ndarray | None) -> np.ndarray | None:
    """(E, 2) vertex pairs a < b that are neighbours in the target shape (module docstring)."""
    if points is None:
        return None
    n = len(points)
    if spec.shape == "lattice":
        pairs = cKDTree(points).query_pairs(spec.spacing * (1 + 1e-6), output_type="ndarray")
    elif spec.shape == "polygon":
        a = np.arange(n)
        pairs = np.column_stack([a, (a + 1) % n]) if n > 2 else np.array([[0, 1]])
    elif spec.shape == "line":
        a = np.arange(n - 1)
        pairs = np.column_stack([a, a + 1])
    else:
        pairs = _delaunay_pairs(points)
    pairs = np.sort(np.asarray(pairs, dtype=np.int64).reshape(-1, 2), axis=1)
    return np.unique(pairs, axis=0)


def _delaunay_pairs(points: np.ndarray) -> np.ndarray:
    centred = points - points.mean(axis=0)
    _, s, vt = np.linalg.svd(centred, full_matrices=False)
    if len(points) < 3 or s[1] <= 1e-9 * max(1.0, s[0]):  # collinear: neighbours along the line
        order = np.argsort(centred @ vt[0], kind="stable")
        return np.column_stack([order[:-1], order[1:]])
    tri = Delaunay(points).simplices
    return np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [0, 2]]])


# slot assignment -----------------------------------------------------------

def assignment_cost(positions: np.ndarray, vertex: np.ndarray, perm) -> float:
    """Σ_{i<j} (|p_i − p_j| − V_π(i)π(j))²."""
    d = np.linalg.norm(positions[:, None, :2] - positions[None, :, :2], axis=-1)
    perm = np.asarray(perm)
    iu = np.triu_indices(len(perm), 1)
    return float(np.sum((d[iu] - vertex[perm[:, None], perm[None, :]][iu]) ** 2))


def matching_cost(positions: np.ndarray, points: np.ndarray, perm) -> float:
    """min_{R,t} Σ_i |p_i − (R q_π(i) + t)|² over rotations and reflections R (Procrustes, no scaling)."""
    p = positions[:, :2] - positions[:, :2].mean(axis=0)
    q = points[np.asarray(perm)]
    q = q - q.mean(axis=0)
    s = np.linalg.svd(q.T @ p, compute_uv=False)
    return float(max(np.sum(p * p) + np.sum(q * q) - 2.0 * s.sum(), 0.0))


def assign_slots(positions: np.ndarray, vertex: np.ndarray, method: str = "assigned",
                 points: np.ndarray | None = None) -> np.ndarray:
    """π as an (n,) int array: robot i takes vertex π[i] (points: vertex coordinates, if any)."""
    n = len(vertex)
    if method == "by_id":
        return np.arange(n)
    if method != "assigned":
        raise ValueError(f"formation.slots: unknown method {method!r}")
    if n <= EXACT_MAX:
        return _exact(positions, vertex)
    if points is not None:
        return _match_points(np.asarray(positions, dtype=float)[:, :2], np.asarray(points, dtype=float))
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


def _rotation(angle: float, flip: float) -> np.ndarray:
    """R(angle) · diag(1, flip), applied as q @ R.T."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]]) @ np.diag([1.0, flip])


def _hungarian(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Exact assignment robots -> vertices minimising Σ |p_i − q_π(i)|²."""
    diff = p[:, None, :] - q[None, :, :]
    _, cols = linear_sum_assignment(np.einsum("ijk,ijk->ij", diff, diff))
    return cols.astype(np.int64)


def _fit(p: np.ndarray, q: np.ndarray, flip: float) -> tuple[np.ndarray, np.ndarray]:
    """Best R (rotation · diag(1, flip)) and t with p ≈ q R.T + t for matched rows (2-D Procrustes)."""
    pm, qm = p.mean(axis=0), q.mean(axis=0)
    qf = (q - qm) * np.array([1.0, flip])
    h = qf.T @ (p - pm)  # Σ qf_iᵀ p_i
    angle = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    r = _rotation(angle, flip)
    return r, pm - qm @ r.T


def _match_points(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    n = len(p)
    pc, qc = p - p.mean(axis=0), q - q.mean(axis=0)
    small = n <= SEEDS_SMALL_MAX
    angles, refine, iters = (ANGLES_SMALL, REFINE, REFINE_ITERS) if small else (ANGLES_LARGE, REFINE_LARGE,
                                                                               REFINE_ITERS_LARGE)
    tree = None if small else cKDTree(pc)
    seeds = []
    for flip in (1.0, -1.0):
        for ang in np.linspace(0.0, 2.0 * np.pi, angles, endpoint=False):
            r = _rotation(float(ang), flip)
            if small:  # the exact assignment for this pose
                cols = _hungarian(pc, qc @ r.T)
                seeds.append((matching_cost(pc, qc, cols), len(seeds), flip, cols, r))
            else:  # rank poses by the nearest-robot proxy Σ_j min_i |p_i − R q_j|² (KD-tree)
                dist, _ = tree.query(qc @ r.T)
                seeds.append((float(np.sum(dist ** 2)), len(seeds), flip, None, r))
    seeds.sort(key=lambda s: (s[0], s[1]))
    best_cost, best = math.inf, None
    for _, _, flip, cols, r in seeds[:refine]:
        if cols is None:
            cols = _hungarian(pc, qc @ r.T)
        for _ in range(iters):
            r, t = _fit(pc, qc[cols], flip)
            new = _hungarian(pc, qc @ r.T + t)
            if np.array_equal(new, cols):
                break
            cols = new
        cost = matching_cost(pc, qc, cols)
        if cost < best_cost - 1e-12:
            best_cost, best = cost, cols
    return best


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


# the formation in force ----------------------------------------------------

def formation_target(spec, positions: np.ndarray) -> Target:
    """The robot-indexed Target of a ``protocol.scenario.FormationSpec`` for positions (n, ≥2)."""
    positions = np.asarray(positions, dtype=float)
    n = len(positions)
    q = vertex_points(spec, n)
    vertex = vertex_deltas(spec.shape, n, spec.side, spec.spacing, spec.deltas, q)
    perm = assign_slots(positions, vertex, spec.slots, q)
    inverse = np.empty(n, dtype=np.int64)
    inverse[perm] = np.arange(n)
    vpairs = target_pairs(spec, q)
    pairs = None if vpairs is None else np.sort(inverse[vpairs], axis=1)
    if pairs is not None:
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    return Target(robot_deltas(vertex, perm), perm, None if q is None else q[perm], pairs)


def formation_matrix(spec, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(robot-indexed D (n, n), π) for a ``protocol.scenario.FormationSpec`` and positions (n, ≥2)."""
    target = formation_target(spec, positions)
    return target.deltas, target.perm


def carries_points(spec, n: int) -> bool:
    """True if the Formation message of this spec carries target points rather than the matrix."""
    return spec.shape in ("lattice", "points") or n > MAX_MATRIX_ROBOTS


def formation_message(version: int, spec, target: Target) -> Formation:
    """The wire Formation of a Target (points or deltas: ``carries_points``)."""
    n = len(target.perm)
    if carries_points(spec, n):
        pts = tuple((float(x), float(y)) for x, y in target.points)
        return Formation(version, spec.shape, (), spec.use_reference, pts)
    return Formation(version, spec.shape, tuple(tuple(float(x) for x in row) for row in target.deltas),
                     spec.use_reference)
