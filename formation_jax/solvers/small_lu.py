"""LU with partial pivoting and its triangular solves for the small dense systems of the
Rosenbrock stages (25-35 unknowns), written in XLA's own operations.

jax.scipy.linalg's `lu_factor` / `lu_solve` call LAPACK (getrf, trsm) through custom calls.
XLA's CPU compiler cannot compile a while loop that contains a custom call into one
function: such a loop runs as a sequence of thunks, dispatched one by one, and every
operation of the closed loop inside it pays that dispatch (formation_jax/__init__.py, the
small-loop threshold). With these two functions a Rosenbrock step has no custom call, so
the stage loop, and for one scenario the whole solve, is compiled into one function
(benchmarks/RESULTS.md, "One compiled function per small loop").

The arithmetic is LAPACK's unblocked getf2 and trsv: the same pivots (the first entry of
largest magnitude), the same eliminations, the same substitutions, so the results equal
LAPACK's up to rounding (tests/test_small_lu.py). Both are differentiable as written.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def lu_factor(a):
    """(lu, perm) of a (n, n): P a = L U with L unit lower triangular (below the diagonal of
    lu), U upper triangular (on and above it), and row i of P a = row perm[i] of a."""
    n = a.shape[-1]
    rows = jnp.arange(n)

    def column(k, carry):
        lu, perm = carry
        p = jnp.argmax(jnp.where(rows >= k, jnp.abs(lu[:, k]), -1.0))  # first largest below k
        row_k, row_p = lu[k], lu[p]
        lu = lu.at[p].set(row_k).at[k].set(row_p)
        perm_k, perm_p = perm[k], perm[p]
        perm = perm.at[p].set(perm_k).at[k].set(perm_p)
        below = rows > k
        l = jnp.where(below, lu[:, k] / row_p[k], 0.0)
        lu = lu - jnp.outer(l, jnp.where(below, row_p, 0.0))
        lu = lu.at[:, k].set(jnp.where(below, l, lu[:, k]))
        return lu, perm

    return jax.lax.fori_loop(0, n, column, (a, rows))


def lu_solve(factors, b):
    """x with a x = b, from `lu_factor(a)`'s factors; b (n,)."""
    lu, perm = factors
    n = lu.shape[-1]
    rows = jnp.arange(n)
    y = b[perm]

    def forward(j, y):  # L y = P b, column by column
        return y - jnp.where(rows > j, lu[:, j], 0.0) * y[j]

    def backward(i, y):  # U x = y, from the last column
        j = n - 1 - i
        xj = y[j] / lu[j, j]
        return jnp.where(rows == j, xj, y - jnp.where(rows < j, lu[:, j], 0.0) * xj)

    return jax.lax.fori_loop(0, n, backward, jax.lax.fori_loop(0, n, forward, y))
