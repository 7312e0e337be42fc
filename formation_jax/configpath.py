"""Reading config values at a dotted path (the writing half is `config.set_path`).

    gains.potential.a        a key of a nested table
    initial.eta              a whole array
    initial.eta[0,1]         an element (also written initial.eta[0][1])
    gains.K_d[0]             an element of a list
    faults[0].start          a table of an array of tables ([[faults]])

Paths are parsed by `config.parse_config_path`; a path that does not lead anywhere
raises ConfigError with one sentence naming what is missing.
"""

from __future__ import annotations

from .config import ConfigError, format_config_path, parse_config_path
from .config import set_path as _set_path


def parse_path(path) -> tuple:
    return parse_config_path(path) if isinstance(path, str) else tuple(path)


def format_path(parts) -> str:
    return format_config_path(tuple(parts))


def _step(node, key, here):
    if isinstance(key, int):
        if not isinstance(node, list):
            raise ConfigError(f"{here or 'the config'} is not a list, so {here}[{key}] does not exist")
        if not 0 <= key < len(node):
            raise ConfigError(f"{here}[{key}] does not exist; {here} has {len(node)} entries (indices 0 to {len(node) - 1})")
        return node[key]
    if not isinstance(node, dict):
        raise ConfigError(f"{here} is not a table, so {here}.{key} does not exist")
    if key not in node:
        known = ", ".join(sorted(node)) or "none"
        raise ConfigError(f"{here + '.' if here else ''}{key} does not exist in the config; keys there: {known}")
    return node[key]


def get_path(cfg: dict, path):
    """The value at `path` (a string or a parsed tuple)."""
    parts = parse_path(path)
    node = cfg
    for n, k in enumerate(parts):
        node = _step(node, k, format_path(parts[:n]))
    return node


def has_path(cfg: dict, path) -> bool:
    try:
        get_path(cfg, path)
        return True
    except ConfigError:
        return False


def set_path(cfg: dict, path, value) -> dict:
    """A copy of cfg with `value` at `path` (a string or a parsed tuple); see config.set_path."""
    return _set_path(cfg, parse_path(path), value)
