"""Configs: TOML -> typed objects. Every check of user input lives here (or in
the per-design builders of `formation_jax.cases`, which use these helpers).

A bad input raises `ConfigError` with one sentence that names the field, the
value and what would be valid. Nothing here touches JAX tracing: configs are
validated once, at the edge, in NumPy.

Numbers may be written as TOML numbers or as strings with pi, e.g.
"-7pi/30", "-7*pi/30", "5*pi/8", "1e-3".
"""

from __future__ import annotations

import ast
import contextvars
import copy
import math
import operator
import re
import tomllib
from pathlib import Path as _FsPath

import numpy as np

_MISSING = object()
# While `with_defaults` validates a config, Section.raw logs here every default it hands out.
_DEFAULTS_LOG: contextvars.ContextVar = contextvars.ContextVar("formation_jax_defaults_log", default=None)


class ConfigError(ValueError):
    """A config or API argument that is not valid; the message is one sentence."""


class UnknownPathError(ConfigError):
    """A config path or key that leads nowhere (an unknown key, an index out of range)."""


# ----------------------------------------------------------------- numbers
_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}


def _eval_expr(node):
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id == "pi":
        return math.pi
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _eval_expr(node.operand)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return _BINOPS[type(node.op)](_eval_expr(node.left), _eval_expr(node.right))
    raise ValueError


def parse_number(value, field: str) -> float:
    """A finite float from a TOML number or a string such as "-7pi/30"."""
    if isinstance(value, bool):
        raise ConfigError(f"{field} = {value!r} is a boolean; expected a number")
    if isinstance(value, (int, float)):
        x = float(value)
    elif isinstance(value, str):
        text = value.strip().replace("π", "pi")
        # "7pi" -> "7*pi"
        text = re.sub(r"(\d)\s*pi", r"\1*pi", text)
        try:
            x = _eval_expr(ast.parse(text, mode="eval").body)
        except (SyntaxError, ValueError, ZeroDivisionError):
            raise ConfigError(
                f"{field} = {value!r} is not a number; write a number or an expression of pi such as \"-7pi/30\""
            ) from None
    else:
        raise ConfigError(f"{field} = {value!r} is not a number")
    if not math.isfinite(x):
        raise ConfigError(f"{field} = {value!r} is not finite; expected a finite number")
    return x


def parse_array(value, field: str) -> np.ndarray:
    """A float array from a number, a pi expression or nested lists of them (rectangular)."""
    if isinstance(value, (list, tuple)):
        items = [parse_array(v, f"{field}[{k + 1}]") for k, v in enumerate(value)]
        shapes = {it.shape for it in items}
        if len(shapes) > 1:
            raise ConfigError(f"{field} is a ragged array (rows of different lengths); expected a rectangular array")
        return np.array(items, dtype=float) if items else np.zeros((0,))
    return np.asarray(parse_number(value, field))


def _shape_str(shape):
    return "(" + ", ".join(str(s) for s in shape) + ")"


# ------------------------------------------------------------ matrix checks
# The conditions themselves live in checks.py (shared with the designs' own checks).
def _raise(problem, field):
    if problem:
        raise ConfigError(f"{field} {problem}")


def check_symmetric(M, field):
    from .checks import symmetric_problem

    _raise(symmetric_problem(M), field)


def check_spd(M, field, what="symmetric positive definite"):
    from .checks import definite_problem

    _raise(definite_problem(M, what), field)


def check_psd(M, field):
    from .checks import semidefinite_problem

    _raise(semidefinite_problem(M), field)


def check_hurwitz(A, field):
    from .checks import hurwitz_problem

    _raise(hurwitz_problem(A), field)


def lyapunov_P(A, Q):
    """P solving P A + A^T P = -Q (gains.lyapunov_solve)."""
    from .gains import lyapunov_solve

    return lyapunov_solve(np.asarray(A, float), np.asarray(Q, float))


# ------------------------------------------------------------------ Section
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
            from .gains import matrix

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


# ---------------------------------------------------------------- loading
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
    `overrides` are strings "key.path=value" (see `configpath.parse_override`)."""
    from .configpath import apply_overrides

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


# ------------------------------------------------------------- defaults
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


# ------------------------------------------------------------ TOML writer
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


# ------------------------------------------------------- common builders
def build_vessels(sec: Section, r_default=None):
    """[vessels]: count, and either preset = "waterfall" or [[vessels.model]] tables
    (one for all vessels or one per vessel) with preset or M, D_L, D_u, D_v, D_r."""
    from . import vessel as vm

    r = sec.number("count", integer=True, lo=1) if r_default is None else r_default
    preset = sec.string("preset", "waterfall", choices=tuple(vm.PRESETS))
    models = sec.sections("model")
    if models and len(models) not in (1, r):
        raise ConfigError(f"{sec.field('model')} has {len(models)} entries; expected 1 (for all vessels) or {r}")
    out = []
    for k in range(r):
        if not models:
            out.append(vm.PRESETS[preset]())
            continue
        m = models[k if len(models) == r else 0]
        base = vm.WATERFALL_MATRICES if m.string("preset", "waterfall", choices=tuple(vm.PRESETS)) else None
        mats = {}
        for name in ("M", "D_L", "D_u", "D_v", "D_r"):
            mats[name] = m.matrix(name, 3, base[name])
        check_spd(mats["M"], m.field("M"), "symmetric positive definite mass")
        for name in ("D_L", "D_u", "D_v", "D_r"):
            if not np.all(np.isfinite(mats[name])):
                raise ConfigError(f"{m.field(name)} has non-finite entries")
        DL = mats["D_L"]
        if np.linalg.eigvalsh(0.5 * (DL + DL.T)).min() <= 0:
            raise ConfigError(f"{m.field('D_L')} is not positive definite; (2.7) needs q^T D q > 0 for every q != 0")
        m.finish()
        out.append(vm.Vessel(**{k2: np.asarray(v) for k2, v in mats.items()}))
    sec.finish()
    return out


def build_path(sec: Section):
    from . import paths as pm

    kind = sec.string("kind", choices=("ellipse", "circle", "sine", "line"))
    if kind == "ellipse":
        path = pm.Ellipse(
            R1=sec.number("R1", positive=True),
            R2=sec.number("R2", positive=True),
            k=sec.number("k"),
            center=tuple(sec.array("center", (2,), [0.0, 0.0]).tolist()),
        )
    elif kind == "circle":
        path = pm.Circle(R=sec.number("R", positive=True), k=sec.number("k"), center=tuple(sec.array("center", (2,), [0.0, 0.0]).tolist()))
    elif kind == "sine":
        path = pm.SineWave(
            amplitude=sec.number("amplitude"),
            wavelength=sec.number("wavelength", positive=True),
            offset=tuple(sec.array("offset", (2,), [0.0, 0.0]).tolist()),
        )
    else:
        start = sec.array("start", (2,), [0.0, 0.0])
        direction = sec.array("direction", (2,))
        if np.linalg.norm(direction) == 0:
            raise ConfigError(f"{sec.field('direction')} = [0, 0]; a straight line needs a nonzero direction")
        path = pm.StraightLine(start=tuple(start.tolist()), direction=tuple(direction.tolist()))
    if kind in ("ellipse", "circle") and path.k == 0:
        raise ConfigError(f"{sec.field('k')} = 0 makes the path a single point; expected a nonzero k")
    sec.finish()
    try:
        pm.check_regular(path, name=sec.where)
    except pm.PathError as e:
        raise ConfigError(str(e)) from None
    return path


def build_schedule(sec: Section, key: str, shape, steps_key: str, default_order: int, default_bandwidth: float):
    """A signal with an initial value `key` and [[steps_key]] tables (time, value, bandwidth, order)."""
    from . import schedules as sm

    initial = sec.array(key, shape) if shape else np.asarray(sec.number(key))
    changes = []
    orders = set()
    for st in sec.sections(steps_key):
        t = st.number("time", nonneg=True)
        value = st.array(key, shape) if shape else np.asarray(st.number(key))
        bw = st.number("bandwidth", default_bandwidth, positive=True)
        orders.add(st.number("filter_order", default_order, integer=True, lo=1, hi=4))
        st.finish()
        changes.append((t, value, bw))
    if len(orders) > 1:
        raise ConfigError(f"{sec.field(steps_key)} mixes filter orders {sorted(orders)}; use one order per signal")
    order = orders.pop() if orders else default_order
    return sm.steps(initial, changes, order=order)


def build_activation(value, field: str, allow_floor: bool = True):
    """{kind = "exp", rate = 2.5[, floor = 0]} -> exp(-rate s) (3.64); {kind = "one"} -> 1."""
    from . import activation as am

    sec = Section(value, field) if isinstance(value, dict) else None
    if sec is None:
        raise ConfigError(f"{field} must be a table such as {{kind = \"exp\", rate = 2.5}} or {{kind = \"one\"}}")
    kind = sec.string("kind", choices=("exp", "one"))
    if kind == "one":
        sec.finish()
        return am.One()
    rate = sec.number("rate", positive=True)
    floor = sec.number("floor", 0.0, lo=0.0, hi=1.0) if allow_floor else 0.0
    if floor >= 1.0:
        raise ConfigError(f"{sec.field('floor')} = {floor} must be < 1 so that the function decreases")
    sec.finish()
    return am.Exponential(rate=rate, floor=floor)


def build_potential(value, field: str):
    """{kind = "quadratic", a, b} (3.62) or {kind = "quartic", a, b, a4, b4} (3.63)."""
    from . import activation as am

    if not isinstance(value, dict):
        raise ConfigError(f"{field} must be a table such as {{kind = \"quadratic\", a = 3000, b = 6e5}}")
    sec = Section(value, field)
    kind = sec.string("kind", choices=("quadratic", "quartic"))
    a, b = sec.number("a", positive=True), sec.number("b", positive=True)
    if kind == "quartic":
        pot = am.QuarticPotential(a, b, sec.number("a4", positive=True), sec.number("b4", positive=True))
    else:
        pot = am.QuadraticPotential(a, b)
    sec.finish()
    return pot


def build_graph(sec: Section, r: int):
    """[graph]: edges = [[m, n], ...] (1-based, m positive end), leader = j* (1-based)."""
    from .graph import GraphError, check_assumption1, incidence_matrix

    raw = sec.raw("edges")
    f = sec.field("edges")
    if not isinstance(raw, list) or not all(isinstance(e, list) and len(e) == 2 for e in raw):
        raise ConfigError(f"{f} must be a list of [m, n] vessel pairs, e.g. [[1, 2], [1, 3]]")
    edges = []
    for e in raw:
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in e):
            raise ConfigError(f"{f} entry {e!r} must hold two whole vessel numbers")
        edges.append((e[0], e[1]))
    try:
        check_assumption1(edges, r, field=f)
    except GraphError as err:
        raise ConfigError(str(err)) from None
    leader = sec.raw("leader", 1)
    if not isinstance(leader, int) or isinstance(leader, bool) or not 1 <= leader <= r:
        raise ConfigError(f"{sec.field('leader')} = {leader!r} is not a vessel; expected a number from 1 to {r}")
    sec.finish()
    return incidence_matrix(edges, r), leader - 1


def build_simulation(sec: Section, default_solver: str):
    """[simulation]: t_final, dt_save, solver, rtol, atol, max_steps, dt0, fixed_step, ..."""
    from .simulate import IMPLICIT_SOLVERS, ROOT_FINDER_KEYS, ROOT_FINDERS, ROSENBROCK_SOLVERS, SOLVERS, SolverSettings

    t0 = sec.number("t_start", 0.0)
    t1 = sec.number("t_final", positive=True)
    if t1 <= t0:
        raise ConfigError(f"{sec.field('t_final')} = {t1} must be after simulation.t_start = {t0}")
    dt = sec.number("dt_save", 1.0, positive=True)
    n = int(round((t1 - t0) / dt)) + 1
    if n > 2_000_000:
        raise ConfigError(f"{sec.field('dt_save')} = {dt} gives {n} output times; expected at most 2,000,000")
    solver = sec.string("solver", default_solver, choices=SOLVERS)
    if solver in ROSENBROCK_SOLVERS:
        for key in ROOT_FINDER_KEYS:
            if sec.has(key):
                raise ConfigError(
                    f"{sec.field(key)} = {sec.raw(key)!r} is set, but {sec.field('solver')} = {solver!r} is a "
                    f"Rosenbrock solver without a root finder; remove {key} or choose one of "
                    f"{', '.join(repr(s) for s in IMPLICIT_SOLVERS)}")
    kw = dict(
        solver=solver,
        rtol=sec.number("rtol", 1e-8, positive=True),
        atol=sec.number("atol", 1e-8, positive=True),
        max_steps=sec.number("max_steps", 200_000, integer=True, lo=1),
        dt0=sec.number("dt0", None, positive=True) if sec.has("dt0") else None,
        fixed_step=sec.number("fixed_step", None, positive=True) if sec.has("fixed_step") else None,
    )
    for key in ("newton_rtol", "newton_atol", "pcoeff", "icoeff", "dtmax"):
        if sec.has(key):
            kw[key] = sec.number(key, nonneg=True)
    if sec.has("root_finder"):
        kw["root_finder"] = sec.string("root_finder", choices=ROOT_FINDERS)
    if sec.has("root_find_max_steps"):
        kw["root_find_max_steps"] = sec.number("root_find_max_steps", integer=True, lo=1)
    sec.finish()
    ts = np.linspace(t0, t1, n)
    return ts, SolverSettings(**kw)


def gain_matrix(sec: Section, key: str, n: int, kind: str, default=_MISSING):
    """A gain matrix checked as kind in {"spd", "psd", "hurwitz", None}."""
    M = sec.matrix(key, n, default)
    if M is None:
        return None
    if not np.all(np.isfinite(M)):
        raise ConfigError(f"{sec.field(key)} has non-finite entries")
    if kind == "spd":
        check_spd(M, sec.field(key))
    elif kind == "psd":
        check_psd(M, sec.field(key))
    elif kind == "hurwitz":
        check_hurwitz(M, sec.field(key))
    return M


def per_vessel_matrix(sec: Section, key: str, r: int, kind="spd"):
    """A 3x3 gain for every vessel: one matrix/diagonal for all, or a list of r of them."""
    v = sec.raw(key)
    f = sec.field(key)
    from .gains import per_vessel

    a = parse_array(v, f)
    if a.shape not in ((3,), (3, 3), (r, 3), (r, 3, 3)):
        raise ConfigError(
            f"{f} has shape {_shape_str(a.shape)}; expected a diagonal (3 numbers), a 3x3 matrix, or one of those per vessel ({r} of them)"
        )
    mats = np.array(per_vessel(a, r))
    if kind == "spd":
        one_for_all = a.shape in ((3,), (3, 3))
        for k, M in enumerate(mats[:1] if one_for_all else mats):
            check_spd(M, f if one_for_all else f"{f}[{k + 1}]")
    return mats


def check_lyapunov_pair(A, P, fieldP):
    """P = P^T > 0 with P A + A^T P = -Q, Q > 0 (Sec. 3.2.3.2)."""
    from .gains import lyapunov_Q

    check_spd(P, fieldP)
    Q = lyapunov_Q(A, P)
    ev = np.linalg.eigvalsh(0.5 * (Q + Q.T))
    if ev.min() <= 0:
        raise ConfigError(
            f"{fieldP}: Q = -(P A + A^T P) has eigenvalue {ev.min():.3g}; expected P with P A + A^T P negative definite"
        )


def block_diagonal_gain(sec: Section, key: str, n_blocks: int, what: str):
    """A PSD weight over n_blocks 3-vectors: the 3x3 block L0 (3 numbers or 3x3),
    repeated as diag(L0, ..., L0), or the full (3n)x(3n) matrix (or its diagonal)."""
    f = sec.field(key)
    from .gains import block_diagonal, matrix

    a = parse_array(sec.raw(key), f)
    n = 3 * n_blocks
    if a.shape in ((3,), (3, 3), (n,), (n, n)):
        check_psd(matrix(a), f)  # the block L0, or the full matrix
        return block_diagonal(a, n_blocks)
    raise ConfigError(
        f"{f} has shape {_shape_str(a.shape)}; expected the 3x3 block L0 (3 numbers or 3x3) "
        f"repeated for each of the {n_blocks} {what}, or the full {n}x{n} matrix"
    )


def report_options(sec: Section | None, defaults: dict) -> dict:
    """[report]: edge options of the metrics (thresholds, windows), each optional.
    Every design has `safety_distance` (m, default 10): the collision flag of the
    safety metrics (metrics.summarize)."""
    defaults = {"safety_distance": 10.0, **defaults}
    out = dict(defaults)
    if sec is None:
        return out
    for key, value in defaults.items():
        if isinstance(value, (list, tuple)):
            out[key] = sec.array(key, (len(value),), list(value)).tolist()
        elif key.endswith("threshold"):
            out[key] = sec.number(key, value, positive=True)
        else:
            out[key] = sec.number(key, value, nonneg=True)
    sec.finish()
    return out


def build_disturbance(sec: Section | None) -> np.ndarray:
    """[disturbance]: b = (b_N, b_E, b_psi), the constant Earth-frame disturbance of (2.9); default 0."""
    if sec is None:
        return np.zeros(3)
    b = sec.array("b", (3,))
    sec.finish()
    return b
