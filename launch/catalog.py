"""Find and validate a scenario before anything is started.

``SCENARIO`` on the command line is a path to a TOML file or the name of a
shipped one under ``launch/scenarios/`` (``pentagon-cuf`` or
``pentagon-cuf.toml``). Parsing and validation of the file belong to
``protocol.scenario``; the ``[controller]`` table is validated here with
``agents.config.from_mapping`` so that an agent never starts with a table it
would reject.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
MODES = ("reference", "cuf", "infinite")
STEPPINGS = ("lockstep", "realtime")


class ScenarioError(ValueError):
    """The scenario (or an override) is unusable; the message names the field."""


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
    controller_table  the scenario's ``[controller]`` table (validated).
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
    scenario: Any


def _get(obj: Any, dotted: str, default: Any = None) -> Any:
    """Attribute or key lookup along a dotted path (tolerates dicts and records)."""
    cur = obj
    for part in dotted.split("."):
        if cur is None:
            return default
        if isinstance(cur, dict):
            cur = cur.get(part)
        else:
            cur = getattr(cur, part, None)
    return default if cur is None else cur


def _load_with_protocol(path: Path) -> Any:
    from protocol import scenario as proto_scenario  # Engineer A's loader and validator

    for fn in ("load_scenario", "load", "read_scenario", "from_file"):
        loader = getattr(proto_scenario, fn, None)
        if callable(loader):
            return loader(path)
    raise ScenarioError("protocol.scenario: no loader function found (expected load_scenario)")


def _validation_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [ValueError, KeyError, TypeError]
    try:
        import tomllib
        errors.append(tomllib.TOMLDecodeError)
    except ImportError:  # pragma: no cover
        pass
    return tuple(errors)


def plan(spec: str, *, seed: int | None = None, duration: float | None = None,
         controller: str | None = None, stepping: str | None = None) -> Plan:
    """Resolve, load and validate a scenario and the command-line overrides.

    Raises ``ScenarioError`` whose message names the offending field.
    """
    import tomllib

    path = resolve(spec)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path.name}: not valid TOML: {exc}") from None
    try:
        scenario = _load_with_protocol(path)
    except ScenarioError:
        raise
    except ImportError:
        scenario = raw  # protocol.scenario not importable: the world will validate it
    except _validation_errors() as exc:
        raise ScenarioError(f"{path.name}: {exc}") from None

    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise ScenarioError(f"--seed: expected a non-negative integer, got {seed!r}")
    if duration is not None and not (duration > 0 and duration < float("inf")):
        raise ScenarioError(f"--duration: expected a positive number of seconds, got {duration!r}")
    if controller is not None and controller not in MODES:
        raise ScenarioError(f"--controller: expected one of {MODES}, got {controller!r}")
    if stepping is not None and stepping not in STEPPINGS:
        raise ScenarioError(f"--mode: expected one of {STEPPINGS}, got {stepping!r}")

    # The contract's example writes both ``controller = "cuf"`` and a
    # ``[controller]`` table, which TOML forbids (one key, two values). Accept
    # either a table ``[controller]`` with ``mode = "..."`` plus parameters, or a
    # string ``controller = "..."`` with the parameters in ``[controller_params]``.
    section = raw.get("controller", "reference")
    if isinstance(section, dict):
        table = {k: v for k, v in section.items() if k != "mode"}
        scenario_mode = section.get("mode", "reference")
        where = "controller"
    else:
        table = dict(raw.get("controller_params", {}))
        scenario_mode = section
        where = "controller_params"
    if scenario_mode not in MODES:
        field_name = "controller.mode" if isinstance(section, dict) else "controller"
        raise ScenarioError(f"{field_name}: expected one of {MODES}, got {scenario_mode!r}")
    mode = controller or scenario_mode
    from agents.config import ConfigError, from_mapping
    try:
        from_mapping(table)
    except ConfigError as exc:
        raise ScenarioError(f"{where}: {exc}") from None

    robots = raw.get("robots", {})
    network = raw.get("network", {})
    seed_value = seed if seed is not None else raw.get("seed", 0)
    duration_value = duration if duration is not None else raw.get("duration", 60.0)
    return Plan(
        path=path,
        name=str(raw.get("name", path.stem)),
        seed=int(seed_value),
        duration=float(duration_value),
        controller=mode,
        stepping=stepping or raw.get("stepping", "lockstep"),
        robots=int(robots.get("count", 5)),
        namespace=str(network.get("namespace", "formation")),
        endpoint=str(network.get("endpoint", "tcp/127.0.0.1:7447")),
        controller_table=table,
        scenario=scenario,
    )
