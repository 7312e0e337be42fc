"""Numeric fields of the equinox modules (designs, vessels, paths, activations).

Every gain, rate, size or matrix of a module is an array leaf, whatever it was
given as: a Python number or sequence becomes a NumPy array when the module is
built (a JAX array or tracer is kept as it is). As array leaves they are traced,
never compiled in, by jit/filter_jit, so scenarios that differ only in numbers
share one compilation, and every gain can be batched and differentiated.
NumPy, not JAX: building a study's scenarios stays host-only (experiments/runner.py
stacks them and moves each block to the device once).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np


def as_array(x):
    """x as an array: NumPy and JAX arrays (and tracers) unchanged; a number or sequence
    np.asarray, or jnp.asarray when it holds a JAX array (a tracer under jit or vmap)."""
    if isinstance(x, (np.ndarray, jax.Array)):
        return x
    if any(isinstance(v, jax.Array) for v in jax.tree_util.tree_leaves(x)):
        return jnp.asarray(x)
    return np.asarray(x)


def as_floats(x):
    """as_array(x) as floats: NumPy float64 for host values, a JAX float array otherwise."""
    x = as_array(x)
    return x.astype(float) if isinstance(x, np.ndarray) else jnp.asarray(x, dtype=float)


def array_field(**kwargs):
    """An equinox field converted by `as_array` (kwargs: default, kw_only, ...)."""
    return eqx.field(converter=as_array, **kwargs)
