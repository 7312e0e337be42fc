"""A run folder (written by `formation-jax run` or `reproduce`) read back: its Scenario
rebuilt from its config.toml, its trajectory.nc and metrics.json; and its figures
redrawn by the design's own `figures(scenario, ds, outdir)`, with no solve."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .cases import Scenario, build_scenario, resolved_config
from .config import ConfigError, load_config
from .results import read_netcdf

if TYPE_CHECKING:
    import xarray as xr


@dataclass
class RunFolder:
    path: Path
    scenario: Scenario
    config: dict  # its config.toml with the defaults filled in (what `show` prints)
    dataset: xr.Dataset
    metrics: dict


def read_run(path) -> RunFolder:
    """Read a run folder; a folder that is not one raises ConfigError naming what is missing."""
    p = Path(path)
    if not p.is_dir():
        raise ConfigError(f"run folder {str(p)!r} does not exist; expected a folder written by formation-jax run")
    for name in ("config.toml", "trajectory.nc"):
        if not (p / name).is_file():
            raise ConfigError(f"{p} has no {name}; expected a folder written by formation-jax run")
    cfg, text = load_config(p / "config.toml")
    sc = build_scenario(cfg, text)
    ds = read_netcdf(p / "trajectory.nc")
    if ds.attrs.get("design") != sc.design_name or len(ds.time) != len(sc.ts) or not np.allclose(ds.time.values, sc.ts):
        raise ConfigError(
            f"{p}: config.toml ({sc.design_name}, {len(sc.ts)} output times) does not match trajectory.nc "
            f"({ds.attrs.get('design')}, {len(ds.time)} output times); the folder was edited after the run"
        )
    mfile = p / "metrics.json"
    metrics = json.loads(mfile.read_text()) if mfile.is_file() else json.loads(ds.attrs.get("metrics", "{}"))
    return RunFolder(p, sc, resolved_config(cfg), ds, metrics)


def redraw_figures(run: RunFolder, only=None, out=None, overwrite: bool = False) -> list[str]:
    """Draw the run's figures again from its trajectory (all, or those named in `only`,
    e.g. ["north_east"]). Into the run folder (default): each file is written whole and
    then moved into place. Into a folder `out`: that folder is written whole, by the
    output rule of `plot` (formation_jax.outputs). A bad name writes nothing."""
    from .outputs import check_folder, write_folder

    if out is not None:
        check_folder(out, "plot", overwrite)
    written = []

    def fill(tmp):
        files = [Path(f) for f in run.scenario.module.figures(run.scenario, run.dataset, tmp)]
        if only:
            by_name = {f.stem: f for f in files}
            want = [n[:-4] if n.endswith(".png") else n for n in only]
            for w in want:
                if w not in by_name:
                    raise ConfigError(
                        f"--only {w!r} is not a figure of {run.path} ({run.scenario.design_name}); "
                        f"expected one of {', '.join(by_name)}"
                    )
            keep = {by_name[w] for w in want}
            for f in files:
                if f not in keep:
                    f.unlink()
            files = [by_name[w] for w in dict.fromkeys(want)]
        written.extend(f.name for f in files)

    if out is not None:
        dest = write_folder(out, fill, "plot", overwrite)
        return [str(dest / n) for n in written]
    tmp = Path(tempfile.mkdtemp(prefix=".plot.tmp-", dir=run.path))
    try:
        fill(tmp)
        for n in written:
            os.replace(tmp / n, run.path / n)
        return [str(run.path / n) for n in written]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
