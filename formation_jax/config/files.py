"""Config files: reading TOML, the `extends` chain, merging, and `--set` overrides."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path as _FsPath

from .errors import ConfigError
from .toml_writer import dump_toml

def load_text(text: str, source: str = "<string>") -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source} is not valid TOML: {e}") from None


def load_config(path, overrides=()) -> tuple[dict, str]:
    """Read a TOML config, resolve its `extends` chain and apply `--set` overrides.

    Returns (config dict, text): the text reproduces the dict. It is the file's own
    text when the file extends nothing and there are no overrides; otherwise the
    merged config written as TOML (`dump_toml`) under a comment naming its sources.
    `overrides` are strings "key.path=value" (see `paths.parse_override`)."""
    from .paths import apply_overrides

    p = _FsPath(path)
    cfg, chain, text = _resolve_extends(p, ())
    overrides = list(overrides)
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    if len(chain) == 1 and not overrides:
        return cfg, text
    head = ["# written by formation-jax: " + " extended by ".join(str(c) for c in chain)]
    head += [f"# --set {o}" for o in overrides]
    return cfg, "\n".join(head) + "\n" + dump_toml(cfg)


def _read_file(p: _FsPath) -> tuple[dict, str]:
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    text = p.read_text()
    return load_text(text, str(p)), text


def _resolve_extends(p: _FsPath, seen: tuple) -> tuple[dict, list, str]:
    """(merged dict, chain of files from the root parent to p, p's text)."""
    key = p.resolve()
    if key in seen:
        names = [str(s) for s in seen[seen.index(key):]] + [str(key)]
        raise ConfigError(f"extends forms a cycle ({' -> '.join(names)}); a config must not extend itself")
    cfg, text = _read_file(p)
    if "extends" not in cfg:
        return cfg, [p], text
    parent = cfg.pop("extends")
    if not isinstance(parent, str) or not parent.strip():
        raise ConfigError(f"{p}: extends = {parent!r} is not a file name; expected a path such as \"design1_case1.toml\"")
    pp = _FsPath(parent).expanduser()
    relative = not pp.is_absolute()
    if relative:
        pp = p.parent / pp
    if not pp.is_file():
        where = f"; a relative path is taken from the folder of {p.name}" if relative else ""
        raise ConfigError(f"{p}: extends = {parent!r} names no file ({pp} does not exist){where}")
    base, chain, _ = _resolve_extends(pp, seen + (key,))
    return merge_configs(base, cfg), chain + [p], text


def merge_configs(parent: dict, child: dict) -> dict:
    """The child's tables merged over the parent's, key by key and at every depth;
    any other value (a number, a string, a list, an array of tables) of the child
    replaces the parent's whole."""
    out = copy.deepcopy(parent)
    for k, v in child.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge_configs(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out
