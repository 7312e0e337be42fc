"""The one error of the config edge: a ConfigError carries one sentence naming the
field, the value and what would be valid."""

from __future__ import annotations

class ConfigError(ValueError):
    """A config or API argument that is not valid; the message is one sentence."""


class UnknownPathError(ConfigError):
    """A config path or key that leads nowhere (an unknown key, an index out of range)."""
