"""The one recipe of a run's controller config, and the one place a reference law is resolved.

Every process and study that runs a scenario's controller builds its
``ControllerConfig`` here, in this order:

    agents.config defaults  <  Δt = world.dt, robot_radius = world.collision_radius,
                               the actuation limits = Scenario.limits()
                            <  the scenario's [controller] table  <  --param overrides

The launcher validates a run with it before anything starts (so a table an
agent would refuse is refused with exit 2, naming the fields), the zygote warms
the controller with it, each agent process runs it, and the in-process runner,
batch, the benchmarks, the sweep and the analyses call it too: the config the
launcher checked is the config the agents run.

The controller's Δt is the world's step: a command answers one observation and
is applied for one world step, so a ``[controller] dt`` (or ``--param dt=``)
different from ``world.dt`` is refused rather than silently controlling at the
wrong period.

The actuation limits (``max_speed``, ``max_omega``, ``max_accel``, ``reverse``) are the
world's envelope (``protocol.scenario.Scenario.limits()``: ``[world]``, tightened by the
faults' and the ROS 2 backend's), so every agent clips its own command to what the world
would apply; a ``[controller]`` or ``--param`` value may tighten one, and one that widens
it is refused naming the field (an agent cannot have more authority than its robot).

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
    table: dict[str, Any] = {} if scenario is None else {"dt": scenario.world.dt,
                                                         "robot_radius": scenario.world.collision_radius,
                                                         **scenario.controller_params}
    table.update(overrides(params))
    return table


def limits_table(scenario: Scenario) -> dict[str, Any]:
    """The config fields of the run's actuation envelope (``Scenario.limits()``)."""
    lim = scenario.limits()
    return {"max_speed": lim.max_speed, "max_omega": lim.max_omega, "max_accel": lim.max_accel,
            "reverse": lim.reverse}


def _check_limits(config: ControllerConfig, scenario: Scenario) -> None:
    world = limits_table(scenario)
    for name in ("max_speed", "max_omega", "max_accel"):
        if getattr(config, name) > world[name]:
            raise ConfigError(f"controller.{name}: {getattr(config, name)} exceeds the world's limit "
                              f"{world[name]} (world.{name}; an agent may tighten the limits, not widen them)")
    if config.reverse and not world["reverse"]:
        raise ConfigError("controller.reverse: true, but the world's robots may not reverse (world.reverse)")


def run_config(scenario: Scenario | None, params: Params = None) -> ControllerConfig:
    """The validated controller config of a run of ``scenario`` with ``params`` overrides.

    Without a scenario (a bare ``python -m agents``, the probe), the defaults and the
    overrides. Raises ``ConfigError`` whose message names the fields: as scenario fields
    (``controller.taus``, and ``world.dt`` where the step is involved) when there is a
    scenario, as config fields (``taus``) when there is none.
    """
    table = controller_table(scenario, params)
    if scenario is not None:   # the world's envelope under the table (which may only tighten it)
        table = {**limits_table(scenario), **table}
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
    if scenario is not None:
        _check_limits(config, scenario)
        if scenario.controller == "mpc" and scenario.obstacles:
            raise ConfigError("controller.mode: the mpc baseline (agents/mpc.py) does not model obstacles "
                              "(the scenario has [[obstacles]]); choose cuf or infinite")
        if scenario.controller == "mpc" and config.reference != DEFAULT_LAW:
            raise ConfigError(f"controller.reference: the mpc baseline writes {DEFAULT_LAW} out symbolically "
                              f"(agents/mpc.py) and cannot use {config.reference}; choose cuf or infinite")
        if scenario.obstacles and config.smoother not in ("unscented", "iterated"):
            raise ConfigError(f"controller.smoother: smoother={config.smoother} does not take obstacles "
                              "(the scenario has [[obstacles]]); use smoother=iterated or smoother=unscented")
    return config


def resolve_law(config: ControllerConfig):
    """The compiled reference law of ``config``, resolved (and checked) once per name; None for
    the default law (the launcher validates without loading numba; the kernels hold it).

    Raises ``ConfigError`` naming the ``reference`` field when the law is unusable.
    """
    if config.reference == DEFAULT_LAW:   # checked by its tests: no import of numba for it here
        return None
    from . import reference   # numba: only a run with a plug-in law pays for it here
    try:
        return reference.resolve(config.reference)
    except reference.LawError as exc:
        raise ConfigError(f"reference: {exc}") from None
