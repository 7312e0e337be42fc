"""Masked reductions over the output times (pure JAX), for the per-design and fault-case
metrics: the largest, smallest or mean value where a mask holds, NaN (or `empty`) where
it holds nowhere, so that an empty window is never a silent 0 or -inf; the leading solved
output times; the output time nearest a given one."""

from __future__ import annotations

import jax.numpy as jnp


def max_where(x, where, axis=0, empty=jnp.nan):
    """max of x over `axis` where `where` (broadcast along x's trailing axes); `empty` if nowhere."""
    w = jnp.reshape(where, where.shape + (1,) * (x.ndim - where.ndim))
    return jnp.where(jnp.any(where), jnp.max(jnp.where(w, x, -jnp.inf), axis=axis), empty)


def min_where(x, where, axis=0, empty=jnp.nan):
    return -max_where(-x, where, axis, -empty)


def mean_where(x, where):
    """Mean of the (T,) series x where `where`; NaN if nowhere."""
    n = jnp.sum(where)
    return jnp.where(n > 0, jnp.sum(jnp.where(where, x, 0.0)) / jnp.maximum(n, 1), jnp.nan)


def solved_rows(eta, nu):
    """(T,) True at the leading output times at which the vessels' state is finite (a
    failed solve leaves the later ones non-finite)."""
    finite = jnp.all(jnp.isfinite(eta), axis=(1, 2)) & jnp.all(jnp.isfinite(nu), axis=(1, 2))
    return jnp.cumprod(finite.astype(jnp.int32)) > 0


def nearest_index(ts, when):
    """Index of the output time nearest `when` (the last one if `when` is not finite)."""
    k = jnp.argmin(jnp.abs(ts - when))
    return jnp.where(jnp.isfinite(when), k, ts.shape[0] - 1)
