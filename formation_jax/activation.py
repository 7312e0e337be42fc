"""Activation functions sigma_k, beta (3.17), (3.18), (3.64) and the
synchronization potentials P_k (3.62), (3.63).

Each is an equinox module mapping a non-negative scalar s to a weight in (0, 1].
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .fields import array_field


class Exponential(eqx.Module):
    """sigma(s) = floor + (1 - floor) exp(-rate s).

    With floor = 0 this is (3.64) written as e^{-rate s} (a^{-bs} with a = e,
    b = rate). `floor` > 0 keeps the weight away from zero, the lower bound
    Design 3 needs (3.148c).
    """

    rate: jnp.ndarray = array_field()
    floor: jnp.ndarray = array_field(default=0.0)

    def __call__(self, s):
        return self.floor + (1.0 - self.floor) * jnp.exp(-self.rate * s)


class One(eqx.Module):
    """beta(s) = 1 identically (D1-1, D1-3)."""

    def __call__(self, s):
        return jnp.ones_like(s)


class QuadraticPotential(eqx.Module):
    """P_k(z) = 1/2 (a z1^2 + a z2^2 + b z3^2) (3.62)."""

    a: jnp.ndarray = array_field()
    b: jnp.ndarray = array_field()

    def __call__(self, z):
        z = jnp.moveaxis(z, -1, 0)
        return 0.5 * (self.a * z[0] ** 2 + self.a * z[1] ** 2 + self.b * z[2] ** 2)

    def gradient(self, z):
        """gamma_k(z) = (dP_k/dz)^T = (a z1, a z2, b z3) (3.13), (3.62); z (..., 3), one
        gradient per row."""
        return z * jnp.stack(jnp.broadcast_arrays(self.a, self.a, self.b), axis=-1)


class QuarticPotential(eqx.Module):
    """P_k(z) = 1/2 (a z1^2 + a z2^2 + b z3^2 + a* z1^4 + a* z2^4 + b* z3^4) (3.63)."""

    a: jnp.ndarray = array_field()
    b: jnp.ndarray = array_field()
    a4: jnp.ndarray = array_field()
    b4: jnp.ndarray = array_field()

    def __call__(self, z):
        z = jnp.moveaxis(z, -1, 0)
        quad = self.a * z[0] ** 2 + self.a * z[1] ** 2 + self.b * z[2] ** 2
        quart = self.a4 * z[0] ** 4 + self.a4 * z[1] ** 4 + self.b4 * z[2] ** 4
        return 0.5 * (quad + quart)

    def gradient(self, z):
        """gamma_k(z) = (dP_k/dz)^T (3.13), (3.63): (a z1 + 2 a* z1^3, a z2 + 2 a* z2^3, b z3 + 2 b* z3^3)."""
        k2 = jnp.stack(jnp.broadcast_arrays(self.a, self.a, self.b), axis=-1)
        k4 = jnp.stack(jnp.broadcast_arrays(self.a4, self.a4, self.b4), axis=-1)
        return z * (k2 + 2.0 * k4 * z * z)
