"""report.md and its figures for a Monte Carlo study table.

Sections: what was studied (the base config and its title, every fault of it with its
parameters, every varied entry with its distribution, n, seed, safety distance); the
solves (successes, failures by reason); the collision rate with its 95 % Wilson
interval, over the whole run and after the fault, overall, per value of every choice
parameter (e.g. the failing vessel) and per fault-time bin; with --rare, the rare event's
probability by subset simulation beside the plain count (rare_section); the distributions of the
distances and the peak errors (after the fault; relative to the healthy twin when the
study has one); the parameter with the largest rank correlation with the worst metric;
the K worst scenarios (their sampled values, north-east plots, links to their run
folders). The report says so where a column is constant (no figure then), empty (no
scenario had a fault) or where the worst scenarios tie, instead of drawing empty
figures or ranking ties. Figures go to DIR/figures/, linked with relative paths.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..config.paths import format_path
from ..metrics import table as metric_table
from .statistics import rate, spearman
from .study_store import atomic_write_text

N_TIME_BINS = 5
PEAK = "peak_formation_error_after_fault"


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
        return "n/a (no scenario)"
    return f"{r['k']}/{r['n']} = {_pct(r['rate'])} % (95 % Wilson interval {_pct(r['lo'])} to {_pct(r['hi'])} %)"


def _label(name: str) -> str:
    u = metric_table.unit(name)
    return f"{name} [{u}]" if u else name


def group_rates(ds, column: str, flag: str = "collision") -> list[tuple[str, dict]]:
    col = ds[column].values
    out = []
    for v in sorted(set(col.tolist()), key=str):
        out.append((str(v), rate(ds[flag].values[col == v])))
    return out


def time_bin_rates(ds, column: str, edges, flag: str = "collision") -> list[tuple[str, dict]]:
    t = ds[column].values.astype(float)
    out = []
    for k in range(len(edges) - 1):
        lo, hi = edges[k], edges[k + 1]
        sel = (t >= lo) & ((t < hi) | ((k == len(edges) - 2) & (t <= hi)))
        out.append((f"[{lo:g}, {hi:g}{']' if k == len(edges) - 2 else ')'} s", rate(ds[flag].values[sel])))
    return out


def column_state(v) -> tuple[str, float]:
    """('empty' | 'constant' | 'varies', value): how a metric column of the successful
    scenarios looks (NaN: no value, e.g. no fault)."""
    v = np.asarray(v, float)
    v = v[~np.isnan(v)]
    if v.size == 0:
        return "empty", float("nan")
    if np.all(v == v[0]):
        return "constant", float(v[0])
    return "varies", float("nan")


def tie_note(values, worst, metric: str) -> str:
    """A sentence when the worst scenarios tie (all of them, or the last with unlisted
    ones), else "". values: the metric over the successful scenarios; worst: the listed ones."""
    values = np.asarray(values, float)
    worst = np.asarray(worst, float)
    if worst.size == 0:
        return ""
    tied = int(np.sum(values == worst[-1]))
    listed = int(np.sum(worst == worst[-1]))
    if worst.size > 1 and np.all(worst == worst[0]):
        return (f"All {worst.size} tie at `{metric}` = {worst[0]:.6g} ({tied} scenarios share that value): "
                "their order is by scenario index, not by severity.")
    if tied > listed:
        return (f"The last of them ties with {tied - listed} scenario(s) not listed at `{metric}` = {worst[-1]:.6g} "
                "(ties are broken by scenario index).")
    return ""


def most_telling(ds, columns, metric) -> tuple[str | None, float]:
    """The numeric parameter column with the largest |Spearman rho| against `metric`
    (constant columns and NaN entries left out)."""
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


def _rates_plot(ax, rows, title):
    """The rate of each group as a dot with its 95 % Wilson interval as a line, and k/n
    written above: with no collision the dots sit at 0 and the lines are upper bounds."""
    names = [n for n, _ in rows]
    p = np.array([r["rate"] if r["n"] else np.nan for _, r in rows]) * 100
    lo = np.array([r["lo"] if r["n"] else np.nan for _, r in rows]) * 100
    hi = np.array([r["hi"] if r["n"] else np.nan for _, r in rows]) * 100
    x = np.arange(len(rows))
    ax.vlines(x, lo, hi, color="k", lw=1.2, label="95 % Wilson interval")
    ax.plot(x, p, "o", color="tab:red", label="collision rate")
    for xi, (_, r) in zip(x, rows):
        if r["n"]:
            ax.annotate(f"{r['k']}/{r['n']}", (xi, r["hi"] * 100), textcoords="offset points", xytext=(0, 3),
                        ha="center", fontsize=7)
    ax.set_xticks(x, names, rotation=30, fontsize=8)
    ax.set_ylim(-2, 105)
    ax.set_ylabel("collision rate [%]")
    if all(r["k"] == 0 for _, r in rows):
        title += " (no collision: the lines are upper bounds)"
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(True, axis="y", lw=0.3)


def _fault_lines(cfg: dict, study) -> list[str]:
    """One line per [[faults]] table of the base config: its kind and parameters, with
    the varied ones named as such."""
    varied = {it.path for it in study.items}
    out = []
    for k, f in enumerate(cfg.get("faults", [])):
        name = format_path(("faults", k))  # 1-based, as every path a user writes
        parts = []
        for key, v in f.items():
            if key == "kind":
                continue
            path = f"{name}.{key}"
            text = f"{v:g}" if isinstance(v, float) else json.dumps(v)
            parts.append(f"{key} = {text}" + (" (varied, below)" if path in varied else ""))
        extra = [it.path.split(".", 1)[1] + " (varied, below)" for it in study.items
                 if it.path.startswith(f"{name}.") and it.path.split(".", 1)[1] not in f]
        out.append(f"  - `{name}`: {f.get('kind', '?')}, " + ", ".join(parts + extra))
    return out


def _describe_item(it) -> str:
    if it.dist == "choice":
        desc = "one of " + ", ".join(json.dumps(v) for v in it.values)
        if it.weights is not None:
            desc += " with weights " + ", ".join(f"{w:.3g}" for w in it.weights)
    elif it.dist == "normal":
        desc = f"normal, mean {_compact(it.a)}, std {_compact(it.b)}"
    else:
        desc = f"{it.dist} from {_compact(it.a)} to {_compact(it.b)}"
    mode = " (offset added to the config's value)" if it.add else (f" (added to {it.relative_to})" if it.relative_to else "")
    return f"  - `{it.path}`: {desc}{mode}"


def solver_line(sc, safety_distance=None) -> str:
    """The report line of the output times and the solver (with the safety distance)."""
    s = sc.settings
    line = (f"- output times: {len(sc.ts)} from {sc.ts[0]:g} to {sc.ts[-1]:g} s, solver {s.solver}, "
            f"rtol {s.rtol:g}, atol {s.atol:g}")
    return line + (f"; safety distance {safety_distance:g} m" if safety_distance is not None else "")


def fault_section(base, study) -> list[str]:
    """The report lines of the base config's faults, each with its parameters."""
    faults = _fault_lines(base.cfg, study)
    return ["- faults of the base config:" if faults else "- faults: none in the base config"] + faults


def studied_section(ds, study, base, config_name=None) -> list[str]:
    sc = base.scenario
    n = ds.sizes["scenario"]
    src = f"`{config_name}`" if config_name else "a config given as a dict"
    L = [f"# Monte Carlo study: {sc.case} ({sc.design_name})", "", f"{sc.title}", "", "## What was studied", ""]
    L += [f"- base config: {src}, case {sc.case}, \"{sc.title}\"",
          f"- scenarios: n = {n}, seed {study.seed}, {study.width} scenarios per vmapped solve and device",
          f"- safety distance: {study.safety_distance:g} m (collision: two vessels closer than that at an output time)",
          solver_line(sc)]
    L += fault_section(base, study)
    L += ["- varied:"] + [_describe_item(it) for it in study.items]
    if study.compare_healthy:
        L.append("- each scenario was also solved without its faults (the healthy twin, over the scenario's fault "
                 "window): the table's `NAME_healthy` and `NAME_vs_healthy` = NAME - NAME_healthy")
    return L


def _sig(x: float) -> str:
    return f"{x:.3g}"


def rare_section(rare: dict, figs: Path | None = None) -> list[str]:
    """The rare-event section (experiments.rare_study.summary's dict): the estimate beside
    the plain study's count, the solves, the levels with their thresholds; with `figs` the
    levels drawn as the estimated tail P(metric < b) against b."""
    pl = rare["plain"]
    word = "below" if rare["op"] == "<" else "above"
    plain_cov = f"{math.sqrt((1 - pl['rate']) / (pl['n'] * pl['rate'])):.3f}" if pl["k"] else "-"
    L = ["", f"## Rare event: P(`{rare['event']}`)", "",
         f"Subset simulation (Au & Beck 2001; adaptive conditional sampling, Papaioannou et al. 2015) in the "
         f"standard-normal coordinates of the varied space, {rare['n']} samples per level, p0 = {rare['p0']:g}; "
         "level 1 is the first scenarios of this study, every later sample a scenario built and solved like them "
         "(docs/worst_case.md).", "",
         "| estimate | P | 95 % interval | coefficient of variation | solves |", "|---|---|---|---|---|",
         f"| subset simulation | {_sig(rare['p'])} | {_sig(rare['lo'])} - {_sig(rare['hi'])} | {rare['cov']:.3f} "
         f"(levels fully correlated: {rare['cov_upper']:.3f}) | {rare['solves']} |",
         f"| plain study (Wilson) | {pl['k']}/{pl['n']} = {_sig(pl['rate'])} | {_sig(pl['lo'])} - {_sig(pl['hi'])} | "
         f"{plain_cov} | {pl['n']} |", ""]
    if not rare["reached"]:
        L += [f"The target was not reached within {len(rare['levels'])} levels: fewer than n p0 samples of the last "
              f"level are {word} {rare['threshold']:g}, and the estimate rests on the few that are.", ""]
    if rare["p"] > 0:
        L.append(f"Relative half-width of the interval: {100 * rare['relative_half_width']:.1f} %. Plain sampling "
                 f"needs about (1.96 / {rare['relative_half_width']:.3f})^2 (1 - P) / P = "
                 f"{rare['plain_solves_same_precision']:.3g} solves for the same precision at this P "
                 f"({rare['plain_solves_same_precision'] / rare['solves']:.3g} times the {rare['solves']} used).")
    L += ["", "| level | threshold of the level | P(level) | conditional p | gamma (chain correlation) | acceptance | "
          "coefficient of variation | solves |", "|---|---|---|---|---|---|---|---|"]
    cum = 1.0
    for lv in rare["levels"]:
        cum *= lv["p"]
        acc = "-" if not math.isfinite(lv["acceptance"]) else f"{lv['acceptance']:.2f}"
        L.append(f"| {lv['index']} | `{rare['metric']}` {rare['op']}{'' if lv['final'] else '='} "
                 f"{lv['metric_threshold']:.4g}{' (the event)' if lv['final'] else ''} | {_sig(cum)} | {lv['p']:.3g} | "
                 f"{lv['gamma']:.2f} | {acc} | {lv['cov']:.3f} | {lv['solves']} |")
    w = rare["worst_sample"]
    if math.isfinite(w["metric"]):
        L += ["", f"The most extreme sample the levels saw: `{rare['metric']}` = {w['metric']:.4g} (batch {w['batch']})."]
    if figs is not None and len(rare["levels"]) > 1:
        import matplotlib.pyplot as plt

        from .. import plotting as P

        b = [lv["metric_threshold"] for lv in rare["levels"]]
        p = np.cumprod([lv["p"] for lv in rare["levels"]])
        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        ax.semilogy(b, p, "o-", color="tab:blue", label="subset levels")
        ax.errorbar([b[-1]], [rare["p"]], yerr=[[rare["p"] - rare["lo"]], [rare["hi"] - rare["p"]]], fmt="s",
                    color="tab:red", capsize=4, label="estimate, 95 % interval")
        ax.axvline(rare["threshold"], color="k", lw=0.8, ls="--")
        ax.set_xlabel(_label(rare["metric"]))
        ax.set_ylabel(f"P({rare['metric']} {rare['op']} threshold)")
        ax.set_title(f"P({rare['event']}) = {rare['p']:.3g}", fontsize=9)
        ax.grid(True, which="both", lw=0.3)
        ax.legend(fontsize=8)
        P.save(fig, figs / "rare_levels.png")
        L += ["", "![subset levels: the estimated tail of the metric](figures/rare_levels.png)"]
    return L


def write_report(ds, study, base, out, worst_dirs, config_name=None, rare=None) -> Path:
    import matplotlib.pyplot as plt

    from .. import plotting as P
    from ..results import read_netcdf

    out = Path(out)
    figs = out / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    n = ds.sizes["scenario"]
    ok = ds["success"].values.astype(bool)
    design = base.scenario.design
    metric = study.worst_metric
    fault = ~np.isnan(ds["fault_start"].values.astype(float)) & ok
    L = studied_section(ds, study, base, config_name)

    L += ["", "## Solves", ""]
    L.append(f"{int(ok.sum())} of {n} scenarios solved; {int((~ok).sum())} failed. "
             f"{int(fault.sum())} of the solved scenarios have a fault that touches a vessel or link, "
             f"{int((ok & ~fault).sum())} have none (their after-fault metrics are empty).")
    if (~ok).any():
        reasons = ds["reason"].values[~ok]
        L += ["", "| failure reason | scenarios |", "|---|---|"]
        for r in sorted(set(reasons.tolist())):
            L.append(f"| {r} | {int(np.sum(reasons == r))} |")

    L += ["", "## Collisions", ""]
    L.append(f"Over the whole run (successful solves): {_fmt_rate(rate(ds['collision'].values))}.")
    L.append(f"After the fault (scenarios with a fault): {_fmt_rate(rate(ds['collision_after_fault'].values))}.")
    tmin, tf = ds["min_distance_time"].values.astype(float), ds["fault_start"].values.astype(float)
    before = fault & (tmin < tf)
    if before.any():
        L += ["", f"In {int(before.sum())} of the {int(fault.sum())} scenarios with a fault the closest approach of the "
              "whole run came before the fault (the start-up transient): `min_distance_after_fault` is the one that "
              "measures the fault."]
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
        fig, axes = plt.subplots(1, len(bar_groups), figsize=(4.5 * len(bar_groups), 3.8), squeeze=False)
        for ax, (title, rows) in zip(axes[0], bar_groups):
            _rates_plot(ax, rows, title)
        P.save(fig, figs / "collision_rates.png")
        L += ["", "![collision rates (dots) with 95 % Wilson intervals (lines)](figures/collision_rates.png)"]

    if rare is not None:
        L += rare_section(rare, figs)

    L += ["", "## Distributions", ""]
    names = ["min_distance", "min_distance_after_fault", PEAK]
    if study.compare_healthy:
        names += ["min_distance_after_fault_vs_healthy", f"{PEAK}_vs_healthy"]
    drawn = []
    for name in names:
        v = ds[name].values.astype(float)[ok]
        state, value = column_state(v)
        if state == "empty":
            L.append(f"- `{name}`: empty in every scenario (no scenario has a fault); no histogram")
        elif state == "constant":
            L.append(f"- `{name}`: {value:.6g} in all {int(np.sum(~np.isnan(v)))} scenarios with a value "
                     "(a degenerate column); no histogram")
        else:
            f = v[np.isfinite(v)]
            q = np.percentile(f, [0, 5, 50, 95, 100])
            L.append(f"- `{name}` ({f.size} scenarios): min {q[0]:.4g}, 5 % {q[1]:.4g}, median {q[2]:.4g}, "
                     f"95 % {q[3]:.4g}, max {q[4]:.4g}")
            drawn.append((name, f))
    if drawn:
        fig, axes = plt.subplots(1, len(drawn), figsize=(4.2 * len(drawn), 3.6), squeeze=False)
        for ax, (name, f) in zip(axes[0], drawn):
            ax.hist(f, bins=min(50, max(5, int(np.sqrt(f.size)))), color="tab:blue", alpha=0.8)
            if name.startswith("min_distance") and not name.endswith("_vs_healthy") and study.safety_distance > 0:
                ax.axvline(study.safety_distance, color="tab:red", lw=1.2, label=f"safety distance {study.safety_distance:g} m")
                ax.legend(fontsize=8)
            ax.set_xlabel(_label(name), fontsize=8)
            ax.set_ylabel("scenarios")
            ax.grid(True, lw=0.3)
        P.save(fig, figs / "histograms.png")
        L += ["", "![histograms](figures/histograms.png)"]

    v = ds[metric].values.astype(float)
    state, value = column_state(v[ok])
    col, rho = most_telling(ds, study.columns, metric) if state == "varies" else (None, 0.0)
    L += ["", "## What matters most", ""]
    if state == "empty":
        L.append(f"`{metric}` is empty in every scenario (no scenario has a fault), so nothing can be ranked by it.")
    elif state == "constant":
        L.append(f"`{metric}` is {value:.6g} in every scenario with a value: no varied number changes it, so no "
                 "rank correlation and no scatter plot. Choose another `worst_metric` (e.g. an after-fault one).")
    elif col is None:
        L.append(f"No varied number has a rank correlation with `{metric}` (each is constant or a choice).")
    else:
        fig, ax = plt.subplots(figsize=(6, 4))
        coll = ds["collision"].values > 0.5
        x, y = ds[col].values, v
        ax.scatter(x[~coll], y[~coll], s=8, alpha=0.6, label="no collision")
        ax.scatter(x[coll], y[coll], s=8, alpha=0.8, color="tab:red", label="collision")
        ax.set_xlabel(_label(col) if col in metric_table.columns(True) else col)
        ax.set_ylabel(_label(metric))
        ax.set_title(f"{metric} against {col} (Spearman rho = {rho:.2f})", fontsize=9)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
        P.save(fig, figs / "scatter.png")
        nv = int(np.sum(~np.isnan(v) & ok))
        L += [f"Of the varied numbers, `{col}` has the largest rank correlation with `{metric}` "
              f"(Spearman rho = {rho:.2f}, over the {nv} scenarios where `{metric}` has a value).",
              "", "![scatter](figures/scatter.png)"]

    L += ["", f"## The {len(worst_dirs)} worst scenarios by `{metric}`", ""]
    if worst_dirs:
        note = tie_note(v[ok], np.array([v[i] for _, i, _ in worst_dirs]), metric)
        if note:
            L += [note, ""]
        cols = list(study.columns) + [metric] + (["fault_start"] if metric != "fault_start" else [])
        L.append("| rank | scenario | " + " | ".join(f"`{c}`" for c in cols) + " | run folder |")
        L.append("|---" * (len(cols) + 3) + "|")
        for rank, i, d in worst_dirs:
            vals = [ds[c].values[i] for c in cols]
            txt = [f"{x:.4g}" if isinstance(x, (float, np.floating)) else str(x) for x in vals]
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
            ax.set_title(f"rank {rank}: scenario {i}, {metric} = {float(v[i]):.3g}", fontsize=9)
        P.save(fig, figs / "worst_north_east.png")
        L += ["", "![north-east plots of the worst scenarios](figures/worst_north_east.png)"]
        if not study.worst_figures:
            first = worst_dirs[0][2].relative_to(out)
            L += ["", f"Each run folder holds the run's trajectory, metrics and config; `formation-jax plot "
                      f"STUDY/{first}` draws its own figures (STUDY: this report's folder), or the study does with "
                      f"`--worst-figures`."]
    elif state != "empty":
        L.append("None kept (`worst = 0`).")
    L += ["", "The table of every scenario is in `scenarios.csv` / `scenarios.nc` (an empty cell: no value, e.g. an "
          "after-fault metric of a scenario without a fault, or a failed solve); timings are in `run.json`.", ""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(L))
    return path
