"""Scenario -> solve -> signals -> Dataset + metrics -> files. The only module
that ties the pure core to the file system (besides the CLI)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .metrics import solver_stats, summarize
from .results import to_dataset, write_netcdf
from .simulate import failure_reason, observations, signals


class SolveFailed(RuntimeError):
    """The solver did not reach the end time (or the state became non-finite)."""


@dataclass
class RunResult:
    dataset: object
    metrics: dict
    trajectory: object


def run(scenario, progress: bool = False, check: bool = True) -> RunResult:
    """Simulate a Scenario; returns the xarray Dataset, the metrics and the raw Trajectory.

    With check=True a failed solve raises SolveFailed naming the reason. The outcome
    metrics (outcomes.NAMES: sync_energy, ...) are accumulated during the same solve.
    """
    from .outcomes import simulate_outcomes

    traj, outcome = simulate_outcomes(scenario.design, scenario.y0, scenario.ts, scenario.settings, progress)
    if check and not bool(np.asarray(traj.success)):
        raise SolveFailed(f"{scenario.case}: {failure_reason(traj)}")
    sig = signals(scenario.design, traj)
    ds = to_dataset(scenario, traj, sig)
    m = scenario.module.metrics(scenario, ds)
    m.update(safety_metrics(scenario, traj))
    m.update(outcome.as_dict())
    m["solver"] = solver_stats(traj, scenario.settings)
    ds.attrs["metrics"] = json.dumps(m)
    return RunResult(ds, m, traj)


def safety_metrics(scenario, traj) -> dict:
    """metrics.SafetySummary of a single run, by the same code a batch runs inside its solve."""
    obs = observations(scenario.design, traj)
    opts = scenario.options
    s = summarize(traj.ts, obs, scenario.design.faults, opts.get("safety_distance", 10.0), opts["coordination_threshold"])
    return s.as_dict()


def write_outputs(scenario, result: RunResult, outdir, plots: bool = True) -> list[str]:
    """Write trajectory.nc, metrics.json, config.toml and figures into `outdir`, atomically:
    everything goes to a temporary folder beside it that is renamed at the end."""
    outdir = Path(outdir)
    parent = outdir.parent if str(outdir.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.tmp-", dir=parent))
    try:
        write_netcdf(result.dataset, tmp / "trajectory.nc")
        (tmp / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n")
        (tmp / "config.toml").write_text(scenario.config_text)
        files = []
        if plots:
            files = scenario.module.figures(scenario, result.dataset, tmp)
        if outdir.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{outdir.name}.old-", dir=parent))
            os.rename(outdir, old / "x")
            os.rename(tmp, outdir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, outdir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [str(outdir / Path(f).name) for f in files]
