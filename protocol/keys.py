"""Key expressions of one run, all derived from one namespace (default "formation").

    {ns}/agent/{i}/obs      world → agent i: Observation
    {ns}/agent/{i}/cmd      agent i → world: Command
    {ns}/agent/*/cmd        what the world subscribes to
    {ns}/world/state        world → viewers: WorldState, every step
    {ns}/formation          world → all: Formation (put on change + queryable)
    {ns}/alive/agent/{i}    liveliness token of agent i
    {ns}/alive/agent/*      what the world's liveliness subscriber watches
    {ns}/alive/world        liveliness token of the world
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_NAMESPACE = "formation"
_CHUNK = re.compile(r"^[A-Za-z0-9_.\-]+$")


class KeyExprError(ValueError):
    """A namespace or key is unusable."""


def check_namespace(ns: str) -> str:
    """``ns`` if it is one or more '/'-separated chunks of [A-Za-z0-9_.-]."""
    if not isinstance(ns, str) or not ns:
        raise KeyExprError("namespace: must be a non-empty string")
    for chunk in ns.split("/"):
        if not _CHUNK.match(chunk):
            raise KeyExprError(f"namespace: chunk {chunk!r} of {ns!r} must match [A-Za-z0-9_.-]+ "
                            "(no wildcards, no empty chunks)")
    return ns


@dataclass(frozen=True)
class Keys:
    """All key expressions of a namespace."""

    namespace: str = DEFAULT_NAMESPACE

    def __post_init__(self) -> None:
        check_namespace(self.namespace)

    def obs(self, i: int) -> str:
        return f"{self.namespace}/agent/{int(i)}/obs"

    def cmd(self, i: int) -> str:
        return f"{self.namespace}/agent/{int(i)}/cmd"

    @property
    def all_cmds(self) -> str:
        return f"{self.namespace}/agent/*/cmd"

    @property
    def world_state(self) -> str:
        return f"{self.namespace}/world/state"

    @property
    def formation(self) -> str:
        return f"{self.namespace}/formation"

    def alive_agent(self, i: int) -> str:
        return f"{self.namespace}/alive/agent/{int(i)}"

    @property
    def all_alive_agents(self) -> str:
        return f"{self.namespace}/alive/agent/*"

    @property
    def alive_world(self) -> str:
        return f"{self.namespace}/alive/world"

    def _agent_id(self, key: str, prefix: str, tail: str) -> int | None:
        """The id i in ``{prefix}{i}{tail}``, or None (leading zeros and > 9 digits refused)."""
        key = str(key)
        if not key.startswith(prefix) or not key.endswith(tail):
            return None
        middle = key[len(prefix):len(key) - len(tail)]
        if not middle.isdigit() or (len(middle) > 1 and middle[0] == "0") or len(middle) > 9:
            return None
        return int(middle)

    def agent_of_cmd(self, key: str) -> int | None:
        """The agent id in ``{ns}/agent/{i}/cmd``, or None."""
        return self._agent_id(key, f"{self.namespace}/agent/", "/cmd")

    def agent_of_token(self, key: str) -> int | None:
        """The agent id in ``{ns}/alive/agent/{i}``, or None."""
        return self._agent_id(key, f"{self.namespace}/alive/agent/", "")
