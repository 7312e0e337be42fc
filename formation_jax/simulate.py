"""One diffrax solve per scenario: solver choice, tolerances, jump times, SaveAt.

`solve` is pure (jit/vmap/grad pass through it); `simulate` wraps it with a
wall-clock timer and returns a `Trajectory` with the solver statistics.
A failed solve (max steps reached, non-finite state) does not raise: the
trajectory carries `success = False` and the diffrax result code, so that one
bad scenario in a batch does not take the others down.
"""

from __future__ import annotations

import time as _time
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

EXPLICIT_SOLVERS = ("Tsit5", "Dopri5", "Dopri8", "Heun", "Bosh3")
IMPLICIT_SOLVERS = ("Kvaerno3", "Kvaerno4", "Kvaerno5")
SOLVERS = EXPLICIT_SOLVERS + IMPLICIT_SOLVERS
ROOT_FINDERS = ("Chord", "VeryChord", "Newton")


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
    # or "Newton" (Jacobian every iteration); tolerances newton_rtol/newton_atol.
    root_finder: str = eqx.field(static=True, default="Chord")
    root_find_max_steps: int = eqx.field(static=True, default=10)

    def make_solver(self):
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {self.solver!r}")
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


class Trajectory(eqx.Module):
    """Saved states at `ts` (pytree with leading time axis) and solver statistics.

    `result` is diffrax's RESULTS of the solve (`result_code` its integer value);
    `success` is result == successful and every saved state finite."""

    ts: jnp.ndarray
    ys: Any
    num_steps: jnp.ndarray
    num_accepted_steps: jnp.ndarray
    num_rejected_steps: jnp.ndarray
    result_code: jnp.ndarray
    success: jnp.ndarray
    result: Any = None
    wall_time: Any = float("nan")


class RunSummary(eqx.Module):
    """What a batch keeps of one scenario: solver status, final state, safety metrics."""

    success: jnp.ndarray
    result: Any  # diffrax RESULTS
    result_code: jnp.ndarray
    num_steps: jnp.ndarray
    num_rejected_steps: jnp.ndarray
    final_state: Any
    summary: Any  # metrics.SafetySummary


def _diffeqsolve(design, y0, ts, settings, t0, saveat, progress=False, adjoint=None, vector_field=None, norm=None):
    """One diffeqsolve of the closed loop; `vector_field` and `norm` (of the step-size
    controller's scaled error) replace the design's own for an augmented state
    (outcomes.py: accumulators appended to the state, left out of the error norm)."""
    ts = jnp.asarray(ts, dtype=float)
    t0 = ts[0] if t0 is None else jnp.asarray(t0, dtype=float)
    dt0 = settings.fixed_step if settings.fixed_step is not None else settings.dt0
    meter = diffrax.TqdmProgressMeter(refresh_steps=200) if progress else diffrax.NoProgressMeter()
    return diffrax.diffeqsolve(
        diffrax.ODETerm(design.vector_field if vector_field is None else vector_field),
        settings.make_solver(),
        t0,
        ts[-1],
        dt0,
        y0,
        saveat=saveat,
        stepsize_controller=settings.make_controller(design.jump_times, norm),
        max_steps=settings.max_steps,
        throw=False,
        progress_meter=meter,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
    )


def _all_finite(tree):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in jax.tree_util.tree_leaves(tree)]))


def solve(design, y0, ts, settings: SolverSettings = SolverSettings(), t0=None, progress: bool = False,
          adjoint=None) -> Trajectory:
    """Integrate `design.vector_field` from y0 at t0 (default ts[0]) and save at `ts`. Pure.

    `adjoint`: diffrax adjoint for differentiation (default RecursiveCheckpointAdjoint,
    reverse mode; pass diffrax.ForwardMode() for jax.jacfwd / jvp)."""
    ts = jnp.asarray(ts, dtype=float)
    sol = _diffeqsolve(design, y0, ts, settings, t0, diffrax.SaveAt(ts=ts), progress, adjoint)
    ok = (sol.result == diffrax.RESULTS.successful) & _all_finite(sol.ys)
    return Trajectory(
        ts=ts,
        ys=sol.ys,
        num_steps=sol.stats["num_steps"],
        num_accepted_steps=sol.stats["num_accepted_steps"],
        num_rejected_steps=sol.stats["num_rejected_steps"],
        result_code=jnp.asarray(sol.result._value),
        success=ok,
        result=sol.result,
    )


def solve_summary(design, y0, ts, settings: SolverSettings = SolverSettings(), safety_distance=10.0,
                  coordination_threshold=0.1, after=None, t0=None) -> RunSummary:
    """Integrate and keep only the safety summary (metrics.summarize) and the final state.

    The closed loop's Observation is saved at `ts` through SaveAt(fn=...), so memory per
    scenario is a few scalars per output time; nothing else of the trajectory is kept.
    Pure: vmap it over scenarios (experiments.montecarlo)."""
    from .metrics import summarize

    ts = jnp.asarray(ts, dtype=float)
    saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts, fn=design.observe), diffrax.SubSaveAt(t1=True)])
    sol = _diffeqsolve(design, y0, ts, settings, t0, saveat)
    obs, final = sol.ys
    final = jax.tree_util.tree_map(lambda x: x[-1], final)
    ok = (sol.result == diffrax.RESULTS.successful) & _all_finite(final) & _all_finite(obs.min_distance)
    return RunSummary(
        success=ok,
        result=sol.result,
        result_code=jnp.asarray(sol.result._value),
        num_steps=sol.stats["num_steps"],
        num_rejected_steps=sol.stats["num_rejected_steps"],
        final_state=final,
        summary=summarize(ts, obs, design.faults, safety_distance, coordination_threshold, after),
    )


def observations(design, traj: Trajectory):
    """closed_loop.Observation at the saved times of a trajectory (vmapped over time)."""
    return _observations_jit(design, traj.ts, traj.ys)


@eqx.filter_jit
def _observations_jit(design, ts, ys):
    return jax.vmap(design.observe)(ts, ys)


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
    return jax.vmap(design.evaluate)(ts, ys)


def failure_reason(traj) -> str:
    """A human-readable sentence for a failed solve (a Trajectory or a RunSummary)."""
    return reason_for(traj.success, traj.result_code)


def reason_for(success, result_code) -> str:
    """The sentence for one scenario's (success, diffrax result code); "" when it succeeded."""
    code = int(np.asarray(result_code))
    if bool(np.asarray(success)):
        return ""
    if code == int(diffrax.RESULTS.max_steps_reached._value):
        return "the solver reached max_steps before the end time; raise simulation.max_steps or loosen the tolerances"
    if code != 0:
        return f"the solver stopped early (diffrax result code {code}); try tighter tolerances or an implicit solver"
    return "the state became non-finite (NaN/inf) during the solve"
