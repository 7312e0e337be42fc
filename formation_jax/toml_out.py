"""A parsed config (dict) back to TOML text: the inverse of tomllib.loads for the
value types a config holds (tables, arrays of tables, arrays, strings, numbers,
booleans, inf). Used to write tuned configs; comments of the original are lost."""

from __future__ import annotations

import json
import math


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if math.isnan(v):
            return "nan"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string (JSON escapes are TOML escapes)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def _is_table_array(v):
    return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)


def _inline(v, prefix):
    """Small tables of plain values inside a table (potential, sigma1, ...) stay inline."""
    return isinstance(v, dict) and bool(prefix) and all(not isinstance(x, (dict, list)) for x in v.values())


def _emit(table: dict, prefix: str, out: list):
    for k, v in table.items():
        if (not isinstance(v, dict) and not _is_table_array(v)) or _inline(v, prefix):
            out.append(f"{_key(k)} = {_value(v)}")
    for k, v in table.items():
        name = f"{prefix}.{_key(k)}" if prefix else _key(k)
        if isinstance(v, dict) and not _inline(v, prefix):
            out.append("")
            out.append(f"[{name}]")
            _emit(v, name, out)
        elif _is_table_array(v):
            for item in v:
                out.append("")
                out.append(f"[[{name}]]")
                _emit(item, name, out)


def dumps(cfg: dict) -> str:
    """TOML text whose tomllib.loads equals `cfg`."""
    out: list[str] = []
    _emit(cfg, "", out)
    return "\n".join(out).lstrip("\n") + "\n"
