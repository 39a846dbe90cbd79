"""The protocol package's error types that several of its modules raise (a leaf: imports nothing)."""


class ScenarioError(ValueError):
    """A scenario is invalid; the message names the field."""
