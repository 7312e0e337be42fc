"""Metrics of a run.

Safety metrics (pure JAX, one implementation for a batch and a report): a solve
saves an `closed_loop.Observation` at each output time (SaveAt(fn=...)), and
`summarize` reduces those to a `SafetySummary`, inside the compiled, vmapped
solve of a batch or after a single run alike. Definitions (docs/faults.md, "Safety
metrics"):

    min_distance                       min over the output times of the smallest distance
                                       between two vessels [m], with its time (the first on a
                                       tie) and pair (1-based, i < j)
    collision                          min_distance < safety_distance
    peak_formation_error_after_fault   max of the formation error (|z|_inf; Design 3 |z_1|_inf)
                                       over the output times t >= t_fault (-inf if there is none)
    peak_path_error_after_fault        max of the path error (|q|_inf; Design 3 max(|e|, |s|))
                                       over the output times t >= t_fault (-inf if there is none)
    recoordination_time                t* - t_ref, t* the first output time >= t_ref after which
                                       the formation error < coordination_threshold at every
                                       later output time (0 if it holds from t_ref on); inf if
                                       the error is >= the threshold at the last output time or
                                       t_ref is after it (the fault has not ended within the run)
    path_following_entered             the path-following weight (sigma_2 beta; Design 3 sigma_1)
                                       reached 0.5 at an output time
    control_effort                     trapezoidal integral of sum_i |tau_i|^2 of the applied forces
    time_at_limit                      trapezoidal integral of at_limit (1 while a surge or force
                                       limit binds on some vessel, faults.AbstractFault.binds) [s]

t_fault is the earliest start of a fault that touches a vessel or link (a non-empty
mask), or `after` when there is none (a study passes the sampled fault time, so
healthy and failing scenarios are compared over the same window; default: the first
output time). t_ref is the latest end of those faults if it is finite, else t_fault.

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
    time, minus t_ref (0 if it already holds at t_ref); inf if it is not below the
    threshold at the last output time, or if t_ref is after the last output time
    (a fault that has not ended within the run)."""
    above = (series >= threshold) & (ts >= t_ref)
    last_above = jnp.max(jnp.where(above, jnp.arange(ts.shape[0]), -1))
    never = (last_above == ts.shape[0] - 1) | (t_ref > ts[-1])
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
        min_distance_pair=(obs.pair[k] + 1).astype(jnp.int32),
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


# --------------------------------------------------------- fault-case metrics
# Report metrics of the failure cases (thesis Ch. 4, docs/chapter4.md), on a saved Dataset.
# Which ones a run gets follows from its fault chain: every fault case gets the error bounds
# after t_after; a surge limit adds the surge speeds and the formation's speed; a blackout
# (effectiveness 0 in every DOF) adds the drift of the failed vessel and how the others keep
# the formation around it. NumPy, outside any solve.

DRIFT_OFFSETS_S = (0.0, 150.0, 350.0, 450.0)  # drift samples at t_fault + these, and at the end


def finite_length(ds) -> int:
    """Number of leading output times at which the vessels' state is finite (a failed
    solve leaves the later ones non-finite)."""
    ok = np.all(np.isfinite(ds.eta.values), axis=(1, 2)) & np.all(np.isfinite(ds.nu.values), axis=(1, 2))
    bad = np.nonzero(~ok)[0]
    return int(bad[0]) if bad.size else int(ok.shape[0])


def _active_vessels(f):
    return [int(i) for i in np.nonzero(np.asarray(f.mask) > 0)[0]]


def fault_events(faults) -> dict:
    """The faults of a chain, by what the reports need: surge limits, blackouts (effectiveness 0
    in every DOF), other effectiveness losses, estimator freezes; each (0-based vessels, start, fault)."""
    from .faults import Effectiveness, EstimatorFreeze, SurgeLimit

    out = {"surge_limit": [], "blackout": [], "effectiveness": [], "estimator_freeze": []}
    for f in faults.items:
        vs = _active_vessels(f)
        start = float(np.asarray(f.start))
        if not vs or not np.isfinite(start):
            continue
        if isinstance(f, SurgeLimit):
            out["surge_limit"].append((vs, start, f))
        elif isinstance(f, Effectiveness):
            out["blackout" if np.all(np.asarray(f.delta) == 0) else "effectiveness"].append((vs, start, f))
        elif isinstance(f, EstimatorFreeze):
            out["estimator_freeze"].append((vs, start, f))
    return out


def evaluation_start(faults, after=None) -> float:
    """t_after of the fault-case bounds: the config's `report.after` if given, else the start
    of the first fault that touches something (nan without faults)."""
    if after is not None:
        return float(after)
    t = float(np.asarray(faults.first_start())) if faults.items else float("inf")
    return t if np.isfinite(t) else float("nan")


def ground_velocity(eta, nu):
    """Velocity over ground (north, east) = R_2D(psi) (u, v), shape (..., 2)."""
    c, s = np.cos(eta[..., 2]), np.sin(eta[..., 2])
    return np.stack([c * nu[..., 0] - s * nu[..., 1], s * nu[..., 0] + c * nu[..., 1]], axis=-1)


def course_deg(vel):
    """Course over ground in degrees, clockwise from north (0 = N, 90 = E), in [0, 360)."""
    return np.degrees(np.arctan2(vel[..., 1], vel[..., 0])) % 360.0


def spacing_errors(eta, l):
    """| |p_i - p_j| - |l_pi - l_pj| | for every pair i < j: (T, n_pairs), and the pairs (1-based).
    The distances between the vessels against those the formation l (T, r, 3) prescribes."""
    r = eta.shape[1]
    iu, ju = np.triu_indices(r, 1)
    d = np.linalg.norm(eta[:, iu, :2] - eta[:, ju, :2], axis=-1)
    d_l = np.linalg.norm(l[:, iu, :2] - l[:, ju, :2], axis=-1)
    return np.abs(d - d_l), np.stack([iu + 1, ju + 1], axis=1)


def relative_heading_errors(eta, l):
    """|(psi_i - psi_j) - (psi_ci - psi_cj)| wrapped into [0, pi], every pair i < j: (T, n_pairs)."""
    r = eta.shape[1]
    iu, ju = np.triu_indices(r, 1)
    e = (eta[:, iu, 2] - eta[:, ju, 2]) - (l[:, iu, 2] - l[:, ju, 2])
    return np.abs((e + np.pi) % (2.0 * np.pi) - np.pi)


def schedule_history(schedule, t):
    """A Schedule (e.g. the formation l_i(t)) evaluated at the times t, as a NumPy array."""
    import jax
    import jax.numpy as jnp

    return np.asarray(jax.vmap(schedule)(jnp.asarray(t, dtype=float)))


def _at(t, when):
    """(index, time) of the output time nearest `when`."""
    k = int(np.argmin(np.abs(t - when)))
    return k, float(t[k])


def fault_case_metrics(ds, faults, errors: dict, formation_speed, path_following, formation_l,
                       vessels=None, after=None) -> dict:
    """Fault-case metrics of one run (docs/chapter4.md, "Metrics").

    errors: name -> series (T,) of the design's error norms (e.g. "z_inf", "q_inf");
    formation_speed (T,): the speed of the formation along the path (Designs 1, 2: of
    p_d(theta); Design 3: surge of F); path_following (T,): the path-following weight;
    formation_l (T, r, 3): l_i(t); vessels: the stacked vessel models (for the drift law).
    Empty without faults and without `after`.
    """
    ev = fault_events(faults)
    t_after = evaluation_start(faults, after)
    if not np.isfinite(t_after):
        return {}
    n = finite_length(ds)
    t = ds.time.values[:n]
    eta, nu = ds.eta.values[:n], ds.nu.values[:n]
    w = t >= t_after
    out = {"after_s": t_after, "solved_until_s": float(t[-1]) if n else float("nan"),
           "solved_to_end": bool(n == ds.time.size)}
    for name, series in errors.items():
        s = np.asarray(series)[:n]
        out[f"{name}_max_after"] = float(s[w].max()) if w.any() else float("nan")
        out[f"{name}_max_after_time_s"] = float(t[w][np.argmax(s[w])]) if w.any() else float("nan")
        out[f"{name}_end"] = float(s[-1]) if n else float("nan")
    speed = np.asarray(formation_speed)[:n]
    out["formation_speed_mean_after"] = float(speed[w].mean()) if w.any() else float("nan")
    out["U_d_end"] = float(ds.U_d.values[n - 1]) if "U_d" in ds and n else float("nan")

    for vs, start, f in ev["surge_limit"][:1]:
        u_max, band = float(np.asarray(f.u_max)), float(np.asarray(f.band))
        u = nu[:, vs, 0]
        at = np.any(u >= u_max - band, axis=1)
        out.update({
            "limited_vessels": [v + 1 for v in vs],
            "u_max": u_max,
            "surge_max_limited": u.max(axis=0).tolist(),
            "surge_excess_max": float(max(u.max() - u_max, 0.0)),
            "limited_fraction_after": float(at[w].mean()) if w.any() else float("nan"),
            "formation_speed_while_limited": float(speed[w & at].mean()) if (w & at).any() else float("nan"),
            "formation_speed_while_free": float(speed[w & ~at].mean()) if (w & ~at).any() else float("nan"),
            "surge_max_per_vessel_after": nu[w, :, 0].max(axis=0).tolist() if w.any() else [],
        })

    for vs, start, f in ev["blackout"][:1]:
        i = vs[0]
        vel = ground_velocity(eta[:, i], nu[:, i])
        sp, crs = np.hypot(vel[:, 0], vel[:, 1]), course_deg(vel)
        post = t >= start
        samples = []
        for when in [start + o for o in DRIFT_OFFSETS_S if start + o < t[-1]] + [float(t[-1])]:
            k, tk = _at(t, when)
            samples.append([tk, float(eta[k, i, 0]), float(eta[k, i, 1]), float(sp[k]), float(crs[k])])
        moving = post & (sp > 0.01)
        # surge decay of a vessel without thrust: m_11 u_dot = -d_u |u| u (no linear surge
        # damping in Appendix B), so 1/u grows linearly in time at the rate d_u / m_11
        u = nu[:, i, 0]
        fit = post & (t >= start + 50.0) & (u > 0.05)
        slope = float(np.polyfit(t[fit], 1.0 / u[fit], 1)[0]) if fit.sum() > 10 else float("nan")
        k0, _ = _at(t, start)
        errs, pairs = spacing_errors(eta, np.asarray(formation_l)[:n])
        herr = relative_heading_errors(eta, np.asarray(formation_l)[:n])
        pw = np.asarray(path_following)[:n]
        out.update({
            "failed_vessels": [v + 1 for v in vs],
            "failed_at_s": start,
            "failed_position_at_fault": [float(eta[k0, i, 0]), float(eta[k0, i, 1])],
            "failed_east_at_fault": float(eta[k0, i, 1]),
            "failed_drift": samples,  # [t, north, east, speed over ground, course (deg)]
            "failed_course_range_deg": [float(crs[moving].min()), float(crs[moving].max())] if moving.any() else [],
            "failed_inverse_surge_slope": slope,
            "spacing_error_max_after": float(errs[post].max()) if post.any() else float("nan"),
            "spacing_error_end": float(errs[-1].max()),
            "spacing_pairs": pairs.tolist(),
            "relative_heading_error_max_after": float(herr[post].max()) if post.any() else float("nan"),
            "relative_heading_error_end": float(herr[-1].max()),
            "path_following_at_fault": float(pw[k0]),
            "path_following_min_after": float(pw[post].min()) if post.any() else float("nan"),
        })
        if vessels is not None:
            # d_u / m_11 of the model; the linear surge damping d_L (Appendix B: d_L / d_u = 0.01 m/s)
            # and the Coriolis coupling with the decaying sway and yaw are left out of this law
            M, Du = (np.asarray(x)[i] for x in (vessels.M, vessels.D_u))
            out["failed_inverse_surge_slope_model"] = float(Du[0, 0] / M[0, 0])

    if ev["estimator_freeze"]:
        vs, start, _ = ev["estimator_freeze"][0]
        out["frozen_vessels"], out["frozen_at_s"] = [v + 1 for v in vs], start
    return out
