"""Report helpers of a single run: NumPy, outside any solve. The solver's statistics for
metrics.json, and what the figures need of a run's faults and of a solve that stopped
early. The metrics themselves are all pure JAX (safety, smooth, convergence, scenario,
fault_case), one implementation for a run and a study's table."""

from __future__ import annotations

import numpy as np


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
