"""Random local views for controller tests, drawn as the scenarios draw starts."""

from __future__ import annotations

import numpy as np

from agents.view import LocalView
from analysis.closedloop import local_view


def random_scene(rng: np.random.Generator, robots: int, box: float = 10.0, min_sep: float = 2.0
                 ) -> np.ndarray:
    """(robots, 4) global states [x, y, θ, v]: docs/controller.md §5's default draw,
    with headings over the whole circle and speeds in [0.5, 3] m/s (the general case)."""
    while True:
        p = rng.uniform(-box, box, size=(robots, 2))
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        if d[np.triu_indices(robots, 1)].min() >= min_sep:
            break
    return np.column_stack([p, rng.uniform(-np.pi, np.pi, robots), rng.uniform(0.5, 3.0, robots)])


def view_from_scene(states: np.ndarray, i: int, deltas: np.ndarray, order=None) -> LocalView:
    """Robot i's body-frame view of all others (or of ``order``, listed in that order):
    ``analysis.closedloop.local_view``, the one world-state-to-view path."""
    return local_view(states, i, None if order is None else list(order), deltas)


def random_view(rng: np.random.Generator, m: int) -> LocalView:
    """A view of robot 0 over m neighbours with nominal distances in [3, 9] m."""
    states = random_scene(rng, m + 1)
    deltas = rng.uniform(3.0, 9.0, size=(m + 1, m + 1))
    deltas = 0.5 * (deltas + deltas.T)
    np.fill_diagonal(deltas, 0.0)      # a formation's δ_ii (unused by any view; the wire wants 0)
    return view_from_scene(states, 0, deltas)


def polygon(robots: int, side: float = 5.0) -> np.ndarray:
    """(robots, 2) vertices of a regular polygon with the given side."""
    radius = side / (2 * np.sin(np.pi / robots))
    a = 2 * np.pi * np.arange(robots) / robots
    return radius * np.column_stack([np.cos(a), np.sin(a)])


def polygon_deltas(robots: int, side: float = 5.0) -> np.ndarray:
    v = polygon(robots, side)
    return np.linalg.norm(v[:, None] - v[None], axis=-1)
