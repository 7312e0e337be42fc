"""Outcome metrics: smooth (differentiable) metrics of one solve (docs/sensitivity.md).

The integrals are accumulated during the solve as extra ODE states (outcomes.py: the
augmented closed loop, left out of the step-size control), the peaks are reductions
over the output times, the terminal errors are evaluated at t1:

    sync_energy                  int_0^T z^T L1 z dt  (z of (3.12), all links stacked; Design 2: the
                                 virtual vessels' z, its L1; Design 3: z_1^T L z_1 (3.148))
    path_energy                  int_0^T q^T P q dt  (q of (3.15); Design 2 the guidance's q, P;
                                 Design 3: int e^2 + s^2 dt of (3.125))
    control_energy               int_0^T sum_i |tau_i|^2 dt of the applied forces [N^2 s] (the one
                                 control-effort metric of the project)
    terminal_sync_error          z(T)^T L1 z(T)  (Design 3: z_1(T)^T L z_1(T))
    terminal_path_error          q(T)^T P q(T)   (Design 3: e(T)^2 + s(T)^2)
    peak_formation_error_smooth  the power mean M_p of |z|_L1 = sqrt(z^T L1 z) over the output times
                                 weighted by the window w(t) after the first fault
                                 (windows.after_fault_weight; the whole run without a fault):
                                 (sum_j w_j |z_j|^p / sum_j w_j)^(1/p), p = PEAK_POWER; it never
                                 exceeds the max over the window and tends to it as p grows
    min_distance_smooth          the power mean with exponent -p of all pairwise distances over all
                                 output times: never below the true minimum, tends to it as p grows
    min_distance_after_fault_smooth  the same power mean weighted by the window w(t) after the first
                                 fault (the whole run without a fault): the smooth counterpart of
                                 min_distance_after_fault, never below it for a hard fault's window

The weighted squared errors of each design are its own `quadratic_errors(signals)`.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

PEAK_POWER = 50.0
NAMES = (
    "sync_energy",
    "path_energy",
    "control_energy",
    "terminal_sync_error",
    "terminal_path_error",
    "peak_formation_error_smooth",
    "min_distance_smooth",
    "min_distance_after_fault_smooth",
)


class Outcomes(eqx.Module):
    """The outcome metrics of one solve (module docstring), its status and the flag
    that a hard (non-smooth) surge or force limit bound at an output time."""

    sync_energy: jnp.ndarray
    path_energy: jnp.ndarray
    control_energy: jnp.ndarray
    terminal_sync_error: jnp.ndarray
    terminal_path_error: jnp.ndarray
    peak_formation_error_smooth: jnp.ndarray
    min_distance_smooth: jnp.ndarray
    min_distance_after_fault_smooth: jnp.ndarray
    hard_limit_active: jnp.ndarray
    success: jnp.ndarray
    num_steps: jnp.ndarray

    def as_dict(self) -> dict:
        import numpy as np

        return {k: float(np.asarray(getattr(self, k))) for k in NAMES}

    def columns(self) -> dict:
        """{column: float scalar} of a study table."""
        return {k: jnp.asarray(getattr(self, k)).astype(float) for k in NAMES}


def power_mean(x, w, p):
    """(sum w x^p / sum w)^(1/p) of positive x, in log space (no overflow for any p)."""
    lw = jnp.log(jnp.maximum(w, 1e-300))
    return jnp.exp((jax.nn.logsumexp(p * jnp.log(x) + lw) - jax.nn.logsumexp(lw)) / p)


def smooth_peak(sync_t, w):
    """peak_formation_error_smooth from |z|_L1^2 at the output times and the window w."""
    tiny = jnp.finfo(sync_t.dtype).tiny
    return jnp.sqrt(power_mean(sync_t + tiny, w, PEAK_POWER / 2.0))  # (mean w (|z|^2)^(p/2))^(1/p)


def smooth_min_distance(dist_t, w=None):
    """min_distance_smooth from the pairwise distances (T, n_pairs); with the window w (T,):
    min_distance_after_fault_smooth (each time's distances weighted by w there)."""
    if not dist_t.shape[-1]:
        return jnp.asarray(jnp.inf)
    weights = jnp.ones_like(dist_t) if w is None else jnp.broadcast_to(w[:, None], dist_t.shape)
    return power_mean(dist_t.reshape(-1), weights.reshape(-1), -PEAK_POWER)
