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


def symmetric_problem(a, what="symmetric") -> str | None:
    """What is wrong with every matrix of a (..., n, n) being symmetric, or None."""
    a = np.asarray(a, float)
    if not np.allclose(a, np.swapaxes(a, -1, -2), rtol=1e-10, atol=1e-12 * max(1.0, float(np.abs(a).max()))):
        return f"is not symmetric; expected a {what} matrix"
    return None


def definite_problem(a, what="symmetric positive definite") -> str | None:
    """What is wrong with every matrix of a (..., n, n) being symmetric positive definite, or None."""
    bad = symmetric_problem(a, what)
    if bad:
        return bad
    ev = float(np.linalg.eigvalsh(np.asarray(a, float)).min())
    if ev <= 0:
        return f"has eigenvalue {ev:.3g}; expected a {what} matrix (all eigenvalues > 0)"
    return None


def semidefinite_problem(a) -> str | None:
    """What is wrong with every matrix of a (..., n, n) being symmetric positive semidefinite, or None."""
    what = "symmetric positive semidefinite"
    bad = symmetric_problem(a, what)
    if bad:
        return bad
    ev = np.linalg.eigvalsh(np.asarray(a, float))
    if ev.min() < -1e-12 * max(1.0, float(np.abs(ev).max())):
        return f"has eigenvalue {ev.min():.3g}; expected a {what} matrix (eigenvalues >= 0)"
    return None


def hurwitz_problem(a) -> str | None:
    """What is wrong with every matrix of a (..., n, n) being Hurwitz, or None."""
    ev = float(np.linalg.eigvals(np.asarray(a, float)).real.max())
    if ev >= 0:
        return f"has an eigenvalue with real part {ev:.3g}; expected a Hurwitz matrix (all real parts < 0)"
    return None


def spd(owner: str, field: str, x):
    """Every matrix of x (..., n, n) symmetric positive definite."""
    bad = definite_problem(x) if _concrete(x) else None
    if bad:
        raise ValueError(f"{owner}.{field} {bad}")


def hurwitz(owner: str, field: str, x):
    """Every matrix of x (..., n, n) with all eigenvalues in the open left half-plane."""
    bad = hurwitz_problem(x) if _concrete(x) else None
    if bad:
        raise ValueError(f"{owner}.{field} {bad}")
