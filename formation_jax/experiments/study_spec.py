"""The `[montecarlo]` section: what varies and how, validated at the edge; the draws.

    [montecarlo]
    n = 1000                    # default of --n
    seed = 1
    safety_distance = 20.0      # m; collision = min distance between two vessels below it
    worst = 5                   # K: keep the full trajectories of the K worst scenarios
    worst_metric = "min_distance"
    worst_figures = false       # also draw each worst run's own figures (formation-jax plot
                                # draws them later; the report shows all K in one figure)
    chunk = 64                  # scenarios per chunk file (resume granularity)
    width = 16                  # scenarios per device in one vmapped solve
    fault_time = "faults[1].start"   # the parameter binned in the report (default: the first *.start)
    compare_healthy = false     # also solve each scenario without its faults (NAME_healthy,
                                # NAME_vs_healthy columns; about twice the solve time)
    rare = "min_distance_after_fault < 10"   # also estimate this small probability by subset
                                # simulation (experiments.rare_study; --rare on the command line)
    rare_n = 1000               # samples per subset level (default n; a multiple of 10, <= n)

    [[montecarlo.vary]]
    path = "initial.eta"        # any config path (formation_jax.config.paths; indices 1-based)
    dist = "normal"             # uniform | loguniform | normal | choice
    mean = 0.0                  # normal: mean, std; uniform/loguniform: low, high;
    std = [5.0, 5.0, 0.1]       #   each a number or an array broadcast to the value's shape
    add = true                  # the draw is an offset added to the config's value
    # relative_to = "faults[1].start"   # the draw is added to that (sampled) value: a duration

    [[montecarlo.vary]]
    path = "faults[1].vessels"
    dist = "choice"
    values = [[1], [2], [3], []]   # which vessel fails, or none
    # weights = [1, 1, 1, 1]

Scenario i's values depend only on (seed, i): its generator is
numpy.random.default_rng(SeedSequence(seed, spawn_key=(i,))), and the items
are drawn in the order they are written. The section is ignored by `run`.
"""

from __future__ import annotations

import copy
import json
import math
import re
from dataclasses import dataclass, field

import numpy as np

from ..config import ConfigError, Section, parse_number
from ..config.paths import check_path, copy_tree, element_path, format_path, get_path, has_path, parse_path, set_path_in

DISTRIBUTIONS = ("uniform", "loguniform", "normal", "choice")


@dataclass(frozen=True)
class Item:
    """One varied config value."""

    path: str
    dist: str
    shape: tuple
    a: np.ndarray | None = None  # low (uniform, loguniform) or mean (normal)
    b: np.ndarray | None = None  # high or std
    values: tuple = ()  # choice
    weights: np.ndarray | None = None
    add: bool = False
    relative_to: str | None = None
    where: str = ""

    @property
    def columns(self) -> list[str]:
        """Table columns of this item: the path, or path[i,j] per element (1-based)."""
        if self.dist == "choice" or self.shape == ():
            return [self.path]
        return [element_path(self.path, idx) for idx in np.ndindex(*self.shape)]


@dataclass(frozen=True)
class Rare:
    """A rare event `metric < threshold` or `metric > threshold` (the [montecarlo] rare entry)."""

    metric: str
    op: str
    threshold: float

    @property
    def text(self) -> str:
        return f"{self.metric} {self.op} {self.threshold:g}"

    @property
    def sign(self) -> float:
        """The response of subset simulation is sign * metric, the event response < sign * threshold."""
        return 1.0 if self.op == "<" else -1.0


_RARE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*([<>])\s*([^<>=\s]+)\s*$")


def parse_rare(text, where: str, metrics) -> Rare:
    """'min_distance_after_fault < 10' -> Rare; one sentence naming `where` otherwise."""
    example = "e.g. 'min_distance_after_fault < 10'"
    if not isinstance(text, str):
        raise ConfigError(f"{where} = {text!r} must be a text METRIC < NUMBER or METRIC > NUMBER, {example}")
    m = _RARE.match(text)
    if m is None:
        raise ConfigError(f"{where} = {text!r} cannot be read; expected METRIC < NUMBER or METRIC > NUMBER, {example}")
    name, op, num = m.groups()
    try:
        thr = float(num)
    except ValueError:
        thr = float("nan")
    if not math.isfinite(thr):
        raise ConfigError(f"{where} = {text!r}: the threshold {num!r} is not a finite number; {example}")
    if name not in metrics:
        raise ConfigError(f"{where} = {text!r}: {name!r} is not a metric; expected one of {', '.join(metrics)}")
    return Rare(name, op, thr)


@dataclass(frozen=True)
class Study:
    seed: int
    n: int | None
    items: tuple
    safety_distance: float = 0.0
    worst: int = 5
    worst_metric: str = "min_distance"
    chunk: int = 64
    width: int = 16
    fault_time: str | None = None
    compare_healthy: bool = False
    worst_figures: bool = False
    extra: dict = field(default_factory=dict)
    rare: Rare | None = None
    rare_n: int | None = None  # samples per subset level (default n)

    @property
    def columns(self) -> list[str]:
        return [c for it in self.items for c in it.columns]

    @property
    def choice_columns(self) -> list[str]:
        return [it.path for it in self.items if it.dist == "choice"]


def _numeric(value, where) -> np.ndarray:
    """A config value (number, "pi" expression, nested list) as a float array."""
    if isinstance(value, list):
        return np.array([_numeric(v, f"{where}[{k + 1}]") for k, v in enumerate(value)], dtype=float)
    return np.asarray(parse_number(value, where))


def _param(sec: Section, key, shape, default=None):
    if not sec.has(key):
        if default is None:
            raise ConfigError(f"{sec.field(key)} is missing; it is required for dist = {sec.data.get('dist')!r}")
        return np.broadcast_to(np.asarray(default, float), shape)
    a = _numeric(sec.raw(key), sec.field(key))
    try:
        return np.broadcast_to(a, shape).astype(float)
    except ValueError:
        raise ConfigError(
            f"{sec.field(key)} has shape {a.shape}; expected a number or shape {shape} like the value at {sec.data.get('path')}"
        ) from None


def parse_item(sec: Section, cfg: dict) -> Item:
    # the sentence of --set for a path the config cannot have; a value the file leaves at its
    # default (faults[1].end) is settable, and the probe builds check the values
    path = format_path(check_path(cfg, sec.string("path")))
    dist = sec.string("dist", choices=DISTRIBUTIONS)
    add = sec.boolean("add", False)
    rel = format_path(parse_path(sec.string("relative_to"))) if sec.has("relative_to") else None
    exists = has_path(cfg, path)
    if not exists:
        if add:
            raise ConfigError(f"{sec.field('add')} = true but {path} is not in the config, so there is no value to add to")
    if rel is not None and add:
        raise ConfigError(f"{sec.field('relative_to')} and {sec.field('add')} are both given; use one")
    if dist == "choice":
        vals = sec.raw("values")
        if not isinstance(vals, list) or not vals:
            raise ConfigError(f"{sec.field('values')} must be a non-empty list of values to choose from")
        w = None
        if sec.has("weights"):
            w = _numeric(sec.raw("weights"), sec.field("weights"))
            if w.shape != (len(vals),) or np.any(w < 0) or w.sum() <= 0:
                raise ConfigError(f"{sec.field('weights')} must be {len(vals)} non-negative numbers, not all zero")
            w = w / w.sum()
        if add or rel is not None:
            raise ConfigError(f"{sec.field('dist')} = 'choice' takes the values as they are; drop add/relative_to")
        sec.finish()
        return Item(path, dist, (), values=tuple(vals), weights=w, where=sec.where)
    if exists:
        try:
            shape = _numeric(get_path(cfg, path), path).shape
        except ConfigError:
            raise ConfigError(f"{sec.field('path')} = {path!r} is not a number or an array of numbers in the config") from None
    else:
        keys = [k for k in ("low", "high", "mean", "std") if sec.has(k)]
        shape = np.broadcast_shapes(*[_numeric(sec.raw(k), sec.field(k)).shape for k in keys]) if keys else ()
    if dist in ("uniform", "loguniform"):
        lo, hi = _param(sec, "low", shape), _param(sec, "high", shape)
        if np.any(lo > hi):
            k = np.unravel_index(np.argmax(lo > hi), shape) if shape else ()
            raise ConfigError(
                f"{sec.where} ({path}{list(k) if k else ''}): low = {lo[k]:g} is above high = {hi[k]:g}; expected low <= high"
            )
        if dist == "loguniform" and np.any(lo <= 0):
            raise ConfigError(f"{sec.field('low')} = {lo.min():g}: dist = 'loguniform' needs low > 0")
        a, b = lo, hi
    else:
        a, b = _param(sec, "mean", shape, 0.0 if (add or rel) else None), _param(sec, "std", shape)
        if np.any(b < 0):
            raise ConfigError(f"{sec.field('std')} = {b.min():g} must be >= 0")
    sec.finish()
    return Item(path, dist, tuple(shape), a=a, b=b, add=add, relative_to=rel, where=sec.where)


def parse_study(cfg: dict, n: int | None = None, seed: int | None = None, require_items: bool = True,
                rare: str | None = None, rare_n: int | None = None) -> Study:
    """Validate the [montecarlo] section of a parsed config (paths exist, bounds, distributions).

    The builder-level checks of the varied values (a vessel that does not exist, a gain
    that must be positive) are made by `check_study`, which builds probe scenarios."""
    if "montecarlo" not in cfg:
        raise ConfigError("the config has no [montecarlo] section; add one with [[montecarlo.vary]] tables (docs/montecarlo.md)")
    sec = Section(cfg["montecarlo"], "montecarlo")
    base = {k: v for k, v in cfg.items() if k != "montecarlo"}
    n_cfg = sec.number("n", None, integer=True) if sec.has("n") else None
    for v, where in ((n_cfg, "montecarlo.n"), (n, "--n")):
        if v is not None and (not isinstance(v, int) or isinstance(v, bool) or v <= 0):
            raise ConfigError(f"{where}: n = {v!r} must be a positive whole number of scenarios")
    if n is None:
        n = n_cfg
    seed_v = sec.number("seed", 0, integer=True, nonneg=True)
    if seed is not None:
        if not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"seed = {seed!r} must be a non-negative whole number")
        seed_v = seed
    items = []
    seen = set()
    for it_sec in sec.sections("vary"):
        it = parse_item(it_sec, base)
        if it.path in seen:
            raise ConfigError(f"{it_sec.field('path')} = {it.path!r} is varied twice; give each path once")
        if it.relative_to is not None and it.relative_to not in seen and not has_path(base, it.relative_to):
            raise ConfigError(f"{it_sec.field('relative_to')} = {it.relative_to!r} is neither in the config nor varied before it")
        seen.add(it.path)
        items.append(it)
    if require_items and not items:
        raise ConfigError("montecarlo.vary is empty; add [[montecarlo.vary]] tables saying what varies")
    sd = sec.number("safety_distance", 0.0, nonneg=True)
    worst = sec.number("worst", 5, integer=True, nonneg=True)
    wm = sec.string("worst_metric", "min_distance")
    chunk = sec.number("chunk", 64, integer=True, lo=1)
    width = sec.number("width", 16, integer=True, lo=1)
    ft = format_path(parse_path(sec.string("fault_time"))) if sec.has("fault_time") else None
    if ft is not None and ft not in seen:
        raise ConfigError(f"montecarlo.fault_time = {ft!r} is not one of the varied paths ({', '.join(sorted(seen))})")
    if ft is None:
        ft = next((it.path for it in items if it.path.startswith("faults") and it.path.endswith("start") and it.dist != "choice"), None)
    healthy = sec.boolean("compare_healthy", False)
    worst_figures = sec.boolean("worst_figures", False)
    rare_spec, rare_size = _parse_rare_entries(sec, healthy, rare, rare_n)
    sec.finish()
    return Study(seed_v, n, tuple(items), sd, worst, wm, chunk, width, ft, healthy, worst_figures=worst_figures,
                 rare=rare_spec, rare_n=rare_size)


def _parse_rare_entries(sec: Section, healthy: bool, rare, rare_n):
    """(Rare | None, samples per level | None) of montecarlo.rare / rare_n or --rare / --rare-n."""
    from ..metrics import table as metric_table

    in_file = sec.raw("rare") if sec.has("rare") else None  # read (so known) even when --rare replaces it
    text, where = (rare, "--rare") if rare is not None else (in_file, "montecarlo.rare")
    size_where = "--rare-n" if rare_n is not None else "montecarlo.rare_n"
    n_file = sec.number("rare_n", None, integer=True) if sec.has("rare_n") else None
    rare_n = n_file if rare_n is None else rare_n
    if text is None:
        if rare_n is not None:
            raise ConfigError(f"{size_where} = {rare_n} is given without a rare event; add --rare 'METRIC < NUMBER' "
                              "(or montecarlo.rare)")
        return None, None
    spec = parse_rare(text, where, metric_table.columns(healthy))
    if rare_n is not None and (not isinstance(rare_n, int) or isinstance(rare_n, bool) or rare_n < 20 or rare_n % 10):
        raise ConfigError(f"{size_where} = {rare_n!r} samples per subset level must be a whole multiple of 10, at least 20 "
                          "(p0 = 0.1 of them seed the next level's chains)")
    return spec, rare_n


# -------------------------------------------------------------------- draws
def rng_for(seed: int, i: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(i),)))


def _draw(it: Item, rng):
    if it.dist == "choice":
        k = int(rng.choice(len(it.values), p=it.weights))
        return copy.deepcopy(it.values[k])
    if it.dist == "uniform":
        return rng.uniform(it.a, it.b, it.shape)
    if it.dist == "loguniform":
        return np.exp(rng.uniform(np.log(it.a), np.log(it.b), it.shape))
    return rng.normal(it.a, it.b, it.shape)


def draw(study: Study, i: int) -> dict:
    """Scenario i's raw draws {path: value} (a function of (seed, i) only)."""
    rng = rng_for(study.seed, i)
    return {it.path: _draw(it, rng) for it in study.items}


def apply(study: Study, cfg: dict, draws: dict) -> tuple[dict, dict]:
    """(config of the scenario, {path: value as set}) for one scenario's draws."""
    out = copy_tree({k: v for k, v in cfg.items() if k != "montecarlo"})
    applied = {}
    for it in study.items:
        v = draws[it.path]
        if it.dist != "choice":
            v = np.asarray(v, float)
            if it.add:
                v = _numeric(get_path(out, it.path), it.path) + v
            elif it.relative_to is not None:
                v = _numeric(get_path(out, it.relative_to), it.relative_to) + v
            v = v.tolist() if v.ndim else float(v)
        out = set_path_in(out, it.path, v)
        applied[it.path] = v
    return out, applied


def row_values(study: Study, applied: dict) -> dict:
    """{column: scalar} of one scenario's applied values (choices as their JSON text)."""
    out = {}
    for it in study.items:
        v = applied[it.path]
        if it.dist == "choice":
            out[it.path] = json.dumps(v)
        else:
            flat = np.ravel(np.asarray(v, float))
            out.update(zip(it.columns, flat.tolist()))
    return out


def probe_configs(study: Study, cfg: dict):
    """Configs at the edges of every item (low/high, mean +- 2 std, each choice), the
    others at their scenario-0 draw: built by check_study before anything is solved."""
    d0 = draw(study, 0)
    for it in study.items:
        if it.dist == "choice":
            cands = list(it.values)
        elif it.dist == "normal":
            cands = [it.a, it.a - 2 * it.b, it.a + 2 * it.b]
        else:
            cands = [it.a, it.b]
        for c in cands:
            d = dict(d0)
            d[it.path] = copy.deepcopy(c)
            conf, applied = apply(study, cfg, d)
            yield it, applied[it.path], conf


def item_where(it: Item) -> str:
    return f"{it.where} ({format_path(parse_path(it.path))})"
