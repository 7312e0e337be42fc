"""Section: a TOML table with its dotted location, typed getters that validate each
value, and the rejection of unknown keys."""

from __future__ import annotations

import contextvars
import copy

import numpy as np

from .errors import ConfigError, UnknownPathError
from .numbers import _shape_str, parse_array, parse_number

MISSING = object()
_MISSING = MISSING
# While `defaults.with_defaults` validates a config, Section.raw logs here every default it hands out.
_DEFAULTS_LOG: contextvars.ContextVar = contextvars.ContextVar("formation_jax_defaults_log", default=None)


class Section:
    """A TOML table with its dotted location; tracks used keys to reject unknown ones."""

    def __init__(self, data: dict, where: str = ""):
        if not isinstance(data, dict):
            raise ConfigError(f"{where or 'the config'} must be a table, got {type(data).__name__}")
        self.data = data
        self.where = where
        self.used: set[str] = set()

    def field(self, key):
        return f"{self.where}.{key}" if self.where else key

    def has(self, key):
        return key in self.data

    def raw(self, key, default=_MISSING):
        self.used.add(key)
        if key not in self.data:
            if default is _MISSING:
                raise ConfigError(f"{self.field(key)} is missing; it is required")
            log = _DEFAULTS_LOG.get()
            if log is not None and default is not None:
                if isinstance(default, dict):
                    default = copy.deepcopy(default)  # its own defaults get logged into the copy
                log.append((self.data, key, default))
            return default
        return self.data[key]

    def number(self, key, default=_MISSING, *, positive=False, nonneg=False, integer=False, lo=None, hi=None):
        v = self.raw(key, default)
        if v is None or (v is default and default is not _MISSING and not isinstance(default, (int, float))):
            return v
        f = self.field(key)
        x = parse_number(v, f)
        if integer and (x != int(x)):
            raise ConfigError(f"{f} = {v!r} is not a whole number; expected an integer")
        if positive and x <= 0:
            raise ConfigError(f"{f} = {v!r} must be positive (> 0)")
        if nonneg and x < 0:
            raise ConfigError(f"{f} = {v!r} must be non-negative (>= 0)")
        if lo is not None and x < lo:
            raise ConfigError(f"{f} = {v!r} must be >= {lo}")
        if hi is not None and x > hi:
            raise ConfigError(f"{f} = {v!r} must be <= {hi}")
        return int(x) if integer else x

    def string(self, key, default=_MISSING, choices=None):
        v = self.raw(key, default)
        f = self.field(key)
        if not isinstance(v, str):
            raise ConfigError(f"{f} = {v!r} is not a string")
        if choices is not None and v not in choices:
            raise ConfigError(f"{f} = {v!r} is not valid; expected one of {', '.join(repr(c) for c in choices)}")
        return v

    def boolean(self, key, default=_MISSING):
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise ConfigError(f"{self.field(key)} = {v!r} is not true or false")
        return v

    def array(self, key, shape, default=_MISSING):
        """An array of the given shape (None in shape = any length)."""
        v = self.raw(key, default)
        if v is default and default is not _MISSING:
            return None if v is None else np.asarray(v, dtype=float)
        f = self.field(key)
        a = parse_array(v, f)
        if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
            want = _shape_str(["n" if s is None else s for s in shape])
            raise ConfigError(f"{f} has shape {_shape_str(a.shape)}; expected shape {want}")
        return a

    def matrix(self, key, n: int, default=_MISSING):
        """An n x n matrix, written in full or as its diagonal (a list of n numbers)."""
        v = self.raw(key, default)
        if v is default and default is not _MISSING:
            return None if v is None else np.asarray(v, dtype=float)
        f = self.field(key)
        a = parse_array(v, f)
        if a.shape in ((n,), (n, n)):
            from ..gains import matrix

            return matrix(a)
        raise ConfigError(
            f"{f} has shape {_shape_str(a.shape)}; expected a diagonal ({n} numbers) or a full {n}x{n} matrix"
        )

    def section(self, key, default=_MISSING) -> "Section":
        v = self.raw(key, default)
        if v is None:
            return None
        if not isinstance(v, dict):
            raise ConfigError(f"{self.field(key)} must be a table, got {type(v).__name__}")
        return Section(v, self.field(key))

    def sections(self, key) -> list["Section"]:
        v = self.raw(key, [])
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise ConfigError(f"{self.field(key)} must be an array of tables ([[{self.field(key)}]])")
        return [Section(x, f"{self.field(key)}[{k + 1}]") for k, x in enumerate(v)]

    def finish(self):
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            known = ", ".join(sorted(self.used)) or "none"
            raise UnknownPathError(f"{self.field(unknown[0])} is not a known key; valid keys here are: {known}")
