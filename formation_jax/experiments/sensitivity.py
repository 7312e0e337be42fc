"""Gain sensitivities by automatic differentiation through the solve.

    J, grads = cost_and_gradient(design, y0, ts, settings, cost, where=lambda d: (d.K_d, d.A))

`where` selects the gains (any leaves of the design pytree); `cost(design, traj)`
is a scalar pure-JAX function of the trajectory. Reverse mode (jax.grad with
diffrax's RecursiveCheckpointAdjoint) suits many gains and one cost; forward
mode (jax.jacfwd with diffrax.ForwardMode) suits few gains. `log_sensitivity`
gives dJ/dlog(k) = k dJ/dk, comparable across gains of different units.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ..simulate import SolverSettings, solve


def integrated_error(name: str):
    """Cost: trapezoidal integral over the saved times of |signal|^2 (e.g. "z", "q")."""

    def cost(design, traj):
        sig = jax.vmap(design.evaluate)(traj.ts, traj.ys)[name]
        e2 = jnp.sum(sig.reshape(sig.shape[0], -1) ** 2, axis=1)
        return jnp.trapezoid(e2, traj.ts)

    return cost


def cost_and_gradient(design, y0, ts, settings: SolverSettings, cost, where, mode: str = "reverse"):
    """(J, dJ/dparams) with params = where(design)."""
    params = where(design)

    def J(p, adjoint):
        d = eqx.tree_at(where, design, p)
        return cost(d, solve(d, y0, ts, settings, adjoint=adjoint))

    if mode == "reverse":
        return jax.value_and_grad(lambda p: J(p, None))(params)
    if mode == "forward":
        f = lambda p: J(p, diffrax.ForwardMode())  # noqa: E731
        return f(params), jax.jacfwd(f)(params)
    raise ValueError(f"mode must be 'reverse' or 'forward', got {mode!r}")


def log_sensitivity(params, grads):
    """dJ/dlog(k) = k * dJ/dk, leaf by leaf."""
    return jax.tree_util.tree_map(lambda k, g: k * g, params, grads)
