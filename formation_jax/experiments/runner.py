"""Many scenarios of one config through one engine: Monte Carlo studies and sweeps.

A *source* says what scenario i is: `config_for(i) -> (config dict, {column: value})`
(Monte Carlo: the draws of (seed, i) applied to the config; sweep: grid point i).
Every scenario is built through the design's validated builder, exactly like a
user's file; the scenarios of a block are stacked (identical pytree structure)
and solved by `batch.Engine` in one vmapped call. A sample the builder
rejects (e.g. a normal tail that makes a gain negative) is not solved: its row
is flagged with `reason = "invalid_config: <the sentence>"`.

`run_source` computes the missing scenarios (all, or those of the chunks a
`StudyDir` does not hold yet) and returns the table as an xarray Dataset with
one row per scenario: `index`, the columns of the source (config paths), the
metrics (by name), `success`, `num_steps`, `num_rejected_steps`,
`result_code`, `reason`.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import jax
import numpy as np

from ..config import ConfigError, Section
from .batch import Engine, StudySummary, combine, constants_of, failure_reasons, stack_designs
from .study_spec import Study, apply, draw, item_where, probe_configs, row_values

if TYPE_CHECKING:
    from ..cases import Scenario



# ------------------------------------------------------------------ building
def strip_study(cfg: dict) -> dict:
    return {k: v for k, v in cfg.items() if k != "montecarlo"}


def build_raw(cfg: dict):
    """A Scenario from a config dict through the design's builder (NumPy leaves; no
    conversion to JAX arrays, which stack_designs does once per block)."""
    from ..cases import DESIGNS, case_module

    sec = Section(strip_study(cfg), "")
    name = sec.string("design", choices=tuple(DESIGNS))
    return case_module(name).build(sec, "")


def check_same_run(sc, base) -> None:
    """A study shares one design, solver and output times across its scenarios."""
    if sc.design_name != base.design_name:
        raise ConfigError(f"design = {sc.design_name!r} differs from the study's {base.design_name!r}; one design per study")
    if sc.settings != base.settings:
        raise ConfigError("the [simulation] solver settings differ from the study's; they are shared by all scenarios (vary them in separate studies)")
    if len(sc.ts) != len(base.ts) or not np.array_equal(sc.ts, base.ts):
        raise ConfigError("the output times (simulation.t_start, t_final, dt_save) differ from the study's; they are shared by all scenarios")


def check_structure(sc, base, where: str) -> None:
    try:
        stack_designs([base.design, sc.design], names=["of the config", where])
        stack_designs([base.y0, sc.y0], names=["of the config", where])
    except ValueError as e:
        raise ConfigError(f"{where}: {e}; a study can only vary numbers, not the kind of a component") from None


@dataclass
class Base:
    """The config's own scenario: validated (`scenario`) and raw (`raw`, the stand-in
    for scenarios the builder rejects)."""

    cfg: dict
    text: str
    scenario: Scenario
    raw: Scenario
    probes: list = field(default_factory=list)  # designs of check_study's probe scenarios


def base_of(cfg: dict, text: str = "") -> Base:
    from ..cases import build_scenario

    sc = build_scenario(copy.deepcopy(strip_study(cfg)), text)
    return Base(cfg, text, sc, build_raw(cfg))


def check_study(cfg: dict, study: Study, text: str = "") -> Base:
    """Every check before anything is solved: the config itself, then probe scenarios at
    the edges of every varied item built and stacked with the config's own."""
    base = base_of(cfg, text)
    for it, value, conf in probe_configs(study, strip_study(cfg)):
        where = f"{item_where(it)} = {_short(value)}"
        try:
            sc = build_raw(conf)
            check_same_run(sc, base.raw)
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from None
        check_structure(sc, base.raw, where)
        base.probes.append(sc.design)
    return base


def _short(value) -> str:
    import json

    v = np.asarray(value).tolist() if not isinstance(value, (list, dict, str)) else value
    s = json.dumps(v)
    return s if len(s) <= 60 else s[:57] + "..."


# ------------------------------------------------------------------- sources
@dataclass
class MonteCarloSource:
    cfg: dict
    study: Study

    @property
    def n(self) -> int:
        return self.study.n

    @property
    def columns(self) -> list[str]:
        return self.study.columns

    def config_for(self, i: int):
        conf, applied = apply(self.study, self.cfg, draw(self.study, i))
        return conf, row_values(self.study, applied)


@dataclass
class GridSource:
    """Grid point i of the product of `axes` [(path, values), ...] (the last axis fastest)."""

    cfg: dict
    axes: list = field(default_factory=list)

    @property
    def shape(self) -> tuple:
        return tuple(len(v) for _, v in self.axes)

    @property
    def n(self) -> int:
        return int(np.prod(self.shape))

    @property
    def columns(self) -> list[str]:
        return [p for p, _ in self.axes]

    def config_for(self, i: int):
        from ..config.paths import set_path

        conf = strip_study(self.cfg)
        idx = np.unravel_index(int(i), self.shape)
        row = {}
        for (path, values), k in zip(self.axes, idx):
            v = float(values[k])
            conf = set_path(conf, path, v)
            row[path] = v
        return conf, row


# ------------------------------------------------------------------ compute
def build_block(source, indices, base: Base):
    """Build scenarios `indices`: (static, stacked designs, stacked y0s, rows, errors)."""
    designs, y0s, rows, errors = [], [], [], []
    for i in indices:
        conf, row = source.config_for(int(i))
        try:
            sc = build_raw(conf)
            check_same_run(sc, base.raw)
            err = ""
        except ConfigError as e:
            sc, err = base.raw, f"invalid_config: {e}"
        designs.append(sc.design)
        y0s.append(sc.y0)
        rows.append(row)
        errors.append(err)
    static, arrays = stack_designs(designs, names=list(indices))
    _, y = stack_designs(y0s, names=list(indices))
    return static, arrays, y, rows, errors


def block_table(source, indices, rows, errors, out) -> dict:
    """Columns of one solved block (NumPy arrays of equal length)."""
    indices = np.asarray(indices, dtype=np.int64)
    cols = {"index": indices}
    for c in source.columns:
        vals = [r[c] for r in rows]
        cols[c] = np.asarray(vals, dtype=str if isinstance(vals[0], str) else float)
    built = np.array([e == "" for e in errors])
    ok = np.asarray(out["success"]).astype(bool) & built
    for k, v in out["metrics"].items():
        v = np.asarray(v, dtype=float)
        cols[k] = np.where(ok, v, np.nan)
    reasons = failure_reasons(ok | ~built, out["result_code"])
    cols["success"] = ok
    cols["num_steps"] = np.where(built, out["num_steps"], 0).astype(np.int64)
    cols["num_rejected_steps"] = np.where(built, out["num_rejected_steps"], 0).astype(np.int64)
    cols["result_code"] = np.where(built, out["result_code"], -1).astype(np.int64)  # -1: not solved
    cols["reason"] = np.asarray([e if e else r for e, r in zip(errors, reasons)], dtype=str)
    return cols


def concat_tables(tables: list[dict]) -> dict:
    keys = list(tables[0])
    out = {k: np.concatenate([t[k] for t in tables]) for k in keys}
    order = np.argsort(out["index"], kind="stable")
    return {k: v[order] for k, v in out.items()}


def compute(source, indices, base: Base, engine: Engine, on_block=None, timing=None):
    """Solve scenarios `indices` block by block; yields each block's table (and calls
    on_block(n)); adds the seconds spent building and solving to `timing`."""
    indices = list(indices)
    timing = {} if timing is None else timing
    for lo in range(0, len(indices), engine.block):
        idx = indices[lo : lo + engine.block]
        t0, c0 = time.perf_counter(), time.process_time()
        static, arrays, y, rows, errors = build_block(source, idx, base)
        t1, c1 = time.perf_counter(), time.process_time()
        out = engine.solve(static, combine, arrays, y)
        t2, c2 = time.perf_counter(), time.process_time()
        timing["build_s"] = timing.get("build_s", 0.0) + t1 - t0
        timing["solve_s"] = timing.get("solve_s", 0.0) + t2 - t1
        # CPU seconds of this process beside the wall seconds: on a shared machine the wall
        # clock counts the other jobs too (benchmarks/RESULTS.md, "The study gap")
        timing["build_cpu_s"] = timing.get("build_cpu_s", 0.0) + c1 - c0
        timing["solve_cpu_s"] = timing.get("solve_cpu_s", 0.0) + c2 - c1
        timing["scenarios"] = timing.get("scenarios", 0) + len(idx)
        tab = block_table(source, idx, rows, errors, out)
        if on_block is not None:
            on_block(len(idx))
        yield tab


def study_constants(base: Base):
    """The design parameters that no probe of the study varies (batch.Constants):
    compiled in as constants instead of being batched. The probes sit at the edges of
    every varied item (study_spec.probe_configs), so they vary every leaf a draw can vary; a
    leaf a later block varies all the same becomes a varying one from that block on
    (Engine.solve)."""
    _, arrays = stack_designs([base.raw.design, *base.probes])
    ref = jax.tree_util.tree_map(lambda x: x[0], arrays)
    rows = [jax.tree_util.tree_map(lambda x, k=k: x[k], arrays) for k in range(1, 1 + len(base.probes))]
    return constants_of(ref, rows)


def engine_for(base: Base, width: int, safety_distance: float, devices=None, healthy: bool = False) -> Engine:
    summary = StudySummary.of(base.scenario, healthy)
    return Engine(base.scenario.ts, base.scenario.settings, width=width, devices=devices, summary=summary,
                  safety_distance=safety_distance, constants=study_constants(base))


def run_source(source, base: Base, engine: Engine, store=None, chunk: int = 64, processes=None, progress=False,
               desc="scenarios"):
    """Compute the source's scenarios; with a StudyDir `store`, only the chunks it does not
    hold, this process's share of them, each chunk written as soon as it is complete.
    Returns (table dict or None on processes other than 0, timing: this process's seconds
    of building, solving (incl. compilation) and in all, and the scenarios it computed)."""
    from .distributed import Processes
    from ..feedback import Solving

    procs = processes or Processes()
    N = source.n
    t0, c0 = time.perf_counter(), time.process_time()
    timing = {"build_s": 0.0, "solve_s": 0.0, "build_cpu_s": 0.0, "solve_cpu_s": 0.0, "scenarios": 0}
    design = base.scenario.design_name
    if store is None:
        bar = Solving(progress, N, 0, desc, design)
        tabs = list(compute(source, range(N), base, engine, on_block=bar.update, timing=timing))
        bar.close()
        timing["compute_s"] = time.perf_counter() - t0
        timing["compute_cpu_s"] = time.process_time() - c0
        return concat_tables(tabs), timing
    C = store.chunk
    n_chunks = (N + C - 1) // C
    done = store.done_chunks()
    mine = [c for c in range(n_chunks) if c % procs.count == procs.index and c not in done]
    todo = [i for c in mine for i in range(c * C, min((c + 1) * C, N))]
    if procs.count > 1:
        desc = f"{desc} (process {procs.index + 1}/{procs.count})"
    bar = Solving(progress, N, N - sum(min(C, N - c * C) for c in range(n_chunks) if c not in done), desc, design)
    pending: dict[int, list] = {}
    need = {c: min((c + 1) * C, N) - c * C for c in mine}
    for tab in compute(source, todo, base, engine, on_block=bar.update, timing=timing):
        for c in np.unique(tab["index"] // C):
            sel = tab["index"] // C == c
            pending.setdefault(int(c), []).append({k: v[sel] for k, v in tab.items()})
            if sum(len(t["index"]) for t in pending[int(c)]) == need[int(c)]:
                store.write_chunk(int(c), concat_tables(pending.pop(int(c))))
    bar.close()
    timing["compute_s"] = time.perf_counter() - t0
    timing["compute_cpu_s"] = time.process_time() - c0
    procs.barrier("chunks")
    if procs.index != 0:
        return None, timing
    return store.load_table(N), timing


# ------------------------------------------------------------------- Dataset
def to_dataset(table: dict, attrs: dict | None = None):
    import xarray as xr

    idx = table["index"]
    data = {k: ("scenario", v) for k, v in table.items() if k != "index"}
    ds = xr.Dataset(data, coords={"scenario": idx})
    ds.attrs.update(attrs or {})
    return ds
