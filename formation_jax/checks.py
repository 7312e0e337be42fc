"""Checks a module runs on itself when it is built (equinox `__check_init__`), so a
design assembled in Python is as safe as one built from a config: shapes always,
definiteness when the values are concrete (not while being traced). Each failure
is one sentence naming the field, what it is and what it must be."""

from __future__ import annotations

import jax
import numpy as np


def _concrete(x):
    return not isinstance(x, jax.core.Tracer)


def shape(owner: str, field: str, x, expected: tuple):
    got = tuple(np.shape(x))
    if got != tuple(expected):
        raise ValueError(f"{owner}.{field} has shape {got}; expected {tuple(expected)}")


def spd(owner: str, field: str, x):
    """Every matrix of x (..., n, n) symmetric positive definite."""
    if not _concrete(x):
        return
    a = np.asarray(x)
    if not np.allclose(a, np.swapaxes(a, -1, -2), rtol=1e-10, atol=1e-12 * max(1.0, float(np.abs(a).max()))):
        raise ValueError(f"{owner}.{field} is not symmetric; expected a symmetric positive definite matrix")
    ev = np.linalg.eigvalsh(a).min()
    if ev <= 0:
        raise ValueError(f"{owner}.{field} has eigenvalue {ev:.3g}; expected a symmetric positive definite matrix")


def hurwitz(owner: str, field: str, x):
    """Every matrix of x (..., n, n) with all eigenvalues in the open left half-plane."""
    if not _concrete(x):
        return
    ev = np.linalg.eigvals(np.asarray(x)).real.max()
    if ev >= 0:
        raise ValueError(f"{owner}.{field} has an eigenvalue with real part {ev:.3g}; expected a Hurwitz matrix")
