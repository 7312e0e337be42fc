"""`worst(config, metric, budget, out, ...)`: the worst case of the space a config's
[montecarlo] section declares (experiments.worst), its run, and the plain Monte Carlo
study of the same number of solves beside it (docs/worst_case.md).

    DIR/worst.toml        the worst scenario's full config (formation-jax run reproduces it)
    DIR/run/              its run folder (pipeline.write_outputs): trajectory.nc, metrics.json,
                          config.toml, figures, animation.gif
    DIR/search.csv        one row per batch of the search: phase, combination, generation,
                          solves so far, the batch's best, the best so far
    DIR/points.csv        every point solved by the search: its phase and generation, the
                          varied values, every metric (the montecarlo table's columns)
    DIR/montecarlo.csv    the plain study: n = budget scenarios of seed S on the same engine
    DIR/convergence.png   the best so far against the solves, search and plain study
    DIR/report.md         what was searched, the worst case and how it happens, the comparison
    DIR/search.json       the settings and the numbers of the report

The folder is written whole at the end (formation_jax.outputs.write_folder): an
interrupted search leaves nothing (it is not resumable; it is deterministic by seed, so
a rerun gives the same result).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..metrics import table as metric_table
from .space import SIGMAS, Space
from .worst import EngineGradient, EngineObjective, SearchResult, check_metric, default_popsize, search, smooth_metric_for


@dataclass
class WorstResult:
    search: SearchResult
    space: Space
    metric: str
    config: dict  # the worst scenario's config
    row: dict  # its row of the search table (every varied value and metric)
    plain: dict | None  # the plain study's table (columns -> arrays)
    plain_best: float
    plain_index: int
    run_metric: float  # the metric of the worst scenario's single run (run/metrics.json)
    seconds: dict


def prepare(config, metric, budget, *, seed=None, sigmas=SIGMAS, overrides=()):
    """Every check before a solve: the config, its [montecarlo] section (probe scenarios
    built), the metric, the budget, a space with something continuous."""
    from .runner import check_study
    from .study_command import load
    from .study_spec import parse_study

    if not isinstance(budget, int) or isinstance(budget, bool) or budget <= 0:
        raise ConfigError(f"--budget {budget!r} must be a positive whole number of solves, e.g. 1000")
    cfg, text = load(config, overrides)
    study = parse_study(cfg, seed=seed)
    space = Space.of(cfg, study, sigmas)
    if space.d == 0:
        raise ConfigError("the [montecarlo] section varies nothing continuous (only choices or values that cannot vary); "
                          "the worst case of a finite set of choices is a Monte Carlo study or a sweep over them")
    base = check_study(cfg, study, text)
    check_metric(metric, study.compare_healthy, base.scenario)
    return cfg, study, space, base


def worst(config, metric, budget, out=None, *, maximize=None, seed=None, sigmas=SIGMAS, overrides=(), progress=False,
          overwrite=False, popsize=None, compare=True, refine=True, outputs=True) -> WorstResult:
    """Search the worst case (module docstring). maximize=None: the metric's worst direction
    (smallest for the distances, largest for the others, as `montecarlo --worst-metric`)."""
    from ..outputs import check_folder
    from ..feedback import Solving
    from .runner import MonteCarloSource, engine_for, run_source

    cfg, study, space, base = prepare(config, metric, budget, seed=seed, sigmas=sigmas, overrides=overrides)
    if out is not None:
        check_folder(out, "worst", overwrite)  # refused before the search, not after it
    if maximize is None:
        maximize = not metric_table.smaller_is_worse(metric)
    engine = engine_for(base, study.width, study.safety_distance, healthy=study.compare_healthy)
    lam = int(popsize or default_popsize(space.d, engine.block))
    design = base.scenario.design_name
    t0 = time.perf_counter()
    bar = Solving(progress, budget, 0, "worst", design)
    objective = EngineObjective(space, base, engine, metric, on_block=bar.update)
    smooth = smooth_metric_for(metric) if refine else None
    gradient = EngineGradient(space, smooth) if smooth else None

    def on_batch(row):
        if row["phase"] == "gradient":
            bar.update(row["batch_size"])
        if np.isfinite(row["best"]):
            bar.postfix(f"{row['phase']}, best {metric} {row['best']:.4g}")

    if gradient is not None:
        _cost = gradient.cost

        def cost(x, combo):
            if not gradient._ready:
                bar.postfix(f"compiling the gradient of {smooth} (forward mode, a minute or more)")
            return _cost(x, combo)

        gradient.cost = cost
    res = search(space, objective, budget, seed=study.seed, maximize=maximize, gradient=gradient, popsize=lam,
                 on_batch=on_batch)
    bar.close()
    t_search = time.perf_counter() - t0
    tabs = [_with_index(t, k) for k, t in enumerate(objective.tables)]
    table = {k: np.concatenate([t[k] for t in tabs]) for k in tabs[0]} if tabs else {}
    plain, plain_best, plain_index = None, float("nan"), -1
    t1 = time.perf_counter()
    if compare:
        src = MonteCarloSource(cfg, replace(study, n=budget))
        plain, _ = run_source(src, base, engine, progress=progress, desc="plain montecarlo")
        v = np.asarray(plain[metric], float)
        if np.any(~np.isnan(v)):
            j = int(np.nanargmax(v) if maximize else np.nanargmin(v))
            plain_best, plain_index = float(v[j]), int(plain["index"][j])
    t_plain = time.perf_counter() - t1
    u = space.unit_from_box(res.x[None])[0]
    conf, _ = space.config_for(u, res.combo)
    if "title" in conf:  # the base config's title describes the base scenario, not this one
        conf["title"] = (f"worst {metric} found by formation-jax worst ({space.describe_combo(res.combo)}) "
                         f"in the space of: {conf['title']}")
    row = _row_of(table, res, metric)
    result = WorstResult(res, space, metric, conf, row, plain, plain_best, plain_index, float("nan"),
                         {"search_s": t_search, "plain_s": t_plain})
    if out is not None and outputs:
        write(result, out, study, base, config_name=config if not isinstance(config, dict) else None,
              progress=progress, overwrite=overwrite, table=table)
    result.seconds["all_s"] = time.perf_counter() - t0
    return result


def _with_index(tab: dict, batch: int) -> dict:
    """A batch's table with global point numbers (in order of evaluation)."""
    t = dict(tab)
    t["batch"] = np.full(len(t["index"]), batch, dtype=np.int64)
    return t


def _row_of(table: dict, res: SearchResult, metric: str) -> dict:
    """The search table's row of the worst point (the first point with its value)."""
    if not table:
        return {}
    v = np.asarray(table[metric], float)
    hit = np.flatnonzero(v == res.value)
    if not hit.size:
        return {}
    j = int(hit[0])
    return {k: (a[j].item() if hasattr(a[j], "item") else a[j]) for k, a in table.items()}


# ------------------------------------------------------------------ outputs
def write(result: WorstResult, out, study, base, config_name=None, progress=False, overwrite=False, table=None):
    from ..animation import animate
    from ..cases import build_scenario
    from ..config import dump_toml
    from ..outputs import write_folder
    from ..pipeline import run, write_outputs
    from ..feedback import Writing
    from .study_store import atomic_write_text

    res, metric = result.search, result.metric
    writing = Writing(progress, 6)

    def fill(tmp: Path):
        text = (f"# The worst case of {metric} ({'largest' if res.maximize else 'smallest'}) found by formation-jax worst "
                f"in the [montecarlo] space of {config_name or 'a config'} ({res.solves} solves, seed {study.seed});\n"
                "# formation-jax run of this file reproduces it.\n" + dump_toml(result.config))
        atomic_write_text(tmp / "worst.toml", text)
        sc = build_scenario(result.config, text)
        r = run(sc, check=False)
        write_outputs(sc, r, tmp / "run", plots=True, command="worst")
        result.run_metric = float(metric_table.from_metrics(r.metrics).get(metric, float("nan")))
        writing.step("worst.toml, run/")
        animate(tmp / "run")
        writing.step("run/animation.gif")
        _write_csv(tmp / "search.csv", res.history)
        _write_points(tmp / "points.csv", table, res)
        if result.plain is not None:
            _write_table(tmp / "montecarlo.csv", result.plain)
        writing.step("search.csv, points.csv, montecarlo.csv")
        _convergence(tmp / "convergence.png", result)
        writing.step("convergence.png")
        atomic_write_text(tmp / "report.md", "\n".join(report_lines(result, study, base, config_name)) + "\n")
        writing.step("report.md")
        atomic_write_text(tmp / "search.json", json.dumps(summary(result, study), indent=1) + "\n")
        writing.step("search.json")

    try:
        write_folder(out, fill, "worst", overwrite)
    finally:
        writing.close()


def _write_csv(path: Path, rows: list[dict]):
    import pandas as pd

    from .study_store import atomic_write_text

    atomic_write_text(path, pd.DataFrame(rows).to_csv(index=False, float_format="%.17g"))


def _write_table(path: Path, table: dict):
    import pandas as pd

    from .study_store import atomic_write_text

    atomic_write_text(path, pd.DataFrame(table).to_csv(index=False, float_format="%.17g"))


def _write_points(path: Path, table: dict, res: SearchResult):
    """Every solved point of the search: phase and generation of its batch, then the table."""
    import pandas as pd

    from .study_store import atomic_write_text

    if not table:
        atomic_write_text(path, "")
        return
    phases = [(ph, g) for ph, g, X, c, v in res.evaluations]
    df = pd.DataFrame(table).drop(columns=["index"])
    b = df.pop("batch").to_numpy()
    df.insert(0, "generation", [phases[k][1] for k in b])
    df.insert(0, "phase", [phases[k][0] for k in b])
    df.insert(0, "point", np.arange(len(df)))
    atomic_write_text(path, df.to_csv(index=False, float_format="%.17g"))


def _plain_curve(result: WorstResult):
    v = np.asarray(result.plain[result.metric], float)
    s = np.where(np.isnan(v), np.inf if not result.search.maximize else -np.inf, v)
    best = np.maximum.accumulate(s) if result.search.maximize else np.minimum.accumulate(s)
    return np.arange(1, len(v) + 1), np.where(np.isfinite(best), best, np.nan)


def best_at(result: WorstResult, solves: int) -> tuple[float, float]:
    """(search, plain study) best value after `solves` solves."""
    h = [r for r in result.search.history if r["solves"] <= solves and np.isfinite(r["best"])]
    s = h[-1]["best"] if h else float("nan")
    p = float("nan")
    if result.plain is not None:
        n, c = _plain_curve(result)
        p = float(c[min(solves, len(c)) - 1]) if solves >= 1 else float("nan")
    return s, p


def _convergence(path: Path, result: WorstResult):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = result.search
    fig, ax = plt.subplots(figsize=(7, 4.2))
    xs = [r["solves"] for r in res.history]
    ys = [r["best"] for r in res.history]
    ax.step(xs, ys, where="post", label="worst-case search (best so far)", color="C3")
    for phase, color in (("line search", "C2"), ("gradient", "C4")):
        pts = [(r["solves"], r["best"]) for r in res.history if r["phase"] == phase]
        if pts:
            ax.plot(*zip(*pts), "o", ms=3, color=color, label=f"{phase} batches")
    if result.plain is not None:
        n, c = _plain_curve(result)
        ax.step(n, c, where="post", label=f"plain Monte Carlo, n = {len(n)} (best so far)", color="C0")
    unit = metric_table.unit(result.metric)
    ax.set_xlabel("solves")
    ax.set_ylabel(f"{result.metric}" + (f" [{unit}]" if unit else ""))
    ax.set_xscale("log")
    shown = np.array([y for y in ys if np.isfinite(y)] + ([] if result.plain is None else list(c[np.isfinite(c)])))
    if shown.size and np.all(shown > 0) and shown.max() / shown.min() > 20:
        ax.set_yscale("log")  # a distance that falls by orders of magnitude
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"worst {result.metric}: search vs plain sampling", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    v = float(v)
    return "nan" if np.isnan(v) else f"{v:.6g}"


def report_lines(result: WorstResult, study, base, config_name=None) -> list[str]:
    from .study_report import _describe_item, fault_section, solver_line

    res, sp, metric = result.search, result.space, result.metric
    sc = base.scenario
    unit = metric_table.unit(metric)
    u = f" {unit}" if unit else ""
    direction = "largest" if res.maximize else "smallest"
    L = [f"# Worst case: {sc.case} ({sc.design_name})", "", sc.title, "", "## What was searched", ""]
    L += [f"- base config: `{config_name}`" if config_name else "- base config: a config given as a dict",
          f"- metric: `{metric}`, its {direction} value (the hard metric, as in a Monte Carlo table)",
          f"- budget: {res.budget} solves, seed {study.seed}; {res.solves} used",
          solver_line(sc, study.safety_distance)]
    L += fault_section(base, study)
    L += ["- the space (the [montecarlo] vary entries):"] + [_describe_item(it) for it in study.items]
    if any(c.dist == "normal" for c in sp.coords):
        L.append(f"- normal entries are searched within mean +- {sp.sigmas:g} std (`--sigmas`); a worst case beyond "
                 "that is outside the search")
    L.append(f"- {sp.d} continuous coordinates, {len(sp.combos())} combination(s) of the choices, each searched")
    L += ["", "## The worst case found", ""]
    L.append(f"`{metric}` = **{_fmt(res.value)}{u}** (the search's solve, the study engine)"
             + (f"; the single run of `worst.toml` (run/metrics.json): {_fmt(result.run_metric)}{u}"
                if np.isfinite(result.run_metric) else "") + ".")
    L.append("")
    L.append(f"Choices: {sp.describe_combo(res.combo)}.")
    L += ["", "| varied value | worst case | declared range | where in the search box |", "|---|---|---|---|"]
    vals = sp.values(sp.unit_from_box(res.x[None]))[0]
    for c, v, x in zip(sp.coords, vals, res.x):
        rng_ = (f"{c.a:g} .. {c.b:g}" if c.dist != "normal" else f"mean {c.a:g}, std {c.b:g}")
        edge = " (at the bound)" if x <= 1e-6 or x >= 1 - 1e-6 else ""
        what = f"{v:.6g}" + (f" ({(v - c.a) / c.b:+.2f} std)" if c.dist == "normal" else "")
        L.append(f"| `{c.column}` | {what} | {rng_} | {x:.3f}{edge} |")
    edges = [c.column for c, x in zip(sp.coords, res.x) if x <= 1e-6 or x >= 1 - 1e-6]
    if edges:
        L += ["", f"{len(edges)} coordinate(s) sit at a bound of the search box ({', '.join(edges)}): the worst case "
              "presses against the declared range there, and a wider range would give a worse one."]
    if result.row:
        r = result.row
        L += ["", "### How it happens", ""]
        pair = lambda k: f"{int(r[k + '_1'])} and {int(r[k + '_2'])}" if np.isfinite(r.get(k + "_1", np.nan)) else "-"  # noqa: E731
        L.append(f"- fault start t_f = {_fmt(r['fault_start'])} s; closest approach after the fault "
                 f"{_fmt(r['min_distance_after_fault'])} m between vessels {pair('min_distance_after_fault_pair')} at "
                 f"t = {_fmt(r['min_distance_after_fault_time'])} s")
        L.append(f"- over the whole run: {_fmt(r['min_distance'])} m between vessels {pair('min_distance_pair')} at "
                 f"t = {_fmt(r['min_distance_time'])} s")
        L.append(f"- peak formation error after the fault {_fmt(r['peak_formation_error_after_fault'])}, "
                 f"recoordination time {_fmt(r['recoordination_time'])} s")
    L += ["", "## Against plain Monte Carlo at the same number of solves", ""]
    if result.plain is not None:
        n = len(result.plain["index"])
        ok = int(np.sum(result.plain["success"]))
        L.append(f"The plain study of the same space (study_spec's distributions, seed {study.seed}, n = {n}, "
                 f"{ok} solved) on the same engine: worst `{metric}` = **{_fmt(result.plain_best)}{u}** "
                 f"(scenario {result.plain_index}); the search: **{_fmt(res.value)}{u}**.")
        L += ["", "| solves | search best so far | plain study best so far |", "|---|---|---|"]
        for k in sorted({s for s in (16, 64, 100, 250, 500, 1000, 2500, 5000, 10000) if s < res.solves} | {res.solves}):
            s, p = best_at(result, k)
            L.append(f"| {k} | {_fmt(s)} | {_fmt(p)} |")
        L += ["", "The plain study samples the declared distributions (a normal entry without the +- K std bound); "
              "the search covers the box uniformly at first, then concentrates where the metric is worst. Its "
              "result is a scenario that exists in the space, not a probability: how likely such a scenario is "
              "is the question of a Monte Carlo study (or a rare-event estimate)."]
    else:
        L.append("Not run (`compare=False`).")
    L += ["", "## The search", ""]
    phases = {}
    for r in res.history:
        phases[r["phase"]] = phases.get(r["phase"], 0) + r["batch_size"]
    L.append("Solves by phase: " + ", ".join(f"{k} {v}" for k, v in phases.items()) + ".")
    ref = res.refinement
    if ref:
        L.append(f"Gradient refinement of the smooth metric `{smooth_metric_for(metric)}`: {ref['steps']} gradient(s) "
                 f"({ref['gradient_solves']} solves: 1 + one per differentiable scalar each), {ref['accepted']} "
                 f"line search(es) improved the hard metric, from {_fmt(ref['start'])} to {_fmt(ref['end'])}{u}.")
        if ref.get("error"):
            L.append(f"The gradient failed ({ref['error']}); the result is CMA-ES's alone.")
    elif smooth_metric_for(metric) is None:
        L.append(f"No gradient refinement: `{metric}` has no smooth counterpart.")
    if res.dropped:
        L.append("Combinations without a value of the metric anywhere in their first generation (e.g. no failing "
                 "vessel for an after-fault metric), dropped: " + "; ".join(sp.describe_combo(c) for c in res.dropped) + ".")
    L += ["", "## Files", "",
          "- `worst.toml`: the worst scenario's full config; `formation-jax run worst.toml --out DIR` reproduces it",
          "- `run/`: its run folder (trajectory.nc, metrics.json, config.toml, figures, animation.gif)",
          "- `search.csv`: one row per batch (phase, combination, generation, solves so far, batch best, best so far)",
          "- `points.csv`: every point the search solved, with the varied values and every metric",
          "- `montecarlo.csv`: the plain study's table", "- `convergence.png`: best so far against the solves",
          "- `search.json`: the settings and the numbers of this report"]
    return L


def summary(result: WorstResult, study) -> dict:
    res, sp = result.search, result.space
    vals = sp.values(sp.unit_from_box(res.x[None]))[0]
    return {
        "metric": result.metric, "maximize": res.maximize, "budget": res.budget, "solves": res.solves,
        "seed": study.seed, "sigmas": sp.sigmas, "value": res.value, "run_value": result.run_metric,
        "point": {c.column: float(v) for c, v in zip(sp.coords, vals)},
        "box": {c.column: float(x) for c, x in zip(sp.coords, res.x)},
        "choices": {c.path: c.values[j] for c, j in zip(sp.categories, res.combo)},
        "plain": {"n": None if result.plain is None else len(result.plain["index"]), "best": result.plain_best,
                  "scenario": result.plain_index},
        "refinement": res.refinement, "seconds": {k: round(v, 1) for k, v in result.seconds.items()},
    }
