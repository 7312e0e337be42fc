"""Values of a parsed config addressed by a dotted path, and a TOML writer.

    gains.potential.a        a key of a nested table
    initial.eta              a whole array
    initial.eta[0][1]        an element (also written initial.eta[0,1])
    gains.K_d[0]             an element of a list
    faults[0].start          a table of an array of tables ([[faults]])

`get_path(cfg, path)` reads, `set_path(cfg, path, value)` returns a copy of cfg
with the value replaced (a missing last key of an existing table is added, so
that e.g. `faults[0].end` can be set although the file leaves it at its
default; the design's builder then checks the key like any other). A path that
does not lead anywhere raises ConfigError with one sentence.

`parse_assignment("gains.potential.a=4000")` parses one `--set` override (the
value as TOML, or a bare string); `dumps(cfg)` writes a config dict back as TOML
(the run folders' config.toml of Monte Carlo and sweep scenarios).
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib

from .config import ConfigError

_TOKEN = re.compile(r"\s*(?:(?P<key>[A-Za-z_][A-Za-z0-9_\-]*)|\[(?P<idx>[0-9,\s]+)\]|(?P<dot>\.))")


def parse_path(path: str) -> tuple:
    """'faults[0].start' -> ('faults', 0, 'start'); 'initial.eta[0,1]' -> ('initial', 'eta', 0, 1)."""
    if not isinstance(path, str) or not path.strip():
        raise ConfigError(f"config path {path!r} is empty; expected something like gains.potential.a")
    out, pos, expect_key = [], 0, True
    text = path.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            raise ConfigError(f"config path {path!r} is not valid at {text[pos:]!r}; expected keys joined by dots and [index]")
        if m.group("key") is not None:
            if not expect_key:
                raise ConfigError(f"config path {path!r} needs a dot before {m.group('key')!r}")
            out.append(m.group("key"))
            expect_key = False
        elif m.group("idx") is not None:
            if expect_key:
                raise ConfigError(f"config path {path!r} has an index where a key is expected")
            out.extend(int(s) for s in m.group("idx").split(",") if s.strip())
        else:
            if expect_key:
                raise ConfigError(f"config path {path!r} has an empty key")
            expect_key = True
        pos = m.end()
    if expect_key:
        raise ConfigError(f"config path {path!r} ends with a dot")
    return tuple(out)


def format_path(parts) -> str:
    s = ""
    for p in parts:
        s += f"[{p}]" if isinstance(p, int) else (f".{p}" if s else p)
    return s


def _step(node, key, here):
    if isinstance(key, int):
        if not isinstance(node, list):
            raise ConfigError(f"{here or 'the config'} is not a list, so [{key}] does not exist")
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
    parts = parse_path(path) if isinstance(path, str) else tuple(path)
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
    """A deep copy of cfg with `value` at `path`."""
    out = copy.deepcopy(cfg)
    set_path_inplace(out, path, value)
    return out


def set_path_inplace(cfg: dict, path, value) -> None:
    parts = parse_path(path) if isinstance(path, str) else tuple(path)
    parent = get_path(cfg, parts[:-1]) if len(parts) > 1 else cfg
    last = parts[-1]
    here = format_path(parts[:-1])
    if isinstance(last, int):
        _step(parent, last, here)  # raises if out of range / not a list
        parent[last] = value
    else:
        if not isinstance(parent, dict):
            raise ConfigError(f"{here} is not a table, so {format_path(parts)} cannot be set")
        parent[last] = value


def parse_assignment(text: str) -> tuple[str, object]:
    """'key.path=value' -> (path, value); the value is read as TOML (number, string,
    array, inline table, true/false), or kept as a bare string if it is not TOML."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r} is not of the form key.path=value")
    path, raw = text.split("=", 1)
    parse_path(path)
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return path.strip(), value


def apply_overrides(cfg: dict, overrides) -> dict:
    """cfg with every 'path=value' override applied (paths must exist up to their last key)."""
    for item in overrides or ():
        path, value = parse_assignment(item) if isinstance(item, str) else item
        cfg = set_path(cfg, path, value)
    return cfg


# ------------------------------------------------------------------ TOML out
def _scalar(v) -> str:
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
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_scalar(x)}" for k, x in v.items()) + " }"
    if hasattr(v, "tolist"):
        return _scalar(v.tolist())
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_\-]+", k) else json.dumps(k)


def _is_table_array(v) -> bool:
    return isinstance(v, list) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def dumps(cfg: dict) -> str:
    """A config dict as TOML text (tomllib.loads(dumps(cfg)) == cfg for TOML-born dicts)."""
    lines: list[str] = []

    def table(d: dict, prefix: str):
        simple = [(k, v) for k, v in d.items() if not isinstance(v, dict) and not _is_table_array(v)]
        for k, v in simple:
            lines.append(f"{_key(k)} = {_scalar(v)}")
        for k, v in d.items():
            name = f"{prefix}.{_key(k)}" if prefix else _key(k)
            if isinstance(v, dict):
                lines.append("")
                lines.append(f"[{name}]")
                table(v, name)
            elif _is_table_array(v):
                for x in v:
                    lines.append("")
                    lines.append(f"[[{name}]]")
                    table(x, name)

    table(cfg, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def load_config_with_overrides(path, overrides=()) -> tuple[dict, str]:
    """Read a TOML config and apply `--set` overrides; returns (dict, text). The text is
    the file's own when there are no overrides, else the merged config written as TOML.
    (To become config.load_config(path, overrides=...) of issue 11.)"""
    from .config import load_config

    cfg, text = load_config(path)
    if overrides:
        cfg = apply_overrides(cfg, overrides)
        text = dumps(cfg)
    return cfg, text
