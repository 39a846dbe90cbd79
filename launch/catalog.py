"""Find and validate a scenario before anything is started.

``SCENARIO`` on the command line is a path to a TOML file or the name of a
shipped one under ``launch/scenarios/`` (``pentagon-cuf`` or
``pentagon-cuf.toml``). Parsing and validation of the file belong to
``protocol.scenario``; the run's controller config is built here by the one
recipe the agents run (``agents.recipe.run_config``: defaults, ``world.dt``, the
``[controller]`` table, ``--param``), so that an agent never starts with a
config it would refuse.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
# The one list of each, and the one error of a scenario or an override (its message names the field).
from protocol.scenario import CONTROLLERS, STEPPINGS, ScenarioError  # noqa: E402,F401


def shipped() -> list[str]:
    """Names of the scenarios shipped under ``launch/scenarios/``."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def resolve(spec: str) -> Path:
    """The scenario file named by ``spec`` (a path, or a shipped scenario's name)."""
    path = Path(spec)
    if path.is_file():
        return path.resolve()
    for candidate in (SCENARIO_DIR / spec, SCENARIO_DIR / f"{spec}.toml"):
        if candidate.is_file() and candidate.parent == SCENARIO_DIR:
            return candidate
    raise ScenarioError(f"scenario: no file {spec!r} and no shipped scenario of that name "
                        f"(shipped: {', '.join(shipped()) or 'none'})")


@dataclass(frozen=True)
class Plan:
    """What the launcher needs from a validated scenario, overrides applied.

    path        the scenario file (as given; the world records it as run).
    name        scenario name (run directory names).
    seed, duration (s), controller mode, stepping, robot count, namespace,
    endpoint    the world's listening endpoint named by the scenario.
    controller_table  the scenario's ``[controller]`` table with the ``--param``
                overrides merged (what the world records as run).
    config      the agents' ``ControllerConfig`` (``agents.recipe.run_config``).
    scenario    the object returned by ``protocol.scenario`` (opaque here).
    """

    path: Path
    name: str
    seed: int
    duration: float
    controller: str
    stepping: str
    robots: int
    namespace: str
    endpoint: str
    controller_table: dict[str, Any]
    config: Any
    scenario: Any


def plan(spec: str, *, seed: int | None = None, duration: float | None = None,
         controller: str | None = None, stepping: str | None = None) -> Plan:
    """Resolve, load and validate a scenario and the command-line overrides.

    Raises ``ScenarioError`` whose message names the offending field.
    """
    from protocol import scenario as proto

    path = resolve(spec)
    try:
        scenario = proto.load_scenario(path)
    except proto.ScenarioError as exc:
        raise ScenarioError(f"{path.name}: {exc}") from None

    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ScenarioError(f"--seed: expected a non-negative integer, got {seed!r}")
    if duration is not None and not (0 < duration < float("inf")):
        raise ScenarioError(f"--duration: expected a positive number of seconds, got {duration!r}")
    if controller is not None and controller not in CONTROLLERS:
        raise ScenarioError(f"--controller: expected one of {CONTROLLERS}, got {controller!r}")
    if stepping is not None and stepping not in STEPPINGS:
        raise ScenarioError(f"--stepping: expected one of {STEPPINGS}, got {stepping!r}")
    try:
        scenario = scenario.with_overrides(**{k: v for k, v in (
            ("seed", seed), ("duration", duration), ("controller", controller),
            ("stepping", stepping)) if v is not None})
    except proto.ScenarioError as exc:
        raise ScenarioError(f"override: {exc}") from None

    if scenario.obstacles and scenario.robots.initial is None and scenario.backend.kind == "sim":
        from world.dynamics import initial_states
        try:
            initial_states(scenario)   # the seeded draw the world will make, refused if a start is inside
        except proto.ScenarioError as exc:
            raise ScenarioError(f"{path.name}: {exc}") from None

    table = dict(scenario.controller_params)
    config = _config(scenario, {}, path.name)
    from protocol.extras import require_scenario
    require_scenario(scenario)   # MissingExtra (a ScenarioError: exit 2) with the pip command

    return Plan(
        path=path,
        name=scenario.name,
        seed=scenario.seed,
        duration=scenario.duration,
        controller=scenario.controller,
        stepping=scenario.stepping,
        robots=scenario.robots.count,
        namespace=scenario.network.namespace,
        endpoint=scenario.network.endpoint,
        controller_table=table,
        config=config,
        scenario=scenario,
    )


def _config(scenario, params, where: str):
    """The agents' config of the run (``agents.recipe.run_config``), its error as a ScenarioError."""
    from agents.config import ConfigError
    from agents.recipe import run_config

    try:
        return run_config(scenario, params)
    except ConfigError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def parse_param(text: str) -> tuple[str, Any]:
    """``NAME=VALUE`` with a TOML value (``protocol.scenario.parse_param``)."""
    from protocol.scenario import parse_param as parse

    return parse(text)


def with_params(p: Plan, params: list[str]) -> Plan:
    """The plan with ``--param`` overrides merged into the controller table and its config (validated)."""
    if not params:
        return p
    import dataclasses

    from agents.config import ConfigError
    from agents.recipe import overrides

    try:
        extra = overrides(params)
    except ConfigError as exc:
        raise ScenarioError(f"--param: {exc}") from None
    table = {**p.controller_table, **extra}
    return dataclasses.replace(p, controller_table=table, config=_config(p.scenario, table, "--param"))
