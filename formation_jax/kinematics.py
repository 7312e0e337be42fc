"""Rotation matrix in yaw, the skew matrix S (Sec. 2.4.1) and the orientation
handler of Algorithm 1 (Sec. 3.2.5.1)."""

from __future__ import annotations

import jax.numpy as jnp

S = jnp.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def rotation(psi):
    """R(psi) of Sec. 2.4.1: rotation in yaw, acting on (x, y, psi)."""
    c, s = jnp.cos(psi), jnp.sin(psi)
    o, z = jnp.ones_like(psi), jnp.zeros_like(psi)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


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
    return e.at[..., 2].set(angle_error(e[..., 2], 0.0))
