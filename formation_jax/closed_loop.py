"""The closed loop, assembled once for every design (README, "How the code is laid out"):

    sensed = faults.sensed(t)                     what the controller receives
    control = design.control(t, y, sensed)       commanded tau + the design's own state rates
    tau = faults.actuate(t, control.tau, ...)     applied tau
    nu_dot = plant.acceleration(eta, nu, tau)     (2.9b) with the disturbance b
    eta_dot = R(psi) nu                           (2.9a)

A design (`designs.common.Design`) provides only `control`; the plant, the
fault chain and the assembly live here. `observe` is what a batch keeps of
the loop at each saved time (a few scalars, through diffrax's SaveAt(fn=...)),
so safety summaries are accumulated during the solve instead of recomputed
from stored trajectories.

`step` is traced once per solve structure: diffrax traces the vector field a dozen times
while building one solve (shape inference, the first evaluation, the initial step size,
the stage loop, SaveAt(fn=...), dense output), and a Rosenbrock step differentiates it
again. `step` is a jitted function, so every later trace with the same shapes reuses the
first one's jaxpr (as one call in the program, which XLA inlines) instead of tracing the
whole controller again: tracing the `run` computation of a Design 1 case went from 6.5 s
to 1.6 s. The design's concrete arrays (a study's shared parameters, a design closed over
by `jit`) stay concrete inside, as static values, so their structural zeros are still
skipped at trace time (linalg3.entries). Batched over scenarios (`vmap`: studies, sweeps,
solve_many), `step` runs with the scenario axis innermost (scenario_axis.py): the same
per-scenario code, evaluated on (r, 3, N) arrays instead of vmap's (N, r, 3). The one-off
evaluations at the output times (`evaluate_at`, `observe_at`, and `evaluate_and_observe_at`,
which a run and a study scenario use: both from one `step` per time) keep vmap's layout.
Both layouts wrap one jitted `_step_once`, so the controller is traced once per program,
not once per layout (a cold `run` of D1-1 traced and lowered ~0.5 s faster, a cold D1
study of 64 scenarios took 13-15 % less time).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import scenario_axis
from .faults import Plant


class Control(eqx.Module):
    """What a design's controller returns at (t, y).

    tau: (r, 3) commanded generalized forces (before the faults)
    derivative: rates of the design's own states (theta, virtual vessels, estimates, zeta, ...)
    signals: diagnostic signals (named arrays) written into trajectory.nc
    lyapunov, lyapunov_rate_bound: the design's Lyapunov function and the bound on its rate
    formation_error: the thesis's formation (synchronization) error norm (|z|_inf or |z_1|_inf)
    path_error: the thesis's path error norm (|q|_inf, or max(|e|, |s|) for Design 3)
    path_following: the weight in [0, 1] of the path-following phase (sigma_2 or sigma_1)
    """

    tau: Float[Array, "r 3"]
    derivative: dict
    signals: dict
    lyapunov: Float[Array, ""]
    lyapunov_rate_bound: Float[Array, ""]
    formation_error: Float[Array, ""]
    path_error: Float[Array, ""]
    path_following: Float[Array, ""]


class Observation(eqx.Module):
    """The closed loop at one time, as a batch keeps it (all scalars).

    min_distance: smallest distance between two vessels [m]; pair: which (0-based i < j),
        stored as floats (exact small integers): diffrax pre-fills SaveAt(fn=...) buffers
        with inf, which an integer buffer cannot hold (a RuntimeWarning on every solve)
    formation_error, path_error, path_following: as in `Control`
    at_limit: 1 if a surge or force limit binds on any vessel, else 0
    """

    min_distance: Float[Array, ""]
    pair: Float[Array, " 2"]
    formation_error: Float[Array, ""]
    path_error: Float[Array, ""]
    path_following: Float[Array, ""]
    at_limit: Float[Array, ""]


def plant_of(design) -> Plant:
    return Plant(vessels=design.vessels, disturbance=design.disturbance)


class _Concrete:
    """A concrete array as a static value of a jitted function: hashed and compared by
    dtype, shape and bytes, so equal constants share one trace. It keeps the array object
    itself: inside the trace that object is still concrete (a NumPy array turned into a JAX
    array there would be a tracer)."""

    __slots__ = ("value", "_key")

    def __init__(self, value):
        self.value = value
        host = np.asarray(value)
        self._key = (host.dtype.str, host.shape, host.tobytes())

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, _Concrete) and other._key == self._key


def _is_tracer(x):
    return isinstance(x, jax.core.Tracer)


def step(design, t, y):
    """(Control, applied tau, full state derivative, at_limit (r,)) at (t, y).

    Jitted (the module docstring). Inside a trace the design's traced leaves are arguments
    and its concrete arrays static values (`_Concrete`: their zeros are skipped); called
    eagerly (nothing traced), every array of the design is an argument, so that eager calls
    share one compilation per design structure whatever the values. t and y are always
    arguments."""
    t = jnp.asarray(t, dtype=y["eta"].dtype)
    tracing = any(_is_tracer(x) for x in jax.tree_util.tree_leaves((design, t, y)))
    traced, known = eqx.partition(design, _is_tracer if tracing else eqx.is_array)
    known = jax.tree_util.tree_map(lambda x: _Concrete(x) if eqx.is_array(x) else x, known)
    return _step_jit(traced, known, t, y, scenario_axis.wanted())


@eqx.filter_jit
def _step_jit(traced, known, t, y, innermost):
    if not innermost:
        return _step_once(traced, known, t, y)
    # batched (vmap): the scenario axis innermost (scenario_axis.py)
    return scenario_axis.innermost(lambda traced, t, y: _step_once(traced, known, t, y))(traced, t, y)


@eqx.filter_jit
def _step_once(traced, known, t, y):
    """The closed loop, traced once for both layouts: a run's solve and its evaluations at
    the output times (vmap's layout) share this jaxpr instead of tracing the controller
    twice."""
    known = jax.tree_util.tree_map(lambda x: x.value if isinstance(x, _Concrete) else x, known,
                                   is_leaf=lambda x: isinstance(x, _Concrete))
    return _step(eqx.combine(traced, known), t, y)


def _step(design, t, y):
    eta, nu = y["eta"], y["nu"]
    r = eta.shape[0]
    sensed = design.faults.sensed(t, design.n_links, r)
    control = design.control(t, y, sensed)
    plant = plant_of(design)
    tau, at_limit = design.faults.actuate_and_limits(t, control.tau, eta, nu, plant)
    derivative = {"eta": plant.kinematics(eta, nu), "nu": plant.acceleration(eta, nu, tau), **control.derivative}
    return control, tau, derivative, at_limit


def evaluate(design, t, y) -> dict:
    """Every signal of the closed loop at (t, y): the derivative and the diagnostics."""
    return signals_of(*step(design, t, y))


def signals_of(control, tau, derivative, at_limit) -> dict:
    """`evaluate`'s signals from one `step` (its four results)."""
    return {
        "derivative": derivative,
        "tau": tau,
        "tau_command": control.tau,
        **control.signals,
        "at_limit": at_limit,
        "lyapunov": control.lyapunov,
        "lyapunov_rate_bound": control.lyapunov_rate_bound,
    }


def evaluate_and_observe_at(design, ts, ys) -> tuple[dict, Observation]:
    """`evaluate`'s signals and the `observe`d Observation at every saved time (ts (T,), ys
    leaves (T, ...)), from one evaluation of the loop per time (XLA did not merge two
    separate ones): vmapped over time with vmap's own layout, a one-off evaluation
    (scenario_axis.scenario_first). Inside a trace, what a caller does not use is left out."""

    def one(t, y):
        control, tau, derivative, at_limit = step(design, t, y)
        return signals_of(control, tau, derivative, at_limit), observation(control, at_limit, y)

    with scenario_axis.scenario_first():
        return jax.vmap(one)(ts, ys)


def evaluate_at(design, ts, ys) -> dict:
    """`evaluate` at every saved time (`evaluate_and_observe_at`'s signals)."""
    return evaluate_and_observe_at(design, ts, ys)[0]


def observe_at(design, ts, ys) -> Observation:
    """`observe` at every saved time (`evaluate_and_observe_at`'s Observations)."""
    return evaluate_and_observe_at(design, ts, ys)[1]


def vector_field(design, t, y):
    return step(design, t, y)[2]


def pair_distances(p):
    """Distances of every vessel pair i < j (in triu order) of the positions p (..., r, 2)."""
    iu, ju = jnp.triu_indices(p.shape[-2], 1)
    return jnp.sqrt(jnp.sum((p[..., iu, :] - p[..., ju, :]) ** 2, axis=-1))


def pairwise_min_distance(p):
    """(min distance, (i, j)) over all pairs i < j of the positions p (r, 2)."""
    r = p.shape[0]
    if r < 2:
        return jnp.asarray(jnp.inf), jnp.zeros(2, dtype=jnp.int32)
    iu, ju = jnp.triu_indices(r, 1)
    d = pair_distances(p)
    k = jnp.argmin(d)
    return d[k], jnp.stack([iu[k], ju[k]]).astype(jnp.int32)


def observation(control, at_limit, y) -> Observation:
    """The Observation of one evaluation of the loop (`step`'s control and at_limit) at state y."""
    d, pair = pairwise_min_distance(y["eta"][:, :2])
    return Observation(
        min_distance=d,
        pair=pair.astype(d.dtype),
        formation_error=control.formation_error,
        path_error=control.path_error,
        path_following=control.path_following,
        at_limit=jnp.max(at_limit),
    )


def observe(design, t, y) -> Observation:
    """The Observation at (t, y) (diffrax SaveAt(fn=...) signature without args)."""
    control, _, _, limit = step(design, t, y)
    return observation(control, limit, y)
