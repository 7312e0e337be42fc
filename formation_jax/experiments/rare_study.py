"""A study's rare event by subset simulation: `formation-jax montecarlo CONFIG --rare 'METRIC < X'`.

    est, extra = rare_estimate(cfg, study, base, engine, plain_table, store=None)

The event is `metric < X` (or `> X`) of one scenario (the metrics of metrics/table.py);
its probability over the study's distribution is estimated by subset simulation
(experiments.rare) in the standard-normal coordinates of the declared space
(experiments.space: every continuous element one coordinate, u = Phi(z) and the value
its inverse CDF; a choice one coordinate too, its category the one whose cumulative
weight first exceeds Phi(z), so choices are sampled by their probabilities and the
chains move between them).

Level 1 is the plain study itself: its first `rare_n` scenarios (drawn by study_spec
from (seed, i), already solved and stored in its chunks) as points z of the space (a
choice's z drawn uniformly within its category's interval, from the level-1 generator
of rare.rng_for). Each later chain step is one batch of rare_n / 10 candidates, built
and solved like any scenario (space.PointSource through runner.run_source: the
design's validated builder, the vmapped engine) and stored through study_store's chunk
mechanism in DIR/rare/<event>/<batch>-<hash of its points>/: an interrupted run recomputes nothing it
finished, and every draw depends only on (seed, rare_n, the results), so the resumed
estimate equals an uninterrupted one. A NaN of the metric (a failed solve, or an
after-fault metric of a scenario whose fault touches nothing) counts as no event.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import numpy as np
from scipy import special

from ..config import ConfigError
from .rare import Estimate, RareError, rng_for, subset_simulation
from .study_spec import Rare, Study
from .study_store import StudyDir

RARE_DIR = "rare"


def response(table: dict, rare: Rare) -> np.ndarray:
    """sign * metric (the event is response < sign * threshold); NaN stays NaN (no event)."""
    return rare.sign * np.asarray(table[rare.metric], float)


def dimension(space) -> int:
    """Coordinates of the standard-normal space: the continuous ones, then one per choice."""
    return space.d + len(space.categories)


def points(space, z):
    """Standard normal z (k, d + m) -> (quantiles U (k, d), category indices (k, m))."""
    z = np.atleast_2d(np.asarray(z, float))
    u = special.ndtr(z)
    combos = space.categories_from_unit(u[:, space.d:]) if space.categories else np.zeros((len(z), 0), np.int64)
    return u[:, : space.d], combos


def normal_of_scenarios(space, n: int, seed: int) -> np.ndarray:
    """Plain scenarios 0..n-1 (study_spec.draw) as points z of the standard-normal space; a
    choice's coordinate is drawn uniformly within its category's quantile interval (given
    the category, the metric does not depend on where in it z lies)."""
    rng = rng_for(seed, 1, 0)
    m = len(space.categories)
    z = np.empty((n, space.d + m))
    for i in range(n):
        u, combo = space.point_of_scenario(i)
        z[i, : space.d] = special.ndtri(np.clip(u, 1e-300, 1 - 1e-16))
        for j, (c, k) in enumerate(zip(space.categories, combo)):
            cdf = np.concatenate([[0.0], np.cumsum(c.weights) / np.sum(c.weights)])
            u_cat = cdf[k] + (cdf[k + 1] - cdf[k]) * rng.uniform()  # uniform within the category's interval
            z[i, space.d + j] = special.ndtri(np.clip(u_cat, 1e-16, 1 - 1e-16))
    return z


class BatchStore(StudyDir):
    """The study's StudyDir with the chunks of one subset batch in their own folder."""

    def __init__(self, parent: StudyDir, folder: Path):
        self.__dict__.update(parent.__dict__)
        self._parent = parent
        self._folder = Path(folder)

    @property
    def chunks_dir(self) -> Path:
        return self._folder

    def write_chunk(self, c: int, table: dict) -> None:
        self._folder.mkdir(parents=True, exist_ok=True)
        self._written = getattr(self._parent, "_written", 0)  # one count for the fault injection
        try:
            super().write_chunk(c, table)
        finally:
            self._parent._written = self._written


def event_folder(rare: Rare, n: int) -> str:
    """DIR/rare/<this>: one folder per event and samples per level (another --rare in the
    same study folder adds its own)."""
    h = hashlib.sha256(json.dumps([rare.metric, rare.op, rare.threshold, n]).encode()).hexdigest()[:10]
    return f"{rare.metric}{'-lt-' if rare.op == '<' else '-gt-'}{rare.threshold:g}-n{n}-{h}"


def rare_estimate(cfg: dict, study: Study, base, engine, plain_table: dict, store: StudyDir | None = None,
                  progress: bool = False) -> tuple[Estimate, dict]:
    """Subset simulation of study.rare over the study's space (module docstring); returns
    the estimate and {plain: the event's count in the whole plain table, worst: the most
    extreme sample seen, timing}."""
    from .distributed import Processes
    from .runner import run_source
    from .space import Space
    from .statistics import rate

    rare, n = study.rare, int(study.rare_n or study.n)  # sizes checked by study_command.prepare
    space = Space.of(cfg, study)
    dim = dimension(space)
    root = None if store is None else store.path / RARE_DIR / event_folder(rare, n)
    y_plain = response(plain_table, rare)
    plain = rate(np.where(np.isnan(y_plain), 0.0, (y_plain < rare.sign * rare.threshold).astype(float)))
    plain["n_with_value"] = int(np.sum(~np.isnan(y_plain)))
    t0 = time.perf_counter()
    timing = {"build_s": 0.0, "solve_s": 0.0, "scenarios": 0}
    has = np.any(~np.isnan(y_plain[:n]))
    worst = {"response": float(np.nanmin(y_plain[:n])) if has else float("inf"), "batch": "level-01",
             "index": int(np.nanargmin(y_plain[:n])) if has else -1}  # index: the scenario of the batch

    bar = Levels(progress, rare, n)

    def evaluate(name: str, z):
        u, combos = points(space, z)
        source = space.source(u, [tuple(c) for c in combos])
        # the folder is named by the batch and a hash of its points: a batch stored by another
        # version of the draws (other code) is never taken for this one
        key = hashlib.sha256(np.ascontiguousarray(z, dtype=np.float64).tobytes()).hexdigest()[:10]
        bstore = None if root is None else BatchStore(store, root / f"{name}-{key}")
        bar.batch(name)
        table, t = run_source(source, base, engine, bstore, processes=Processes(), progress=False)
        bar.done(len(z))
        for k in ("build_s", "solve_s", "scenarios"):
            timing[k] += t[k]
        y = response(table, rare)
        if np.any(~np.isnan(y)) and np.nanmin(y) < worst["response"]:
            k = int(np.nanargmin(y))
            worst.update(response=float(y[k]), batch=name, index=k,
                         values={c: (table[c][k].item() if hasattr(table[c][k], "item") else table[c][k])
                                 for c in source.columns})
        return y

    z1 = normal_of_scenarios(space, n, study.seed)
    try:
        est = subset_simulation(evaluate, dim, n, study.seed, rare.sign * rare.threshold, first=(z1, y_plain[:n]),
                                on_level=bar.level)
    except RareError as e:
        raise ConfigError(f"--rare {rare.text!r}: {e}") from None
    finally:
        bar.close()
    timing["compute_s"] = time.perf_counter() - t0
    worst["metric"] = rare.sign * worst.pop("response")
    if worst["batch"] == "level-01" and worst["index"] >= 0:  # a scenario of the plain study
        worst["values"] = {c: (v.item() if hasattr(v, "item") else v)
                           for c, v in ((c, plain_table[c][worst["index"]]) for c in study.columns)}
    return est, {"plain": plain, "worst": worst, "timing": timing, "folder": None if root is None else str(root)}


class Levels:
    """What the subset simulation tells the user (stderr, on a terminal, formation_jax.feedback):
    a line per level (its threshold and P so far) and a bar over the chain steps' solves."""

    def __init__(self, progress, rare: Rare, n: int):
        from ..feedback import enabled

        self.on, self.rare, self.n = enabled(progress), rare, n
        self.bar, self.p, self.t0 = None, 1.0, time.perf_counter()

    def _say(self, text):
        import sys

        (self.bar.write if self.bar is not None else (lambda t: print(t, file=sys.stderr, flush=True)))(text)

    def level(self, lv) -> None:
        self.p *= lv.p
        if self.on:
            op = self.rare.op if lv.final else self.rare.op + "="
            what = "the event" if lv.final else f"level {lv.index}"
            self._say(f"subset simulation, {what}: {self.rare.metric} {op} {self.rare.sign * lv.threshold:.4g} "
                      f"has P = {self.p:.3g} ({time.perf_counter() - self.t0:.0f} s)")

    def batch(self, name: str) -> None:
        if not self.on:
            return
        if self.bar is None:
            from tqdm.auto import tqdm
            import sys

            self.bar = tqdm(unit="scenario", desc="subset simulation", smoothing=0.1, file=sys.stderr)
        self.bar.set_description(f"subset {name}")

    def done(self, k: int) -> None:
        if self.bar is not None:
            self.bar.update(k)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def metric_thresholds(est: Estimate, rare: Rare) -> list[float]:
    """The levels' thresholds in the metric's units (b_j / sign)."""
    return [rare.sign * lv.threshold for lv in est.levels]


def summary(est: Estimate, rare: Rare, extra: dict) -> dict:
    """What rare.json and run.json record: the event, the estimate, the levels, the plain count."""
    d = est.to_dict()
    for lv, b in zip(d["levels"], metric_thresholds(est, rare)):
        lv["metric_threshold"] = b
    return {"event": rare.text, "metric": rare.metric, "op": rare.op, "threshold": rare.threshold,
            "method": "subset simulation (Au & Beck 2001), adaptive conditional sampling (Papaioannou et al. 2015)",
            **d, "plain": extra["plain"], "worst_sample": extra["worst"]}
