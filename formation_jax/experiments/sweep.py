"""`sweep(config, grid, ...) -> xarray.Dataset`: a grid of config values as one batch of
the Monte Carlo engine (a study with a grid instead of random draws).

    --grid gains.potential.a=1000:6000:6     6 values from 1000 to 6000 (numpy.linspace)
    --grid 'gains.K_d[1,1]=2e4,5e4,8e4'      the listed values (paths: formation_jax.config.paths, 1-based)

The grid is the product of the axes (the last axis varies fastest). Each grid point is
built through the design's validated builder like a `--set` of the same values, and
solved in the same vmapped engine. Outputs in DIR: sweep.csv / sweep.nc (one row per
grid point: index, the config paths, the metrics, the solver status), and
sweep_<metric>.png (a line plot for one axis, a heat map for two).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from ..config import ConfigError, parse_number
from ..config.paths import check_path, format_path, parse_path
from ..metrics import table as metric_table
from .runner import GridSource, build_raw, check_same_run, check_structure, engine_for, run_source, strip_study, to_dataset
from .study_store import StudyDir

MAX_WIDTH = 256


_RANGE = re.compile(r"\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*-\s*(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*")


def parse_axis(spec: str) -> tuple[str, np.ndarray]:
    """'path=lo:hi:n' or 'path=v1,v2,...' -> (path as format_path writes it, values)."""
    if "=" not in spec:
        raise ConfigError(f"--grid {spec!r} is not of the form path=low:high:count or path=v1,v2,...")
    path, rhs = (s.strip() for s in spec.split("=", 1))
    path = format_path(parse_path(path))
    for v in rhs.split(","):
        if _RANGE.fullmatch(v):  # "1000-6000" would be the number -5000
            raise ConfigError(
                f"--grid {spec!r}: {v.strip()!r} is a difference of two numbers, not a range; "
                f"write low:high:count, e.g. {path}=1000:6000:6"
            )
    if ":" in rhs:
        parts = rhs.split(":")
        if len(parts) != 3:
            raise ConfigError(f"--grid {spec!r}: write low:high:count, e.g. 1000:6000:6")
        lo, hi = parse_number(parts[0], f"--grid {path} low"), parse_number(parts[1], f"--grid {path} high")
        cnt = parse_number(parts[2], f"--grid {path} count")
        if cnt != int(cnt) or cnt < 1:
            raise ConfigError(f"--grid {spec!r}: the count {parts[2]!r} must be a whole number >= 1")
        if lo > hi:
            raise ConfigError(f"--grid {spec!r}: low = {lo:g} is above high = {hi:g}")
        values = np.linspace(lo, hi, int(cnt))
    else:
        values = np.array([parse_number(v, f"--grid {path}") for v in rhs.split(",") if v.strip()])
        if values.size == 0:
            raise ConfigError(f"--grid {spec!r} lists no values")
    return path, values


def check_grid(cfg: dict, axes, base_raw) -> list:
    """Each path must hold a number in the config, and the grid's corners must build;
    returns the corners' designs (the probes of runner.study_constants)."""
    seen = set()
    for path, _ in axes:
        if path in seen:
            raise ConfigError(f"--grid {path} is given twice")
        seen.add(path)
        check_path(cfg, path)  # the sentence of --set for an unknown path; the corner builds check the values
    src = GridSource(cfg, axes)
    probes = []
    corners = {0, src.n - 1} | {int(np.ravel_multi_index(tuple(s - 1 if k == j else 0 for k, s in enumerate(src.shape)), src.shape)) for j in range(len(axes))}
    for i in sorted(corners):
        conf, row = src.config_for(i)
        where = "grid point " + ", ".join(f"{p} = {v:g}" for p, v in row.items())
        try:
            sc = build_raw(conf)
            check_same_run(sc, base_raw)
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from None
        check_structure(sc, base_raw, where)
        probes.append(sc.design)
    return probes


def sweep(config, grid, out=None, *, metric="min_distance", overrides=(), devices=None, progress=False,
          safety_distance=None, width=None, plot=True, compare_healthy=None, overwrite=False):
    """Solve the grid of `config` (a path or dict) in one vmapped batch; returns the table
    (every metric of metrics/table.py; compare_healthy, default the config's
    `montecarlo.compare_healthy`: also each grid point without its faults, NAME_healthy and
    NAME_vs_healthy). With `out`, the folder follows the output rule of
    formation_jax.outputs (`overwrite` discards what is there)."""
    from .study_command import identity, load, write_table
    from .runner import base_of
    from .distributed import Processes

    cfg, text = load(config, overrides)
    axes = [parse_axis(g) if isinstance(g, str) else (g[0], np.asarray(g[1], float)) for g in grid]
    if not axes:
        raise ConfigError("a sweep needs at least one --grid path=low:high:count")
    base = base_of(cfg, text)
    base.probes.extend(check_grid(strip_study(cfg), axes, base.raw))
    mc = cfg.get("montecarlo", {})
    if compare_healthy is None:
        compare_healthy = mc.get("compare_healthy", False)
        if not isinstance(compare_healthy, bool):
            raise ConfigError(f"montecarlo.compare_healthy = {compare_healthy!r} must be true or false")
    names = metric_table.columns(compare_healthy, base.scenario)
    if metric not in names:
        raise ConfigError(f"--metric {metric!r} is not a metric; expected one of {', '.join(names)}")
    sd = float(safety_distance if safety_distance is not None else mc.get("safety_distance", 0.0))
    src = GridSource(strip_study(cfg), axes)
    procs = Processes()
    if width is None:
        nd = len(devices) if devices is not None else __import__("jax").local_device_count()
        width = min(MAX_WIDTH, math.ceil(src.n / nd))
    engine = engine_for(base, width, sd, devices, healthy=compare_healthy)
    store = None
    if out is not None:
        ident = identity("sweep", cfg, grid=[(p, v.tolist()) for p, v in axes], width=width, safety_distance=sd,
                         **({"compare_healthy": True} if compare_healthy else {}))
        store = StudyDir(out, ident, chunk=max(1, engine.block), kind="sweep", command="sweep",
                         overwrite=overwrite).open(procs)
    table, _timing = run_source(src, base, engine, store, processes=procs, progress=progress, desc="sweep")
    ds = to_dataset(table, attrs={"kind": "sweep", "design": base.scenario.design_name, "case": base.scenario.case,
                                  "grid": json.dumps([p for p, _ in axes]), "shape": json.dumps(list(src.shape)),
                                  "safety_distance": sd, "width": width})
    if out is not None:
        from ..feedback import Writing

        out = Path(out)
        writing = Writing(progress, 1 + int(plot))
        write_table(ds, out / "sweep")
        writing.step("sweep.csv, sweep.nc")
        if plot:
            plot_sweep(ds, axes, metric, out / f"sweep_{metric}.png")
            writing.step(f"sweep_{metric}.png")
        writing.close()
    return ds


def metric_label(metric: str) -> str:
    """The metric with its unit for an axis label (metrics/table.py's columns)."""
    from ..metrics.table import unit

    u = unit(metric)
    return f"{metric} [{u}]" if u else metric


def plot_sweep(ds, axes, metric, path):
    import matplotlib.pyplot as plt

    from .. import plotting as P

    v = ds[metric].values.astype(float)
    label = metric_label(metric)
    if len(axes) == 1:
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(axes[0][1], v, "o-")
        ax.set_xlabel(axes[0][0])
        ax.set_ylabel(label)
        ax.grid(True, lw=0.3)
    elif len(axes) == 2:
        (p0, v0), (p1, v1) = axes
        Z = v.reshape(len(v0), len(v1))
        fig, ax = plt.subplots(figsize=(6.5, 5))
        im = ax.pcolormesh(v1, v0, Z, shading="nearest", cmap="viridis")
        ax.set_xticks(v1, [f"{x:.3g}" for x in v1], fontsize=8)
        ax.set_yticks(v0, [f"{x:.3g}" for x in v0], fontsize=8)
        ax.set_xlabel(p1)
        ax.set_ylabel(p0)
        fig.colorbar(im, ax=ax, label=label)
        for a in range(len(v0)):
            for b in range(len(v1)):
                ax.text(v1[b], v0[a], f"{Z[a, b]:.3g}", ha="center", va="center", fontsize=7, color="w")
    else:
        return None
    if np.all(np.isnan(v)):
        ax.text(0.5, 0.5, f"{metric} is empty at every grid point\n(no fault in the run, or every solve failed)",
                transform=ax.transAxes, ha="center", va="center", fontsize=9)
    ax.set_title(f"sweep: {metric}", fontsize=10)
    return P.save(fig, path)
