"""`formation-jax compare`: runs of one design side by side. Figures overlay the
runs' north-east paths, the design's error norms (its `error_norms(ds)`) and the
speeds; tables list where the configs differ and the metrics of every run."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import ConfigError, toml_value
from .config.paths import format_index
from .run_folder import RunFolder

VESSEL_STYLES = ["-", "--", ":", "-."]
PATH_STYLE = (0, (8, 3, 1, 3, 1, 3))  # dash-dot-dot: the path, unlike every vessel style


def labels(runs: list[RunFolder]) -> list[str]:
    """The folders' names, or their paths where two names are equal."""
    names = [r.path.name for r in runs]
    return names if len(set(names)) == len(names) else [str(r.path) for r in runs]


def check_comparable(runs: list[RunFolder]) -> None:
    """At least two runs, one design, one vessel count; else ConfigError with one sentence."""
    if len(runs) < 2:
        raise ConfigError(f"compare needs at least two run folders; got {len(runs)}")
    a = runs[0]
    for b in runs[1:]:
        if b.scenario.design_name != a.scenario.design_name:
            raise ConfigError(
                f"{b.path} is a {b.scenario.design_name} run but {a.path} is a {a.scenario.design_name} run; "
                "compare overlays design-specific error norms and metrics, so give runs of one design"
            )
        ra, rb = a.dataset.sizes["vessel"], b.dataset.sizes["vessel"]
        if ra != rb:
            raise ConfigError(
                f"{b.path} has {rb} vessels but {a.path} has {ra}; compare overlays the runs vessel by vessel, "
                "so give runs with the same number of vessels"
            )


def _flatten(v, prefix=""):
    """{"a": {"b": [1, 2]}} -> {"a.b": [1, 2]}; arrays of tables by their 1-based index, "steps[1].time"."""
    if isinstance(v, dict):
        out = {}
        for k, x in v.items():
            out.update(_flatten(x, f"{prefix}.{k}" if prefix else k))
        return out
    if isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
        out = {}
        for i, x in enumerate(v):
            out.update(_flatten(x, prefix + format_index((i,))))
        return out
    return {prefix: v}


def _union_keys(dicts):
    return list(dict.fromkeys(k for d in dicts for k in d))


def config_differences(configs: list[dict]) -> list[list[str]]:
    """Rows (config path, value in each config) where the configs differ ("" = not set).
    Given configs with their defaults filled in, a default and the same value written out agree."""
    flat = [_flatten(c) for c in configs]
    rows = []
    for k in _union_keys(flat):
        vals = [f.get(k) for f in flat]
        if any(v != vals[0] for v in vals[1:]):
            rows.append([k] + ["" if v is None else toml_value(v) for v in vals])
    return rows


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def metrics_table(metrics: list[dict]) -> list[list[str]]:
    """Rows (metric name, value in each run); solver statistics as solver.<name>."""
    flat = [_flatten(m) for m in metrics]
    return [[k] + [_fmt(f.get(k)) for f in flat] for k in _union_keys(flat)]


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    cell = lambda x: str(x).replace("|", "\\|")  # noqa: E731
    lines = ["| " + " | ".join(map(cell, header)) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(map(cell, r)) + " |" for r in rows]
    return "\n".join(lines)


def figures(runs: list[RunFolder], names: list[str], outdir) -> list[str]:
    """north_east.png, errors.png, speeds.png: one colour per run, one line style per vessel."""
    import matplotlib.pyplot as plt

    from . import plotting as P

    outdir = Path(outdir)
    cols = [f"C{j % 10}" for j in range(len(runs))]
    widths = _widths(len(runs))
    files = []

    fig, ax = plt.subplots(figsize=(8, 7))
    for j, (run, name) in enumerate(zip(runs, names)):
        ds = run.dataset
        eta = ds.eta.values
        pxy = P.path_xy(run.scenario.design.path, ds.theta.values)
        ax.plot(pxy[:, 1], pxy[:, 0], ls=PATH_STYLE, color=cols[j], lw=0.6, alpha=0.6)
        scale = max(1.0, max(np.ptp(eta[:, :, 0]), np.ptp(eta[:, :, 1]), 1.0) / 35.0 / 30.0)
        for i in range(eta.shape[1]):
            ax.plot(eta[:, i, 1], eta[:, i, 0], VESSEL_STYLES[i % 4], color=cols[j], lw=widths[j], alpha=0.8)
            P.draw_ship(ax, eta[-1, i, 0], eta[-1, i, 1], eta[-1, i, 2], cols[j], scale=scale)
    ax.set_xlabel("East [m]")
    ax.set_ylabel("North [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, lw=0.3)
    _legend(ax, names, cols, runs[0].dataset.eta.shape[1], path=True)
    ax.set_title("north-east paths; ships at the end of each run", fontsize=10)
    files.append(P.save(fig, outdir / "north_east.png"))

    module = runs[0].scenario.module
    norms = [module.error_norms(r.dataset) for r in runs]
    keys = list(norms[0])
    fig, axes = plt.subplots(len(keys), 1, figsize=(8, 2.8 * len(keys)), sharex=True, squeeze=False)
    for k, key in enumerate(keys):
        ax = axes[k, 0]
        for j, (run, name) in enumerate(zip(runs, names)):
            ax.semilogy(run.dataset.time.values, np.maximum(np.abs(norms[j][key]), 1e-16), color=cols[j], lw=widths[j],
                        alpha=0.8, label=name)
        ax.set_ylabel(key if "[" in key else f"{key} {P.NORM_UNIT}")
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=8)
    axes[0, 0].set_title(f"error norms ({runs[0].scenario.design_name})", fontsize=10)
    axes[-1, 0].set_xlabel("time [s]")
    files.append(P.save(fig, outdir / "errors.png"))

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for j, (run, name) in enumerate(zip(runs, names)):
        nu, t = run.dataset.nu.values, run.dataset.time.values
        for i in range(nu.shape[1]):
            for c in (0, 1):
                axes[c].plot(t, nu[:, i, c], VESSEL_STYLES[i % 4], color=cols[j], lw=widths[j], alpha=0.8)
    axes[0].set_ylabel("surge u [m/s]")
    axes[1].set_ylabel("sway v [m/s]")
    axes[1].set_xlabel("time [s]")
    axes[0].set_title("surge and sway speeds", fontsize=10)
    for ax in axes:
        ax.grid(True, lw=0.3)
    _legend(axes[0], names, cols, runs[0].dataset.nu.shape[1])
    files.append(P.save(fig, outdir / "speeds.png"))
    return files


def _widths(n: int) -> list[float]:
    """Line widths of n overlaid runs: the first widest, so that a run on top of another
    (the same trajectory) leaves the one below visible as a border."""
    return [1.0 + 2.0 * (n - 1 - j) / max(n - 1, 1) for j in range(n)]


def _legend(ax, names, cols, n_vessels, path=False):
    """One entry per run (its colour) and one per vessel (its line style)."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, lw=2.0, label=name) for name, c in zip(names, cols)]
    handles += [Line2D([], [], color="0.35", ls=VESSEL_STYLES[i % 4], lw=1.0, label=f"vessel {i + 1}") for i in range(n_vessels)]
    if path:
        handles.append(Line2D([], [], color="0.35", ls=PATH_STYLE, lw=0.6, label="path (each run's)"))
    ax.legend(handles=handles, fontsize=8, loc="best")


def report(runs: list[RunFolder], names: list[str], figure_files=()) -> str:
    """compare.md: the runs, where their configs differ, their metrics, the figures."""
    header = ["", *names]
    diff = config_differences([r.config for r in runs])
    lines = ["# formation-jax compare", ""]
    lines += [f"- {n}: `{r.path}` ({r.scenario.case}, {r.scenario.design_name})" for n, r in zip(names, runs)]
    lines += ["", "## Where the configs differ", ""]
    lines += [markdown_table(["config path", *names], diff) if diff else "The configs are the same."]
    lines += ["", "## Metrics", "", markdown_table(header, metrics_table([r.metrics for r in runs])), ""]
    lines += [f"![{Path(f).stem}]({Path(f).name})" for f in figure_files]
    return "\n".join(lines) + "\n"


def write_comparison(runs: list[RunFolder], outdir, overwrite: bool = False) -> list[str]:
    """Check the runs are comparable, then write compare.md and the figures into `outdir`
    atomically, by the output rule (formation_jax.outputs)."""
    from .outputs import check_folder, write_folder

    check_comparable(runs)
    check_folder(outdir, "compare", overwrite)
    names = labels(runs)
    written = []

    def fill(tmp):
        files = figures(runs, names, tmp)
        (tmp / "compare.md").write_text(report(runs, names, files))
        written.extend(Path(f).name for f in files + ["compare.md"])

    outdir = write_folder(outdir, fill, "compare", overwrite)
    return [str(outdir / n) for n in written]
