"""Benchmark: how to integrate Design 3 (Sec. 3.4.6, configs/design3_case{1,2}.toml).

Solves a case with each named setting (solver, root finder and its tolerance,
step-size controller, fixed step); prints one JSON line per setting with the
steps, rejected steps, compile + first-run time, the wall time of a second
(compiled) run, the final errors and, with --reference, the largest deviation
from a scipy Radau(1e-10) reference computed with the JAX Jacobian
(--make-reference writes it). The numbers of docs/design3_stiffness.md came
from

    taskset -c 1 python benchmarks/bench_design3_solvers.py --case 1 --t-final 1200 --make-reference
    taskset -c 1 python benchmarks/bench_design3_solvers.py --case 1 --t-final 1200 \\
        --settings chord verychord chord_pid chord_pid_loose newton newton_pid newton_pid_loose kv3
    taskset -c 1 python benchmarks/bench_design3_solvers.py --case 1 --t-final 100 \\
        --settings tsit5_fixed tsit5 kv5_fixed kv5_fixed_newton
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from formation_jax.cases import load_scenario
from formation_jax.simulate import SolverSettings, signals, simulate

jax.config.update("jax_enable_x64", True)
ROOT = Path(__file__).resolve().parent.parent

K5 = dict(solver="Kvaerno5", rtol=1e-6, atol=1e-6)
TIGHT = dict(newton_rtol=1e-6, newton_atol=1e-6)
LOOSE = dict(newton_rtol=1e-3, newton_atol=1e-3)
PID = dict(pcoeff=0.3, icoeff=0.4)
SETTINGS = {
    "chord": K5 | TIGHT,
    "verychord": K5 | TIGHT | dict(root_finder="VeryChord"),
    "chord_pid": K5 | TIGHT | PID,
    "chord_pid_loose": K5 | LOOSE | PID,
    "newton": K5 | TIGHT | dict(root_finder="Newton"),
    "newton_pid": K5 | TIGHT | PID | dict(root_finder="Newton"),
    "newton_pid_loose": K5 | LOOSE | PID | dict(root_finder="Newton"),  # the configs' choice
    "kv3": dict(solver="Kvaerno3", rtol=1e-6, atol=1e-6) | TIGHT,
    "tsit5": dict(solver="Tsit5", rtol=1e-6, atol=1e-6, max_steps=2_000_000),
    "tsit5_fixed": dict(solver="Tsit5", fixed_step=0.01, max_steps=2_000_000),
    "kv5_fixed": dict(solver="Kvaerno5", fixed_step=0.5, max_steps=2_000_000) | TIGHT,
    "kv5_fixed_newton": dict(solver="Kvaerno5", fixed_step=0.05, root_finder="Newton", root_find_max_steps=30,
                             max_steps=2_000_000) | TIGHT,
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="1", choices=("1", "2"))
    ap.add_argument("--t-final", type=float, default=1200.0)
    ap.add_argument("--settings", nargs="*", default=["newton_pid_loose"])
    ap.add_argument("--make-reference", action="store_true")
    ap.add_argument("--reference", default=None, help="npz from --make-reference (default: beside this script)")
    a = ap.parse_args()
    sc = load_scenario(ROOT / "configs" / f"design3_case{a.case}.toml")
    d, y0 = sc.design, sc.y0
    ts = jnp.linspace(0.0, a.t_final, int(a.t_final) // 10 + 1)
    ref_path = Path(a.reference or Path(__file__).with_name(f"design3_case{a.case}_radau_{int(a.t_final)}.npz"))
    if a.make_reference:
        from scipy.integrate import solve_ivp

        x0, unravel = ravel_pytree(y0)
        f = jax.jit(lambda t, x: ravel_pytree(d.vector_field(t, unravel(x)))[0])
        J = jax.jit(lambda t, x: jax.jacfwd(lambda z: ravel_pytree(d.vector_field(t, unravel(z)))[0])(x))
        t0 = time.perf_counter()
        sol = solve_ivp(lambda t, x: np.asarray(f(float(t), x)), (0.0, a.t_final), np.asarray(x0), method="Radau",
                        t_eval=np.asarray(ts), rtol=1e-10, atol=1e-10, jac=lambda t, x: np.asarray(J(float(t), x)))
        ys = jax.vmap(unravel)(jnp.asarray(sol.y.T))
        np.savez(ref_path, **{k: np.asarray(v) for k, v in ys.items()})
        print(json.dumps(dict(name="radau_1e-10", status=int(sol.status), nfev=int(sol.nfev), njev=int(sol.njev),
                              wall=time.perf_counter() - t0)))
    ref = np.load(ref_path) if ref_path.exists() else None
    for name in a.settings:
        kw = dict(SETTINGS[name])
        kw.setdefault("max_steps", 200_000)
        st = SolverSettings(**kw)
        t0 = time.perf_counter()
        tr = simulate(d, y0, ts, st)
        first = time.perf_counter() - t0
        tr = simulate(d, y0, ts, st)
        res = dict(name=name, case=a.case, t_final=a.t_final, settings=kw, compile_and_first_run_s=first,
                   wall_s=tr.wall_time, steps=int(tr.num_steps), rejected=int(tr.num_rejected_steps),
                   success=bool(tr.success))
        if bool(tr.success):
            sig = signals(d, tr)
            res.update({k: float(abs(sig[k][-1])) for k in ("z1_norm_inf", "zeta3_tilde", "cross_track", "along_track")})
            if ref is not None:
                res.update({f"dev_{k}": float(np.max(np.abs(np.asarray(tr.ys[k]) - ref[k]))) for k in ref.files})
        print(json.dumps(res), flush=True)


if __name__ == "__main__":
    main()
