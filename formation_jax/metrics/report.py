"""Report metrics of a single run: NumPy, on its saved Dataset (the per-design rows of
metrics.json: cases/design*.metrics, and the fault-case metrics of the thesis's Ch. 4,
docs/chapter4.md). They read the full trajectory, so a study's table does not carry
them (it carries the safety, outcome and convergence metrics, metrics/table.py)."""

from __future__ import annotations

import numpy as np

from .windows import evaluation_start


def inf_norm(x, axes):
    """|x|_inf over `axes` at every time."""
    return np.max(np.abs(np.asarray(x)), axis=axes)


def settling_time(ts, series, threshold):
    """First output time after which `series` stays below `threshold`: ts[0] plus
    safety.settle_time_after from ts[0] (inf if it has not settled by the last output time)."""
    from .safety import settle_time_after

    ts = np.asarray(ts, float)
    return float(ts[0] + np.asarray(settle_time_after(ts, np.asarray(series, float), ts[0], threshold)))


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
    from ..faults import Effectiveness, EstimatorFreeze, SurgeLimit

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
