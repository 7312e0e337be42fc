"""Fault-case metrics of one scenario (pure JAX): the failure cases of the thesis's Ch. 4
(docs/chapter4.md, "Metrics"), one implementation for a run's metrics.json and a study's
or sweep's table, as the per-design metrics (scenario.py) that call it.

Which groups a scenario has follows from its fault chain's structure (known at trace
time); their values from its data (masks, start times: a study varies them):

    bounds      with any fault or report.after: after the evaluation start t_after
                (report.after, else the fault start; NaN: no window) and over the solved
                part (the leading output times with a finite state), for each error series
                NAME of the design: NAME_max_after, NAME_max_after_time_s, NAME_end; and
                after_s, solved_until_s, solved_to_end, formation_speed_mean_after, U_d_end
    surge       with a SurgeLimit (the first that touches a vessel): u_max,
                surge_max_limited (per vessel, NaN for a vessel it does not limit),
                surge_excess_max, limited_fraction_after (of the output times after
                t_after at which a limited vessel is within `band` of u_max),
                formation_speed_while_limited, formation_speed_while_free,
                surge_max_per_vessel_after
    blackout    with an Effectiveness (the first that touches a vessel with effectiveness
                0 in every DOF; NaN if none does): of the first failed vessel i, failed_at_s,
                failed_position_at_fault (north, east), failed_east_at_fault, failed_drift
                (rows [t, north, east, speed over ground, course in deg] at the output
                times nearest t_f + 0, 150, 350, 450 s while before the last solved time,
                and at the last; NaN rows where that time is past it),
                failed_course_range_deg (of the output times after t_f at which it moves
                faster than 0.01 m/s), failed_inverse_surge_slope (the least-squares slope
                of 1/u_i over t >= t_f + 50 s while u_i > 0.05 m/s, NaN with 10 points or
                fewer; a vessel without thrust decays as m_11 u_dot = -d_u |u| u, so 1/u
                grows at d_u/m_11), failed_inverse_surge_slope_model (d_u/m_11 of its
                model), spacing_error_max_after, spacing_error_end (| |p_i - p_j| - |l_i -
                l_j| | over the pairs i < j), relative_heading_error_max_after, _end,
                path_following_at_fault, path_following_min_after

`echoes(faults, options)` gives what metrics.json says of the chain itself (which vessels
are limited, failed or frozen, from when; the pairs of the spacing errors): configuration,
not measured, so not in a table (a study's varied parameters are its own columns).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .reduce import max_where, mean_where, min_where, nearest_index, solved_rows
from .windows import after_start, touches

DRIFT_OFFSETS_S = (0.0, 150.0, 350.0, 450.0)  # drift samples at t_fault + these, and at the end
NAN = jnp.nan


def _kinds():
    from ..faults import Effectiveness, SurgeLimit

    return SurgeLimit, Effectiveness


def _first(items, cond):
    """(found, fault fields of the first item with cond) over `items` (a static list)."""
    found = jnp.asarray(False)
    picked = None
    for f in items:
        c = cond(f) & ~found
        picked = f if picked is None else jax.tree_util.tree_map(lambda a, b, c=c: jnp.where(c, a, b), f, picked)
        found = found | c
    return found, picked


def ground_velocity(eta, nu):
    """Velocity over ground (north, east) = R_2D(psi) (u, v), shape (..., 2): the first two
    components of eta_dot = R(psi) nu (kinematics.rotate)."""
    from ..kinematics import rotate

    return rotate(eta[..., 2], nu)[..., :2]


def course_deg(vel):
    """Course over ground in degrees, clockwise from north (0 = N, 90 = E), in [0, 360)."""
    return jnp.degrees(jnp.arctan2(vel[..., 1], vel[..., 0])) % 360.0


def pairs(r: int):
    """(i, j) 0-based for every pair i < j."""
    return np.triu_indices(r, 1)


def spacing_errors(eta, l):
    """| |p_i - p_j| - |l_pi - l_pj| | for every pair i < j (closed_loop.pair_distances' order): (T, n_pairs)."""
    from ..closed_loop import pair_distances

    return jnp.abs(pair_distances(eta[..., :2]) - pair_distances(l[..., :2]))


def relative_heading_errors(eta, l):
    """|(psi_i - psi_j) - (psi_ci - psi_cj)| wrapped into [0, pi], every pair i < j: (T, n_pairs)."""
    iu, ju = pairs(eta.shape[1])
    e = (eta[:, iu, 2] - eta[:, ju, 2]) - (l[:, iu, 2] - l[:, ju, 2])
    return jnp.abs((e + jnp.pi) % (2.0 * jnp.pi) - jnp.pi)


def metrics(design, options, ts, s, errors: dict, formation_speed, path_following, formation_l) -> dict:
    """The fault-case metrics (module docstring) of one scenario: `s` its states and signals
    at `ts` (scenario.series); errors: name -> (T,) error series of the design;
    formation_speed (T,): the speed of the formation along the path; path_following (T,):
    the path-following weight; formation_l (T, r, 3): l_i(t). Pure JAX; {} for a scenario
    whose chain has no fault and no report.after."""
    SurgeLimit, Effectiveness = _kinds()
    items = list(design.faults.items)
    after = options.get("after")
    if not items and after is None:
        return {}
    eta, nu = s["eta"], s["nu"]
    T = ts.shape[0]
    solved = solved_rows(eta, nu)
    n = jnp.sum(solved)
    last = jnp.maximum(n - 1, 0)
    t_last = jnp.where(n > 0, ts[last], NAN)
    t_after = after_start(design.faults, after)
    has_window = jnp.isfinite(t_after)
    w = solved & (ts >= t_after)
    out = {"after_s": jnp.where(has_window, t_after, NAN), "solved_until_s": t_last,
           "solved_to_end": (n == T).astype(float)}
    for name, series in errors.items():
        top = max_where(series, w)
        k = jnp.argmax(jnp.where(w, series, -jnp.inf))
        out[f"{name}_max_after"] = top
        out[f"{name}_max_after_time_s"] = jnp.where(jnp.any(w), ts[k], NAN)
        out[f"{name}_end"] = jnp.where(n > 0, series[last], NAN)
    out["formation_speed_mean_after"] = mean_where(formation_speed, w)
    out["U_d_end"] = jnp.where(n > 0, s["U_d"][last], NAN)

    surges = [f for f in items if isinstance(f, SurgeLimit)]
    if surges:
        found, f = _first(surges, touches)
        limited = (f.mask > 0) & found  # (r,)
        u = nu[:, :, 0]
        at = jnp.any(limited[None, :] & (u >= f.u_max - f.band), axis=1)  # (T,)
        rows = solved[:, None] & limited[None, :]
        umax_l = max_where(u, solved)  # per vessel over the solved part
        out.update({
            "u_max": jnp.where(found, f.u_max, NAN),
            "surge_max_limited": jnp.where(limited, umax_l, NAN),
            "surge_excess_max": jnp.where(found, jnp.maximum(jnp.max(jnp.where(rows, u, -jnp.inf)) - f.u_max, 0.0), NAN),
            "limited_fraction_after": jnp.where(found, mean_where(at.astype(float), w), NAN),
            "formation_speed_while_limited": jnp.where(found, mean_where(formation_speed, w & at), NAN),
            "formation_speed_while_free": jnp.where(found, mean_where(formation_speed, w & ~at), NAN),
            "surge_max_per_vessel_after": jnp.where(found, max_where(u, w), NAN),
        })

    outages = [f for f in items if isinstance(f, Effectiveness)]
    if outages:
        found, f = _first(outages, lambda f: touches(f) & jnp.all(f.delta == 0))
        i = jnp.argmax(f.mask > 0)
        start = jnp.where(found, f.start, jnp.inf)
        ei, ni = eta[:, i], nu[:, i]
        vel = ground_velocity(ei, ni)
        sp, crs = jnp.hypot(vel[:, 0], vel[:, 1]), course_deg(vel)
        post = solved & (ts >= start)
        whens = jnp.concatenate([start + jnp.asarray(DRIFT_OFFSETS_S), t_last[None]])
        valid = jnp.concatenate([start + jnp.asarray(DRIFT_OFFSETS_S) < t_last, jnp.ones(1, bool)]) & found
        ks = jax.vmap(lambda x: nearest_index(ts, x))(whens)
        drift = jnp.stack([ts[ks], ei[ks, 0], ei[ks, 1], sp[ks], crs[ks]], axis=1)
        moving = post & (sp > 0.01)
        u = ni[:, 0]
        fit = post & (ts >= start + 50.0) & (u > 0.05)
        m = jnp.sum(fit)
        x, y = ts, jnp.where(fit, 1.0 / jnp.where(fit, u, 1.0), 0.0)
        xb, yb = mean_where(x, fit), mean_where(y, fit)
        sxy = jnp.sum(jnp.where(fit, (x - xb) * (y - yb), 0.0))
        sxx = jnp.sum(jnp.where(fit, (x - xb) ** 2, 0.0))
        k0 = nearest_index(ts, start)
        errs = spacing_errors(eta, formation_l)
        herr = relative_heading_errors(eta, formation_l)
        vessels = design.vessels
        out.update({
            "failed_at_s": jnp.where(found, start, NAN),
            "failed_position_at_fault": jnp.where(found, ei[k0, :2], NAN),
            "failed_east_at_fault": jnp.where(found, ei[k0, 1], NAN),
            "failed_drift": jnp.where(valid[:, None], drift, NAN),
            "failed_course_range_deg": jnp.stack([min_where(crs, moving), max_where(crs, moving)]),
            "failed_inverse_surge_slope": jnp.where(m > 10, sxy / jnp.where(sxx > 0, sxx, 1.0), NAN),
            "failed_inverse_surge_slope_model": jnp.where(found, jnp.asarray(vessels.D_u)[i, 0, 0] / jnp.asarray(vessels.M)[i, 0, 0], NAN),
            "spacing_error_max_after": max_where(jnp.max(errs, axis=1), post),
            "spacing_error_end": jnp.where(found, jnp.max(errs[last]), NAN),
            "relative_heading_error_max_after": max_where(jnp.max(herr, axis=1), post),
            "relative_heading_error_end": jnp.where(found, jnp.max(herr[last]), NAN),
            "path_following_at_fault": jnp.where(found, path_following[k0], NAN),
            "path_following_min_after": min_where(path_following, post),
        })
    return out


def echoes(faults, options) -> dict:
    """What metrics.json says of the chain itself (NumPy, on a concrete chain, from
    report.fault_events): the limited, failed and frozen vessels (1-based) and the freeze's
    start, the pairs of the spacing errors (1-based)."""
    from .report import fault_events

    ev = fault_events(faults)
    out = {}
    if ev["surge_limit"]:
        out["limited_vessels"] = [v + 1 for v in ev["surge_limit"][0][0]]
    if ev["blackout"]:
        vs, _, f = ev["blackout"][0]
        out["failed_vessels"] = [v + 1 for v in vs]
        out["spacing_pairs"] = [[int(i) + 1, int(j) + 1] for i, j in zip(*pairs(int(np.asarray(f.mask).shape[0])))]
    if ev["estimator_freeze"]:
        vs, start, _ = ev["estimator_freeze"][0]
        out["frozen_vessels"], out["frozen_at_s"] = [v + 1 for v in vs], start
    return out


# the groups of metrics.json a single run keeps: those its echoes say apply (the keys of a
# group that does not apply are NaN in a table and left out of metrics.json, as before)
SURGE = ("u_max", "surge_max_limited", "surge_excess_max", "limited_fraction_after", "formation_speed_while_limited",
         "formation_speed_while_free", "surge_max_per_vessel_after")
BLACKOUT = ("failed_at_s", "failed_position_at_fault", "failed_east_at_fault", "failed_drift", "failed_course_range_deg",
            "failed_inverse_surge_slope", "failed_inverse_surge_slope_model", "spacing_error_max_after",
            "spacing_error_end", "relative_heading_error_max_after", "relative_heading_error_end",
            "path_following_at_fault", "path_following_min_after")


BOUNDS = ("after_s", "solved_until_s", "solved_to_end", "formation_speed_mean_after", "U_d_end")


def names(errors) -> set:
    """Every fault-case metric name of a design with error series `errors` (names)."""
    per = {f"{e}{k}" for e in errors for k in ("_max_after", "_max_after_time_s", "_end")}
    return set(BOUNDS) | per | set(SURGE) | set(BLACKOUT)


def for_json(values: dict, echo: dict) -> dict:
    """The fault-case part of a run's metrics.json from its JAX `values` and `echo`: plain
    numbers and lists, the same as a table's (NaN rows and entries kept: a drift sample
    past the end, a vessel the limit does not touch); only the groups that apply (none
    without a window)."""
    if "after_s" not in values or not np.isfinite(float(values["after_s"])):
        return {}
    skip = set()
    if "limited_vessels" not in echo:
        skip |= set(SURGE)
    if "failed_vessels" not in echo:
        skip |= set(BLACKOUT)
    out = {}
    for k, v in values.items():
        if k in skip:
            continue
        a = np.asarray(v, float)
        out[k] = bool(a) if k == "solved_to_end" else a.tolist() if a.ndim else float(a)
    return out | echo
