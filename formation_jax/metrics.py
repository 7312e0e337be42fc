"""Scalar metrics of a run (NumPy on the saved Dataset; pure JAX versions where a
gradient is wanted live with the experiments)."""

from __future__ import annotations

import numpy as np


def inf_norm(x, axes):
    """|x|_inf over `axes` at every time."""
    return np.max(np.abs(np.asarray(x)), axis=axes)


def min_distance(eta):
    """Minimum over time of the smallest distance between any two vessels, and when.

    eta: (T, r, 3). Returns (distance, time index, (i, j) 1-based).
    """
    p = np.asarray(eta)[:, :, :2]
    r = p.shape[1]
    if r < 2:
        return float("inf"), 0, (1, 1)
    d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=-1)
    iu = np.triu_indices(r, 1)
    pair = d[:, iu[0], iu[1]]  # (T, npairs)
    k = np.unravel_index(np.argmin(pair), pair.shape)
    return float(pair[k]), int(k[0]), (int(iu[0][k[1]]) + 1, int(iu[1][k[1]]) + 1)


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
