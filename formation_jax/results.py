"""Trajectory + signals -> xarray Dataset, and NetCDF read/write.

Every state entry and every diagnostic signal of the design becomes a
variable; dimensions are inferred from shapes: (T,) -> (time); (T, 3) ->
(time, dof); (T, r, 3) -> (time, vessel, dof); (T, p, 3) -> (time, link, dof);
(T, r) -> (time, vessel); anything else gets dims named <var>_dim<k>.
"""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

DOF = ["x", "y", "psi"]  # for eta; for nu the same axis means (u, v, r)


def _dims(name, shape, r, p):
    rest = shape[1:]
    if rest == ():
        return ("time",)
    if rest == (3,):
        return ("time", "dof")
    if len(rest) == 2 and rest[1] == 3 and rest[0] == r:
        return ("time", "vessel", "dof")
    if len(rest) == 2 and rest[1] == 3 and p is not None and rest[0] == p:
        return ("time", "link", "dof")
    if len(rest) == 1 and rest[0] == r:
        return ("time", "vessel")
    return ("time",) + tuple(f"{name}_dim{k}" for k in range(1, len(shape)))


def to_dataset(scenario, traj, sig: dict, metrics: dict | None = None) -> xr.Dataset:
    """Build the results Dataset (see the README's 'Output format')."""
    ys = {k: np.asarray(v) for k, v in traj.ys.items()}
    r = ys["eta"].shape[1]
    B = getattr(scenario.design, "B", None)
    p = None if B is None else int(np.asarray(B).shape[1])
    data = {}
    for name, arr in list(ys.items()) + [(k, np.asarray(v)) for k, v in sig.items()]:
        if name in data:
            raise ValueError(f"signal {name!r} collides with a state variable of the same name")
        if arr.ndim == 0 or arr.shape[0] != len(traj.ts):
            continue
        data[name] = (_dims(name, arr.shape, r, p), arr)
    coords = {"time": np.asarray(traj.ts), "vessel": np.arange(1, r + 1), "dof": DOF}
    if p is not None:
        coords["link"] = np.arange(1, p + 1)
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
