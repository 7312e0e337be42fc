"""Benchmark: which solver for a case? (Designs 1 and 2; Design 3 has its own
study in bench_design3_solvers.py with root finders and controllers.)

Solves the config with each solver at the given tolerances; reports steps,
rejected steps, compile + first-run time, the wall time of a second
(compiled) run, and the final inf-norms of the design's error signals
(`error_signals`: Design 1 z, q; Design 2 z, q, s1, b_tilde) so that the
accuracy of each choice is visible beside its cost. Also prints the largest
eigenvalue magnitudes of the closed-loop Jacobian along the trajectory (a
stiffness indicator).

    taskset -c 1 python benchmarks/bench_solvers.py --config configs/design2_case1.toml \
        --solvers Tsit5 Dopri5 Dopri8 Kvaerno5 --tols 1e-6 1e-8 1e-10 --json benchmarks/results_design2_solvers.json
    taskset -c 1 python benchmarks/bench_solvers.py --config configs/design1_case1.toml \
        --solvers Tsit5 Dopri5 Dopri8 Kvaerno5 --tols 1e-8 --json benchmarks/results_design1_solvers.json
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from formation_jax.cases import load_scenario
from formation_jax.simulate import SolverSettings, signals, simulate

HERE = Path(__file__).resolve().parent


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--solvers", nargs="+", default=["Tsit5", "Dopri5", "Dopri8", "Kvaerno5"])
    ap.add_argument("--tols", type=float, nargs="+", default=[1e-8])
    ap.add_argument("--config", default=str(HERE.parent / "configs" / "design2_case1.toml"))
    ap.add_argument("--json", required=True, help="where to write the results")
    args = ap.parse_args()
    sc = load_scenario(args.config)
    d = sc.design
    ts = jnp.asarray(sc.ts)
    rows = []
    for solver in args.solvers:
        for tol in args.tols:
            st = SolverSettings(solver=solver, rtol=tol, atol=tol, max_steps=2_000_000)
            t0 = time.perf_counter()
            tr = simulate(d, sc.y0, ts, st)
            first = time.perf_counter() - t0
            tr = simulate(d, sc.y0, ts, st)
            sig = signals(d, tr)
            row = {
                "solver": solver,
                "tol": tol,
                "steps": int(tr.num_steps),
                "rejected": int(tr.num_rejected_steps),
                "compile_plus_run_s": first,
                "wall_s": float(tr.wall_time),
                "success": bool(tr.success),
            }
            for name in d.error_signals:
                row[f"{name}_final"] = float(np.abs(np.asarray(sig[name][-1])).max())
            rows.append(row)
            print(json.dumps(row), flush=True)
    # stiffness indicator: eigenvalues of the closed-loop Jacobian at a few saved times
    tr = simulate(d, sc.y0, ts, SolverSettings(rtol=1e-8, atol=1e-8))
    eig = []
    for t in np.linspace(0, float(ts[-1]), 6):
        k = int(np.argmin(np.abs(np.asarray(ts) - t)))
        y = jax.tree_util.tree_map(lambda a: a[k], tr.ys)
        flat, unravel = ravel_pytree(y)
        J = eqx.filter_jit(jax.jacfwd(lambda f: ravel_pytree(d.vector_field(ts[k], unravel(f)))[0]))(flat)
        ev = np.linalg.eigvals(np.asarray(J))
        eig.append({"t": float(ts[k]), "max_abs_eig": float(np.abs(ev).max()), "max_real": float(ev.real.max())})
        print(json.dumps(eig[-1]), flush=True)
    out = {"machine": platform.platform(), "processor": platform.processor(), "date": time.strftime("%Y-%m-%d"), "rows": rows, "eigs": eig}
    Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
