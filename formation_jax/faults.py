"""Faults: composable, batchable alterations of the closed loop (thesis Ch. 4).

A fault acts in a time window [start, end) on the vessels (or links) of its
`mask`. It may alter what reaches the plant (`actuate`: commanded tau ->
applied tau) or what the controller receives (`links`, `estimator`). Faults
wrap the closed loop the way diffrax's `ClipStepSizeController` wraps another
step-size controller: the design never knows which faults exist.

Every fault has a fixed pytree structure whatever is active: "no fault" is a
fault with an empty mask or an empty window (start = +inf). Every parameter
(mask, start, end, severity, sharpness) is a leaf, so one compiled solve
serves a batch that mixes failing and healthy scenarios, and `grad` passes
through the smooth variants.

Kinds (docs/faults.md):

    Effectiveness   tau_ij <- (1 - w_i(t) (1 - delta_j)) tau_ij, delta in [0, 1]^3;
                    `blackout` is delta = 0: tau_i = 0 (Sec. 4.2.2.2)
    SurgeLimit      the vessel cannot exceed u_max in surge (Sec. 4.2.2.1): when the
                    commanded surge thrust would accelerate the vessel, its
                    accelerating part is scaled by g(u) = clip((u_max - u)/band, 0, 1),
                    so u_dot = g(u) u_dot_cmd: at u = u_max no thrust beyond what
                    holds the speed is delivered, and u never exceeds u_max
    ForceLimit      |tau_ij| <= tau_max_j (thruster saturation)
    EstimatorFreeze the bias estimator's update law is switched off (Design 2, Sec. 4.2.2.1)
    LinkLoss        communication channels are down: for Designs 1 and 2 the links of
                    the graph (both ends lose the link's synchronization terms), for
                    Design 3 the vessel-to-frame links (the frame update loses the
                    vessel's state)

Smooth variants (`smooth=True`, for gradients) replace each hard switch by a
smooth one with sharpness k: the window by logistic functions of
k (t - start) and k (end - t) [k in 1/s], the clips by softplus(k x)/k of the
normalized quantity (x = tau/tau_max; x = (u_max - u)/band) [k dimensionless].
The hard variant is the default. docs/faults.md has the models in full.
"""

from __future__ import annotations

import abc
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import linalg3
from .fields import as_floats
from .kinematics import rotate
from .vessel import Vessel

NEVER = jnp.inf


def _floats(x):
    """A fault parameter as a float array (scalar or vector): NumPy for numbers given on the
    host (a config's), JAX for JAX arrays and tracers (fields.as_array)."""
    return as_floats(x)


def _softplus(x, k):
    """softplus(k x) / k: a smooth relu of sharpness k."""
    return jax.nn.softplus(k * x) / k


def _logistic(x, k):
    """sigmoid(k x), and exactly 1 (x = +inf) or 0 (x = -inf) with zero derivatives
    where x is infinite (the double-where trick)."""
    x = jnp.asarray(x, dtype=float)
    finite = jnp.isfinite(x)
    return jnp.where(finite, jax.nn.sigmoid(k * jnp.where(finite, x, 0.0)), (x > 0).astype(float))


def _jump(t):
    """A fault time as a jump time for the step-size controller; +-inf (never) maps to
    -1e30, before any solve, where it clips nothing. (Design.jump_times stops their
    derivative.)"""
    return jnp.where(jnp.isfinite(t), t, -1e30)


class AbstractFault(eqx.Module):
    """One fault: a mask over vessels (or links), a window [start, end), a variant.

    The equinox abstract/final pattern: the window (`window`, `weight`, `jump_times`)
    is implemented here once, and what a fault alters is abstract, implemented once
    by each kind: `actuate` (commanded -> applied tau), `binds` (where a limit binds),
    `links` (channel availability seen by the controller) and `estimator` (estimator
    update on/off). `AbstractActuation` and `AbstractSensing` pass through what their
    kinds never alter.
    """

    mask: eqx.AbstractVar[Float[Array, " n"]]
    start: eqx.AbstractVar[Float[Array, ""]]
    end: eqx.AbstractVar[Float[Array, ""]]
    smooth: eqx.AbstractVar[bool]
    sharpness: eqx.AbstractVar[Float[Array, ""]]
    # Whether the fault is a limit (surge or force): `binds` can be non-zero, and its hard
    # variant makes an outcome metric non-differentiable where it binds (outcomes.py).
    is_limit: eqx.AbstractClassVar[bool]

    def __check_init__(self):
        if jnp.ndim(self.mask) != 1:
            raise ValueError(f"{type(self).__name__}.mask must be a vector (one entry per vessel or link), got shape {jnp.shape(self.mask)}")
        if jnp.ndim(self.start) != 0 or jnp.ndim(self.end) != 0:
            raise ValueError(f"{type(self).__name__}.start and .end must be scalars")

    def window(self, t):
        """1 inside [start, end), 0 outside; the smooth variant has logistic edges
        sigmoid(k (t - start)) sigmoid(k (end - t)), where an infinite edge gives
        exactly 0 or 1 with finite derivatives (k * inf would make the derivative
        with respect to k, and in forward mode every derivative, NaN)."""
        if self.smooth:
            return _logistic(t - self.start, self.sharpness) * _logistic(self.end - t, self.sharpness)
        return ((t >= self.start) & (t < self.end)).astype(float)

    def weight(self, t):
        """w_i(t) = mask_i * window(t), shape of the mask."""
        return self.mask * self.window(t)

    @abc.abstractmethod
    def actuate(self, t, tau, eta, nu, plant):
        """Applied tau (r, 3) from the tau that reaches this fault."""

    @abc.abstractmethod
    def binds(self, t, tau, eta, nu, plant):
        """(r,) 1 where this fault is a limit that binds on the vessel at (t, tau), else 0
        (the time-at-limit metric)."""

    @abc.abstractmethod
    def links(self, t, available):
        """Channel availability in [0, 1] after this fault."""

    @abc.abstractmethod
    def estimator(self, t, on):
        """Estimator update weights in [0, 1] per vessel after this fault."""

    @property
    def jump_times(self):
        """The window edges as jump times of the step-size controller: a hard fault's
        switches are discontinuities in t that a step must not straddle. A smooth fault
        (logistic edges of finite sharpness) has none: its edges are left to the error
        control, so that d metric / d start (end) is the derivative of the metric rather
        than that of a step grid pinned to the edge (docs/sensitivity.md)."""
        if self.smooth:
            return jnp.zeros((0,))
        return jnp.stack([_jump(self.start), _jump(self.end)])


class AbstractActuation(AbstractFault):
    """A fault on what reaches the plant (`actuate`, `binds`); the controller's links and
    estimator pass through."""

    def links(self, t, available):
        return available

    def estimator(self, t, on):
        return on


class AbstractSensing(AbstractFault):
    """A fault on what the controller receives (`links`, `estimator`); the applied tau
    passes through and nothing binds."""

    is_limit: ClassVar[bool] = False

    def actuate(self, t, tau, eta, nu, plant):
        return tau

    def binds(self, t, tau, eta, nu, plant):
        return jnp.zeros(tau.shape[:1])


class Effectiveness(AbstractActuation):
    """Loss of actuator effectiveness: tau_ij <- (1 - w_i (1 - delta_j)) tau_ij."""

    mask: Float[Array, " r"] = eqx.field(converter=_floats)
    delta: Float[Array, " 3"] = eqx.field(converter=_floats)
    start: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=0.0)
    end: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=NEVER)
    smooth: bool = eqx.field(static=True, kw_only=True, default=False)
    sharpness: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=10.0)

    def __check_init__(self):
        if jnp.shape(self.delta) != (3,):
            raise ValueError(f"Effectiveness.delta must have shape (3,), got {jnp.shape(self.delta)}")

    is_limit: ClassVar[bool] = False

    def actuate(self, t, tau, eta, nu, plant):
        w = self.weight(t)[:, None]
        return (1.0 - w * (1.0 - self.delta)[None, :]) * tau

    def binds(self, t, tau, eta, nu, plant):
        return jnp.zeros(tau.shape[:1])


def blackout(mask, start=0.0, end=NEVER, smooth=False, sharpness=10.0) -> Effectiveness:
    """Loss of propulsion: tau_i = 0 (Sec. 4.2.2.2), effectiveness 0 in all three DOFs."""
    return Effectiveness(mask=mask, delta=np.zeros(3), start=start, end=end, smooth=smooth, sharpness=sharpness)


class SurgeLimit(AbstractActuation):
    """Physical surge-speed limit u <= u_max (Sec. 4.2.2.1, "saturation").

    With u_dot_cmd the surge acceleration the commanded tau would give (the plant
    (2.9b) with the vessel's own model and the disturbance), the applied surge
    thrust is

        tau_u <- tau_u - w (1 - g(u)) relu(u_dot_cmd) / (M^-1)_11,
        g(u) = clip(x, 0, 1),  x = (u_max - u) / band,

    so the accelerating part of the thrust fades out over the last `band` m/s
    below u_max and u_dot = g(u) u_dot_cmd when accelerating: the vector field
    stays Lipschitz (no sliding mode at u_max for the step-size controller) and
    u = u_max is never crossed from below (u_dot <= u_dot_cmd (u_max - u)/band).
    Decelerating thrust is never cut. Sway and yaw thrust are untouched; the surge
    acceleration changes by exactly the cut times (M^-1)_11 for any M (for the
    decoupled surge row of Appendix B, sway and yaw accelerations are unchanged).

    Smooth variant: g_k(x) = (softplus(k x) - softplus(k (x - 1))) / k, a smooth
    clip of the normalized speed x (k dimensionless; |g_k - g| <= log(2)/k, at
    x = 0 and x = 1). relu(u_dot_cmd) stays exact (the cut and the vector field
    stay continuous; it only switches where the cut is zero), so no decelerating
    thrust is ever cut and no force appears at u_dot_cmd = 0. Above u_max
    g_k ~ exp(-k (u - u_max)/band)/k: the speed creeps at most a few band/k
    above u_max.
    """

    mask: Float[Array, " r"] = eqx.field(converter=_floats)
    u_max: Float[Array, ""] = eqx.field(converter=_floats)
    start: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=0.0)
    end: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=NEVER)
    band: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=0.02)
    smooth: bool = eqx.field(static=True, kw_only=True, default=False)
    sharpness: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=50.0)

    is_limit: ClassVar[bool] = True

    def gate(self, u):
        """g(u) in [0, 1]: the fraction of an accelerating surge acceleration delivered."""
        x = (self.u_max - u) / self.band
        if self.smooth:
            k = self.sharpness
            return _softplus(x, k) - _softplus(x - 1.0, k)
        return jnp.clip(x, 0.0, 1.0)

    def actuate(self, t, tau, eta, nu, plant):
        a = plant.acceleration(eta, nu, tau)[:, 0]
        e1 = jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0]), nu.shape)
        Minv11 = linalg3.solve(plant.vessels.M, e1)[:, 0]  # (M^-1)_11
        cut = self.weight(t) * (1.0 - self.gate(nu[:, 0])) * jnp.maximum(a, 0.0) / Minv11
        return tau - cut[:, None] * jnp.array([1.0, 0.0, 0.0])

    def binds(self, t, tau, eta, nu, plant):
        """Where the hard limit cuts thrust: w >= 1/2, u > u_max - band and accelerating
        (the same for the smooth variant, whose cut never vanishes exactly)."""
        a = plant.acceleration(eta, nu, tau)[:, 0]
        on = (self.weight(t) >= 0.5) & (nu[:, 0] > self.u_max - self.band) & (a > 0.0)
        return on.astype(float)


class ForceLimit(AbstractActuation):
    """Thruster saturation |tau_ij| <= tau_max_j (smooth: a softplus clip of tau/tau_max)."""

    mask: Float[Array, " r"] = eqx.field(converter=_floats)
    tau_max: Float[Array, " 3"] = eqx.field(converter=_floats)
    start: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=0.0)
    end: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=NEVER)
    smooth: bool = eqx.field(static=True, kw_only=True, default=False)
    sharpness: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=20.0)

    def __check_init__(self):
        if jnp.shape(self.tau_max) != (3,):
            raise ValueError(f"ForceLimit.tau_max must have shape (3,), got {jnp.shape(self.tau_max)}")

    def actuate(self, t, tau, eta, nu, plant):
        m = self.tau_max[None, :]
        if self.smooth:
            y = tau / m
            k = self.sharpness
            limited = m * (y - _softplus(y - 1.0, k) + _softplus(-y - 1.0, k))
        else:
            limited = jnp.clip(tau, -m, m)
        w = self.weight(t)[:, None]
        return tau + w * (limited - tau)

    is_limit: ClassVar[bool] = True

    def binds(self, t, tau, eta, nu, plant):
        """Where the hard clip acts: w >= 1/2 and |tau_ij| > tau_max_j in some DOF (the same
        for the smooth variant, which changes tau slightly everywhere)."""
        over = jnp.any(jnp.abs(tau) > self.tau_max[None, :], axis=1)
        return ((self.weight(t) >= 0.5) & over).astype(float)


class EstimatorFreeze(AbstractSensing):
    """The bias estimator's update law of the masked vessels is off (Design 2, (3.81))."""

    mask: Float[Array, " r"] = eqx.field(converter=_floats)
    start: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=0.0)
    end: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=NEVER)
    smooth: bool = eqx.field(static=True, kw_only=True, default=False)
    sharpness: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=10.0)

    def links(self, t, available):
        return available

    def estimator(self, t, on):
        return on * (1.0 - self.weight(t))


class LinkLoss(AbstractSensing):
    """Communication channels down: `mask` over the graph's links (Designs 1, 2)
    or over the vessels' links to the frame (Design 3)."""

    mask: Float[Array, " p"] = eqx.field(converter=_floats)
    start: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=0.0)
    end: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=NEVER)
    smooth: bool = eqx.field(static=True, kw_only=True, default=False)
    sharpness: Float[Array, ""] = eqx.field(converter=_floats, kw_only=True, default=10.0)

    def links(self, t, available):
        return available * (1.0 - self.weight(t))

    def estimator(self, t, on):
        return on


class Sensed(eqx.Module):
    """What the faults let the controller receive at time t.

    links: (n_links,) availability of each communication channel in [0, 1]
    estimator: (r,) 1 where the estimator update law runs, 0 where frozen
    """

    links: Float[Array, " n_links"]
    estimator: Float[Array, " r"]


class Faults(eqx.Module):
    """An ordered chain of faults. `actuate` applies them in order (an
    effectiveness loss before a force limit means the limit acts on the reduced
    thrust). Empty chain = a healthy closed loop."""

    items: tuple[AbstractFault, ...] = ()

    def __check_init__(self):
        for f in self.items:
            if not isinstance(f, AbstractFault):
                raise TypeError(f"Faults.items must be faults, got {type(f).__name__}")

    def actuate(self, t, tau, eta, nu, plant):
        """Applied tau (r, 3) from the commanded tau."""
        return self.actuate_and_limits(t, tau, eta, nu, plant)[0]

    def actuate_and_limits(self, t, tau, eta, nu, plant):
        """(applied tau, at_limit (r,)): at_limit_i = 1 where a surge or force limit binds
        on vessel i (`binds`, evaluated on the tau that reaches that limit)."""
        at_limit = jnp.zeros(tau.shape[:1])
        for f in self.items:  # a fixed, short chain unrolled at trace time (not a loop over time or vessels)
            at_limit = jnp.maximum(at_limit, f.binds(t, tau, eta, nu, plant))
            tau = f.actuate(t, tau, eta, nu, plant)
        return tau, at_limit

    def sensed(self, t, n_links: int, r: int) -> Sensed:
        links = jnp.ones((n_links,))
        on = jnp.ones((r,))
        for f in self.items:
            links = f.links(t, links)
            on = f.estimator(t, on)
        return Sensed(links=links, estimator=on)

    @property
    def jump_times(self):
        if not self.items:
            return jnp.zeros((0,))
        return jnp.concatenate([f.jump_times for f in self.items])


def NoFaults() -> Faults:  # noqa: N802 - kept as the name of "a healthy loop"
    """An empty fault chain."""
    return Faults(())


class Plant(eqx.Module):
    """The vessels' dynamics (2.9b) with the Earth-frame disturbance b: what the
    applied tau drives. Faults that model physics (the surge limit) ask it for the
    acceleration a tau would give."""

    vessels: Vessel  # stacked: leading axis r
    disturbance: Float[Array, " 3"]

    def acceleration(self, eta, nu, tau):
        return self.vessels.acceleration(eta[:, 2], nu, tau, self.disturbance)  # stacked vessels, elementwise

    def kinematics(self, eta, nu):
        """eta_dot = R(psi) nu (2.9a) for every vessel."""
        return rotate(eta[:, 2], nu)
