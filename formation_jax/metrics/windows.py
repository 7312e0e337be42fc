"""The fault window: where "after the fault" starts and where recovery is counted from.

One definition for every metric family (safety, smooth, report):

    fault_start(faults)      t_f: the earliest start of a fault that touches a vessel or link
                             (a non-empty mask, a finite start); inf when there is none: a
                             healthy run, whose after-fault metrics are NaN ("no fault")
    recovery_start(faults)   t_r: the latest end of those faults if it is finite, else t_f
    FaultWindow              (start, recovery) of one scenario; a study's healthy twin is
                             measured over its faulty scenario's window
    after_fault_weight       w(t) in [0, 1]: the smooth window of the differentiable peak
                             (outcomes, docs/sensitivity.md)
    after_start              t_after of the Chapter 4 fault-case bounds: the config's
                             report.after if given, else t_f (pure JAX; evaluation_start
                             is its Python float for the figures)
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float


def touches(f):
    """True if the fault `f` touches a vessel or link (a non-empty mask) at a finite start. Pure JAX."""
    return jnp.any(f.mask > 0) & jnp.isfinite(f.start)


def fault_start(faults):
    """t_f: earliest start of a fault that touches anything (inf if none). Pure JAX."""
    starts = [jnp.where(touches(f), f.start, jnp.inf) for f in faults.items]
    return jnp.min(jnp.stack(starts)) if starts else jnp.asarray(jnp.inf)


def recovery_start(faults):
    """t_r: the latest end of the faults that touch anything if it is finite, else t_f
    (a fault that never ends: recovery is counted from its start; inf without a fault)."""
    ends = [jnp.where(touches(f), f.end, -jnp.inf) for f in faults.items]
    t_end = jnp.max(jnp.stack(ends)) if ends else jnp.asarray(-jnp.inf)
    return jnp.where(jnp.isfinite(t_end), t_end, fault_start(faults))


class FaultWindow(eqx.Module):
    """Where a scenario's after-fault metrics are measured: output times t >= start;
    recovery counted from `recovery`. start = inf: no fault (the metrics are NaN)."""

    start: Float[Array, ""]
    recovery: Float[Array, ""]

    @property
    def has_fault(self):
        return jnp.isfinite(self.start)


def fault_window(faults) -> FaultWindow:
    return FaultWindow(jnp.asarray(fault_start(faults), float), jnp.asarray(recovery_start(faults), float))


def after_fault_weight(faults, t):
    """w(t) in [0, 1]: 0 before the first fault that touches anything, 1 after; a logistic
    step of the fault's sharpness for a smooth fault, a step for a hard one; 1 always
    when there is no fault (the smooth peak is then over the whole run)."""
    steps = []
    for f in faults.items:
        h = jax.nn.sigmoid(f.sharpness * (t - f.start)) if f.smooth else (t >= f.start).astype(float)
        steps.append(jnp.where(jnp.any(f.mask > 0), h, 0.0))
    if not steps:
        return jnp.ones_like(t)
    any_active = jnp.any(jnp.stack([jnp.any(f.mask > 0) for f in faults.items]))
    return jnp.where(any_active, jnp.max(jnp.stack(steps), axis=0), 1.0)


def after_start(faults, after=None):
    """t_after of the fault-case bounds: the config's `report.after` if given, else t_f
    (inf without a fault: no window). Pure JAX."""
    return jnp.asarray(after, float) if after is not None else jnp.asarray(fault_start(faults), float)


def evaluation_start(faults, after=None) -> float:
    """after_start as a Python float, nan where there is no window (the figures)."""
    t = float(np.asarray(after_start(faults, after)))
    return t if np.isfinite(t) else float("nan")
