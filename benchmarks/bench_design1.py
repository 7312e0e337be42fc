"""Benchmark: Design 1 Monte Carlo over initial states, formation_jax vs scipy.

Scenario: D1-2 (configs/design1_case2.toml: constant formation and speed, so
the NumPy baseline applies), horizon --t-final s, output every 1 s, initial
positions/headings perturbed (sigma 10 m / 0.2 rad).

Compared, at the same rtol = atol = --tol:
  fj_batch      formation_jax: one vmapped solve of N scenarios (Tsit5), compiled once
  scipy_numpy   scipy.integrate.solve_ivp(RK45) over the NumPy vector field with the
                hand-written Table 3.1 feedforward (benchmarks/baseline_numpy.py), in a loop
  scipy_jaxrhs  solve_ivp(RK45) in a loop, the RHS being formation_jax's jitted vector field

Run pinned to one core (the machine has two; JAX spin-waits under contention):
    taskset -c 1 python benchmarks/bench_design1.py --sizes 1 8 32 128
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from baseline_numpy import from_design  # noqa: E402

from formation_jax.cases import load_scenario  # noqa: E402
from formation_jax.experiments.batch import perturb_initial_states, solve_batch  # noqa: E402
from formation_jax.simulate import SolverSettings  # noqa: E402


def flat(y):
    return np.concatenate([np.asarray(y["eta"]).ravel(), np.asarray(y["nu"]).ravel(), [float(y["theta"])]])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 32, 128])
    ap.add_argument("--t-final", type=float, default=400.0)
    ap.add_argument("--tol", type=float, default=1e-8)
    ap.add_argument("--scipy-max", type=int, default=8, help="scipy loops run at most this many scenarios; per-scenario time is extrapolated beyond")
    ap.add_argument("--json", default=str(HERE / "results_design1.json"))
    args = ap.parse_args()

    sc = load_scenario(HERE.parent / "configs" / "design1_case2.toml")
    d = sc.design
    ts = np.arange(0.0, args.t_final + 0.5, 1.0)
    settings = SolverSettings(solver="Tsit5", rtol=args.tol, atol=args.tol, max_steps=100_000)
    ref = from_design(d, l=np.asarray(d.formation.initial), U_d=float(d.speed.U_d.initial), beta_rate=float(d.beta.rate))
    vf = jax.jit(lambda t, y: d.vector_field(t, y, None))
    r = 3

    def jax_rhs(t, yf):
        y = {"eta": yf[: 3 * r].reshape(r, 3), "nu": yf[3 * r : 6 * r].reshape(r, 3), "theta": yf[6 * r]}
        return flat(vf(t, y))

    rows = []
    nmax = max(args.sizes)
    y0s = perturb_initial_states(sc.y0, nmax, jax.random.PRNGKey(0), sigma_position=10.0, sigma_heading=0.2)
    # scipy per-scenario costs (measured on the first few scenarios)
    k = min(args.scipy_max, nmax)
    t_np, t_jr, finals_np, nfev = [], [], [], []
    _ = jax_rhs(0.0, flat(jax.tree_util.tree_map(lambda x: x[0], y0s)))  # compile the RHS
    for i in range(k):
        y0 = flat(jax.tree_util.tree_map(lambda x: x[i], y0s))
        t0 = time.perf_counter()
        s1 = solve_ivp(ref.rhs, (0, ts[-1]), y0, method="RK45", t_eval=ts, rtol=args.tol, atol=args.tol)
        t_np.append(time.perf_counter() - t0)
        finals_np.append(s1.y[:, -1])
        nfev.append(s1.nfev)
        t0 = time.perf_counter()
        solve_ivp(jax_rhs, (0, ts[-1]), y0, method="RK45", t_eval=ts, rtol=args.tol, atol=args.tol)
        t_jr.append(time.perf_counter() - t0)
    per_np, per_jr = float(np.mean(t_np)), float(np.mean(t_jr))

    def vary(base, p):
        return base

    for n in args.sizes:
        params = jnp.ones(n)
        ys = jax.tree_util.tree_map(lambda x: x[:n], y0s)
        t0 = time.perf_counter()
        res = solve_batch(d, vary, params, ys, ts, settings, chunk_size=n)
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = solve_batch(d, vary, params, ys, ts, settings, chunk_size=n)
        steady = time.perf_counter() - t0
        m = min(n, k)
        fin = np.concatenate([res.final_state["eta"][:m].reshape(m, -1), res.final_state["nu"][:m].reshape(m, -1), res.final_state["theta"][:m, None]], axis=1)
        err = float(np.max(np.abs(fin[:, :9] - np.array(finals_np)[:m, :9])))
        row = {
            "N": n,
            "fj_first_call_s": first,
            "fj_steady_s": steady,
            "fj_per_scenario_ms": 1e3 * steady / n,
            "fj_mean_steps": float(np.mean(res.num_steps)),
            "scipy_numpy_s": per_np * n,
            "scipy_jaxrhs_s": per_jr * n,
            "scipy_measured_scenarios": m,
            "speedup_vs_scipy_numpy": per_np * n / steady,
            "speedup_vs_scipy_jaxrhs": per_jr * n / steady,
            "max_final_position_diff_m": err,
            "all_success": bool(res.success.all()),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    meta = {
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores visible, affinity {sorted(os.sched_getaffinity(0))}",
        "jax": jax.__version__,
        "t_final": args.t_final,
        "tol": args.tol,
        "scipy_rk45_mean_nfev": float(np.mean(nfev)),
        "scipy_numpy_per_scenario_s": per_np,
        "scipy_jaxrhs_per_scenario_s": per_jr,
        "command": "python " + " ".join(sys.argv),
    }
    Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(json.dumps(meta))


if __name__ == "__main__":
    main()
