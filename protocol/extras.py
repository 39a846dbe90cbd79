"""The optional extras of the install, and the one check that a feature's extra is there.

``pip install formation-runtime`` (the core) runs the world, the agents, the
launcher, the records (JSON lines and MCAP), the plots and the live view.
Three features need more, each behind an extra of ``pyproject.toml``:

    mpc      casadi (IPOPT): the MPC baseline, ``--controller mpc`` / ``controller = "mpc"``
    cluster  distributed (Dask): ``experiments.batch --executor dask``
    ros2     rosbags (CDR, RIHS01) and xxhash (rmw_zenoh's GID): ``[backend] kind = "ros2"``

``require(extra, feature)`` is called where a feature is chosen, before any
process starts; it raises ``MissingExtra`` (a ``ScenarioError``, so every
caller that turns a ScenarioError into exit status 2 does so here too) whose
message ends with the exact pip command. Nothing is imported to check: a module
counts as missing when ``importlib`` cannot find it, or when ``sys.modules``
holds ``None`` for it (Python's own way of blocking an import, which the tests
use to stand for an install without the extra).
"""

from __future__ import annotations

import importlib.util
import sys

from .errors import ScenarioError

DISTRIBUTION = "formation-runtime"
EXTRAS: dict[str, tuple[str, ...]] = {        # extra: the modules it brings
    "mpc": ("casadi",),
    "cluster": ("distributed",),
    "ros2": ("rosbags", "xxhash"),
}


class MissingExtra(ScenarioError):
    """A feature was asked for whose extra is not installed; ``pip_command`` installs it."""

    def __init__(self, extra: str, feature: str, missing: tuple[str, ...]) -> None:
        self.extra, self.feature, self.missing = extra, feature, missing
        self.pip_command = pip_command(extra)
        super().__init__(f"{feature} needs the '{extra}' extra ({', '.join(missing)} not installed): "
                         f"{self.pip_command}")


def pip_command(extra: str) -> str:
    """The command that installs ``extra``: ``pip install 'formation-runtime[mpc]'``."""
    return f"pip install '{DISTRIBUTION}[{extra}]'"


def _present(module: str) -> bool:
    if module in sys.modules:
        return sys.modules[module] is not None
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def missing(extra: str) -> tuple[str, ...]:
    """The modules of ``extra`` that cannot be imported here (empty when it is installed)."""
    if extra not in EXTRAS:
        raise ValueError(f"extra: expected one of {sorted(EXTRAS)}, got {extra!r}")
    return tuple(m for m in EXTRAS[extra] if not _present(m))


def require(extra: str, feature: str) -> None:
    """``MissingExtra`` naming ``feature`` and the pip command unless ``extra`` is installed."""
    gone = missing(extra)
    if gone:
        raise MissingExtra(extra, feature, gone)


def require_controller(controller: str, where: str = "--controller") -> None:
    """The MPC baseline needs the ``mpc`` extra; the other controllers need nothing."""
    if controller == "mpc":
        require("mpc", f"{where} mpc")


def require_scenario(scenario, controller: bool = True) -> None:
    """What running ``scenario`` needs: ``mpc`` for its MPC agents (unless ``controller``
    is False: the world does not run them), ``ros2`` for its ROS 2 backend."""
    if controller:
        require_controller(scenario.controller, f"scenario {scenario.name!r}: controller")
    if scenario.backend.kind == "ros2":
        require("ros2", f'scenario {scenario.name!r}: backend.kind = "ros2"')
