"""Rotation matrix in yaw, the skew matrix S (Sec. 2.4.1) and the orientation
handler of Algorithm 1 (Sec. 3.2.5.1)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

S = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])  # NumPy: importing must not start the XLA backend (jax.distributed)


def rotation(psi):
    """R(psi) of Sec. 2.4.1: rotation in yaw, acting on (x, y, psi)."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    o, z = jnp.ones_like(psi), jnp.zeros_like(psi)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


@jax.custom_jvp
def cos_sin(psi):
    """(cos psi, sin psi), computed once per evaluation of the closed loop.

    XLA's CPU fusion duplicates an elementwise producer into every fused loop that
    reads it; sin and cos (~20 ns each in float64) were recomputed 17 times per heading
    in Design 1's vector field (126 transcendentals per evaluation, 70% of its time;
    benchmarks/RESULTS.md). A product with the 2x2 identity is a dot op, which XLA
    neither fuses nor simplifies away: the pair is computed once, stored, and read by
    every consumer. An optimization barrier does not do this (the CPU pipeline removes
    it before fusion). Differentiable to any order: the jvp reuses the pair."""
    v = jnp.stack([jnp.cos(psi), jnp.sin(psi)], -1) @ jnp.eye(2, dtype=jnp.result_type(psi, float))
    return v[..., 0], v[..., 1]


@cos_sin.defjvp
def _cos_sin_jvp(primals, tangents):
    (psi,), (dpsi,) = primals, tangents
    c, s = cos_sin(psi)
    return (c, s), (-s * dpsi, c * dpsi)


def rotate(psi, x, transpose=False):
    """R(psi) x (or R(psi)^T x) for x (..., 3) without forming R: the elementwise form
    (c x_1 - s x_2, s x_1 + c x_2, x_3) fuses under vmap (linalg3's docstring)."""
    c, s = cos_sin(psi)
    if transpose:
        s = -s
    x1, x2 = x[..., 0], x[..., 1]
    return jnp.stack([c * x1 - s * x2, s * x1 + c * x2, x[..., 2]], axis=-1)


def with_heading(e, psi):
    """The pose e (..., 3) with its orientation component replaced by psi (no scatter)."""
    return jnp.concatenate([e[..., :2], jnp.asarray(psi)[..., None]], axis=-1)


def rotation2(psi):
    """The 2x2 planar rotation block of R(psi)."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    return jnp.array([[c, -s], [s, c]])


def shortest_angle(psi, psi_d):
    """Algorithm 1: psi + 2 pi n with n chosen to minimise |psi_out - psi_d|.

    Returns the representation of `psi` closest to `psi_d`; the error
    `shortest_angle(psi, psi_d) - psi_d` then lies in [-pi, pi].  The shift
    2 pi n is piecewise constant, so derivatives pass straight through (its
    derivative is 1 in psi and 0 in psi_d, as for the unwrapped angle).
    Where |psi - psi_d| <= pi the input is returned unchanged (line 13).
    """
    err = psi - psi_d
    n = jnp.floor((err + jnp.pi) / (2.0 * jnp.pi))
    n = jnp.where(jnp.abs(err) > jnp.pi, n, 0.0)
    return psi - 2.0 * jnp.pi * n


def angle_error(psi, psi_d):
    """Orientation error psi - psi_d after Algorithm 1, in [-pi, pi]."""
    return shortest_angle(psi, psi_d) - psi_d


def wrap_pose_error(e):
    """Apply Algorithm 1 to the orientation component (last entry) of a pose error."""
    return with_heading(e, angle_error(e[..., 2], 0.0))
