"""Time signals with step changes passed through reference filters.

A reference filter of order n with bandwidth omega, H(s) = omega^n / (s + omega)^n
(critically damped), fed with a step of height Delta at time t_k, has the
closed-form response Delta * h_n(omega (t - t_k)) with

    h_2(x) = 1 - e^{-x} (1 + x)
    h_3(x) = 1 - e^{-x} (1 + x + x^2 / 2)

for x >= 0 and 0 before. h_n is C^{n-1}: a second-order filter gives a C^1
signal (U_d(t), so that v_s is C^1, Assumption 3), a third-order filter a C^2
one (l_i(t), Assumption 2). Being linear, several steps superpose. The signal
is therefore a smooth function of t with no extra states; its time
derivatives come from autodiff, and the step times are jump times for the
step-size controller.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .fields import as_floats


def filter_step_response(x, order: int):
    """h_n(x) for x = omega (t - t_k); 0 for x <= 0."""
    x = jnp.maximum(x, 0.0)
    if order == 1:
        poly = 1.0
    elif order == 2:
        poly = 1.0 + x
    elif order == 3:
        poly = 1.0 + x + 0.5 * x**2
    elif order == 4:
        poly = 1.0 + x + 0.5 * x**2 + x**3 / 6.0
    else:
        raise ValueError(f"reference filter order must be 1, 2, 3 or 4, got {order}")
    return 1.0 - jnp.exp(-x) * poly


class Schedule(eqx.Module):
    """A signal v(t) = v0 + sum_k delta_k h_n(omega_k (t - t_k)).

    Fields: `initial` (shape S), `times` (K,), `deltas` (K, *S), `bandwidths`
    (K,) and the filter `order` (static). With K = 0 the signal is constant.
    """

    initial: jnp.ndarray
    times: jnp.ndarray
    deltas: jnp.ndarray
    bandwidths: jnp.ndarray
    order: int = eqx.field(static=True, default=3)

    def __call__(self, t):
        h = filter_step_response(self.bandwidths * (t - self.times), self.order)  # (K,)
        return self.initial + jnp.tensordot(h, self.deltas, axes=(0, 0))

    def derivative(self, t, n: int = 1):
        """d^n v / dt^n by nested forward-mode autodiff."""
        f = self.__call__
        for _ in range(n):
            f = _time_derivative(f)
        return f(t)

    @property
    def jump_times(self):
        return self.times

    @property
    def levels(self):
        """The values the signal settles to: initial, then after each step (K+1, *S); NumPy
        for a concrete schedule (a config check at build time compiles nothing)."""
        xp = np if isinstance(self.initial, np.ndarray) and isinstance(self.deltas, np.ndarray) else jnp
        return xp.concatenate([self.initial[None], self.initial[None] + xp.cumsum(self.deltas, axis=0)])


def _time_derivative(f):
    def df(t):
        return jax.jvp(f, (t,), (jnp.ones_like(t),))[1]

    return df


def _host(*arrays) -> bool:
    """All NumPy (a config's numbers, built on the host as the modules' fields are, fields.py)
    rather than JAX arrays or tracers."""
    return all(isinstance(a, np.ndarray) for a in arrays)


def constant(value) -> Schedule:
    """A signal that never changes."""
    value = as_floats(value)
    xp = np if _host(value) else jnp
    return Schedule(
        initial=value,
        times=xp.zeros((0,)),
        deltas=xp.zeros((0,) + value.shape),
        bandwidths=xp.zeros((0,)),
        order=3,
    )


def steps(initial, changes, order: int = 3) -> Schedule:
    """Build a Schedule from `initial` and a list of (time, new_value, bandwidth)."""
    initial = as_floats(initial)
    if not changes:
        return constant(initial)
    changes = sorted(changes, key=lambda c: c[0])
    values = [initial] + [as_floats(v) for _, v, _ in changes]
    times, bandwidths = as_floats([c[0] for c in changes]), as_floats([c[2] for c in changes])
    xp = np if _host(*values, times, bandwidths) else jnp
    deltas = xp.stack([values[k + 1] - values[k] for k in range(len(changes))])
    return Schedule(
        initial=initial,
        times=times,
        deltas=deltas,
        bandwidths=bandwidths,
        order=order,
    )
