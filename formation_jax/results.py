"""Trajectory + signals -> xarray Dataset, and NetCDF read/write.

Every state entry and every diagnostic signal of the design becomes a
variable; its dimensions are the design's declared ones (`Design.dims`:
"vessel", "link", "dof" after "time"), never guessed from shapes, so a link
signal stays on "link" when the graph has as many links as vessels. A signal
the design does not declare gets dims named <var>_dim<k>.
"""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

DOF = ["x", "y", "psi"]  # for eta; for nu the same axis means (u, v, r)


def _dims(design, name, shape):
    declared = design.dims.get(name)
    if declared is None:
        return ("time",) + tuple(f"{name}_dim{k}" for k in range(1, len(shape)))
    if len(declared) != len(shape) - 1:
        raise ValueError(f"{type(design).__name__}.dims[{name!r}] = {declared} does not fit its shape {shape} after time")
    return ("time",) + declared


def to_dataset(scenario, traj, sig: dict, metrics: dict | None = None) -> xr.Dataset:
    """Build the results Dataset (see the README's 'Output format')."""
    ys = {k: np.asarray(v) for k, v in traj.ys.items()}
    r = ys["eta"].shape[1]
    data = {}
    for name, arr in list(ys.items()) + [(k, np.asarray(v)) for k, v in sig.items()]:
        if name in data:
            raise ValueError(f"signal {name!r} collides with a state variable of the same name")
        if arr.ndim == 0 or arr.shape[0] != len(traj.ts):
            continue
        data[name] = (_dims(scenario.design, name, arr.shape), arr)
    coords = {"time": np.asarray(traj.ts), "vessel": np.arange(1, r + 1), "dof": DOF}
    links = {arr.shape[dims.index("link")] for dims, arr in data.values() if "link" in dims}
    if links:
        coords["link"] = np.arange(1, links.pop() + 1)
    ds = xr.Dataset(data, coords=coords)
    ds.attrs.update(
        {
            "design": scenario.design_name,
            "case": scenario.case,
            "title": scenario.title,
            "config": scenario.config_text,
            "solver": scenario.settings.solver,
            "success": int(bool(np.asarray(traj.success))),
            "num_steps": int(np.asarray(traj.num_steps)),
            "num_rejected_steps": int(np.asarray(traj.num_rejected_steps)),
            "wall_time_s": float(traj.wall_time),
            "formation_jax_version": __import__("formation_jax").__version__,
        }
    )
    if metrics is not None:
        ds.attrs["metrics"] = json.dumps(metrics)
    ds["time"].attrs["units"] = "s"
    return ds


def write_netcdf(ds: xr.Dataset, path) -> None:
    ds.to_netcdf(path, engine="h5netcdf")


def read_netcdf(path) -> xr.Dataset:
    return xr.load_dataset(path, engine="h5netcdf")
