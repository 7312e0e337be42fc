"""A config dict as TOML text that tomllib reads back to the same dict."""

from __future__ import annotations

import math
import re

from .defaults import _plain

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_str(s: str) -> str:
    out = []
    for ch in s:
        if ch in _ESCAPES:
            out.append(_ESCAPES[ch])
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else _toml_str(k)


def toml_value(v) -> str:
    """One config value as TOML (a number, string, array or inline table)."""
    v = _plain(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + " }" if v else "{}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _is_array_of_tables(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dump_toml(cfg: dict) -> str:
    """A config dict as TOML text that tomllib reads back to the same dict: top-level
    tables as [table] sections, arrays of tables at the top two levels as [[a.b]],
    anything deeper as inline tables and arrays."""
    lines = []

    def header(path, array=False):
        name = ".".join(_toml_key(p) for p in path)
        lines.extend(["", f"[[{name}]]" if array else f"[{name}]"])

    def body(d, path, level):  # level 0: root, 1: a [table], 2: an [[array]] element
        nested = []
        for k, v in d.items():
            if level == 0 and isinstance(v, dict):
                nested.append((k, v, False))
            elif level < 2 and _is_array_of_tables(v):
                nested.append((k, v, True))
            else:
                lines.append(f"{_toml_key(k)} = {toml_value(v)}")
        for k, v, is_array in nested:
            if is_array:
                for item in v:
                    header(path + (k,), array=True)
                    body(item, path + (k,), 2)
            else:
                header(path + (k,))
                body(v, path + (k,), 1)

    body(_plain(cfg), (), 0)
    return "\n".join(lines).lstrip("\n") + "\n"
