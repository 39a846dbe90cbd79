"""The one recipe of a run's controller config, and the one place a reference law is resolved.

Every process and study that runs a scenario's controller builds its
``ControllerConfig`` here, in this order:

    agents.config defaults  <  Δt = world.dt  <  the scenario's [controller] table  <  --param overrides

The launcher validates a run with it before anything starts (so a table an
agent would refuse is refused with exit 2, naming the fields), the zygote warms
the controller with it, each agent process runs it, and the in-process runner,
batch, the benchmarks, the sweep and the analyses call it too: the config the
launcher checked is the config the agents run.

The controller's Δt is the world's step: a command answers one observation and
is applied for one world step, so a ``[controller] dt`` (or ``--param dt=``)
different from ``world.dt`` is refused rather than silently controlling at the
wrong period.

A non-default reference law ("module:function") is resolved (imported, checked
and trial-compiled, ``agents.reference.resolve``) once, here, at the edge; a
config copy (``ControllerConfig.replace``) never resolves or compiles.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

from protocol.scenario import Scenario, ScenarioError, parse_param

from .config import DEFAULT_LAW, ConfigError, ControllerConfig, from_mapping

Params = Mapping[str, Any] | Iterable[str] | None


def overrides(params: Params) -> dict[str, Any]:
    """``--param`` overrides as a table: a mapping as it is, or ``NAME=VALUE`` texts parsed
    by the one parser (``protocol.scenario.parse_param``; VALUE in TOML syntax)."""
    if params is None:
        return {}
    if isinstance(params, Mapping):
        return dict(params)
    if isinstance(params, (str, bytes)):
        params = [params]
    table: dict[str, Any] = {}
    for text in params:
        try:
            name, value = parse_param(text)
        except ScenarioError as exc:
            raise ConfigError(str(exc).removeprefix("--param: ")) from None
        table[name] = value
    return table


def controller_table(scenario: Scenario | None, params: Params = None) -> dict[str, Any]:
    """The controller table a run's agents use: Δt from ``world.dt``, then the scenario's
    ``[controller]`` table, then the overrides (not yet validated)."""
    table: dict[str, Any] = {} if scenario is None else {"dt": scenario.world.dt, **scenario.controller_params}
    table.update(overrides(params))
    return table


def run_config(scenario: Scenario | None, params: Params = None) -> ControllerConfig:
    """The validated controller config of a run of ``scenario`` with ``params`` overrides.

    Without a scenario (a bare ``python -m agents``, the probe), the defaults and the
    overrides. Raises ``ConfigError`` whose message names the fields: as scenario fields
    (``controller.taus``, and ``world.dt`` where the step is involved) when there is a
    scenario, as config fields (``taus``) when there is none.
    """
    table = controller_table(scenario, params)
    world_dt = None if scenario is None else scenario.world.dt
    if world_dt is not None and "dt" in table:
        dt = table["dt"]
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or float(dt) != world_dt:
            raise ConfigError(f"controller.dt: {dt!r} differs from world.dt = {world_dt} s (the controller's "
                              "step is the world's: set world.dt instead)")
    prefix = "" if scenario is None else "controller."
    try:
        config = from_mapping(table)
        resolve_law(config)
    except ConfigError as exc:
        text = f"{prefix}{exc}"
        if world_dt is not None and "multiple of dt" in text:
            text += f" (Δt is the scenario's world.dt = {world_dt} s)"
        raise ConfigError(text) from None
    return config


def resolve_law(config: ControllerConfig):
    """The compiled reference law of ``config``, resolved (and checked) once per name.

    Raises ``ConfigError`` naming the ``reference`` field when the law is unusable.
    """
    from . import reference   # numba: only what runs or validates a controller pays for it

    if config.reference == DEFAULT_LAW:
        return reference.flocking
    try:
        return reference.resolve(config.reference)
    except reference.LawError as exc:
        raise ConfigError(f"reference: {exc}") from None
