"""Agents: the controller (reference law, model, unscented smoother, corrections)
and the agent process (``python -m agents``)."""

from pathlib import Path as _Path

from .jitcache import refresh as _refresh_kernel_cache

_refresh_kernel_cache(_Path(__file__).resolve().parent)
