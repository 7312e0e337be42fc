"""`montecarlo(config, n, ...) -> xarray.Dataset`: a study declared by a config's
[montecarlo] section (experiments.study_spec), run through the batch engine, stored
chunk by chunk, and written as a table, the K worst runs and a report.

    DIR/scenarios.csv, scenarios.nc   one row per scenario (columns: index, the sampled
                                      config paths, the metrics of metrics/table.py, success,
                                      num_steps, num_rejected_steps, result_code, reason)
    DIR/worst/01_scenario000123/      the K worst scenarios re-run singly (pipeline.run):
                                      trajectory.nc, metrics.json, config.toml, figures
    DIR/report.md, DIR/figures/*.png  the report (experiments.study_report)
    DIR/run.json                      wall time, scenarios/s, devices, processes (not in report.md,
                                      so that an interrupted and resumed study's outputs equal
                                      an uninterrupted one's)
    DIR/study.json, DIR/chunks/       identity and finished chunks (experiments.study_store)
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..metrics import table as metric_table
from .runner import MonteCarloSource, check_study, engine_for, run_source, to_dataset
from .study_spec import Study, parse_study
from .study_store import StudyDir, atomic_write_bytes, atomic_write_text

REPORT_ONLY = ("n", "chunk", "worst", "worst_metric", "worst_figures", "fault_time", "rare", "rare_n")  # rare: its own folder



def load(config, overrides=()) -> tuple[dict, str]:
    """A config path (extends resolved) or dict, with --set overrides -> (dict, text)."""
    import copy

    from ..config import dump_toml, load_config
    from ..config.paths import apply_overrides

    if isinstance(config, dict):
        cfg = apply_overrides(copy.deepcopy(config), list(overrides))
        return cfg, dump_toml(cfg)
    return load_config(config, list(overrides))


def identity(kind: str, cfg: dict, **extra) -> dict:
    """What makes a study's table: the merged config without the report-only keys of
    [montecarlo], plus n, seed, width (and the grid of a sweep)."""
    import formation_jax

    c = {k: v for k, v in cfg.items() if k != "montecarlo"}
    mc = {k: v for k, v in cfg.get("montecarlo", {}).items() if k not in REPORT_ONLY}
    return {"kind": kind, "config": c, "montecarlo": mc, "version": formation_jax.__version__, **extra}


def worst_indices(ds, metric: str, k: int) -> list[int]:
    """The k worst successful scenarios by `metric` (smallest first for the distances,
    largest first otherwise; ties by index; scenarios where it is NaN, e.g. an after-fault
    metric of a healthy scenario, are not ranked). The report says when they tie."""
    v = ds[metric].values.astype(float)
    ok = ~np.isnan(v)
    idx = ds["scenario"].values[ok]
    v = v[ok]
    order = np.lexsort((idx, v if metric_table.smaller_is_worse(metric) else -v))
    return [int(i) for i in idx[order][:k]]


def prepare(config, n=None, *, seed=None, overrides=(), worst=None, worst_metric=None, rare=None, rare_n=None,
            worst_figures=None):
    """Load, validate the study and build the probe scenarios: every check before any solve."""
    cfg, text = load(config, overrides)
    study = parse_study(cfg, n=n, seed=seed, rare=rare, rare_n=rare_n)
    if study.n is None:
        raise ConfigError("the number of scenarios is not given; pass --n N or write n = ... in [montecarlo]")
    if study.rare is not None:  # rare_n itself is checked by parse_study
        if study.rare_n is not None and study.rare_n > study.n:
            raise ConfigError(f"--rare-n {study.rare_n} is more than the study's n = {study.n}: level 1 of the subset "
                              "simulation is the first rare_n scenarios of the plain study; raise --n or lower --rare-n")
        if study.rare_n is None and (study.n < 20 or study.n % 10):
            raise ConfigError(f"--n {study.n}: with --rare the samples per subset level (default n) must be a whole "
                              "multiple of 10, at least 20 (p0 = 0.1 of them seed the next level's chains); pass --rare-n")
    if worst is not None:
        if worst < 0:
            raise ConfigError(f"--worst {worst} must be >= 0")
        study = replace(study, worst=int(worst))
    if worst_metric is not None:
        study = replace(study, worst_metric=worst_metric)
    if worst_figures is not None:
        study = replace(study, worst_figures=bool(worst_figures))
    base = check_study(cfg, study, text)
    names = metric_table.columns(study.compare_healthy, base.scenario)
    if study.worst_metric not in names:
        raise ConfigError(f"montecarlo.worst_metric = {study.worst_metric!r} is not a metric; expected one of {', '.join(names)}")
    return cfg, study, base


def montecarlo(config, n=None, out=None, *, chunk=None, seed=None, overrides=(), devices=None, progress=False,
               worst=None, worst_metric=None, report=True, processes=None, overwrite=False, rare=None, rare_n=None,
               worst_figures=None):
    """Run the study of `config` (a path or a dict with a [montecarlo] section) over n
    scenarios; returns the table as an xarray Dataset (None on processes other than 0).

    With `out`, the study is stored in that folder (resumable, refused if it belongs to
    another study or another command, formation_jax.outputs; `overwrite` discards what
    is there) and the table, the K worst runs and the report are written there.

    `rare` ('METRIC < X', or montecarlo.rare) adds the event's probability by subset
    simulation (experiments.rare_study) with `rare_n` samples per level (default n):
    DIR/rare.json, a report section, and ds.attrs["rare"] (its JSON)."""
    from .distributed import Processes, init_from_env

    # jax.distributed must start before anything touches the XLA backend (building a scenario does)
    procs = processes or (init_from_env() if out is not None else Processes())
    cfg, study, base = prepare(config, n, seed=seed, overrides=overrides, worst=worst, worst_metric=worst_metric,
                               rare=rare, rare_n=rare_n, worst_figures=worst_figures)
    if study.rare is not None and procs.count > 1:
        raise ConfigError(f"--rare runs in one process (its chain steps depend on each other), not {procs.count}; "
                          "run it without FORMATION_JAX_NUM_PROCESSES (several local devices are used)")
    if chunk is not None and (not isinstance(chunk, int) or chunk < 1):
        raise ConfigError(f"--chunk {chunk!r} must be a positive whole number")
    source = MonteCarloSource(cfg, study)
    engine = engine_for(base, study.width, study.safety_distance, devices, healthy=study.compare_healthy)
    store = None
    if out is not None:
        ident = identity("montecarlo", cfg, n=study.n, seed=study.seed, width=study.width)
        store = StudyDir(out, ident, chunk or study.chunk, kind="Monte Carlo study", command="montecarlo",
                         overwrite=overwrite).open(procs)
    t_start, c_start = time.perf_counter(), time.process_time()
    table, timing = run_source(source, base, engine, store, processes=procs, progress=progress, desc="montecarlo")
    if table is None:
        return None
    ds = to_dataset(table, attrs={
        "kind": "montecarlo", "design": base.scenario.design_name, "case": base.scenario.case, "n": study.n,
        "seed": study.seed, "safety_distance": study.safety_distance, "width": study.width,
        "parameters": json.dumps(study.columns), "metrics": json.dumps(metric_table.columns(study.compare_healthy, base.scenario)),
    })
    rare_doc = None
    if study.rare is not None:
        from .rare_study import rare_estimate, summary

        c_rare = time.process_time()
        est, extra = rare_estimate(cfg, study, base, engine, table, store=store, progress=progress)
        c_rare = time.process_time() - c_rare
        rare_doc = summary(est, study.rare, extra)
        if extra["folder"] is not None:  # each event's estimate kept beside its levels (rare.json: the last one)
            atomic_write_text(Path(extra["folder"]) / "estimate.json", json.dumps(rare_doc, indent=1, default=float) + "\n")
        ds.attrs["rare"] = json.dumps(rare_doc, default=float)
        timing["rare"] = {**extra["timing"], "compute_cpu_s": c_rare, "solves": est.solves}
    if out is not None:
        from ..feedback import Writing

        out = Path(out)
        writing = Writing(progress, 1 + len(worst_indices(ds, study.worst_metric, study.worst)) + int(report))
        write_table(ds, out / "scenarios")
        writing.step("scenarios.csv, scenarios.nc")
        worst_dirs = rerun_worst(source, ds, study, out / "worst", on_run=writing.step)
        if report:
            from .study_report import write_report

            write_report(ds, study, base, out, worst_dirs, config_name=config if not isinstance(config, dict) else None,
                         rare=rare_doc)
            writing.step("report.md, figures")
        writing.close()
        rare_t = timing.get("rare", {})
        timing["outputs_s"] = time.perf_counter() - t_start - timing["compute_s"] - rare_t.get("compute_s", 0.0)
        timing["outputs_cpu_s"] = (time.process_time() - c_start - timing["compute_cpu_s"]
                                   - rare_t.get("compute_cpu_s", 0.0))
        # the whole command's CPU time: everything this process did since it started
        # (imports, checks and probes, engine, solves, outputs)
        timing["command_cpu_s"] = time.process_time()
        if rare_doc is not None:
            atomic_write_text(out / "rare.json", json.dumps(rare_doc, indent=1, default=float) + "\n")
            timing["rare"].update({k: rare_doc[k] for k in ("event", "p", "lo", "hi", "cov", "plain_solves_same_precision")})
        rate = timing["scenarios"] / timing["compute_s"] if timing["compute_s"] > 0 else float("nan")
        cpu = {f"scenarios_per_cpu_s_{k}": timing["scenarios"] / timing[f"{k}_cpu_s"] if timing[f"{k}_cpu_s"] > 0
               else float("nan") for k in ("solve", "compute", "command")}
        run = {**timing, "scenarios_per_s": rate, **cpu, "devices": len(engine.devices), "processes": procs.count,
               "block": engine.block, "mode": engine.mode, "note": "timings of process 0 and of this run only"}
        atomic_write_text(out / "run.json", json.dumps(run, indent=1) + "\n")
    return ds


def write_table(ds, stem: Path) -> tuple[Path, Path]:
    """stem.csv and stem.nc, each written atomically."""

    stem = Path(stem)
    df = ds.to_dataframe().reset_index().rename(columns={"scenario": "index"})
    atomic_write_text(stem.with_suffix(".csv"), df.to_csv(index=False, float_format="%.17g"))
    atomic_write_bytes(stem.with_suffix(".nc"), bytes(ds.to_netcdf(engine="h5netcdf")))
    return stem.with_suffix(".csv"), stem.with_suffix(".nc")


def rerun_worst(source, ds, study: Study, folder: Path, on_run=None) -> list[tuple[int, int, Path]]:
    """Re-run the K worst scenarios singly (pipeline.run) into run folders, with their own
    figures only when `study.worst_figures` (drawing them cost ~1.2 CPU-s per run, more than
    the solve of 100 scenarios; `formation-jax plot FOLDER` draws them later); returns
    [(rank, scenario, folder)]. Folders this study wrote already (by an earlier,
    interrupted run of it; their marker says montecarlo) are kept; anything else in
    their place is refused by the output rule (formation_jax.outputs). on_run(text) after each."""
    from ..cases import build_scenario
    from ..config import dump_toml as dumps
    from ..outputs import marker_command
    from ..pipeline import run, write_outputs

    out = []
    for rank, i in enumerate(worst_indices(ds, study.worst_metric, study.worst), start=1):
        d = Path(folder) / f"{rank:02d}_scenario{i:06d}"
        if not ((d / "trajectory.nc").exists() and marker_command(d) == "montecarlo"):
            conf, _ = source.config_for(i)
            text = f"# scenario {i} of a Monte Carlo study (seed {study.seed}), rank {rank} by {study.worst_metric}\n" + dumps(conf)
            sc = build_scenario(conf, text)
            write_outputs(sc, run(sc, check=False), d, plots=study.worst_figures, command="montecarlo")
        out.append((rank, i, d))
        if on_run is not None:
            on_run(f"worst/{d.name}")
    return out
