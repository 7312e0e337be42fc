"""Pieces shared by the designs: time derivatives along trajectories by
forward-mode autodiff, and the resolution of control laws that need the
vessel's own acceleration without an algebraic loop ((3.59)-(3.61))."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp


class Design(eqx.Module):
    """Base of the designs: subclasses implement `evaluate(t, y) -> dict` with the
    state derivative under "derivative" and the Lyapunov function under "lyapunov"."""

    def evaluate(self, t, y):
        raise NotImplementedError

    def vector_field(self, t, y, args=None):
        """The closed-loop right-hand side dy/dt (diffrax's ODETerm signature)."""
        return self.evaluate(t, y)["derivative"]

    def lyapunov(self, t, y):
        """The design's Lyapunov function at (t, y)."""
        return self.evaluate(t, y)["lyapunov"]


def unit_rate(t):
    """dt/dt = 1: the time tangent of a jvp along a trajectory."""
    return jnp.ones_like(t)


def plant_acceleration(vessels, eta, nu, tau, b):
    """nu_dot of every vessel from (2.9b) with the applied tau and the Earth-frame disturbance b."""
    return jax.vmap(lambda v, psi, n, tq: v.acceleration(psi, n, tq, b))(vessels, eta[:, 2], nu, tau)


def quadratic_sum(x, W):
    """sum_i x_i^T W_i x_i for x (r, n) and W (r, n, n)."""
    return jnp.sum(jnp.einsum("ri,rij,rj->r", x, W, x))


def along(f, primals, tangents):
    """(f(x), df/dt) for x(t) with dx/dt = tangents: one forward-mode jvp."""
    return jax.jvp(f, primals, tangents)


def resolve_acceleration(tau_fn, dtau_dnudot, vessel, nu):
    """Solve a control law that depends (affinely) on the vessel's own acceleration.

    Design 1's tau_i depends on nu_dot_i through f_2i_dot (psi_ddot appears in
    f_1i_ddot, Sec. 3.2.5.1). Writing tau = tau_0 + J nu_dot, with
    tau_0 = tau_fn(0) and J = dtau_dnudot, the plant M nu_dot = tau - (C + D) nu
    gives (M - J) nu_dot = tau_0 - (C + D) nu: the generic form of (3.60),
    whose closed-form inverse is (3.61). The controller solves it with its own
    model (as an IMU/observer would supply the acceleration) and returns the
    commanded tau; faults then act on that tau before it reaches the plant.

    Returns (tau_command, nu_dot_model).
    """
    tau0 = tau_fn(jnp.zeros_like(nu))
    rhs = tau0 - (vessel.coriolis(nu) + vessel.damping(nu)) @ nu
    nu_dot = jnp.linalg.solve(vessel.M - dtau_dnudot, rhs)
    return tau0 + dtau_dnudot @ nu_dot, nu_dot
