"""Differentiable outcome metrics, accumulated during the solve (docs/sensitivity.md).

    traj, out = simulate_outcomes(design, y0, ts, settings)      # run: trajectory + outcomes, one solve
    out = solve_outcomes(design, y0, ts, settings, adjoint)      # gradients: no trajectory kept

The integrals are extra ODE states appended to the closed loop's state
(Y = {"x": y, "acc": (3,)}), integrated by the same Runge-Kutta steps as the
vessels, and left out of the step-size controller's error norm: the steps, and
so the trajectory, are the same as without them, and the integrals are exact
quadratures of the solver's order on those steps (not trapezoids over the
output times). The peaks are reductions over the output times, through
diffrax's SaveAt(fn=...), and the terminal errors are evaluated at t1. Nothing
of the trajectory is stored for a gradient. On the gradient path (kink_eps > 0) the
slopes of the smooth |nu| are extra states inside the error norm (`_solve`); with an
implicit solver the run path solves the accumulators' stages apart from the Newton
iteration (`StatesApart`), so its steps are the plain solve's; a Rosenbrock solver forms
its Jacobian and LU on the closed loop's state alone (solvers/rosenbrock.py, `active`).

The metrics themselves (names, definitions, the reductions) live in
metrics/smooth.py; this module is the solve that accumulates them.

Where they are differentiable: everywhere the closed loop is, except
- Algorithm 1 (angle wrapping of heading errors into [-pi, pi]): a heading error that
  crosses +-pi during the run makes z (and q) jump; the metrics are not differentiable
  in a parameter that moves that crossing;
- |u|, |v|, |r| of the damping (B.3): a kink at zero speed; use `smooth_damping`
  (the sensitivity commands do, docs/sensitivity.md);
- hard fault switches: the window edges of a fault with smooth = false and a binding
  hard surge/force limit. `Outcomes.hard_limit_active` tells whether a hard limit bound
  at an output time; the smooth variants (smooth = true) are C-infinity;
- the window w(t) of peak_formation_error_smooth: a logistic in t - t_fault of the
  fault's sharpness when the first fault is smooth, a step when it is hard.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from . import closed_loop
from .metrics.smooth import NAMES, Outcomes, smooth_min_distance, smooth_peak  # noqa: F401 (NAMES: the metric names)
from .metrics.windows import after_fault_weight
from .simulate import IMPLICIT_SOLVERS, ROSENBROCK_SOLVERS, Trajectory, all_finite, integrate
from .vessel import Vessel

def _hard_limit(design):
    """True if the fault chain has a hard (non-smooth) surge or force limit (static)."""
    return any(f.is_limit and not f.smooth for f in design.faults.items)


def _pair_distances(eta):
    return closed_loop.pair_distances(eta[:, :2])


def _sample(design, t, x):
    """What is kept at an output time: (|z|_L1^2, pairwise distances, at_limit)."""
    control, _, _, limit = closed_loop.step(design, t, x)
    sync, _ = design.quadratic_errors(control.signals)
    return sync, _pair_distances(x["eta"]), jnp.max(limit)


# The velocity leaves of the closed loop's state whose |.| enters the damping (B.3): the
# real vessels' nu (plant and tracking laws) and, for Design 2, the virtual vessels' nu_v.
VELOCITIES = ("nu", "nu_v")
# The kink states are sign_eps(nu) times KINK_SCALE: the error control then holds each slope
# to ~(atol + rtol) / KINK_SCALE. Measured on D2-1 over 30 s at rtol 1e-10 (docs/sensitivity.md):
# 1 -> 2467 steps, 1e-3 -> 968 (forward and reverse on the same steps), 1e-5 -> 589 / 581
# (the two modes' steps differ again; their gradients still agree to 1e-9); none: 276 / 288.
KINK_SCALE = 1e-3


def kink_indicator(nu, eps):
    """sign_eps(x) = x / sqrt(x^2 + eps^2) = d/dx sqrt(x^2 + eps^2), elementwise: the slope
    of the smooth |x| of (B.3), which turns from -1 to 1 within |x| < eps."""
    return nu / jnp.sqrt(nu * nu + eps * eps)


def _kink_rate(nu, nu_dot, eps):
    """d/dt sign_eps(nu(t)) = eps^2 / (nu^2 + eps^2)^(3/2) nu_dot."""
    return eps * eps * (nu * nu + eps * eps) ** -1.5 * nu_dot


def augmented_field(design, kink_eps=0.0):
    """The closed loop with the three integrands appended: d/dt acc = (z^T L1 z, q^T P q, |tau|^2);
    with kink_eps > 0 also d/dt kink = d/dt sign_eps(nu) for every velocity leaf (`_solve`)."""

    def field(t, Y, args=None):
        control, tau, derivative, _ = closed_loop.step(design, t, Y["x"])
        sync, path = design.quadratic_errors(control.signals)
        out = {"x": derivative, "acc": jnp.stack([sync, path, jnp.sum(tau**2)])}
        if kink_eps > 0:
            out["kink"] = {k: KINK_SCALE * _kink_rate(Y["x"][k], derivative[k], kink_eps) for k in Y["kink"]}
        return out

    return field


def state_norm(err):
    """The step-size controller's norm over the closed loop's own state (and the kink
    indicators, when present), never over the accumulators."""
    return optx.rms_norm({k: v for k, v in err.items() if k != "acc"})


class StatesApart(optx.AbstractRootFinder):
    """The root finder of an implicit stage for the closed loop's state "x" alone; the other
    parts of the state (the accumulators) are solved for afterwards, exactly.

    The stage relation is F(f) = f - vf(y_partial + h a f) (diffrax). The accumulators'
    rates depend on "x" only and nothing depends on them, so F_x is a function of f_x and
    F_acc = f_acc - g(f_x): Newton on f_x with `inner` is the plain solve's iteration (the
    same Jacobian, the same convergence test), and f_acc = f_acc - F_acc(f) is the exact
    root once f_x is known (one more evaluation of the field per stage). Left in one
    Newton iteration, the accumulators stalled Kvaerno5 on D3-1: optimistix's Cauchy
    termination asks |F| < atol in f-space (rtol does not scale it), and F_acc is in units
    of the integrands (|tau|^2 ~ 1e12 N^2), so the iteration never terminated as converged
    and the step was rejected (D3-1: 33811 steps, 15038 rejected, over the first 100 s; the
    plain solve takes 436 for all 1200 s)."""

    inner: optx.AbstractRootFinder
    rtol: float
    atol: float
    norm: Callable

    @staticmethod
    def _x(fn, y):
        def fx(yx, args):
            out, aux = fn({**y, "x": yx}, args)
            return out["x"], aux

        return fx

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        return self.inner.init(self._x(fn, y), y["x"], args, options, f_struct["x"], aux_struct, tags)

    def step(self, fn, y, args, options, state, tags):
        yx, state, aux = self.inner.step(self._x(fn, y), y["x"], args, options, state, tags)
        return {**y, "x": yx}, state, aux

    def terminate(self, fn, y, args, options, state, tags):
        return self.inner.terminate(self._x(fn, y), y["x"], args, options, state, tags)

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        yx, aux, stats = self.inner.postprocess(self._x(fn, y), y["x"], aux, args, options, state, tags, result)
        y = {**y, "x": yx}
        F, _ = fn(y, args)
        return {k: (v if k == "x" else jax.tree_util.tree_map(lambda a, b: a - b, v, F[k])) for k, v in y.items()}, aux, stats


def states_apart(solver):
    """The implicit `solver` (diffrax Kvaerno*) with its root finder wrapped in StatesApart; a
    Rosenbrock solver with its Jacobian and LU on "x" alone (solvers.Rosenbrock, `active`:
    the accumulators' stages follow from the same stages exactly, outside the LU)."""
    from .solvers import Rosenbrock

    if isinstance(solver, Rosenbrock):
        return dataclasses.replace(solver, active="x")
    rf = solver.root_finder
    return eqx.tree_at(lambda s: s.root_finder, solver, StatesApart(rf, rf.rtol, rf.atol, rf.norm))


def _solve(design, y0, ts, settings, adjoint, progress=False, kink_eps=0.0, decouple=False, observe=False,
           window_faults=None):
    """kink_eps > 0: the slopes sign_eps(nu) of the smooth |nu| (`kink_indicator`) are
    integrated as extra states and enter the step-size controller's error norm, so the steps
    resolve every passage of a velocity through |nu| < eps. The primal barely notices those
    passages (the damping force is continuous and small there), but the tangent and adjoint
    equations do: their Jacobian holds sign_eps(nu), which jumps from -1 to 1 there
    (docs/sensitivity.md, "Design 2").

    decouple=True (the run path with an implicit solver, `observed_run`): the
    implicit stages' Newton iteration runs on the closed loop's state alone and the
    accumulators' stages are solved for after it (`StatesApart`), so the steps are those of
    the plain solve (docs/sensitivity.md). A Rosenbrock solver always forms its Jacobian and
    LU on the closed loop's state alone (`states_apart`), on both paths.

    observe=True: the states at the output times are saved, and the closed_loop.Observation
    and every signal of closed_loop.evaluate (but the derivative) are evaluated on them
    after the solve, one evaluation of the loop per output time: (Observation, signals) in
    place of the trajectory's samples (a run, `observed_run`; a study, `solve_observed`).
    observe=False (the gradient path): only the samples the outcome metrics need, inside
    the solve through SaveAt(fn=...).
    window_faults: the fault chain whose window weights the smooth peak (default the
    design's own; a study's healthy twin is weighted by its faulty scenario's window)."""
    ts = jnp.asarray(ts, dtype=float)
    Y0 = {"x": y0, "acc": jnp.zeros(3, dtype=ts.dtype)}
    if kink_eps > 0:
        Y0["kink"] = {k: KINK_SCALE * kink_indicator(jnp.asarray(y0[k]), kink_eps) for k in VELOCITIES if k in y0}

    def at_ts(t, Y, args):
        if observe:  # the state only; observed after the solve (below)
            return Y["x"]
        return _sample(design, t, Y["x"])

    def at_end(t, Y, args):
        control, _, _, _ = closed_loop.step(design, t, Y["x"])
        return Y["acc"], design.quadratic_errors(control.signals), Y["x"]

    saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts, fn=at_ts), diffrax.SubSaveAt(t1=True, fn=at_end)])
    sol = integrate(augmented_field(design, kink_eps), Y0, ts, settings, design.jump_times, saveat, progress=progress,
                    adjoint=adjoint, norm=state_norm,
                    wrap_solver=states_apart if decouple or settings.solver in ROSENBROCK_SOLVERS else None)
    if observe:
        # The Observation is evaluated on the saved states after the solve, vmapped over the
        # output times. Evaluated inside it through SaveAt(fn=...) it gives the same values
        # but, under a study's vmap, runs the closed loop for every lane at every save
        # iteration of the slowest lane (benchmarks/RESULTS.md, "The study gap"). The same
        # evaluations give the per-design metrics' series (one evaluation per output time,
        # not two: XLA did not merge them, and the second cost 30 % of a study's block).
        saved, (acc, (sync_T, path_T), x_T) = sol.ys
        sig, obs = closed_loop.evaluate_and_observe_at(design, ts, saved)
        sig.pop("derivative")
        sync_t = jax.vmap(lambda s: design.quadratic_errors(s)[0])(sig)
        dist_t, limit_t = jax.vmap(_pair_distances)(saved["eta"]), obs.at_limit
        xs = (obs, sig)
    else:
        (sync_t, dist_t, limit_t), (acc, (sync_T, path_T), x_T) = sol.ys
        xs = None
    acc, sync_T, path_T = acc[-1], sync_T[-1], path_T[-1]
    w = after_fault_weight(design.faults if window_faults is None else window_faults, ts)
    peak = smooth_peak(sync_t, w)
    dmin = smooth_min_distance(dist_t)
    dmin_after = smooth_min_distance(dist_t, w)
    ok = (sol.result == diffrax.RESULTS.successful) & all_finite(acc) & all_finite(sync_t)
    hard = jnp.asarray(_hard_limit(design)) & (jnp.max(limit_t) > 0)
    out = Outcomes(
        sync_energy=acc[0],
        path_energy=acc[1],
        control_energy=acc[2],
        terminal_sync_error=sync_T,
        terminal_path_error=path_T,
        peak_formation_error_smooth=peak,
        min_distance_smooth=dmin,
        min_distance_after_fault_smooth=dmin_after,
        hard_limit_active=hard,
        success=ok,
        num_steps=sol.stats["num_steps"],
    )
    return out, xs, sol


def solve_observed(design, y0, ts, settings, window_faults=None):
    """(Outcomes, closed_loop.Observation series at ts, series, final state, diffrax
    solution) of one solve, on the run path's steps (an implicit solver's accumulators
    solved apart, as `observed_run`): what a study keeps of a scenario. The
    series is metrics.scenario.series's (the states and every signal at ts), from the same
    evaluations as the Observations. Pure (vmap it)."""
    out, (obs, sig), sol = _solve(design, y0, ts, settings, None, observe=True, window_faults=window_faults,
                                  decouple=settings.solver in IMPLICIT_SOLVERS)
    final = jax.tree_util.tree_map(lambda x: x[-1], sol.ys[1][2])
    return out, obs, {**sol.ys[0], **sig}, final, sol


def solve_outcomes(design, y0, ts, settings, adjoint=None, kink_eps=0.0) -> Outcomes:
    """The Outcomes of one solve, nothing of the trajectory kept. Pure: jit, vmap, grad,
    jacfwd (with adjoint=diffrax.ForwardMode()) pass through it. kink_eps > 0: the steps
    also resolve the smooth |nu| of (B.3) (`_solve`; the gradient path uses it)."""
    return _solve(design, y0, ts, settings, adjoint, kink_eps=kink_eps)[0]


def simulate_outcomes(design, y0, ts, settings, progress: bool = False):
    """(simulate.Trajectory, Outcomes) from one jit-compiled solve, wall time measured
    around it: the trajectory is the one `simulate.simulate` gives (the accumulators do
    not enter the step-size control)."""
    import time

    start = time.perf_counter()
    traj, out = _simulate_jit(design, y0, ts, settings, progress)
    jax.block_until_ready(traj.ys)
    return eqx.tree_at(lambda tr: tr.wall_time, traj, time.perf_counter() - start), out


def trajectory_and_outcomes(design, y0, ts, settings, progress=False):
    """(simulate.Trajectory, Outcomes) of one solve. Pure; `simulate_outcomes` jits it."""
    return observed_run(design, y0, ts, settings, progress)[:2]


def observed_run(design, y0, ts, settings, progress=False):
    """(simulate.Trajectory, Outcomes, every signal of closed_loop.evaluate but the derivative,
    closed_loop.Observation series) of one solve, the signals and Observations at ts from one
    evaluation of the loop per output time after the solve (what `run` keeps; `aot` exports
    it). Pure."""
    implicit = settings.solver in IMPLICIT_SOLVERS  # Rosenbrock solvers: always apart (`_solve`)
    out, (obs, sig), sol = _solve(design, y0, ts, settings, None, progress, decouple=implicit, observe=True)
    return Trajectory.from_solution(sol, ts, sol.ys[0]), out, sig, obs


_simulate_jit = eqx.filter_jit(trajectory_and_outcomes)


def smooth_damping(tree, eps):
    """Every Vessel in `tree` (a design) with the smooth |x| = sqrt(x^2 + eps^2) in (B.3)."""
    return jax.tree_util.tree_map(
        lambda v: dataclasses.replace(v, abs_eps=float(eps)) if isinstance(v, Vessel) else v,
        tree,
        is_leaf=lambda v: isinstance(v, Vessel),
    )
