"""Matrix conditions on config fields (symmetric, definite, Hurwitz) as one-sentence
ConfigErrors; the conditions themselves live in formation_jax/checks.py, shared with
the designs' own `__check_init__`."""

from __future__ import annotations

import numpy as np

from .errors import ConfigError

# The conditions themselves live in checks.py (shared with the designs' own checks).
def _raise(problem, field):
    if problem:
        raise ConfigError(f"{field} {problem}")


def check_symmetric(M, field):
    from ..checks import symmetric_problem

    _raise(symmetric_problem(M), field)


def check_spd(M, field, what="symmetric positive definite"):
    from ..checks import definite_problem

    _raise(definite_problem(M, what), field)


def check_psd(M, field):
    from ..checks import semidefinite_problem

    _raise(semidefinite_problem(M), field)


def check_hurwitz(A, field):
    from ..checks import hurwitz_problem

    _raise(hurwitz_problem(A), field)


def lyapunov_P(A, Q):
    """P solving P A + A^T P = -Q (gains.lyapunov_solve)."""
    from ..gains import lyapunov_solve

    return lyapunov_solve(np.asarray(A, float), np.asarray(Q, float))
