"""The worst case of a scenario space: a population search with gradient refinement
(docs/worst_case.md).

    res = search(space, objective, budget=1000, seed=1, maximize=False, gradient=None)
    res.x, res.combo, res.value, res.solves, res.history

`objective(X, combos) -> values` evaluates a whole population at once: X (n, d) points of
the search box [0,1]^d of a `space.Space` (x: uniform/loguniform over their range, normal
within +- K std), combos[i] the category indices of point i; NaN marks a point without a
value (a failed solve, a builder-rejected point, an after-fault metric without a fault),
ranked last. `EngineObjective` is the real one: the points become scenarios through
Space.source (study_spec.apply and the validated builder, as `montecarlo`) and are solved
by runner.compute on the study's batch.Engine, one vmapped batch per population.

The search, per combination of the categories (every choice entry enumerated):

1. generation 0: a Latin hypercube of `popsize` points over the box;
2. CMA-ES (Hansen, "The CMA Evolution Strategy: A Tutorial", 2016: rank-mu and rank-one
   updates, cumulative step-size adaptation) from the best point of generation 0 with
   sigma_0 = 0.25 of the box; the box is kept by evaluating the clipped points (and updating
   with them). Half of the search budget is shared equally by the combinations, the
   other half goes to the combination with the best value after that. A combination
   whose whole generation 0 has no value (e.g. `[]`, no failing vessel, for an after-fault
   metric) is dropped and its share goes to the others.
3. refinement with gradients of the smooth metric where one exists (`SMOOTH`:
   min_distance_after_fault_smooth for min_distance_after_fault*, min_distance_smooth for the
   other min_distance*, peak_formation_error_smooth for
   peak_formation_error*): at the best point, the gradient in the box coordinates
   (forward mode through the solve, `EngineGradient`), then a line search along the
   projected steepest-descent direction at `popsize` step lengths 0.2 * 2^-j of the box
   (clipped into it), evaluated on the hard metric as one batch; the best of them is taken
   if it improves the hard metric, otherwise refinement stops. Coordinates the gradient
   cannot see (the start of a hard fault, whose switch is not differentiable) are held.
   `refine_share` of the budget is set aside for it; what refinement leaves unused goes
   back to CMA-ES on the best combination.

The budget counts solves: each point of the hard metric is one solve; a forward-mode
gradient over d' coordinates counts 1 + d' solves (its primal and one tangent per
coordinate, each integrated over the same steps as the primal). The search never uses more
than the budget. Everything is deterministic by `seed` (NumPy generators of
SeedSequence(seed, spawn_key=(combination,)); the solves themselves are deterministic).

No part of CMA-ES comes from a library: evosax (the JAX one) would add some forty packages
(flax, orbax, tensorstore, gcsfs, ...) to the environment, and its JAX ask/tell would gain
nothing here, where a population is built on the host by the config builder anyway.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..config import ConfigError
from ..metrics import table as metric_table

# checked in this order (the first prefix that matches)
SMOOTH = {"min_distance_after_fault": "min_distance_after_fault_smooth", "min_distance": "min_distance_smooth",
          "peak_formation_error": "peak_formation_error_smooth"}
SIGMA0 = 0.25  # initial CMA-ES step size, as a fraction of the box
STEP0 = 0.2  # the longest step of the gradient line search, as a fraction of the box


def smooth_metric_for(metric: str) -> str | None:
    """The differentiable metric that refines `metric` (None: no gradient refinement)."""
    if metric.endswith("_healthy"):
        return None  # a difference from (or the value of) the healthy twin: no smooth counterpart
    for prefix, smooth in SMOOTH.items():
        if metric.startswith(prefix):
            return smooth
    return None


def default_popsize(d: int, block: int = 1) -> int:
    """Hansen's 4 + 3 ln d, raised to a whole number of engine blocks (a population is one
    batch: lanes left empty would be solved anyway as padding)."""
    lam = 4 + int(3 * math.log(max(d, 1)))
    return max(lam, block * max(1, -(-lam // block)))


# ------------------------------------------------------------------ CMA-ES
class CMAES:
    """CMA-ES over the box [0,1]^d (module docstring); ask() -> (popsize, d), tell(X, f)."""

    def __init__(self, d: int, popsize: int, rng: np.random.Generator, mean, sigma: float = SIGMA0):
        self.d, self.lam, self.rng = int(d), int(popsize), rng
        self.mu = self.lam // 2
        w = np.log(self.mu + 0.5) - np.log(np.arange(1, self.mu + 1))
        self.w = w / w.sum()
        self.mueff = 1.0 / np.sum(self.w**2)
        n, me = self.d, self.mueff
        self.cs = (me + 2) / (n + me + 5)
        self.ds = 1 + 2 * max(0.0, math.sqrt((me - 1) / (n + 1)) - 1) + self.cs
        self.cc = (4 + me / n) / (n + 4 + 2 * me / n)
        self.c1 = 2 / ((n + 1.3) ** 2 + me)
        self.cmu = min(1 - self.c1, 2 * (me - 2 + 1 / me) / ((n + 2) ** 2 + me))
        self.chi = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
        self.m = np.clip(np.asarray(mean, float), 0, 1)
        self.sigma = float(sigma)
        self.C = np.eye(n)
        self.B, self.D = np.eye(n), np.ones(n)
        self.ps, self.pc = np.zeros(n), np.zeros(n)
        self.g = 0

    def ask(self, k: int | None = None) -> np.ndarray:
        z = self.rng.standard_normal((self.lam if k is None else k, self.d))
        return np.clip(self.m + self.sigma * (z * self.D) @ self.B.T, 0.0, 1.0)

    def tell(self, X, f) -> None:
        """Update from a full population X and its values f (smaller is better; NaN last)."""
        f = np.where(np.isnan(f), np.inf, np.asarray(f, float))
        order = np.argsort(f, kind="stable")[: self.mu]
        Y = (np.asarray(X)[order] - self.m) / self.sigma
        yw = self.w @ Y
        self.m = np.clip(self.m + self.sigma * yw, 0.0, 1.0)
        Cinv_half = self.B @ np.diag(1 / self.D) @ self.B.T
        self.ps = (1 - self.cs) * self.ps + math.sqrt(self.cs * (2 - self.cs) * self.mueff) * Cinv_half @ yw
        self.g += 1
        hs = np.linalg.norm(self.ps) / math.sqrt(1 - (1 - self.cs) ** (2 * self.g)) < (1.4 + 2 / (self.d + 1)) * self.chi
        self.pc = (1 - self.cc) * self.pc + hs * math.sqrt(self.cc * (2 - self.cc) * self.mueff) * yw
        rank_mu = (Y.T * self.w) @ Y
        self.C = ((1 - self.c1 - self.cmu) * self.C + self.c1 * (np.outer(self.pc, self.pc)
                  + (1 - hs) * self.cc * (2 - self.cc) * self.C) + self.cmu * rank_mu)
        self.sigma = min(self.sigma * math.exp(self.cs / self.ds * (np.linalg.norm(self.ps) / self.chi - 1)), 1.0)
        self.C = 0.5 * (self.C + self.C.T)
        ev, self.B = np.linalg.eigh(self.C)
        self.D = np.sqrt(np.maximum(ev, 1e-20))


# ------------------------------------------------------------------ the search
@dataclass
class SearchResult:
    x: np.ndarray  # the worst point in the box (d,)
    combo: tuple  # its category indices
    value: float  # the hard metric there
    solves: int
    budget: int
    maximize: bool
    history: list  # one row per batch: phase, combo, generation, solves, batch_best, best
    evaluations: list  # (phase, generation, X, combos, values) per batch
    refinement: dict = field(default_factory=dict)
    dropped: list = field(default_factory=list)  # combinations without a value in generation 0


class _Tracker:
    def __init__(self, objective, sign, budget, on_batch):
        self.objective, self.sign, self.budget, self.on_batch = objective, sign, budget, on_batch
        self.solves = 0
        self.best = (np.inf, None, None)  # (signed value, x, combo)
        self.history, self.evaluations = [], []

    @property
    def left(self) -> int:
        return self.budget - self.solves

    def evaluate(self, X, combos, phase, generation, label=""):
        X = np.atleast_2d(np.asarray(X, float))
        vals = np.asarray(self.objective(X, combos), float).reshape(-1)
        self.solves += len(X)
        self._record(X, combos, vals, phase, generation, label)
        return vals

    def spend(self, k: int, phase: str, generation: int, label: str = "") -> None:
        """Solves of a gradient: counted, and a row of the history without new points."""
        self.solves += int(k)
        best = float(self.sign * self.best[0]) if np.isfinite(self.best[0]) else float("nan")
        row = {"phase": phase, "combination": label, "generation": int(generation), "solves": self.solves,
               "batch_size": int(k), "batch_best": float("nan"), "best": best}
        self.history.append(row)
        if self.on_batch is not None:
            self.on_batch(row)

    def _record(self, X, combos, vals, phase, generation, label):
        s = self.sign * np.where(np.isnan(vals), np.nan, vals)
        if np.any(~np.isnan(s)):
            j = int(np.nanargmin(s))
            if s[j] < self.best[0]:
                self.best = (float(s[j]), X[j].copy(), tuple(combos[j]))
        batch_best = float(self.sign * np.nanmin(s)) if np.any(~np.isnan(s)) else float("nan")
        best = float(self.sign * self.best[0]) if np.isfinite(self.best[0]) else float("nan")
        row = {"phase": phase, "combination": label, "generation": int(generation), "solves": self.solves,
               "batch_size": len(X), "batch_best": batch_best, "best": best}
        self.history.append(row)
        self.evaluations.append((phase, int(generation), X, [tuple(c) for c in combos], vals))
        if self.on_batch is not None:
            self.on_batch(row)


def search(space, objective: Callable, budget: int, seed: int = 0, maximize: bool = False, gradient=None,
           popsize: int | None = None, refine_share: float = 0.2, on_batch=None) -> SearchResult:
    """The worst point of `space` by `objective` within `budget` solves (module docstring).

    gradient: None (no refinement) or an object with `cost(x, combo)` (the solves one
    gradient counts) and `gradient(x, combo) -> g`, the gradient of the smooth metric in
    the box coordinates at x (0 where a coordinate is not differentiable)."""
    if not isinstance(budget, int) or isinstance(budget, bool) or budget <= 0:
        raise ConfigError(f"--budget {budget!r} must be a positive whole number of solves")
    d = space.d
    if d == 0:
        raise ConfigError("the [montecarlo] section varies nothing continuous (only choices or fixed values); "
                          "the worst case of a finite set of choices is a Monte Carlo study or a sweep over them")
    lam = int(popsize or default_popsize(d))
    sign = -1.0 if maximize else 1.0
    T = _Tracker(objective, sign, budget, on_batch)
    combos = space.combos()
    labels = {c: space.describe_combo(c) for c in combos}
    reserve = int(round(refine_share * budget)) if gradient is not None else 0
    search_budget = budget - reserve

    # generation 0 of every combination, then CMA-ES from its best point
    from scipy.stats import qmc

    rngs = {c: np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(k,))) for k, c in enumerate(combos)}
    state, dropped = {}, []
    n0 = max(2, min(lam, search_budget // max(len(combos), 1)))
    for c in combos:
        if T.left <= reserve:
            break
        k = min(n0, T.left - reserve)
        X = qmc.LatinHypercube(d, seed=rngs[c]).random(k)
        v = T.evaluate(X, [c] * k, "initial", 0, labels[c])
        if np.all(np.isnan(v)):
            dropped.append(c)  # the metric has no value anywhere here
            continue
        s = sign * np.where(np.isnan(v), np.inf, v)
        state[c] = {"es": CMAES(d, lam, rngs[c], X[int(np.argmin(s))]), "best": float(np.min(s)), "gen": 0}

    def generation(c, limit):
        st = state[c]
        k = min(lam, limit)
        if k <= 0:
            return
        X = st["es"].ask(k)
        st["gen"] += 1
        v = T.evaluate(X, [c] * k, "cmaes", st["gen"], labels[c])
        if k == lam:
            st["es"].tell(X, sign * v)
        s = sign * np.where(np.isnan(v), np.inf, v)
        st["best"] = min(st["best"], float(np.min(s)))

    # half of the search budget shared by the combinations, round robin
    shared_until = T.solves + (search_budget - T.solves) // 2
    while state and T.solves < shared_until:
        for c in list(state):
            generation(c, min(lam, shared_until - T.solves))
            if T.solves >= shared_until:
                break

    def continue_best():
        if not state:
            return
        c = min(state, key=lambda k: state[k]["best"])
        while T.left - reserve > 0:
            generation(c, T.left - reserve)

    continue_best()
    refinement = {}
    if gradient is not None and T.best[1] is not None:
        refinement = _refine(T, gradient, lam, labels)
        reserve = 0  # what refinement left goes back to the search
        if T.left > 0 and state:
            continue_best()
    value, x, combo = T.best
    if x is None:
        raise ConfigError("no point of the space has a value of the metric (every solve failed or the metric is "
                          "undefined everywhere, e.g. an after-fault metric with no fault)")
    return SearchResult(x, combo, float(sign * value), T.solves, budget, maximize, T.history, T.evaluations, refinement,
                        dropped)


def _refine(T: _Tracker, gradient, lam: int, labels) -> dict:
    """Projected steepest descent with a batched line search on the hard metric (module docstring)."""
    info = {"steps": 0, "accepted": 0, "gradient_solves": 0, "start": float(T.sign * T.best[0])}
    while True:
        _, x, combo = T.best
        try:
            cost = int(gradient.cost(x, combo))
            if cost <= 0 or T.left < cost + 1:
                break
            g = gradient(x, combo)
        except Exception as e:  # noqa: BLE001 -- the search's result stands without refinement
            info["error"] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"[:300]
            break
        T.spend(cost, "gradient", info["steps"] + 1, labels.get(combo, ""))
        info["gradient_solves"] += int(cost)
        g = np.asarray(g, float) * T.sign  # descend the signed objective
        # a coordinate at a bound whose descent leaves the box is not moved (projection)
        g = np.where(((x <= 0) & (g > 0)) | ((x >= 1) & (g < 0)), 0.0, g)
        gmax = np.max(np.abs(g)) if g.size else 0.0
        if not np.isfinite(gmax) or gmax == 0:
            break
        k = min(lam, T.left)
        steps = STEP0 * 0.5 ** np.arange(k)
        X = np.clip(x[None] - steps[:, None] * (g / gmax)[None], 0.0, 1.0)
        before = T.best[0]
        info["steps"] += 1
        T.evaluate(X, [combo] * k, "line search", info["steps"], labels.get(combo, ""))
        if not T.best[0] < before:
            break
        info["accepted"] += 1
        if T.left <= 0:
            break
    info["end"] = float(T.sign * T.best[0])
    return info


# ------------------------------------------------------------------ on the engine
class EngineObjective:
    """The hard metric of points of `space`, solved on the study's engine (runner.compute):
    objective(X, combos) -> values (module docstring). Keeps every solved block's table."""

    def __init__(self, space, base, engine, metric: str, on_block=None):
        self.space, self.base, self.engine, self.metric = space, base, engine, metric
        self.on_block = on_block
        self.tables = []

    def __call__(self, X, combos):
        from .runner import compute, concat_tables

        U = self.space.unit_from_box(X)
        src = self.space.source(U, combos)
        tab = concat_tables(list(compute(src, range(src.n), self.base, self.engine, on_block=self.on_block)))
        self.tables.append(tab)
        return np.asarray(tab[self.metric], float)


class EngineGradient:
    """The smooth metric's gradient in the box coordinates, forward mode through the solve
    (sensitivity.value_and_gradient) with the study's solver settings and the smooth
    damping of the gradient path: `cost(x, combo)` in solves, then `self(x, combo) -> g`.
    One Problem (and one compilation) at the first point: later points write all their
    differentiable values in, so the categories and the held coordinates are those of the
    first point (refinement moves within one combination)."""

    def __init__(self, space, smooth_metric: str):
        self.space, self.metric = space, smooth_metric
        self._fn = None
        self._ready = False
        self.paths: list[str] = []
        self.held: list[str] = []
        self.values: list[float] = []

    def _setup(self, x, combo):
        import equinox as eqx

        from ..cases import build_scenario
        from ..parameters import resolve
        from .sensitivity import problem, value_and_gradient

        self._ready = True
        self.combo = tuple(combo)
        conf, _ = self.space.config_for(self.space.unit_from_box(np.asarray(x, float)[None])[0], combo)
        sc = build_scenario(conf)
        for c in self.space.coords:
            p = self.space.study.items[c.item].path
            if p in self.paths or p in self.held:
                continue
            try:
                prm = resolve(sc, p)
            except ConfigError:
                self.held.append(p)
                continue
            if prm.note:  # a hard fault's switch time: not differentiable
                self.held.append(p)
                continue
            self.paths.append(p)
        if self.paths:
            pb = problem(sc, self.metric, self.paths, settings=sc.settings, resolve_kinks=False)
            self._fn = eqx.filter_jit(value_and_gradient(pb, "forward"))
            self._size = int(sum(pb.params[p].size for p in self.paths))

    def cost(self, x, combo) -> int:
        """Solves one gradient counts: 1 + the number of scalar parameters (tangents)."""
        if not self._ready:
            self._setup(x, combo)
        return 1 + self._size if self.paths else 0

    def __call__(self, x, combo):
        import jax.numpy as jnp

        from ..config.paths import get_path
        from .study_spec import _numeric

        if not self._ready:
            self._setup(x, combo)
        sp = self.space
        g = np.zeros(sp.d)
        if not self.paths:
            return g
        u = sp.unit_from_box(np.asarray(x, float)[None])[0]
        conf, _ = sp.config_for(u, self.combo)
        values = {p: jnp.asarray(_numeric(get_path(conf, p), p), float) for p in self.paths}
        val, grad, out = self._fn(values, None)
        if not bool(np.asarray(out.success)):
            return g
        self.values.append(float(val))
        draws = sp.values(u[None])[0]
        for k, c in enumerate(sp.coords):
            it = sp.study.items[c.item]
            if it.path not in self.paths:
                continue
            gk = float(np.asarray(grad[it.path])[c.index])
            for other in sp.study.items:  # an item relative to this one moves with it
                if other.relative_to == it.path and other.path in grad:
                    gk += float(np.sum(np.asarray(grad[other.path])))
            g[k] = gk * _draw_slope(c, draws[k], sp.sigmas)
        return g


def _draw_slope(c, draw, K) -> float:
    """d draw / d x of a coordinate of the search box."""
    if c.dist == "uniform":
        return c.b - c.a
    if c.dist == "loguniform":
        return draw * math.log(c.b / c.a)
    return 2.0 * K * c.b


def check_metric(metric: str, healthy: bool = False, scenario=None) -> None:
    names = metric_table.columns(healthy, scenario)
    if metric not in names:
        raise ConfigError(f"--metric {metric!r} is not a metric of a study table; expected one of {', '.join(names)}")
