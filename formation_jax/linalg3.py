"""Small dense algebra written elementwise, for the closed loop's hot path.

The vessels' matrices are 3x3 and the graphs small. `x @ A` and
`jnp.linalg.solve` on such arrays compile to XLA dot ops and LAPACK calls,
which, under `vmap` over thousands of scenarios, break XLA's loop fusion and
add transposes and copies (benchmarks/RESULTS.md, "Where the time goes").
Written as sums of elementwise products they fuse into a few loops over the
scenario axis, wherever vmap puts it. Same values as the matrix forms
(tests/test_vessel.py checks them against NumPy).

Zero entries known at trace time are skipped. A matrix whose values are known while
tracing (a NumPy array, or a concrete jax array: a design closed over by `jit`, a study's
shared parameters compiled in as constants, experiments/batch.Constants) contributes
only its nonzero entries: XLA keeps `x * 0.0` (it may not fold it, for NaN and inf), so
the diagonal gains and the sparse vessel matrices of Appendix B would otherwise cost
their full 3x3 products (benchmarks/RESULTS.md, issue 16). A traced matrix (a gain varied
across a vmapped study, a design passed as an argument of `jit`) is used in full, so one
compilation serves any of its values.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def known(A):
    """The values of A as a NumPy array if they are known at trace time, else None."""
    if isinstance(A, jax.core.Tracer):
        return None
    try:
        return np.asarray(A)
    except Exception:  # noqa: BLE001 - anything without concrete values
        return None


def entries(A):
    """A (..., m, n) as a nested list [i][j] of its entries A[..., i, j]; None where the entry
    is zero in every leading index and known at trace time (a structural zero)."""
    An = known(A)
    m, n = np.shape(A)[-2:]
    if An is None:
        return [[A[..., i, j] for j in range(n)] for i in range(m)]
    return [[An[..., i, j] if np.any(An[..., i, j] != 0) else None for j in range(n)] for i in range(m)]


def _mul(a, b):
    return None if a is None or b is None else a * b


def _add(a, b):
    return b if a is None else a if b is None else a + b


def sub(a, b):
    """a - b of two entries (None: a structural zero)."""
    return (None if b is None else -b) if a is None else a if b is None else a - b


def _dense(a, shape, dtype):
    return jnp.zeros(shape, dtype) if a is None else jnp.broadcast_to(a, shape)


def matvec_entries(a, x, lead=()):
    """A x for A given by `entries` (structural zeros None; `lead` its leading shape) and
    x (..., n): (..., m)."""
    xs = [x[..., j] for j in range(x.shape[-1])]
    rows = []
    for row in a:
        acc = None
        for aij, xj in zip(row, xs):
            acc = _add(acc, _mul(aij, xj))
        rows.append(acc)
    shape = jnp.broadcast_shapes(*[jnp.shape(v) for v in rows if v is not None], x.shape[:-1], tuple(lead))
    return jnp.stack([_dense(v, shape, x.dtype) for v in rows], axis=-1)


def matvec(A, x):
    """A x for A (..., m, n) and x (..., n): unrolled over n when n <= 4, structural zeros of a
    known A skipped."""
    n = x.shape[-1]
    if n <= 4:
        return matvec_entries(entries(A), x, np.shape(A)[:-2])
    return jnp.sum(A * x[..., None, :], axis=-1)


def matmul(A, X):
    """A X for A (..., m, k) and X (..., k, n): one `matvec` per column of X (small k)."""
    if np.shape(A)[-1] <= 4:
        return jnp.stack([matvec(A, X[..., :, c]) for c in range(X.shape[-1])], axis=-1)
    return jnp.sum(A[..., :, :, None] * X[..., None, :, :], axis=-2)


def quadratic(x, A, y=None):
    """x^T A y (default y = x) for vectors x, y and a matrix A."""
    y = x if y is None else y
    Ay = matvec(A, y)
    if x.shape[-1] <= 4:  # unrolled: a reduce op would end XLA's fused loop
        out = x[..., 0] * Ay[..., 0]
        for j in range(1, x.shape[-1]):
            out = out + x[..., j] * Ay[..., j]
        return out
    return jnp.sum(x * Ay, axis=-1)


def solve(A, b):
    """A^{-1} b for A (..., 3, 3): a known A is inverted at trace time (NumPy) and applied as a
    `matvec` with its structural zeros skipped; a traced A by the adjugate (`solve_entries`)."""
    An = known(A)
    if An is not None:
        return matvec(np.linalg.inv(An), b)
    return solve_entries(entries(A), b)


def solve_entries(a, b):
    """A^{-1} b by the adjugate (Cramer's rule) for A given by `entries` (3 x 3 nested list,
    structural zeros None) and b (..., 3)."""
    c00 = sub(_mul(a[1][1], a[2][2]), _mul(a[1][2], a[2][1]))
    c01 = sub(_mul(a[1][2], a[2][0]), _mul(a[1][0], a[2][2]))
    c02 = sub(_mul(a[1][0], a[2][1]), _mul(a[1][1], a[2][0]))
    c10 = sub(_mul(a[0][2], a[2][1]), _mul(a[0][1], a[2][2]))
    c11 = sub(_mul(a[0][0], a[2][2]), _mul(a[0][2], a[2][0]))
    c12 = sub(_mul(a[0][1], a[2][0]), _mul(a[0][0], a[2][1]))
    c20 = sub(_mul(a[0][1], a[1][2]), _mul(a[0][2], a[1][1]))
    c21 = sub(_mul(a[0][2], a[1][0]), _mul(a[0][0], a[1][2]))
    c22 = sub(_mul(a[0][0], a[1][1]), _mul(a[0][1], a[1][0]))
    det = _add(_add(_mul(a[0][0], c00), _mul(a[0][1], c01)), _mul(a[0][2], c02))
    # x = adj(A) b / det, adj(A)_ij = cofactor_ji
    x = matvec_entries([[c00, c10, c20], [c01, c11, c21], [c02, c12, c22]], b)
    return x / jnp.asarray(det)[..., None]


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

    return jax.tree_util.tree_map(one, tree)
