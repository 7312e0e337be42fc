"""Rosenbrock (linearly implicit) methods as diffrax solvers: Rodas5P, Rodas4, Ros3P.

    solver = Rosenbrock(RODAS5P)                       # any diffrax.diffeqsolve with an ODETerm
    solver = Rosenbrock(RODAS5P, active="x")           # state {"x": ..., "acc": ...}: J of "x" only

A step forms the exact Jacobian J = df/dy and df/dt at (t0, y0) in one forward-mode pass
over (y, t) (the closed loop is non-autonomous through its schedules and faults), with the
tangents batched innermost (`scenario_axis.jacfwd`: jax.jacfwd's values, 1.4x the batched
throughput of Design 3, benchmarks/RESULTS.md), factorizes W = I/(h gamma) - J once (LU by
`small_lu`, in XLA's operations: the loops of a solve hold no LAPACK call, so they can be
compiled whole, 2x for one scenario), and solves the s stages of the tableau (tableaux.py,
Hairer & Wanner (7.25)) with that one factorization, in a `lax.fori_loop` over the stages
(one traced stage: the compile time does not grow with s). No Newton iteration, no root
finder. diffrax does the rest: the step-size controller (PIDController with the method's
order), jump times, SaveAt (dense output: `RosenbrockInterpolation`) and adjoints.

`active`: for a dict state whose other entries are passive -- their rates depend on the
active entry (and t) only and nothing depends on them (the outcome accumulators of
outcomes.py) -- the Jacobian is taken with respect to the active entry alone and W is
factorized on it alone; the passive rows follow exactly from the block structure
J = [[J_aa, 0], [J_pa, 0]]: k_p = h gamma (rhs_p + J_pa k_a). That is the same method applied
to the whole state (no approximation), at the cost of the closed loop's own LU.
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
from diffrax._local_interpolation import AbstractLocalInterpolation
from jax.flatten_util import ravel_pytree

from .. import scenario_axis
from . import small_lu
from .tableaux import Tableau


class RosenbrockInterpolation(AbstractLocalInterpolation):
    """y(t0 + theta h) = (1 - theta) y0 + theta (y1 + (1 - theta)(q_1 + theta (q_2 + ...)))
    over one step; q (leaves with a leading axis of the dense-output rows) from the stages."""

    t0: jax.Array
    t1: jax.Array
    y0: object
    y1: object
    q: object

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is not None:
            return jax.tree_util.tree_map(lambda a, b: a - b, self.evaluate(t1), self.evaluate(t0))
        th = (t0 - self.t0) / (self.t1 - self.t0)

        def one(y0, y1, q):
            p = q[-1]
            for j in range(q.shape[0] - 2, -1, -1):
                p = q[j] + th * p
            return (1 - th) * y0 + th * (y1 + (1 - th) * p)

        return jax.tree_util.tree_map(one, self.y0, self.y1, self.q)


class _Layout:
    """The state as one flat vector [active entries, passive entries] and back."""

    def __init__(self, y, active):
        self.active = active
        if active is None:
            flat, self._ua = ravel_pytree(y)
            self.na, self._up = flat.size, None
        else:
            fa, self._ua = ravel_pytree(y[active])
            fp, self._up = ravel_pytree({k: v for k, v in y.items() if k != active})
            self.na = fa.size

    def ravel(self, y):
        if self.active is None:
            return ravel_pytree(y)[0]
        return jnp.concatenate([ravel_pytree(y[self.active])[0],
                                ravel_pytree({k: v for k, v in y.items() if k != self.active})[0]])

    def unravel(self, flat):
        if self.active is None:
            return self._ua(flat)
        return {self.active: self._ua(flat[: self.na]), **self._up(flat[self.na :])}


class Rosenbrock(diffrax.AbstractAdaptiveSolver):
    """A Rosenbrock method of `tableau` (tableaux.RODAS5P, RODAS4, ROS3P) for ODETerms; see
    the module docstring for `active`."""

    tableau: Tableau = eqx.field(static=True)
    active: str | None = eqx.field(static=True, default=None)

    term_structure: ClassVar = diffrax.ODETerm
    interpolation_cls: ClassVar = RosenbrockInterpolation

    def order(self, terms):
        return self.tableau.order

    def init(self, terms, t0, t1, y0, args):
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del made_jump
        tab = self.tableau
        lay = _Layout(y0, self.active)
        na = lay.na
        y0f = lay.ravel(y0)
        n = y0f.size
        dtype = y0f.dtype
        h = jnp.asarray(t1 - t0, dtype)
        t0 = jnp.asarray(t0, dtype)

        def f(t, yf):
            return lay.ravel(terms.vf(t, lay.unravel(yf), args))

        def f_active(z):  # z = (active part of y, t): f and its derivatives in one forward pass
            return f(z[na], jnp.concatenate([z[:na], y0f[na:]]))

        Jz, f0 = scenario_axis.jacfwd(f_active)(jnp.concatenate([y0f[:na], t0[None]]))
        Jaa, Jpa, ft = Jz[:na, :na], Jz[na:, :na], Jz[:, na]
        hg = h * tab.gamma
        lu = small_lu.lu_factor(jnp.eye(na, dtype=dtype) / hg - Jaa)

        def solve_W(rhs):  # (I/(h gamma) - J) k = rhs with J = [[Jaa, 0], [Jpa, 0]]
            ka = small_lu.lu_solve(lu, rhs[:na])
            return jnp.concatenate([ka, hg * (rhs[na:] + Jpa @ ka)])

        A, C = jnp.asarray(tab.a, dtype), jnp.asarray(tab.C, dtype) / h
        c, d = jnp.asarray(tab.c, dtype), jnp.asarray(tab.d, dtype) * h
        K = jnp.zeros((tab.stages, n), dtype).at[0].set(solve_W(f0 + d[0] * ft))

        def stage(i, K):
            fi = f(t0 + c[i] * h, y0f + A[i] @ K)
            return K.at[i].set(solve_W(fi + d[i] * ft + C[i] @ K))

        K = jax.lax.fori_loop(1, tab.stages, stage, K)
        y1f = y0f + jnp.asarray(tab.m, dtype) @ K
        errf = jnp.asarray(tab.e, dtype) @ K
        if tab.H is not None:
            Q = jnp.asarray(tab.H, dtype) @ K
        else:  # cubic Hermite from f(t0, y0) and f(t1, y1) (module docstring of tableaux.py)
            dy = y1f - y0f
            q1 = h * f0 - dy
            Q = jnp.stack([q1, dy - h * f(t0 + h, y1f) - q1])
        y1 = lay.unravel(y1f)
        dense = dict(y0=y0, y1=y1, q=jax.vmap(lay.unravel)(Q))
        return y1, lay.unravel(errf), dense, None, diffrax.RESULTS.successful
