"""Small dense algebra written elementwise, for the closed loop's hot path.

The vessels' matrices are 3x3 and the graphs small. `x @ A` and
`jnp.linalg.solve` on such arrays compile to XLA dot ops and LAPACK calls,
which, under `vmap` over thousands of scenarios, break XLA's loop fusion and
add transposes and copies (benchmarks/RESULTS.md, "Where the time goes").
Written as sums of elementwise products they fuse into a few loops over the
scenario axis, wherever vmap puts it. Same values as the matrix forms
(tests/test_vessel.py checks them against NumPy).
"""

from __future__ import annotations

import jax.numpy as jnp


def matvec(A, x):
    """A x for A (..., m, n) and x (..., n): unrolled over n when n <= 4."""
    n = x.shape[-1]
    if n <= 4:
        out = A[..., 0] * x[..., None, 0]
        for j in range(1, n):
            out = out + A[..., j] * x[..., None, j]
        return out
    return jnp.sum(A * x[..., None, :], axis=-1)


def matmul(A, X):
    """A X for A (..., m, k) and X (..., k, n) as a sum over k of outer products (small k)."""
    return jnp.sum(A[..., :, :, None] * X[..., None, :, :], axis=-2)


def quadratic(x, A, y=None):
    """x^T A y (default y = x) for vectors x, y and a matrix A."""
    y = x if y is None else y
    return jnp.sum(x * matvec(A, y), axis=-1)


def solve(A, b):
    """A^{-1} b for A (..., 3, 3) by the adjugate (Cramer's rule)."""
    a = [[A[..., i, j] for j in range(3)] for i in range(3)]
    c00 = a[1][1] * a[2][2] - a[1][2] * a[2][1]
    c01 = a[1][2] * a[2][0] - a[1][0] * a[2][2]
    c02 = a[1][0] * a[2][1] - a[1][1] * a[2][0]
    c10 = a[0][2] * a[2][1] - a[0][1] * a[2][2]
    c11 = a[0][0] * a[2][2] - a[0][2] * a[2][0]
    c12 = a[0][1] * a[2][0] - a[0][0] * a[2][1]
    c20 = a[0][1] * a[1][2] - a[0][2] * a[1][1]
    c21 = a[0][2] * a[1][0] - a[0][0] * a[1][2]
    c22 = a[0][0] * a[1][1] - a[0][1] * a[1][0]
    det = a[0][0] * c00 + a[0][1] * c01 + a[0][2] * c02
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    # x = adj(A) b / det, adj(A)_ij = cofactor_ji
    return jnp.stack(
        [c00 * b0 + c10 * b1 + c20 * b2, c01 * b0 + c11 * b1 + c21 * b2, c02 * b0 + c12 * b1 + c22 * b2], axis=-1
    ) / det[..., None]


def materialize(tree):
    """The same values, computed once and stored: each leaf (last axis n) goes through a
    product with the n x n identity, a dot op, which XLA's CPU fusion neither duplicates into
    its consumers nor simplifies away (kinematics.cos_sin has the measurements). For values
    that many fused loops read, e.g. the guidance layer's outputs read by every vessel law."""

    def one(x):
        x = jnp.asarray(x)
        if x.ndim == 0:
            return (x[None] @ jnp.eye(1, dtype=x.dtype))[0]
        return x @ jnp.eye(x.shape[-1], dtype=x.dtype)

    import jax

    return jax.tree_util.tree_map(one, tree)
