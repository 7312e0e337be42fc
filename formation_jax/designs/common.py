"""Pieces shared by the designs: time derivatives along trajectories by
forward-mode autodiff, and the resolution of control laws that need the
vessel's own acceleration without an algebraic loop ((3.59)-(3.61))."""

from __future__ import annotations

import jax
import jax.numpy as jnp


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
