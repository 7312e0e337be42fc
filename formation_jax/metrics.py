"""Metrics of a run.

Safety metrics (pure JAX, one implementation for a batch and a report): a solve
saves an `closed_loop.Observation` at each output time (SaveAt(fn=...)), and
`summarize` reduces those to a `SafetySummary`, inside the compiled, vmapped
solve of a batch or after a single run alike. Definitions (README, "Safety
metrics"):

    min_distance                       min over the output times of the smallest distance
                                       between two vessels [m], with its time and pair (1-based)
    collision                          min_distance < safety_distance
    peak_formation_error_after_fault   max of the formation error (|z|_inf; Design 3 |z_1|_inf)
                                       over t >= t_fault
    peak_path_error_after_fault        max of the path error (|q|_inf; Design 3 max(|e|, |s|))
                                       over t >= t_fault
    recoordination_time                time from t_ref until the formation error stays below the
                                       coordination threshold [s]; inf if it never does
    path_following_entered             the path-following weight (sigma_2 beta; Design 3 sigma_1)
                                       reached 0.5
    control_effort                     integral of sum_i |tau_i|^2 of the applied forces (trapezoid)
    time_at_limit                      time during which a vessel is at an active surge/force limit [s]

t_fault is the start of the first fault that touches a vessel or link (or `after`
when there is none: a study passes the sampled fault time, so healthy and failing
scenarios are compared over the same window; default: the start of the run).
t_ref is the end of the last fault if it ends, else t_fault.

NumPy helpers for the per-design report metrics on a saved Dataset follow.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int


class SafetySummary(eqx.Module):
    """The safety metrics of one scenario (see the module docstring)."""

    min_distance: Float[Array, ""]
    min_distance_time: Float[Array, ""]
    min_distance_pair: Int[Array, " 2"]
    collision: Bool[Array, ""]
    peak_formation_error_after_fault: Float[Array, ""]
    peak_path_error_after_fault: Float[Array, ""]
    recoordination_time: Float[Array, ""]
    path_following_entered: Bool[Array, ""]
    control_effort: Float[Array, ""]
    time_at_limit: Float[Array, ""]

    def as_dict(self) -> dict:
        """Plain Python numbers, named as in metrics.json (pair as two 1-based columns)."""
        out = {}
        for name in SUMMARY_FIELDS:
            v = np.asarray(getattr(self, name))
            out[name] = v.tolist() if v.ndim else (bool(v) if v.dtype == bool else float(v))
        return out


SUMMARY_FIELDS = tuple(SafetySummary.__dataclass_fields__)


def _trapezoid(y, ts):
    return jnp.sum(0.5 * (y[1:] + y[:-1]) * jnp.diff(ts))


def settle_time_after(ts, series, t_ref, threshold):
    """First output time t >= t_ref after which `series` < threshold at every later output
    time, minus t_ref; inf if it is not below the threshold at the last output time."""
    above = (series >= threshold) & (ts >= t_ref)
    last_above = jnp.max(jnp.where(above, jnp.arange(ts.shape[0]), -1))
    never = last_above == ts.shape[0] - 1
    first_ok = jnp.where(last_above < 0, jnp.maximum(t_ref, ts[0]), ts[jnp.minimum(last_above + 1, ts.shape[0] - 1)])
    return jnp.where(never, jnp.inf, jnp.maximum(first_ok - t_ref, 0.0))


def summarize(ts, obs, faults, safety_distance=10.0, coordination_threshold=0.1, after=None) -> SafetySummary:
    """SafetySummary from the observations `obs` (closed_loop.Observation with a leading
    time axis) at the output times `ts`, for the fault chain `faults`. Pure JAX."""
    ts = jnp.asarray(ts, float)
    k = jnp.argmin(obs.min_distance)
    t_first = faults.first_start()
    default_after = ts[0] if after is None else jnp.asarray(after, float)
    t_fault = jnp.where(jnp.isfinite(t_first), t_first, default_after)
    t_end = faults.last_end()
    t_ref = jnp.where(jnp.isfinite(t_end), t_end, t_fault)
    window = ts >= t_fault
    dmin = obs.min_distance[k]
    return SafetySummary(
        min_distance=dmin,
        min_distance_time=ts[k],
        min_distance_pair=obs.pair[k] + 1,
        collision=dmin < safety_distance,
        peak_formation_error_after_fault=jnp.max(jnp.where(window, obs.formation_error, -jnp.inf)),
        peak_path_error_after_fault=jnp.max(jnp.where(window, obs.path_error, -jnp.inf)),
        recoordination_time=settle_time_after(ts, obs.formation_error, t_ref, coordination_threshold),
        path_following_entered=jnp.max(obs.path_following) >= 0.5,
        control_effort=_trapezoid(obs.effort, ts),
        time_at_limit=_trapezoid(obs.at_limit, ts),
    )


def inf_norm(x, axes):
    """|x|_inf over `axes` at every time."""
    return np.max(np.abs(np.asarray(x)), axis=axes)


def settling_time(ts, series, threshold):
    """First time after which `series` stays below `threshold` (nan if it never settles)."""
    ts, s = np.asarray(ts), np.asarray(series)
    above = np.nonzero(s >= threshold)[0]
    if above.size == 0:
        return float(ts[0])
    if above[-1] == len(s) - 1:
        return float("nan")
    return float(ts[above[-1] + 1])


def first_time_below(ts, series, threshold):
    """First time `series` drops below `threshold` (nan if never)."""
    idx = np.nonzero(np.asarray(series) < threshold)[0]
    return float(np.asarray(ts)[idx[0]]) if idx.size else float("nan")


def solver_stats(traj, settings) -> dict:
    return {
        "solver": settings.solver,
        "rtol": settings.rtol,
        "atol": settings.atol,
        "steps": int(np.asarray(traj.num_steps)),
        "accepted_steps": int(np.asarray(traj.num_accepted_steps)),
        "rejected_steps": int(np.asarray(traj.num_rejected_steps)),
        "wall_time_s": float(traj.wall_time),
        "success": bool(np.asarray(traj.success)),
    }
