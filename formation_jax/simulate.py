"""One diffrax solve per scenario: solver choice, tolerances, jump times, SaveAt.

`solve` is pure (jit/vmap/grad pass through it); `simulate` wraps it with a
wall-clock timer and returns a `Trajectory` with the solver statistics.
A failed solve (max steps reached, non-finite state) does not raise: the
trajectory carries `success = False` and the diffrax result code, so that one
bad scenario in a batch does not take the others down.
"""

from __future__ import annotations

import time as _time
from typing import TYPE_CHECKING

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jax.flatten_util import ravel_pytree

from .closed_loop import evaluate_at, observe_at

# Vern6 / Vern7: Verner's efficient pairs (formation_jax/solvers/verner.py).
EXPLICIT_SOLVERS = ("Tsit5", "Dopri5", "Dopri8", "Vern6", "Vern7", "Heun", "Bosh3")
VERNER_SOLVERS = ("Vern6", "Vern7")
IMPLICIT_SOLVERS = ("Kvaerno3", "Kvaerno4", "Kvaerno5")
# Linearly implicit (formation_jax/solvers): one Jacobian and one LU per step, no root finder.
ROSENBROCK_SOLVERS = ("Rodas5P", "Rodas4", "Ros3P")
SOLVERS = EXPLICIT_SOLVERS + IMPLICIT_SOLVERS + ROSENBROCK_SOLVERS
ROOT_FINDERS = ("Chord", "VeryChord", "Newton")
# The [simulation] keys that set the Kvaerno stages' root finder (an error with a Rosenbrock solver).
ROOT_FINDER_KEYS = ("root_finder", "root_find_max_steps", "newton_rtol", "newton_atol")

if TYPE_CHECKING:
    from .closed_loop import Observation
    from .metrics import Convergence, Outcomes, SafetySummary


class SolverSettings(eqx.Module):
    """How to integrate: all static, so that one compiled solve serves a batch."""

    solver: str = eqx.field(static=True, default="Tsit5")
    rtol: float = eqx.field(static=True, default=1e-8)
    atol: float = eqx.field(static=True, default=1e-8)
    max_steps: int = eqx.field(static=True, default=200_000)
    dt0: float | None = eqx.field(static=True, default=None)
    fixed_step: float | None = eqx.field(static=True, default=None)  # constant step instead of adaptive
    newton_rtol: float = eqx.field(static=True, default=1e-6)
    newton_atol: float = eqx.field(static=True, default=1e-6)
    pcoeff: float = eqx.field(static=True, default=0.0)
    icoeff: float = eqx.field(static=True, default=1.0)
    dtmax: float | None = eqx.field(static=True, default=None)
    # Root finder of the implicit (Kvaerno) stages: "Chord" (optimistix, Jacobian once
    # per stage), "VeryChord" (diffrax, Jacobian once per step, reused over the stages)
    # or "Newton" (Jacobian every iteration); tolerances newton_rtol/newton_atol. The
    # Rosenbrock solvers (ROSENBROCK_SOLVERS) have none and ignore these four fields.
    root_finder: str = eqx.field(static=True, default="Chord")
    root_find_max_steps: int = eqx.field(static=True, default=10)

    def make_solver(self):
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
        if self.solver in ROSENBROCK_SOLVERS:
            from .solvers import TABLEAUX, Rosenbrock

            return Rosenbrock(TABLEAUX[self.solver])
        if self.solver in VERNER_SOLVERS:
            from .solvers.verner import VERNER

            return VERNER[self.solver]()
        cls = getattr(diffrax, self.solver)
        if self.solver in IMPLICIT_SOLVERS:
            tol = dict(rtol=self.newton_rtol, atol=self.newton_atol)
            if self.root_finder == "Chord":
                rf = optx.Chord(**tol)
            elif self.root_finder == "VeryChord":
                rf = diffrax.VeryChord(**tol)
            elif self.root_finder == "Newton":
                rf = optx.Newton(**tol)
            else:
                raise ValueError(f"root_finder must be one of Chord, VeryChord, Newton, got {self.root_finder!r}")
            return cls(root_finder=rf, root_find_max_steps=self.root_find_max_steps)
        return cls()

    def make_controller(self, jump_ts, norm=None):
        """`norm` of the scaled error (default: the RMS norm over the whole state)."""
        if self.fixed_step is not None:
            return diffrax.ConstantStepSize()
        pid = diffrax.PIDController(
            rtol=self.rtol, atol=self.atol, pcoeff=self.pcoeff, icoeff=self.icoeff, dtmax=self.dtmax,
            norm=optx.rms_norm if norm is None else norm,
        )
        if jump_ts is None or jump_ts.shape[0] == 0:
            return pid
        return diffrax.ClipStepSizeController(pid, jump_ts=jump_ts)


# diffrax's outcomes of a solve by their public names, in diffrax's own order; a solve's
# `result_code` is its index here (len(RESULT_NAMES): an outcome this table does not know).
_RESULTS = {
    "successful": diffrax.RESULTS.successful,
    "max_steps_reached": diffrax.RESULTS.max_steps_reached,
    "singular": diffrax.RESULTS.singular,
    "breakdown": diffrax.RESULTS.breakdown,
    "stagnation": diffrax.RESULTS.stagnation,
    "conlim": diffrax.RESULTS.conlim,
    "nonfinite_input": diffrax.RESULTS.nonfinite_input,
    "nonlinear_max_steps_reached": diffrax.RESULTS.nonlinear_max_steps_reached,
    "nonlinear_divergence": diffrax.RESULTS.nonlinear_divergence,
    "nonfinite": diffrax.RESULTS.nonfinite,
    "dt_min_reached": diffrax.RESULTS.dt_min_reached,
    "event_occurred": diffrax.RESULTS.event_occurred,
    "max_steps_rejected": diffrax.RESULTS.max_steps_rejected,
    "internal_error": diffrax.RESULTS.internal_error,
}
RESULT_NAMES = tuple(_RESULTS)


def result_code(result) -> jnp.ndarray:
    """The integer code of a diffrax RESULTS (the index of its name in RESULT_NAMES), by
    comparisons with the public items only; traced and vmapped results pass through."""
    return jnp.select([result == item for item in _RESULTS.values()], list(range(len(_RESULTS))), len(_RESULTS))


def all_finite(tree) -> jnp.ndarray:
    """True if every leaf of `tree` is finite everywhere."""
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(tree)]))


class Trajectory(eqx.Module):
    """Saved states at `ts` (pytree with leading time axis) and solver statistics.

    `result` is diffrax's RESULTS of the solve (`result_code` its index in RESULT_NAMES);
    `success` is result == successful and every saved state finite."""

    ts: jnp.ndarray
    ys: dict
    num_steps: jnp.ndarray
    num_accepted_steps: jnp.ndarray
    num_rejected_steps: jnp.ndarray
    result_code: jnp.ndarray
    success: jnp.ndarray
    result: diffrax.RESULTS | None = None
    wall_time: float | jnp.ndarray = float("nan")

    @classmethod
    def from_solution(cls, sol: diffrax.Solution, ts, ys=None) -> "Trajectory":
        """The Trajectory of a diffrax solution: `ys` the states saved at `ts` (default
        `sol.ys`; a solve that saves more than the states passes its states here)."""
        ys = sol.ys if ys is None else ys
        return cls(
            ts=jnp.asarray(ts, dtype=float),
            ys=ys,
            num_steps=sol.stats["num_steps"],
            num_accepted_steps=sol.stats["num_accepted_steps"],
            num_rejected_steps=sol.stats["num_rejected_steps"],
            result_code=result_code(sol.result),
            success=(sol.result == diffrax.RESULTS.successful) & all_finite(ys),
            result=sol.result,
        )


class RunSummary(eqx.Module):
    """What a batch keeps of one scenario: solver status, final state, its metrics."""

    success: jnp.ndarray
    result: diffrax.RESULTS
    result_code: jnp.ndarray
    num_steps: jnp.ndarray
    num_rejected_steps: jnp.ndarray
    final_state: dict
    summary: SafetySummary
    outcomes: Outcomes
    convergence: Convergence
    # the per-design metrics (metrics.scenario): {name: array}; empty without `report`
    design_metrics: dict = eqx.field(default_factory=dict)


class FlatState:
    """A state pytree as one contiguous vector for an explicit or Rosenbrock solver (`integrate`), by
    `jax.flatten_util.ravel_pytree` (as the Rosenbrock step flattens its state).

    diffrax applies every stage combination, error estimate and step selection leaf by
    leaf; the closed loop's state is a dict of small (r, 3) arrays (and scalars), so each
    of those operations was a dozen tiny loops. On one vector they are one loop each: a
    batched Design 1 solve ran 1.14x faster and compiled in about a quarter less time
    (benchmarks/RESULTS.md, "One vector for the explicit solvers"). The arithmetic is the
    same; only the summation order inside the error norm changes (rounding)."""

    def __init__(self, tree):
        self.treedef = jax.tree_util.tree_structure(tree)
        _, self.unravel = ravel_pytree(tree)

    def ravel(self, tree):
        treedef = jax.tree_util.tree_structure(tree)
        if treedef != self.treedef:
            raise ValueError(f"the vector field returned a state of structure {treedef}, expected {self.treedef}")
        return ravel_pytree(tree)[0]

    def saveat(self, saveat: diffrax.SaveAt) -> diffrax.SaveAt:
        """`saveat` with every SubSaveAt's fn reading the structured state (what it saves
        is then structured too)."""
        def wrap(sub):
            fn = sub.fn
            return eqx.tree_at(lambda s: s.fn, sub, lambda t, x, args: fn(t, self.unravel(x), args))

        subs = jax.tree_util.tree_map(wrap, saveat.subs, is_leaf=lambda s: isinstance(s, diffrax.SubSaveAt))
        return eqx.tree_at(lambda s: s.subs, saveat, subs)


def integrate(vector_field, y0, ts, settings: SolverSettings, jump_ts, saveat: diffrax.SaveAt, *, t0=None,
              args=None, norm=None, wrap_solver=None, progress: bool = False, adjoint=None,
              flatten: bool = True) -> diffrax.Solution:
    """The one diffeqsolve of the package: `vector_field(t, y, args)` from y0 at t0
    (default ts[0]) to ts[-1] with the solver, step-size controller and limits of
    `settings`, steps clipped at `jump_ts`, saving what `saveat` asks. Never raises on a
    failed solve (throw=False; the result says why). `norm`: of the step-size controller's
    scaled error (default the RMS norm over the whole state; an augmented state leaves its
    accumulators out, outcomes.py; a shared-step batch takes the max over its scenarios,
    `solve_many`); `wrap_solver(solver)` adapts the solver to such a state
    (outcomes.states_apart); `adjoint` default RecursiveCheckpointAdjoint (reverse mode).

    flatten (explicit and Rosenbrock solvers, without `wrap_solver`): the solver steps the
    state as one vector (`FlatState`); `vector_field`, `norm` and the SaveAt functions still
    see the structured state, and what is saved (and `sol.ys`) is structured. `solve_many`
    keeps its scenario-last leaves (flatten=False). Kvaerno solvers, and any solver of an
    augmented state (`wrap_solver`: the root finder and the LU address the closed loop's
    part of it by name), step the structured state."""
    ts = jnp.asarray(ts, dtype=float)
    t0 = ts[0] if t0 is None else jnp.asarray(t0, dtype=float)
    dt0 = settings.fixed_step if settings.fixed_step is not None else settings.dt0
    solver = settings.make_solver()
    meter = diffrax.TqdmProgressMeter(refresh_steps=200) if progress else diffrax.NoProgressMeter()
    if flatten and wrap_solver is None and settings.solver in EXPLICIT_SOLVERS + ROSENBROCK_SOLVERS:
        flat = FlatState(y0)
        field, structured = vector_field, norm
        vector_field = lambda t, x, a: flat.ravel(field(t, flat.unravel(x), a))  # noqa: E731
        norm = None if structured is None else (lambda x: structured(flat.unravel(x)))
        saveat = flat.saveat(saveat)
        y0 = flat.ravel(y0)
    return diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        solver if wrap_solver is None else wrap_solver(solver),
        t0,
        ts[-1],
        dt0,
        y0,
        args=args,
        saveat=saveat,
        stepsize_controller=settings.make_controller(jump_ts, norm),
        max_steps=settings.max_steps,
        throw=False,
        progress_meter=meter,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
    )


def solve(design, y0, ts, settings: SolverSettings = SolverSettings(), t0=None, progress: bool = False,
          adjoint=None) -> Trajectory:
    """Integrate `design.vector_field` from y0 at t0 (default ts[0]) and save at `ts`. Pure.

    `adjoint`: diffrax adjoint for differentiation (default RecursiveCheckpointAdjoint,
    reverse mode; pass diffrax.ForwardMode() for jax.jacfwd / jvp)."""
    ts = jnp.asarray(ts, dtype=float)
    sol = integrate(design.vector_field, y0, ts, settings, design.jump_times, diffrax.SaveAt(ts=ts), t0=t0,
                    progress=progress, adjoint=adjoint)
    return Trajectory.from_solution(sol, ts)


def solve_summary(design, y0, ts, settings: SolverSettings = SolverSettings(), safety_distance=10.0,
                  coordination_threshold=0.1, window=None, healthy_of=None, path_threshold=1.0,
                  report=None) -> RunSummary:
    """Integrate and keep only the metrics (metrics.SafetySummary, metrics.Outcomes, metrics.Convergence) and
    the final state: the states at `ts` are saved during the solve and the closed loop's
    Observation is evaluated on them afterwards inside the same compiled call, and the
    outcome integrals are accumulated as extra states (outcomes.solve_observed); only the
    metrics and the final state leave the call. `window` (a metrics.FaultWindow; default the design's own) says where the
    after-fault metrics start; `healthy_of`: the faulty design whose window a healthy twin
    is measured over. `report`: (design name, the scenario's [report] options as a dict)
    adds the per-design metrics (metrics.scenario), from the same saved states. Pure: vmap
    it over scenarios (experiments.batch)."""
    from .metrics import converge, fault_window, summarize
    from .metrics import scenario as per_design
    from .outcomes import solve_observed

    ts = jnp.asarray(ts, dtype=float)
    window_faults = None if healthy_of is None else healthy_of.faults
    if healthy_of is not None and window is None:
        window = fault_window(healthy_of.faults)
    outcomes, obs, series, final, sol = solve_observed(design, y0, ts, settings, window_faults=window_faults)
    ok = outcomes.success & all_finite(final) & all_finite(obs.min_distance)
    conv = converge(ts, obs, coordination_threshold, path_threshold)
    extra = {}
    if report is not None:
        name, options = report
        extra = per_design.design_metrics(name, design, options, ts, series, conv)
    return RunSummary(
        success=ok,
        result=sol.result,
        result_code=result_code(sol.result),
        num_steps=sol.stats["num_steps"],
        num_rejected_steps=sol.stats["num_rejected_steps"],
        final_state=final,
        summary=summarize(ts, obs, design.faults, safety_distance, coordination_threshold, window),
        outcomes=outcomes,
        convergence=conv,
        design_metrics=extra,
    )


def observations(design, traj: Trajectory):
    """closed_loop.Observation at the saved times of a trajectory (vmapped over time)."""
    return _observations_jit(design, traj.ts, traj.ys)


@eqx.filter_jit
def _observations_jit(design, ts, ys):
    return observe_at(design, ts, ys)


_solve_jit = eqx.filter_jit(solve)


def simulate(design, y0, ts, settings: SolverSettings = SolverSettings(), progress: bool = False) -> Trajectory:
    """jit-compiled `solve` with wall time (compilation excluded when cached) measured around it."""
    start = _time.perf_counter()
    traj = _solve_jit(design, y0, ts, settings, progress=progress)
    jax.block_until_ready(traj.ys)
    wall = _time.perf_counter() - start
    return eqx.tree_at(lambda tr: tr.wall_time, traj, wall)


def signals(design, traj: Trajectory) -> dict:
    """Every diagnostic signal of `design.evaluate` at the saved times (vmapped over time)."""
    out = _signals_jit(design, traj.ts, traj.ys)
    out.pop("derivative", None)
    return out


@eqx.filter_jit
def _signals_jit(design, ts, ys):
    return evaluate_at(design, ts, ys)


def failure_reason(traj) -> str:
    """A human-readable sentence for a failed solve (a Trajectory or a RunSummary)."""
    return reason_for(traj.success, traj.result_code)


def reason_for(success, result_code) -> str:
    """The sentence for one scenario's (success, diffrax result code); "" when it succeeded."""
    code = int(np.asarray(result_code))
    if bool(np.asarray(success)):
        return ""
    if code == RESULT_NAMES.index("max_steps_reached"):
        return "the solver reached max_steps before the end time; raise simulation.max_steps or loosen the tolerances"
    if code != 0:
        return f"the solver stopped early (diffrax result code {code}); try tighter tolerances or an implicit solver"
    return "the state became non-finite (NaN/inf) during the solve"


# --------------------------------------------------------------------- batches
class BatchSolution(eqx.Module):
    """One shared-step solve of a batch (`solve_many`); every array has the leading scenario axis N.

    ys: the state at `ts` (leaves (N, T, ...)), or None when only the final state is kept
    final_state: the state at ts[-1] (leaves (N, ...))
    observations: what `observe` returned at ts (leaves (N, T, ...)), or None
    success: per scenario, solve successful and its final state finite
    num_steps, num_rejected_steps: of the shared step sequence (the same for every scenario)
    """

    ts: jnp.ndarray
    ys: dict | None
    final_state: dict
    observations: Observation | None
    success: jnp.ndarray
    result_code: jnp.ndarray
    num_steps: jnp.ndarray
    num_rejected_steps: jnp.ndarray


def _scenario_last(tree):
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(jnp.asarray(x), 0, -1), tree)


def _scenario_first(tree, axis=-1):
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, axis, 0), tree)


def _batch_norm(tree):
    """The error norm of a shared-step batch (leaves (..., N)): each scenario's RMS norm over
    its components, then the max over scenarios, so every scenario meets the tolerance it
    would meet alone. Scenarios whose error is not finite (their state blew up) are left out,
    so one failed scenario neither stalls nor fails the others."""
    leaves = jax.tree_util.tree_leaves(tree)
    sq = sum(jnp.sum(jnp.reshape(x, (-1, x.shape[-1])) ** 2, axis=0) for x in leaves)
    n = sum(int(np.prod(x.shape[:-1])) for x in leaves)
    per = jnp.sqrt(sq / n)
    return jnp.max(jnp.where(jnp.isfinite(per), per, 0.0))


def solve_many(design_of, params, y0s, ts, settings: SolverSettings = SolverSettings(), save: str = "final",
               observe: bool = False, t0=None) -> BatchSolution:
    """Integrate N scenarios as one system with a shared step. Pure (jit it).

    design_of(p) -> design builds scenario i from params[i] (any pytree with leading
    axis N: gains, fault times, ...); y0s is the batch of initial states (leading axis N).
    Behind the public layout, the batch is transposed so that the scenario axis is the
    innermost (last) axis of every state array, and the closed loop
    (`design.vector_field`, the same one `solve` integrates) is vmapped over that axis:
    every operation of the vector field then runs over contiguous scenario vectors and
    fuses (benchmarks/RESULTS.md). The step is shared: it is accepted when every
    scenario's error meets rtol/atol (`_batch_norm`), so each scenario is integrated at
    least as accurately as alone, and the solver's own loop runs once for the batch
    instead of once per scenario. Jump times are the union of the scenarios'.

    save: "final" (keep the final state only) or "ts" (the state at every ts);
    observe: also keep design.observe at ts (closed_loop.Observation per scenario).
    """
    ts = jnp.asarray(ts, dtype=float)
    P = _scenario_last(params)
    Y0 = _scenario_last(y0s)

    def per_scenario(fn):
        return jax.vmap(lambda p, y, t: fn(design_of(p), t, y), in_axes=(-1, -1, None), out_axes=-1)

    field = per_scenario(lambda d, t, y: d.vector_field(t, y))
    subs = [diffrax.SubSaveAt(t1=True)]
    if save == "ts":
        subs.append(diffrax.SubSaveAt(ts=ts))
    elif save != "final":
        raise ValueError(f"save must be 'final' or 'ts', got {save!r}")
    if observe:
        obs_fn = per_scenario(lambda d, t, y: d.observe(t, y))
        subs.append(diffrax.SubSaveAt(ts=ts, fn=lambda t, y, args: obs_fn(args, y, t)))
    jumps = jax.vmap(lambda p: design_of(p).jump_times, in_axes=-1, out_axes=-1)(P)
    jumps = jnp.sort(jnp.reshape(jumps, (-1,)))
    sol = integrate(lambda t, y, args: field(args, y, t), Y0, ts, settings, jumps, diffrax.SaveAt(subs=subs),
                    t0=t0, args=P, norm=_batch_norm, flatten=False)
    final = _scenario_first(jax.tree_util.tree_map(lambda x: x[0], sol.ys[0]))
    k = 1
    ys = obs = None
    if save == "ts":
        ys = _scenario_first(sol.ys[k])  # (T, ..., N) -> (N, T, ...)
        k += 1
    if observe:
        obs = _scenario_first(sol.ys[k])
    leaves = jax.tree_util.tree_leaves(final)
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1) for x in leaves]), axis=0)
    ok = (sol.result == diffrax.RESULTS.successful) & finite
    n = finite.shape[0]
    return BatchSolution(
        ts=ts, ys=ys, final_state=final, observations=obs, success=ok,
        result_code=jnp.full((n,), result_code(sol.result)), num_steps=jnp.full((n,), sol.stats["num_steps"]),
        num_rejected_steps=jnp.full((n,), sol.stats["num_rejected_steps"]),
    )
