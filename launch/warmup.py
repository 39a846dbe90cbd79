"""Compile the controller's numba kernels once, before any process starts.

The first ``compute_command`` of a smoother mode compiles the kernels (≈10 s)
and caches them on disk; every agent process then loads the cache instead of
compiling five times in parallel on two cores. Run in the launcher before it
opens any Zenoh session (nothing here touches Zenoh).
"""

from __future__ import annotations

import time
from typing import Any, Mapping


def warm(mode: str, table: Mapping[str, Any]) -> float:
    """Run one command of ``mode`` on a two-neighbour view; returns wall seconds.

    The view is deliberately outside the formation set F so CUF smooths.
    """
    start = time.perf_counter()
    if mode == "reference":
        return 0.0
    from agents.config import from_mapping
    from agents.controller import compute_command
    from agents.view import LocalView, Neighbor

    config = from_mapping(dict(table))
    view = LocalView(own_speed=1.0, neighbors=(
        Neighbor(id=1, rel_pos=(7.0, 0.5), rel_heading=0.3, speed=1.2, delta=5.0),
        Neighbor(id=2, rel_pos=(-1.0, 6.0), rel_heading=-0.2, speed=0.8, delta=5.0),
    ))
    compute_command(view, mode, config)
    return time.perf_counter() - start
