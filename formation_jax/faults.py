"""Faults acting on the commanded generalized forces before they reach the plant.

The controllers compute tau from the state; a fault model maps that commanded
tau to the applied one. Fault times are jump times for the step-size
controller. All are pure JAX and batchable (the fault parameters are leaves).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp


class NoFaults(eqx.Module):
    """The applied tau equals the commanded tau."""

    def apply(self, t, tau, eta, nu):
        return tau

    @property
    def jump_times(self):
        return jnp.zeros((0,))


class Blackout(eqx.Module):
    """Vessels with `mask` True lose propulsion (tau = 0) from time `start` (Sec. 4.2.2)."""

    mask: jnp.ndarray  # (r,) bool/float
    start: float

    def apply(self, t, tau, eta, nu):
        off = (t >= self.start) & (jnp.asarray(self.mask) > 0)
        return jnp.where(off[:, None], 0.0, tau)

    @property
    def jump_times(self):
        return jnp.atleast_1d(jnp.asarray(self.start, dtype=float))
