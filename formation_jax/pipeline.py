"""Scenario -> solve -> signals -> Dataset + metrics -> files. The only module
that ties the pure core to the file system (besides the CLI)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .metrics import converge, solver_stats, summarize
from .metrics.scenario import as_json as scenario_json
from .metrics.scenario import design_metrics
from .results import to_dataset, write_netcdf
from .simulate import Trajectory, failure_reason, observations, signals

if TYPE_CHECKING:
    import xarray as xr


class SolveFailed(RuntimeError):
    """The solver did not reach the end time (or the state became non-finite)."""


@dataclass
class RunResult:
    dataset: xr.Dataset
    metrics: dict
    trajectory: Trajectory


def run(scenario, progress: bool = False, check: bool = True) -> RunResult:
    """Simulate a Scenario; returns the xarray Dataset, the metrics and the raw Trajectory.

    With check=True a failed solve raises SolveFailed naming the reason. The outcome
    metrics (outcomes.NAMES: sync_energy, ...) are accumulated during the same solve.
    """
    if progress:  # a progress bar is a host callback: the ordinary jit path
        from .outcomes import simulate_outcomes

        traj, outcome = simulate_outcomes(scenario.design, scenario.y0, scenario.ts, scenario.settings, True)
        sig = obs = None
    else:  # solve, signals, observations, outcomes exported once per scenario structure, cached on disk (aot.py)
        from .aot import solve_and_signals

        solved = solve_and_signals(scenario.design, scenario.y0, scenario.ts, scenario.settings)
        traj, sig, obs, outcome = solved.trajectory, solved.signals, solved.observations, solved.outcomes
    if check and not bool(np.asarray(traj.success)):
        raise SolveFailed(f"{scenario.case}: {failure_reason(traj)}")
    if sig is None:
        sig = signals(scenario.design, traj)
        obs = observations(scenario.design, traj)
    ds = to_dataset(scenario, traj, sig)
    safety, conv, per_design = observed_metrics(scenario, traj.ts, obs, {**traj.ys, **sig})
    m = scenario.module.metrics(scenario, ds, conv)
    m.update(per_design)
    m.update(conv)
    m.update(safety)
    m.update(outcome.as_dict())
    m["solver"] = solver_stats(traj, scenario.settings)
    ds.attrs["metrics"] = json.dumps(m)
    return RunResult(ds, m, traj)


def _observed(ts, obs, faults, safety_distance, coordination_threshold, path_threshold, report):
    safety = summarize(ts, obs, faults, safety_distance, coordination_threshold)
    conv = converge(ts, obs, coordination_threshold, path_threshold)
    extra = {} if report is None else design_metrics(*report[:3], ts, report[3], conv)
    return safety, conv, extra


# metrics.summarize, metrics.converge and the per-design metrics as one compiled call
# (persistently cached) rather than many eager operations, each traced and lowered again
# in every process
_observed_jit = eqx.filter_jit(_observed)


def observed_metrics(scenario, ts, obs, series=None) -> tuple[dict, dict, dict]:
    """(metrics.SafetySummary, metrics.Convergence, the per-design metrics) of a single run
    from its Observation series and, for the per-design ones, its states and signals at ts
    (`series`; {} without), as dicts, by the same code a batch runs inside its solve, with
    the thresholds of the config's [report]."""
    opts = scenario.options
    report = None if series is None else (scenario.design_name, scenario.design, opts, series)
    s, c, d = _observed_jit(jnp.asarray(ts, float), obs, scenario.design.faults,
                            jnp.asarray(opts.get("safety_distance", 10.0), float),
                            jnp.asarray(opts["coordination_threshold"], float),
                            jnp.asarray(opts.get("path_threshold", 1.0), float), report)
    return s.as_dict(), c.as_dict(), scenario_json(d, scenario)


def safety_metrics(scenario, ts, obs) -> dict:
    """metrics.SafetySummary of a single run (observed_metrics)."""
    return observed_metrics(scenario, ts, obs)[0]


def write_outputs(scenario, result: RunResult, outdir, plots: bool = True, command: str = "run",
                  overwrite: bool = False) -> list[str]:
    """Write trajectory.nc, metrics.json, config.toml (the config that made the run) and
    figures into `outdir`, atomically and by the output rule of `command`
    (outputs.write_folder)."""
    from .outputs import write_folder

    files = []

    def fill(tmp):
        write_netcdf(result.dataset, tmp / "trajectory.nc")
        (tmp / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n")
        (tmp / "config.toml").write_text(scenario.config_text)
        if plots:
            files.extend(scenario.module.figures(scenario, result.dataset, tmp))

    outdir = write_folder(outdir, fill, command, overwrite)
    return [str(outdir / Path(f).name) for f in files]
