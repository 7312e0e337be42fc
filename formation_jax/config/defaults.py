"""The defaults log: a copy of a config with every default its builder used written in."""

from __future__ import annotations

import copy

import numpy as np

from .section import _DEFAULTS_LOG

def with_defaults(cfg: dict, build) -> dict:
    """A copy of cfg with every default that `build` (a validator such as
    cases.build_scenario) used written in; `build(copy)` must succeed."""
    out = copy.deepcopy(cfg)
    log = []
    token = _DEFAULTS_LOG.set(log)
    try:
        build(out)
    finally:
        _DEFAULTS_LOG.reset(token)
    reachable = _table_ids(out)
    for data, key, value in log:
        if id(data) not in reachable or key in data or (isinstance(value, list) and not value):
            continue  # a table the builder made itself, or an empty list of optional tables
        data[key] = value
        reachable |= _table_ids(value)
    return _plain(out)


def _table_ids(v) -> set:
    if isinstance(v, dict):
        return {id(v)}.union(*(_table_ids(x) for x in v.values()))
    if isinstance(v, list):
        return set().union(*(_table_ids(x) for x in v))
    return set()


def _plain(v):
    """Python/TOML types for a config value (NumPy arrays and scalars converted)."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v
