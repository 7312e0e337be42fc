"""report.md and its figures for a Monte Carlo study table.

Sections: the study (config, n, seed, safety distance, what varied); the solves
(successes, failures by reason); the collision rate with its 95 % Wilson interval
overall, per value of every choice parameter (e.g. the failing vessel) and per
fault-time bin; histograms of the minimum distance and the peak formation error;
the parameter with the largest rank correlation with the worst metric against it;
the K worst scenarios (table, north-east plots, links to their run folders).
Figures go to DIR/figures/, linked with relative paths.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .montecarlo import PEAK_FORMATION
from .statistics import rate, spearman
from .studystore import atomic_write_text

N_TIME_BINS = 5


def _compact(a) -> str:
    a = np.asarray(a, float)
    if a.size and np.all(a == a.flat[0]):
        return f"{a.flat[0]:g}"
    return str(np.round(a, 6).tolist())


def _pct(x: float) -> str:
    """A proportion in per cent: one decimal, two significant digits below 1 %."""
    return f"{100 * x:.2g}" if 0 < x < 0.01 else f"{100 * x:.1f}"


def _fmt_rate(r: dict) -> str:
    if not r["n"]:
        return "n/a (no successful solve)"
    return f"{r['k']}/{r['n']} = {_pct(r['rate'])} % (95 % Wilson interval {_pct(r['lo'])} to {_pct(r['hi'])} %)"


def group_rates(ds, column: str) -> list[tuple[str, dict]]:
    col = ds[column].values
    out = []
    for v in sorted(set(col.tolist()), key=str):
        out.append((str(v), rate(ds["collision"].values[col == v])))
    return out


def time_bin_rates(ds, column: str, edges) -> list[tuple[str, dict]]:
    t = ds[column].values.astype(float)
    out = []
    for k in range(len(edges) - 1):
        lo, hi = edges[k], edges[k + 1]
        sel = (t >= lo) & ((t < hi) | ((k == len(edges) - 2) & (t <= hi)))
        out.append((f"[{lo:g}, {hi:g}{']' if k == len(edges) - 2 else ')'} s", rate(ds["collision"].values[sel])))
    return out


def most_telling(ds, columns, metric) -> tuple[str | None, float]:
    """The numeric parameter column with the largest |Spearman rho| against `metric`."""
    best, rho_best = None, 0.0
    for c in columns:
        if ds[c].dtype.kind not in "fi":
            continue
        rho = spearman(ds[c].values, ds[metric].values)
        if np.isfinite(rho) and abs(rho) > abs(rho_best):
            best, rho_best = c, rho
    return best, rho_best


def _rate_table(title, rows) -> list[str]:
    lines = [f"| {title} | scenarios | collisions | rate | 95 % interval |", "|---|---|---|---|---|"]
    for name, r in rows:
        if r["n"]:
            lines.append(f"| {name} | {r['n']} | {r['k']} | {_pct(r['rate'])} % | {_pct(r['lo'])} - {_pct(r['hi'])} % |")
        else:
            lines.append(f"| {name} | 0 | 0 | n/a | n/a |")
    return lines


def _bar(ax, rows, title):
    names = [n for n, _ in rows]
    p = np.array([r["rate"] if r["n"] else np.nan for _, r in rows]) * 100
    lo = np.array([r["lo"] if r["n"] else np.nan for _, r in rows]) * 100
    hi = np.array([r["hi"] if r["n"] else np.nan for _, r in rows]) * 100
    x = np.arange(len(rows))
    ax.bar(x, np.nan_to_num(p), color="tab:red", alpha=0.6)
    ax.errorbar(x, p, yerr=[np.clip(p - lo, 0, None), np.clip(hi - p, 0, None)], fmt="none", ecolor="k", capsize=3)
    ax.set_xticks(x, names, rotation=30, fontsize=8)
    ax.set_ylabel("collision rate [%]")
    ax.set_title(title, fontsize=9)
    ax.grid(True, axis="y", lw=0.3)


def write_report(ds, study, base, out, worst_dirs) -> Path:
    import matplotlib.pyplot as plt

    from .. import plotting as P
    from ..results import read_netcdf

    out = Path(out)
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    n = ds.sizes["scenario"]
    ok = ds["success"].values.astype(bool)
    design = base.scenario.design
    peak = PEAK_FORMATION
    metric = study.worst_metric
    L = [f"# Monte Carlo study: {base.scenario.case} ({base.scenario.design_name})", ""]
    L += [f"{base.scenario.title}", ""]
    L += [f"- scenarios: {n}, seed {study.seed}, {study.width} scenarios per vmapped solve and device",
          f"- safety distance: {study.safety_distance:g} m (collision: two vessels closer than that at a saved time)",
          f"- output times: {len(base.scenario.ts)} from {base.scenario.ts[0]:g} to {base.scenario.ts[-1]:g} s, "
          f"solver {base.scenario.settings.solver}",
          "- varied:"]
    for it in study.items:
        if it.dist == "choice":
            desc = "one of " + ", ".join(map(str, it.values))
        elif it.dist == "normal":
            desc = f"normal, mean {_compact(it.a)}, std {_compact(it.b)}"
        else:
            desc = f"{it.dist} from {_compact(it.a)} to {_compact(it.b)}"
        mode = " (offset added to the config's value)" if it.add else (f" (added to {it.relative_to})" if it.relative_to else "")
        L.append(f"  - `{it.path}`: {desc}{mode}")
    L += ["", "## Solves", ""]
    L.append(f"{int(ok.sum())} of {n} scenarios solved; {int((~ok).sum())} failed.")
    if (~ok).any():
        reasons = ds["reason"].values[~ok]
        L += ["", "| failure reason | scenarios |", "|---|---|"]
        for r in sorted(set(reasons.tolist())):
            L.append(f"| {r} | {int(np.sum(reasons == r))} |")
    L += ["", "## Collisions", ""]
    L.append(f"Collision rate over the successful solves: {_fmt_rate(rate(ds['collision'].values))}.")
    bar_groups = []
    for c in study.choice_columns:
        rows = group_rates(ds, c)
        L += ["", *_rate_table(f"`{c}`", rows)]
        bar_groups.append((f"by {c}", rows))
    if study.fault_time is not None:
        it = next(i for i in study.items if i.path == study.fault_time)
        t = ds[study.fault_time].values.astype(float)
        lo = float(np.min(it.a)) if it.dist in ("uniform", "loguniform") else float(np.nanmin(t))
        hi = float(np.max(it.b)) if it.dist in ("uniform", "loguniform") else float(np.nanmax(t))
        if hi > lo:
            rows = time_bin_rates(ds, study.fault_time, np.linspace(lo, hi, N_TIME_BINS + 1))
            L += ["", *_rate_table(f"`{study.fault_time}`", rows)]
            bar_groups.append((f"by {study.fault_time}", rows))
    if bar_groups:
        fig, axes = plt.subplots(1, len(bar_groups), figsize=(4.5 * len(bar_groups), 3.6), squeeze=False)
        for ax, (title, rows) in zip(axes[0], bar_groups):
            _bar(ax, rows, title)
        P.save(fig, figs / "collision_rates.png")
        L += ["", "![collision rates with 95 % Wilson intervals](figures/collision_rates.png)"]

    L += ["", "## Distributions", ""]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, name, unit in ((axes[0], "min_distance", "m"), (axes[1], peak, "")):
        v = ds[name].values.astype(float)
        v = v[np.isfinite(v)]
        if v.size:
            ax.hist(v, bins=min(50, max(5, int(np.sqrt(v.size)))), color="tab:blue", alpha=0.8)
        if name == "min_distance" and study.safety_distance > 0:
            ax.axvline(study.safety_distance, color="tab:red", lw=1.2, label=f"safety distance {study.safety_distance:g} m")
            ax.legend(fontsize=8)
        ax.set_xlabel(f"{name} [{unit}]" if unit else name)
        ax.set_ylabel("scenarios")
        ax.grid(True, lw=0.3)
    axes[0].set_title("minimum distance between two vessels", fontsize=9)
    axes[1].set_title("peak formation error after the fault", fontsize=9)
    P.save(fig, figs / "histograms.png")
    L.append("![histograms](figures/histograms.png)")
    for name in ("min_distance", peak):
        v = ds[name].values.astype(float)
        v = v[np.isfinite(v)]
        if v.size:
            q = np.percentile(v, [0, 5, 50, 95, 100])
            L.append("")
            L.append(f"`{name}`: min {q[0]:.4g}, 5 % {q[1]:.4g}, median {q[2]:.4g}, 95 % {q[3]:.4g}, max {q[4]:.4g}")

    col, rho = most_telling(ds, study.columns, metric)
    if col is not None:
        fig, ax = plt.subplots(figsize=(6, 4))
        coll = ds["collision"].values > 0.5
        x, y = ds[col].values, ds[metric].values
        ax.scatter(x[~coll], y[~coll], s=8, alpha=0.6, label="no collision")
        ax.scatter(x[coll], y[coll], s=8, alpha=0.8, color="tab:red", label="collision")
        ax.set_xlabel(col)
        ax.set_ylabel(metric)
        ax.set_title(f"{metric} against {col} (Spearman rho = {rho:.2f})", fontsize=9)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
        P.save(fig, figs / "scatter.png")
        L += ["", "## What matters most", "",
              f"Of the varied numbers, `{col}` has the largest rank correlation with `{metric}` (Spearman rho = {rho:.2f}).",
              "", "![scatter](figures/scatter.png)"]

    L += ["", f"## The {len(worst_dirs)} worst scenarios by `{metric}`", ""]
    if worst_dirs:
        cols = [c for c in study.columns if ds[c].dtype.kind not in "fi"] + [metric, "min_distance_time"]
        L.append("| rank | scenario | " + " | ".join(f"`{c}`" for c in cols) + " | run folder |")
        L.append("|---" * (len(cols) + 3) + "|")
        for rank, i, d in worst_dirs:
            vals = [ds[c].values[i] for c in cols]
            txt = [f"{v:.4g}" if isinstance(v, (float, np.floating)) else str(v) for v in vals]
            rel = d.relative_to(out)
            L.append(f"| {rank} | {i} | " + " | ".join(txt) + f" | [{rel}]({rel}/) |")
        k = len(worst_dirs)
        ncol = min(k, 3)
        nrow = (k + ncol - 1) // ncol
        fig, axes = plt.subplots(nrow, ncol, figsize=(5 * ncol, 4.6 * nrow), squeeze=False)
        for ax in axes.ravel()[k:]:
            ax.axis("off")
        for ax, (rank, i, d) in zip(axes.ravel(), worst_dirs):
            tr = read_netcdf(d / "trajectory.nc")
            P.north_east(ax, tr.eta.values, path_xy=P.path_xy(design.path, tr.theta.values) if "theta" in tr else None,
                         n_ships=6)
            ax.set_title(f"rank {rank}: scenario {i}, {metric} = {float(ds[metric].values[i]):.3g}", fontsize=9)
        P.save(fig, figs / "worst_north_east.png")
        L += ["", "![north-east plots of the worst scenarios](figures/worst_north_east.png)"]
    L += ["", "The table of every scenario is in `scenarios.csv` / `scenarios.nc`; timings are in `run.json`.", ""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(L))
    return path
