"""The scenario space a `[montecarlo]` section declares, as coordinates (docs/worst_case.md).

    space = Space.of(cfg, study, sigmas=3.0)
    space.d, space.coords, space.categories, space.combos()
    U = space.unit_from_box(X)                 # the search box [0,1]^d -> quantiles u
    V = space.values(U)                        # quantiles -> the draws of the coordinates
    conf, row = space.config_for(U[0], combo)  # -> the scenario's config (study_spec.apply)
    source = space.source(U, combos)           # a runner source: run_source / compute solve it

Every scalar element of a continuous `[[montecarlo.vary]]` entry is one coordinate; an
element that cannot vary (low = high, std = 0) is held at its value and is no coordinate.
A `choice` entry is a categorical coordinate (its index into `values`).

Three systems of coordinates, each a deterministic, vectorized map of the others:

    u  in (0,1)^d   quantiles: the draw of coordinate k is F_k^{-1}(u_k), F_k its
                    distribution in study_spec (uniform: low + (high - low) u; loguniform:
                    low (high/low)^u; normal: mean + std Phi^{-1}(u)). u uniform on the box
                    reproduces the study's distribution (tested against study_spec.draw).
    z  in R^d       standard normal: u = Phi(z) (the map of rare-event methods: subset
                    simulation and importance sampling work in an i.i.d. standard normal
                    space); a normal coordinate's draw is mean + std z directly.
    x  in [0,1]^d   the search box of the worst-case search: uniform/loguniform u = x
                    (their whole range, the log box for loguniform); normal z = K (2x - 1),
                    within K = `sigmas` standard deviations of the mean (a normal has no
                    bounds: a worst case is searched, and reported, within mean +- K std).

A categorical coordinate can also be read off a quantile (`categories_from_unit`: the
category whose cumulative weight first exceeds u), so that a method that samples
everything in u or z covers the choices with their weights.

Whatever the coordinates, a point becomes a scenario only through study_spec.apply (the
same draws-to-config step as `montecarlo`), and a source of points is built and solved by
runner.build_block / compute through the design's validated builder, exactly like a
Monte Carlo scenario: a point the builder rejects is flagged `invalid_config`, not solved.
"""

from __future__ import annotations

import copy
import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy import special

from ..config import ConfigError
from ..config.paths import element_path
from .study_spec import Study, apply, draw, row_values

SIGMAS = 3.0  # default half-width of the search box of a normal coordinate, in standard deviations


@dataclass(frozen=True)
class Coordinate:
    """One scalar element of a continuous entry: item `item` of the study, element `index`
    (0-based into the value's shape; () for a scalar), its distribution (a, b) =
    (low, high) or (mean, std)."""

    item: int
    index: tuple
    dist: str
    a: float
    b: float
    column: str

    def value(self, u):
        """The draw at quantile u (vectorized)."""
        u = np.asarray(u, float)
        if self.dist == "uniform":
            return self.a + (self.b - self.a) * u
        if self.dist == "loguniform":
            return np.exp(np.log(self.a) + (np.log(self.b) - np.log(self.a)) * u)
        return self.a + self.b * special.ndtri(u)

    def unit(self, v):
        """The quantile of a draw (the inverse of `value`)."""
        v = np.asarray(v, float)
        if self.dist == "uniform":
            return (v - self.a) / (self.b - self.a)
        if self.dist == "loguniform":
            return (np.log(v) - np.log(self.a)) / (np.log(self.b) - np.log(self.a))
        return special.ndtr((v - self.a) / self.b)


@dataclass(frozen=True)
class Category:
    """A choice entry: item `item`, its values and their probabilities."""

    item: int
    path: str
    values: tuple
    weights: np.ndarray

    @property
    def labels(self) -> list[str]:
        import json

        return [json.dumps(v) for v in self.values]


@dataclass(frozen=True)
class Space:
    """The coordinates of a study's scenario space (module docstring)."""

    cfg: dict
    study: Study
    coords: tuple
    categories: tuple
    fixed: dict = field(default_factory=dict)  # item -> the value array of its fixed elements
    sigmas: float = SIGMAS

    # ------------------------------------------------------------ construction
    @classmethod
    def of(cls, cfg: dict, study: Study, sigmas: float = SIGMAS) -> "Space":
        if not (isinstance(sigmas, (int, float)) and np.isfinite(sigmas) and sigmas > 0):
            raise ConfigError(f"--sigmas {sigmas!r} must be a positive number of standard deviations, e.g. 3")
        coords, cats, fixed = [], [], {}
        for k, it in enumerate(study.items):
            if it.dist == "choice":
                w = np.full(len(it.values), 1.0 / len(it.values)) if it.weights is None else np.asarray(it.weights, float)
                cats.append(Category(k, it.path, tuple(it.values), w))
                continue
            a, b = np.broadcast_to(it.a, it.shape), np.broadcast_to(it.b, it.shape)
            held = np.array(a, float, copy=True)  # normal with std 0: the mean; low = high: low
            for idx in np.ndindex(*it.shape):
                degenerate = (b[idx] == 0) if it.dist == "normal" else (a[idx] == b[idx])
                if degenerate:
                    continue
                col = element_path(it.path, idx) if it.shape else it.path
                coords.append(Coordinate(k, tuple(idx), it.dist, float(a[idx]), float(b[idx]), col))
            fixed[k] = held
        return cls(cfg, study, tuple(coords), tuple(cats), fixed, float(sigmas))

    @property
    def d(self) -> int:
        return len(self.coords)

    @property
    def columns(self) -> list[str]:
        return [c.column for c in self.coords]

    def combos(self) -> list[tuple]:
        """Every combination of the categories' indices (one empty tuple without choices),
        categories of zero weight left out."""
        ranges = [[j for j in range(len(c.values)) if c.weights[j] > 0] for c in self.categories]
        return list(itertools.product(*ranges))

    def describe_combo(self, combo) -> str:
        return ", ".join(f"{c.path} = {c.labels[j]}" for c, j in zip(self.categories, combo)) or "(no choices)"

    # ------------------------------------------------------------ coordinate maps
    def _normal_mask(self) -> np.ndarray:
        return np.array([c.dist == "normal" for c in self.coords], bool)

    def unit_from_box(self, x):
        """Search box x in [0,1]^d -> quantiles u (normal: z = K (2x - 1))."""
        x = np.clip(np.asarray(x, float), 0.0, 1.0)
        m = self._normal_mask()
        return np.where(m, special.ndtr(self.sigmas * (2.0 * x - 1.0)), x)

    def box_from_unit(self, u):
        """The inverse of unit_from_box (a normal quantile beyond K std maps outside [0, 1])."""
        u = np.asarray(u, float)
        m = self._normal_mask()
        with np.errstate(divide="ignore", invalid="ignore"):
            xz = 0.5 * (special.ndtri(u) / self.sigmas + 1.0)
        return np.where(m, xz, u)

    @staticmethod
    def unit_from_normal(z):
        """Standard normal z -> quantiles u = Phi(z)."""
        return special.ndtr(np.asarray(z, float))

    @staticmethod
    def normal_from_unit(u):
        return special.ndtri(np.asarray(u, float))

    def values(self, u):
        """Quantiles (n, d) -> the coordinates' draws (n, d)."""
        u = np.atleast_2d(np.asarray(u, float))
        self._check_width(u)
        return np.stack([c.value(u[:, k]) for k, c in enumerate(self.coords)], axis=1) if self.d else u

    def values_from_normal(self, z):
        """Standard normal (n, d) -> the draws (n, d); a normal coordinate is mean + std z
        (no detour through Phi, exact in the far tails)."""
        z = np.atleast_2d(np.asarray(z, float))
        self._check_width(z)
        out = self.values(self.unit_from_normal(z))
        for k, c in enumerate(self.coords):
            if c.dist == "normal":
                out[:, k] = c.a + c.b * z[:, k]
        return out

    def unit(self, values):
        """The draws (n, d) -> quantiles (the inverse of `values`)."""
        v = np.atleast_2d(np.asarray(values, float))
        self._check_width(v)
        return np.stack([c.unit(v[:, k]) for k, c in enumerate(self.coords)], axis=1) if self.d else v

    def normal(self, values):
        """The draws (n, d) -> standard normal z (the inverse of `values_from_normal`)."""
        v = np.atleast_2d(np.asarray(values, float))
        z = self.normal_from_unit(self.unit(v))
        for k, c in enumerate(self.coords):
            if c.dist == "normal":
                z[:, k] = (v[:, k] - c.a) / c.b
        return z

    def categories_from_unit(self, u):
        """Quantiles (n, m), one per categorical coordinate -> category indices (n, m): the
        first category whose cumulative weight exceeds u (so u uniform draws them with
        their weights)."""
        u = np.atleast_2d(np.asarray(u, float))
        out = np.zeros(u.shape, dtype=np.int64)
        for j, c in enumerate(self.categories):
            cdf = np.cumsum(c.weights)
            out[:, j] = np.minimum(np.searchsorted(cdf / cdf[-1], u[:, j], side="right"), len(c.values) - 1)
        return out

    def _check_width(self, a):
        if a.shape[1] != self.d:
            raise ValueError(f"expected {self.d} coordinates per point ({', '.join(self.columns)}), got {a.shape[1]}")

    # ------------------------------------------------------------ points -> configs
    def draws(self, u_row, combo=()) -> dict:
        """One point (quantiles of the d coordinates, category indices) -> {path: draw} in
        study_spec's form (the value drawn, before add / relative_to)."""
        u_row = np.asarray(u_row, float).reshape(-1)
        vals = self.values(u_row[None])[0] if self.d else np.zeros(0)
        out = {}
        for k, it in enumerate(self.study.items):
            if it.dist == "choice":
                continue
            out[it.path] = np.array(self.fixed[k], float, copy=True)
        for c, v in zip(self.coords, vals):
            out[self.study.items[c.item].path][c.index] = v
        for k, it in enumerate(self.study.items):
            if it.dist != "choice" and it.shape == ():
                out[it.path] = float(out[it.path])
        combo = tuple(combo)
        if len(combo) != len(self.categories):
            raise ValueError(f"expected {len(self.categories)} category indices, got {len(combo)}")
        for c, j in zip(self.categories, combo):
            out[c.path] = copy.deepcopy(c.values[int(j)])
        return {it.path: out[it.path] for it in self.study.items}

    def config_for(self, u_row, combo=()) -> tuple[dict, dict]:
        """(the scenario's config, its table row {column: value}) through study_spec.apply."""
        conf, applied = apply(self.study, self.cfg, self.draws(u_row, combo))
        return conf, row_values(self.study, applied)

    def point_of_draws(self, draws: dict) -> tuple[np.ndarray, tuple]:
        """The inverse of `draws`: (quantiles (d,), category indices) of a draw dict, e.g.
        of study_spec.draw(study, i) (a Monte Carlo scenario as a point of the space)."""
        v = np.array([np.asarray(draws[self.study.items[c.item].path], float)[c.index] for c in self.coords])
        combo = []
        for c in self.categories:
            d = draws[c.path]
            match = [j for j, x in enumerate(c.values) if x == d]
            if not match:
                raise ValueError(f"{c.path} = {d!r} is not one of the choices {c.labels}")
            combo.append(match[0])
        return (self.unit(v[None])[0] if self.d else v), tuple(combo)

    def point_of_scenario(self, i: int):
        """Monte Carlo scenario i of the study (study_spec.draw) as a point of the space."""
        return self.point_of_draws(draw(self.study, i))

    def source(self, U, combos) -> "PointSource":
        """A runner source of the points (U[i], combos[i])."""
        U = np.atleast_2d(np.asarray(U, float)).reshape(len(combos), self.d)
        return PointSource(self, U, [tuple(int(j) for j in c) for c in combos])


@dataclass
class PointSource:
    """Points of a Space as a runner source: scenario i is (U[i], combos[i]); built and
    solved by runner.compute / run_source like a Monte Carlo scenario."""

    space: Space
    U: np.ndarray
    combos: list

    @property
    def n(self) -> int:
        return len(self.combos)

    @property
    def columns(self) -> list[str]:
        return self.space.study.columns

    def config_for(self, i: int):
        return self.space.config_for(self.U[int(i)], self.combos[int(i)])
