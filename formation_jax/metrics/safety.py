"""Safety metrics of one scenario (pure JAX, one implementation for a batch and a report).

A solve saves a `closed_loop.Observation` at each output time (SaveAt(fn=...)), and
`summarize` reduces those to a `SafetySummary`, inside the compiled, vmapped solve of
a batch or after a single run alike. Definitions (docs/faults.md, "Safety metrics"),
with the fault window t >= t_f of `windows` (t_f the earliest start of a fault that
touches a vessel or link):

    min_distance                       min over the output times of the smallest distance
                                       between two vessels [m], with its time (the first on a
                                       tie) and pair (1-based, i < j)
    collision                          min_distance < safety_distance
    fault_start                        t_f [s]
    min_distance_after_fault           as min_distance over the output times t >= t_f, with
                                       its time and pair
    collision_after_fault              min_distance_after_fault < safety_distance (0/1)
    peak_formation_error_after_fault   max of the formation error (|z|_inf; Design 3 |z_1|_inf)
                                       over the output times t >= t_f
    peak_path_error_after_fault        max of the path error (|q|_inf; Design 3 max(|e|, |s|))
                                       over the output times t >= t_f
    recoordination_time                t* - t_r, t* the first output time >= t_r after which
                                       the formation error < coordination_threshold at every
                                       later output time (0 if it holds from t_r on); inf if
                                       the error is >= the threshold at the last output time or
                                       t_r is after it (the fault has not ended within the run);
                                       t_r the latest end of the faults, or t_f if none ends
    path_following_entered             the path-following weight (sigma_2 beta; Design 3 sigma_1)
                                       reached 0.5 at an output time
    time_at_limit                      trapezoidal integral of at_limit (1 while a surge or force
                                       limit binds on some vessel, faults.AbstractFault.binds) [s]

Without a fault (t_f = inf) every after-fault metric is NaN, meaning "no fault": a
healthy run has no after-fault window (an empty cell in a study's CSV), never a copy of
its whole-run value. A study that compares with the healthy run measures the healthy
twin over the faulty scenario's window (`summarize(..., window=)`, docs/montecarlo.md).
The control energy is an outcome metric (smooth.py), not a safety one.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .windows import FaultWindow, fault_window


class SafetySummary(eqx.Module):
    """The safety metrics of one scenario (see the module docstring)."""

    min_distance: Float[Array, ""]
    min_distance_time: Float[Array, ""]
    min_distance_pair: Int[Array, " 2"]
    collision: Bool[Array, ""]
    fault_start: Float[Array, ""]
    min_distance_after_fault: Float[Array, ""]
    min_distance_after_fault_time: Float[Array, ""]
    min_distance_after_fault_pair: Float[Array, " 2"]
    collision_after_fault: Float[Array, ""]
    peak_formation_error_after_fault: Float[Array, ""]
    peak_path_error_after_fault: Float[Array, ""]
    recoordination_time: Float[Array, ""]
    path_following_entered: Bool[Array, ""]
    time_at_limit: Float[Array, ""]

    def as_dict(self) -> dict:
        """Plain Python numbers, named as in metrics.json (pairs as [i, j], 1-based;
        NaN where there is no fault)."""
        out = {}
        for name in SUMMARY_FIELDS:
            v = np.asarray(getattr(self, name))
            if v.ndim:
                out[name] = [int(x) if np.isfinite(x) else float("nan") for x in v.tolist()]
            elif v.dtype == bool or name in BOOLEAN and np.isfinite(v):
                out[name] = bool(v)
            else:
                out[name] = float(v)
        return out

    def columns(self) -> dict:
        """{column: float scalar} of a study table: pairs as NAME_1, NAME_2, booleans 0/1."""
        out = {}
        for name in SUMMARY_FIELDS:
            v = jnp.asarray(getattr(self, name)).astype(float)
            if name in PAIRS:
                out[f"{name}_1"], out[f"{name}_2"] = v[0], v[1]
            else:
                out[name] = v
        return out


SUMMARY_FIELDS = tuple(SafetySummary.__dataclass_fields__)
PAIRS = ("min_distance_pair", "min_distance_after_fault_pair")
BOOLEAN = ("collision", "collision_after_fault", "path_following_entered")


def trapezoid(y, ts):
    return jnp.sum(0.5 * (y[1:] + y[:-1]) * jnp.diff(ts))


def settle_time_after(ts, series, t_ref, threshold):
    """First output time t >= t_ref after which `series` < threshold at every later output
    time, minus t_ref (0 if it already holds at t_ref); inf if it is not below the
    threshold at the last output time, or if t_ref is after the last output time
    (a fault that has not ended within the run). The one settling time of the project."""
    above = (series >= threshold) & (ts >= t_ref)
    last_above = jnp.max(jnp.where(above, jnp.arange(ts.shape[0]), -1))
    never = (last_above == ts.shape[0] - 1) | (t_ref > ts[-1])
    first_ok = jnp.where(last_above < 0, jnp.maximum(t_ref, ts[0]), ts[jnp.minimum(last_above + 1, ts.shape[0] - 1)])
    return jnp.where(never, jnp.inf, jnp.maximum(first_ok - t_ref, 0.0))


def _closest(ts, obs, where):
    """(distance, time, 1-based pair as floats) of the smallest distance at the times `where`."""
    d = jnp.where(where, obs.min_distance, jnp.inf)
    k = jnp.argmin(d)
    return d[k], ts[k], obs.pair[k] + 1.0


def summarize(ts, obs, faults, safety_distance=10.0, coordination_threshold=0.1, window: FaultWindow | None = None
              ) -> SafetySummary:
    """SafetySummary from the observations `obs` (closed_loop.Observation with a leading
    time axis) at the output times `ts`, for the fault chain `faults`; `window` (default
    the chain's own, windows.fault_window) says where "after the fault" starts. Pure JAX."""
    ts = jnp.asarray(ts, float)
    win = fault_window(faults) if window is None else window
    nan = jnp.asarray(jnp.nan)
    has = win.has_fault
    after = ts >= win.start
    dmin, tmin, pair = _closest(ts, obs, jnp.ones_like(after))
    da, ta, pa = _closest(ts, obs, after)
    some = has & jnp.any(after)  # a fault that starts after the last output time has no window either

    def if_fault(x):
        return jnp.where(some, x, nan)

    return SafetySummary(
        min_distance=dmin,
        min_distance_time=tmin,
        min_distance_pair=pair.astype(jnp.int32),
        collision=dmin < safety_distance,
        fault_start=jnp.where(has, win.start, nan),
        min_distance_after_fault=if_fault(da),
        min_distance_after_fault_time=if_fault(ta),
        min_distance_after_fault_pair=jnp.where(some, pa, nan),
        collision_after_fault=if_fault((da < safety_distance).astype(float)),
        peak_formation_error_after_fault=if_fault(jnp.max(jnp.where(after, obs.formation_error, -jnp.inf))),
        peak_path_error_after_fault=if_fault(jnp.max(jnp.where(after, obs.path_error, -jnp.inf))),
        recoordination_time=jnp.where(has, settle_time_after(ts, obs.formation_error, win.recovery, coordination_threshold), nan),
        path_following_entered=jnp.max(obs.path_following) >= 0.5,
        time_at_limit=trapezoid(obs.at_limit, ts),
    )
