"""Benchmark: one Design 3 solve (D3-1, configs/design3_case1.toml; --case 2: D3-2) against scipy's BDF (issue 10).

In one process, interleaved rounds (only same-run ratios count on a shared machine):
  scipy_bdf        scipy solve_ivp(BDF) driven by formation_jax's jitted right-hand side and
                   jitted jacfwd Jacobian (what a user would do without an implicit JAX solver)
  fj[NAME]         formation_jax.simulate.simulate with the implicit-solver setting NAME
                   (solver, root finder, Newton tolerance, PID coefficients; SETTINGS below;
                   rodas*: the Rosenbrock solvers of formation_jax/solvers, issue 17)
Time: the wall time and the CPU time of the process (time.process_time) of every round; on a
shared core the CPU time is the robust one (the wall time counts the other processes' slices
too), so the speed-ups are given for both (median of the rounds).
The peer's calls: after the rounds, the CPU time of one call of the jitted f and J from
Python (2000 and 300 calls) and the share of BDF's CPU time they make up (nfev f + njev J),
since BDF's time is those calls and scipy's own Python, whose speed varies with the host.
Accuracy: max deviation of the vessels' positions at the saved times from scipy Radau at
rtol = atol = 1e-10 (computed once, cached beside this script as an .npz).

    taskset -c 1 python benchmarks/bench_design3_bdf.py                 # full: 1200 s, 3 rounds
    taskset -c 1 python benchmarks/bench_design3_bdf.py --quick         # 300 s, 1 round, 3 settings
    flock /tmp/bench.lock taskset -c 1 python benchmarks/bench_design3_bdf.py \
        --settings newton_pid_loose rodas5p rodas5p_1e-5 --json benchmarks/results_design3_rosenbrock.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from formation_jax.cases import load_scenario  # noqa: E402
from formation_jax.simulate import SolverSettings, simulate  # noqa: E402

BASE = dict(solver="Kvaerno5", rtol=1e-6, atol=1e-6, max_steps=200_000)
SETTINGS = {
    "newton_pid_loose": BASE | dict(root_finder="Newton", newton_rtol=1e-3, newton_atol=1e-3, pcoeff=0.3, icoeff=0.4),
    "chord_pid_loose": BASE | dict(root_finder="Chord", newton_rtol=1e-3, newton_atol=1e-3, pcoeff=0.3, icoeff=0.4),
    "verychord_pid_loose": BASE | dict(root_finder="VeryChord", newton_rtol=1e-3, newton_atol=1e-3, pcoeff=0.3,
                                       icoeff=0.4),
    "verychord_pid_tight": BASE | dict(root_finder="VeryChord", newton_rtol=1e-6, newton_atol=1e-6, pcoeff=0.3,
                                       icoeff=0.4),
    "kv3_newton_pid_loose": BASE | dict(solver="Kvaerno3", root_finder="Newton", newton_rtol=1e-3, newton_atol=1e-3,
                                        pcoeff=0.3, icoeff=0.4),
    "kv4_newton_pid_loose": BASE | dict(solver="Kvaerno4", root_finder="Newton", newton_rtol=1e-3, newton_atol=1e-3,
                                        pcoeff=0.3, icoeff=0.4),
    "kv5_newton_pid_loose_1e-5": BASE | dict(root_finder="Newton", rtol=1e-5, atol=1e-5, newton_rtol=1e-3,
                                             newton_atol=1e-3, pcoeff=0.3, icoeff=0.4),
    # Rosenbrock (formation_jax/solvers, issue 17): no root finder
    "rodas5p": dict(solver="Rodas5P", rtol=1e-6, atol=1e-6, max_steps=200_000, pcoeff=0.3, icoeff=0.4),
    "rodas5p_1e-5": dict(solver="Rodas5P", rtol=1e-5, atol=1e-5, max_steps=200_000, pcoeff=0.3, icoeff=0.4),
    "rodas5p_2e-5": dict(solver="Rodas5P", rtol=2e-5, atol=2e-5, max_steps=200_000, pcoeff=0.3, icoeff=0.4),
    "rodas5p_1e-4": dict(solver="Rodas5P", rtol=1e-4, atol=1e-4, max_steps=200_000, pcoeff=0.3, icoeff=0.4),
    "rodas4": dict(solver="Rodas4", rtol=1e-6, atol=1e-6, max_steps=200_000, pcoeff=0.3, icoeff=0.4),
    "rodas4_1e-5": dict(solver="Rodas4", rtol=1e-5, atol=1e-5, max_steps=200_000, pcoeff=0.3, icoeff=0.4),
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-final", type=float, default=1200.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--settings", nargs="*", default=list(SETTINGS))
    ap.add_argument("--bdf-rtol", type=float, default=1e-6)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=None)
    ap.add_argument("--case", type=int, default=1, help="1: D3-1, 2: D3-2 (configs/design3_case{1,2}.toml)")
    a = ap.parse_args()
    if a.quick:
        a.t_final, a.rounds = 300.0, 1
        a.settings = [s for s in a.settings if s in ("newton_pid_loose", "chord_pid_loose", "verychord_pid_loose")]
    sc = load_scenario(HERE.parent / "configs" / f"design3_case{a.case}.toml")
    d, y0 = sc.design, sc.y0
    ts = jnp.linspace(0.0, a.t_final, int(a.t_final) // 10 + 1)
    x0, unravel = ravel_pytree(y0)
    f = jax.jit(lambda t, x: ravel_pytree(d.vector_field(t, unravel(x)))[0])
    J = jax.jit(lambda t, x: jax.jacfwd(lambda z: ravel_pytree(d.vector_field(t, unravel(z)))[0])(x))
    # float(t): solve_ivp passes numpy scalars; one signature, so the warm-up below compiles the one used
    fn = lambda t, x: np.asarray(f(float(t), x))  # noqa: E731
    jn = lambda t, x: np.asarray(J(float(t), x))  # noqa: E731
    fn(0.0, np.asarray(x0)), jn(0.0, np.asarray(x0))
    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "t_final": a.t_final,
            "load_start": os.getloadavg()[0], "command": "python " + " ".join(sys.argv)}
    ref_path = HERE / f"design3_case{a.case}_radau_{int(a.t_final)}.npz"
    if not ref_path.exists() and a.case != 1:
        from make_design3_reference import reference

        np.savez(ref_path, **reference(a.case, a.t_final))
    if not ref_path.exists():
        t0 = time.perf_counter()
        sol = solve_ivp(fn, (0.0, a.t_final), np.asarray(x0), method="Radau", t_eval=np.asarray(ts), rtol=1e-10,
                        atol=1e-10, jac=jn)
        ys = jax.vmap(unravel)(jnp.asarray(sol.y.T))
        np.savez(ref_path, **{k: np.asarray(v) for k, v in ys.items()})
        print(f"reference Radau 1e-10: {time.perf_counter() - t0:.1f} s", flush=True)
    ref = np.load(ref_path)

    def dev(eta):
        return float(np.max(np.abs(np.asarray(eta)[..., :2] - ref["eta"][..., :2])))

    systems = {}

    def bdf():
        s = solve_ivp(fn, (0.0, a.t_final), np.asarray(x0), method="BDF", t_eval=np.asarray(ts), rtol=a.bdf_rtol,
                      atol=a.bdf_rtol, jac=jn)
        eta = jax.vmap(unravel)(jnp.asarray(s.y.T))["eta"]
        return {"eta": eta, "steps": None, "nfev": int(s.nfev), "njev": int(s.njev), "nlu": int(s.nlu)}

    systems["scipy_bdf"] = bdf
    compile_s = {}
    for name in a.settings:
        st = SolverSettings(**SETTINGS[name])
        t0 = time.perf_counter()
        simulate(d, y0, ts, st)
        compile_s[name] = time.perf_counter() - t0
        print(f"compiled fj[{name}]: {compile_s[name]:.1f} s", flush=True)

        def run(st=st):
            tr = simulate(d, y0, ts, st)
            return {"eta": tr.ys["eta"], "steps": int(tr.num_steps), "rejected": int(tr.num_rejected_steps),
                    "success": bool(tr.success)}

        systems[f"fj[{name}]"] = run
    times = {k: [] for k in systems}
    cpus = {k: [] for k in systems}
    outs = {}
    for rnd in range(a.rounds):
        for k, fn_ in systems.items():
            t0, c0 = time.perf_counter(), time.process_time()
            outs[k] = fn_()
            times[k].append(time.perf_counter() - t0)
            cpus[k].append(time.process_time() - c0)
        print(f"round {rnd + 1}: " + ", ".join(f"{k} {times[k][-1]:.2f} s ({cpus[k][-1]:.2f} CPU-s)" for k in systems),
              flush=True)
    rows = []
    t_bdf = float(np.median(times["scipy_bdf"]))
    c_bdf = float(np.median(cpus["scipy_bdf"]))
    for k in systems:
        o = outs[k]
        med, cmed = float(np.median(times[k])), float(np.median(cpus[k]))
        row = {"system": k, "wall_s": med, "speedup_vs_bdf": t_bdf / med, "cpu_s": cmed,
               "speedup_vs_bdf_cpu": c_bdf / cmed, "max_position_dev_m": dev(o["eta"])}
        row.update({kk: v for kk, v in o.items() if kk != "eta"})
        if o.get("steps"):
            row["rejected_fraction"] = o["rejected"] / o["steps"]
            row["compile_s"] = compile_s[k[3:-1]]
        rows.append(row)
    meta["load_end"] = os.getloadavg()[0]
    # The peer's time is its calls into the jitted f and J from Python plus scipy's own Python;
    # both move with the host more than the compiled solve does, so the calls are measured here,
    # in the same process, for each run.
    calls, xs = {}, np.asarray(x0)
    for name, g, n in (("f", fn, 2000), ("J", jn, 300)):
        c0 = time.process_time()
        for i in range(n):
            g(float(i) * 1e-3, xs)
        calls[name] = (time.process_time() - c0) / n
    bdf_row = next(r for r in rows if r["system"] == "scipy_bdf")
    in_calls = bdf_row["nfev"] * calls["f"] + bdf_row["njev"] * calls["J"]
    meta["bdf_call_us"] = {k: v * 1e6 for k, v in calls.items()}
    meta["bdf_cpu_in_calls"] = in_calls / bdf_row["cpu_s"]
    print()
    print(f"| system | wall [s] (median of {a.rounds}) | CPU [s] | speed-up vs BDF (wall; CPU) | steps (rejected) | "
          "max position dev. vs Radau 1e-10 [m] | compile [s] |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        stp = f"{row['steps']} ({row['rejected']}, {row['rejected_fraction']:.0%})" if row.get("steps") else (
            f"nfev {row['nfev']}, njev {row['njev']}, nlu {row['nlu']}")
        comp = f"{row['compile_s']:.0f}" if row.get("compile_s") else "-"
        print(f"| {row['system']} | {row['wall_s']:.2f} | {row['cpu_s']:.2f} | {row['speedup_vs_bdf']:.2f}; "
              f"{row['speedup_vs_bdf_cpu']:.2f} | {stp} | "
              f"{row['max_position_dev_m']:.1e} | {comp} |")
    print(f"scipy BDF's calls from Python: f {calls['f'] * 1e6:.0f} us, J {calls['J'] * 1e6:.0f} us per call; "
          f"nfev f + njev J = {in_calls:.2f} s, {meta['bdf_cpu_in_calls']:.0%} of its CPU time")
    print(f"load average: {meta['load_start']:.1f} at start, {meta['load_end']:.1f} at end")
    meta["case"] = a.case
    out = Path(a.json or HERE / f"results_design3_bdf{'_quick' if a.quick else ''}.json")
    out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
