"""Pieces shared by the designs: time derivatives along trajectories by
forward-mode autodiff, and the resolution of control laws that need the
vessel's own acceleration without an algebraic loop ((3.59)-(3.61))."""

from __future__ import annotations

import abc
import equinox as eqx
import jax
import jax.numpy as jnp

from .. import closed_loop, linalg3
from ..faults import Faults
from ..paths import Path
from ..vessel import Vessel


class Design(eqx.Module):
    """Base of the designs: a design is a controller. It provides `control` (the
    commanded tau and the rates of its own states, `closed_loop.Control`) and the
    fields the closed loop needs (the vessels, the disturbance of the plant, the
    fault chain); `closed_loop` assembles controller, faults and plant once for all
    designs, so `evaluate`, `vector_field` and `jump_times` live here."""

    vessels: eqx.AbstractVar[Vessel]
    disturbance: eqx.AbstractVar[jnp.ndarray]
    faults: eqx.AbstractVar[Faults]
    # The signals of `evaluate` a batch summarizes by their inf-norms (experiments/batch.py).
    error_signals: eqx.AbstractClassVar[tuple[str, ...]]
    # The axes after time of every state entry and signal, by name (results.py's Dataset):
    # "vessel" (r), "link" (the graph's p links), "dof" (x, y, psi or u, v, r), or the
    # design's own (Design 3's "filter_state" of (3.188)).
    dims: eqx.AbstractClassVar[dict[str, tuple[str, ...]]]

    @abc.abstractmethod
    def control(self, t, y, sensed):
        """closed_loop.Control at (t, y), given what the faults let through (`faults.Sensed`)."""

    @abc.abstractmethod
    def quadratic_errors(self, signals):
        """(sync, path): the weighted squared synchronization and path errors at one time from
        `control`'s signals, the integrands of the outcome metrics (metrics/smooth.py)."""

    @abc.abstractmethod
    def reference_path(self) -> Path:
        """The path p_d(theta) the formation follows (3.2)."""

    @property
    @abc.abstractmethod
    def n_links(self) -> int:
        """Number of communication channels a LinkLoss fault can cut."""

    @property
    @abc.abstractmethod
    def schedule_times(self):
        """Step times of the design's reference filters (jump times)."""

    def evaluate(self, t, y):
        """Every signal of the closed loop at (t, y): "derivative", "tau", "lyapunov", ..."""
        return closed_loop.evaluate(self, t, y)

    def vector_field(self, t, y, args=None):
        """The closed-loop right-hand side dy/dt (diffrax's ODETerm signature)."""
        return closed_loop.vector_field(self, t, y)

    def observe(self, t, y, args=None):
        """closed_loop.Observation at (t, y) (diffrax's SaveAt(fn=...) signature)."""
        return closed_loop.observe(self, t, y)

    def lyapunov(self, t, y):
        """The design's Lyapunov function at (t, y)."""
        return self.evaluate(t, y)["lyapunov"]

    @property
    def jump_times(self):
        """Schedule steps and fault window edges, for the step-size controller.

        Without derivative: jump times only place step boundaries, the solution does not
        depend on them (a step time or fault start still acts through the vector field).
        Differentiating through them differentiates diffrax's step grid: d(cost)/d(start)
        of a smooth fault came out 9.37 against 0.976 by central differences
        (tests/test_faults.py, the gradient test)."""
        return jax.lax.stop_gradient(jnp.concatenate([jnp.atleast_1d(self.schedule_times), self.faults.jump_times]))


def unit_rate(t):
    """dt/dt = 1: the time tangent of a jvp along a trajectory."""
    return jnp.ones_like(t)


def quadratic_sum(x, W):
    """sum_i x_i^T W_i x_i for x (r, n) and W (r, n, n)."""
    return jnp.sum(linalg3.quadratic(x, W))


def resolve_yaw_acceleration(tau0, m, vessel, nu):
    """Solve a control law that depends on the vessel's own yaw acceleration (3.59)-(3.61).

    Design 1's tau_i depends on nu_dot_i through f_2i_dot, and only through the yaw
    acceleration r_dot_i = psi_ddot_i (psi_dot appears in f_1i_dot, Sec. 3.2.5.1):
    tau = tau_0 + m r_dot with m = M df_2i/dr. The plant M nu_dot = tau - (C + D) nu then
    gives (M - m e_3^T) nu_dot = tau_0 - (C + D) nu: M with its third column replaced by
    M e_3 - m, the generic form of (3.60), whose closed-form inverse is (3.61). The
    controller solves it with its own model (as an IMU/observer would supply the
    acceleration) and returns the commanded tau; faults then act on that tau before it
    reaches the plant. The known entries of M keep their structural zeros (linalg3).

    Returns (tau_command, nu_dot_model).
    """
    rhs = tau0 - vessel.coriolis_force(nu) - vessel.damping_force(nu)
    a = linalg3.entries(vessel.M)
    a = [[a[i][0], a[i][1], linalg3.sub(a[i][2], m[..., i])] for i in range(3)]
    nu_dot = linalg3.solve_entries(a, rhs)
    return tau0 + m * nu_dot[..., 2:3], nu_dot
