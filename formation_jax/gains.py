"""Config gains -> design matrices: the one mapping, shared by the config builders
(NumPy, validated at the edge; `config.gain_matrix`, `per_vessel_matrix`,
`block_diagonal_gain`, `lyapunov_P`) and the differentiable parameters (JAX, traced;
`parameters.REGISTRY`, `sensitivity.tuned_config`).

    matrix(v)                  a matrix written in full (n, n) or as its diagonal (n,)
    per_vessel(v, r)           a 3x3 gain for each of r vessels: (3,), (3, 3), (r, 3) or (r, 3, 3) -> (r, 3, 3)
    block_diagonal(v, blocks)  the 3x3 block L0 repeated, diag(L0, ..., L0) (L1 of Sec. 3.2.3.2, L of (3.170)),
                               or the full (3 blocks) x (3 blocks) matrix (or its diagonal)
    lyapunov_solve(A, Q)       P with P A + A^T P = -Q (Sec. 3.2.3.2), batched over leading axes

Each function takes NumPy arrays (and returns NumPy arrays) or JAX arrays (traced or not,
returning JAX arrays); `is_full(shape)` says how a config shape is read.
"""

from __future__ import annotations

import numpy as np


def _xp(*xs):
    """numpy, or jax.numpy when any argument is a JAX array (or tracer)."""
    if any(type(x).__module__.startswith("jax") for x in xs):
        import jax.numpy as jnp

        return jnp
    return np


def is_full(shape) -> bool:
    """Whether a per-vessel config gain of this shape is full matrices (3x3 or r of them);
    (3, 3) is one full matrix, not three diagonals."""
    return len(shape) == 3 or tuple(shape) == (3, 3)


def matrix(v):
    """(n,) -> diag(v); (n, n) as it is."""
    xp = _xp(v)
    v = xp.asarray(v)
    return xp.diag(v) if v.ndim == 1 else v


def per_vessel(v, r: int):
    """A config gain of shape (3,), (3, 3), (r, 3) or (r, 3, 3) as r matrices (r, 3, 3)."""
    xp = _xp(v)
    v = xp.asarray(v)
    if v.ndim == 1 or v.shape == (3, 3):
        return xp.broadcast_to(matrix(v), (r, 3, 3))
    if v.ndim == 2:
        return v[:, :, None] * xp.eye(3, dtype=v.dtype)[None]
    return v


def block_diagonal(v, n_blocks: int):
    """The 3x3 block L0 ((3,) or (3, 3)) as diag(L0, ..., L0); any other shape as the full matrix."""
    xp = _xp(v)
    v = xp.asarray(v)
    if v.shape in ((3,), (3, 3)):
        return xp.kron(xp.eye(n_blocks, dtype=v.dtype), matrix(v))
    return matrix(v)


def lyapunov_solve(A, Q):
    """P with P A + A^T P = -Q, by the n^2 x n^2 Kronecker system (row-major vec):
    (I (x) A^T + A^T (x) I) vec(P) = -vec(Q). Batched over leading axes; differentiable in JAX."""
    xp = _xp(A, Q)
    A, Q = xp.asarray(A), xp.asarray(Q)
    if A.ndim > 2:
        return xp.stack([lyapunov_solve(a, q) for a, q in zip(A, Q)]) if xp is np else _vmap(lyapunov_solve)(A, Q)
    n = A.shape[-1]
    eye = xp.eye(n, dtype=A.dtype)
    K = xp.kron(eye, A.T) + xp.kron(A.T, eye)
    P = xp.linalg.solve(K, -Q.reshape(-1)).reshape(n, n)
    return 0.5 * (P + P.T)


def _vmap(f):
    import jax

    return jax.vmap(f)


def lyapunov_Q(A, P):
    """Q = -(P A + A^T P) of a pair (batched over leading axes)."""
    xp = _xp(A, P)
    return -(P @ A + xp.swapaxes(A, -1, -2) @ P)
