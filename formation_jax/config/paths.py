"""Config paths: the one grammar by which every command addresses a value of a config.

    gains.potential.a         a key of a nested table
    initial.eta               a whole array
    initial.eta[2,1]          an element: vessel 2's north position (also written initial.eta[2][1])
    gains.K_d[1,1]            the first diagonal entry of a matrix, also of one written as its diagonal
    gains.K_d[2]              the second entry of a list as the file writes it
    faults[1].start           a key of the first table of an array of tables ([[faults]])
    formation.steps[1].time   the time of the first step

Indices are 1-based, like vessels and links: [1] is the first entry. The same spelling is
read by `--set`, `--grid`, `--wrt` and `[[montecarlo.vary]] path`, and written back as
table columns and plot labels (`element_path`). Parsed, a path is a tuple of keys and
0-based Python indices: "gains.K_d[1,1]" -> ("gains", "K_d", 0, 0).

A path that leads nowhere raises `UnknownPathError` (a ConfigError) with one sentence; the
same path gets the same sentence from every command (`check_path`).
"""

from __future__ import annotations

import copy
import re
import tomllib

from .errors import ConfigError, UnknownPathError

_SEGMENT = re.compile(r"([A-Za-z0-9_-]+)((?:\[\s*\d+\s*(?:,\s*\d+\s*)*\])*)")
EXAMPLE = "gains.potential.a, gains.K_d[1,1] or faults[1].start"


# ------------------------------------------------------------------ grammar
def parse_path(path) -> tuple:
    """A path string as a tuple of keys and 0-based indices (a tuple is returned as it is).

    "gains.K_d[1,1]" -> ("gains", "K_d", 0, 0); `[i, j]` is the same as `[i][j]`."""
    if not isinstance(path, str):
        return tuple(path)
    text = path.strip()
    parts = []
    for seg in text.split("."):
        m = _SEGMENT.fullmatch(seg.strip())
        if m is None:
            raise ConfigError(
                f"{path!r} is not a config path; expected keys joined by dots with optional [i] or [i, j] "
                f"indices (1-based), e.g. {EXAMPLE}"
            )
        parts.append(m.group(1))
        for i in re.findall(r"\d+", m.group(2)):
            if int(i) == 0:
                raise ConfigError(f"{text}: indices are 1-based, so [0] does not exist; write [1] for the first entry")
            parts.append(int(i) - 1)
    return tuple(parts)


def format_index(idx) -> str:
    """0-based indices as the 1-based text of a path: (0, 1) -> "[1,2]"; () -> ""."""
    idx = tuple(int(i) for i in idx)
    return "[" + ",".join(str(i + 1) for i in idx) + "]" if idx else ""


def format_path(parts) -> str:
    """The inverse of parse_path: ("gains", "K_d", 0, 0) -> "gains.K_d[1,1]"."""
    out, idx = "", []
    for p in tuple(parts):
        if isinstance(p, int):
            idx.append(p)
            continue
        out += format_index(idx) + ("." if out else "") + p
        idx = []
    return out + format_index(idx)


def element_path(path, idx) -> str:
    """The path of one element of the array at `path`: ("initial.eta", (1, 0)) -> "initial.eta[2,1]"."""
    return format_path(parse_path(path) + tuple(int(i) for i in idx))


def split_indices(path) -> tuple[tuple, tuple]:
    """(the path up to its trailing indices, those 0-based indices): gains.K_d[1,1] -> (gains.K_d, (0, 0))."""
    parts = parse_path(path)
    n = len(parts)
    while n and isinstance(parts[n - 1], int):
        n -= 1
    return parts[:n], parts[n:]


# ------------------------------------------------------------------ reading
def _kind(v) -> str:
    if isinstance(v, bool):
        return "true/false"
    if isinstance(v, (int, float)):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "a list"
    return "a table"


def _index_error(where: str, k: int, n: int) -> UnknownPathError:
    rng = f"indices 1 to {n}" if n else "no entries"
    return UnknownPathError(f"{where}{format_index((k,))} does not exist; {where} has {n} entries ({rng})")


def _is_diagonal(node, rest) -> bool:
    """Whether `node` is a flat list of numbers addressed as a matrix ([i, j] on a diagonal)."""
    return (len(rest) >= 1 and isinstance(rest[0], int) and isinstance(node, list) and bool(node)
            and not any(isinstance(x, (list, dict)) for x in node))


def get_path(cfg: dict, path):
    """The value at `path` (a string or a parsed tuple); [i, j] on a matrix written as its
    diagonal reads the matrix element (0 off the diagonal)."""
    parts = parse_path(path)
    node = cfg
    for n, k in enumerate(parts):
        here = format_path(parts[:n])
        if isinstance(k, int):
            if not isinstance(node, list):
                raise UnknownPathError(f"{here or 'the config'} is {_kind(node)}, not a list, so it has no element {format_index((k,))}")
            if len(parts) == n + 2 and _is_diagonal(node, parts[n + 1:]):
                j = parts[n + 1]
                for i in (k, j):
                    if not 0 <= i < len(node):
                        raise _index_error(here, i, len(node))
                return node[k] if k == j else 0.0
            if not 0 <= k < len(node):
                raise _index_error(here, k, len(node))
            node = node[k]
            continue
        if not isinstance(node, dict):
            raise UnknownPathError(f"{here} is {_kind(node)}, not a table, so it has no key {k!r}")
        if k not in node:
            known = ", ".join(sorted(node)) or "none"
            raise UnknownPathError(f"{here + '.' if here else ''}{k} is not in the config; keys there: {known}")
        node = node[k]
    return node


def lookup(cfg: dict, path, default=None):
    """The value at `path`, or `default` where the config does not write it."""
    try:
        return get_path(cfg, path)
    except UnknownPathError:
        return default


def has_path(cfg: dict, path) -> bool:
    return lookup(cfg, path, _ABSENT) is not _ABSENT


_ABSENT = object()


# ------------------------------------------------------------------ writing
def set_path(cfg: dict, path, value) -> dict:
    """A copy of cfg with `value` at `path` (a string or a parsed tuple); missing tables and
    keys are created (the validator then rejects keys it does not know). [i, j] on a matrix
    written as its diagonal (a list of n numbers) addresses the full n x n matrix, which is
    written out with zeros off the diagonal."""
    return set_path_in(copy_tree(cfg), path, value)


def set_path_in(cfg: dict, path, value) -> dict:
    """set_path on cfg itself (no copy of it; `value` is copied): for a config the caller
    has copied already, such as a study's scenario with several varied entries."""
    return _set(cfg, parse_path(path), value, ())


def copy_tree(x):
    """A deep copy of a config (dicts, lists, numbers, strings, as TOML gives them), ~5x
    faster than copy.deepcopy on them; anything else is copy.deepcopy'd."""
    if isinstance(x, dict):
        return {k: copy_tree(v) for k, v in x.items()}
    if isinstance(x, list):
        return [copy_tree(v) for v in x]
    if x is None or isinstance(x, (str, int, float, bool)):
        return x
    return copy.deepcopy(x)


def _set(node, path, value, here):
    if not path:
        return copy_tree(value)
    k, rest = path[0], path[1:]
    where = format_path(here)
    if isinstance(k, str):
        if node is None:
            node = {}
        if not isinstance(node, dict):
            raise UnknownPathError(f"{where} is {_kind(node)}, not a table, so it has no key {k!r}")
        child = node.get(k)
        if child is None and rest and isinstance(rest[0], int):
            raise UnknownPathError(f"{format_path(here + (k,))} is not in the config, so it has no element {format_index(rest[:1])}")
        node[k] = _set(child, rest, value, here + (k,))
        return node
    if not isinstance(node, list):
        raise UnknownPathError(f"{where} is {_kind(node)}, not a list, so it has no element {format_index((k,))}")
    if len(rest) == 1 and _is_diagonal(node, rest):
        n = len(node)
        node = [[node[a] if a == b else 0.0 for b in range(n)] for a in range(n)]
    if not 0 <= k < len(node):
        raise _index_error(where, k, len(node))
    node[k] = _set(node[k], rest, value, here + (k,))
    return node


# ------------------------------------------------------------------ --set
def parse_value(text: str, where: str = "value"):
    """The right-hand side of an override: a TOML value (number, string, list, inline
    table, boolean), or else the text itself as a string (so Dopri5 or -7pi/30 need no quotes)."""
    s = text.strip()
    if not s:
        raise ConfigError(f"{where} has no value after '='; write e.g. {where}=4000")
    try:
        parsed = tomllib.loads("v = " + s)
        if set(parsed) == {"v"}:
            return parsed["v"]
    except tomllib.TOMLDecodeError as e:
        if s[0] in "[{\"'":
            raise ConfigError(f"{where} = {s} is not a valid TOML value ({e})") from None
    if "\n" in s:
        raise ConfigError(f"{where} = {s!r} spans several lines; expected one TOML value")
    return s


def parse_override(text: str) -> tuple[tuple, object]:
    """ "gains.potential.a=4000" -> (("gains", "potential", "a"), 4000)."""
    key, eq, value = text.partition("=")
    if not eq or not key.strip():
        raise ConfigError(f"--set {text!r} is not of the form key.path=value; e.g. --set gains.potential.a=4000")
    path = parse_path(key)
    if path[0] == "extends":
        raise ConfigError("--set extends=... is not allowed; overrides apply after the extends chain is merged")
    return path, parse_value(value, format_path(path))


def apply_overrides(cfg: dict, overrides) -> dict:
    """A copy of cfg with every "key.path=value" override applied in order."""
    for text in overrides:
        path, value = parse_override(text)
        cfg = set_path(cfg, path, value)
    return cfg


# ------------------------------------------------------------------ checking
def check_path(cfg: dict, path, build=None) -> tuple:
    """The parsed path, after checking that the config's schema has it: a path the config
    writes, or one its builder reads (a default such as faults[1].end, an off-diagonal
    element of a diagonal). Otherwise UnknownPathError with the sentence that `--set` of the
    path gets from the validator, so --set, --grid, --wrt and vary say the same.
    `build` validates a config dict (default: cases.build_scenario)."""
    parts = parse_path(path)
    if has_path(cfg, parts):
        return parts
    probe = set_path(cfg, parts, 0.0)
    if build is None:
        from ..cases import build_scenario as build
    try:
        build(probe)
    except UnknownPathError as e:
        raise UnknownPathError(str(e)) from None
    except ConfigError:
        pass  # a known field; the value 0 of the probe may be invalid, the real value is checked where it is used
    return parts
