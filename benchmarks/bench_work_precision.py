"""Benchmark: work-precision of the explicit solvers on the throughput problem (issue 16), Designs 1 and 2.

For each tolerance rtol = atol = tol and each solver (Tsit5, Dopri5, Dopri8, Vern6, Vern7:
jit(vmap(simulate.solve)) over N perturbed starts, final state only): CPU seconds per
scenario (time.process_time, median of --rounds), right-hand-side evaluations per scenario
(stages x steps, mean over the starts; the batch runs until its slowest lane: max steps also
recorded) and the max final position error over the starts against a tight reference.

Peers: Design 1 -- numbalsoda LSODA and DOP853 with the numba right-hand side
(benchmarks/peer_numba.py, checked equal to formation_jax's vector field by bench_throughput.py),
the loop over starts inside numba; reference numbalsoda DOP853 at 1e-12. Design 2 has no numba
peer: its LSODA row is scipy's LSODA (the same ODEPACK code) over formation_jax's jitted vector
field on the first --lsoda-n starts, for its evaluations and error only (its CPU time is
Python-bound and not comparable); reference formation_jax Vern7 at 1e-11.

Writes results_work_precision_<design>.json and work_precision.png (one panel per design),
and prints a Markdown table per design:

    flock /tmp/bench.lock taskset -c 1 python benchmarks/bench_work_precision.py              # both designs
    flock /tmp/bench.lock taskset -c 1 python benchmarks/bench_work_precision.py --quick      # N = 50, 1 round
    python benchmarks/bench_work_precision.py --plot-only                                   # redraw, print tables
    ... --design design1 --tols 1e-5 1e-6 1e-7 --solvers Tsit5 Vern6 [--tag 2026-12-21]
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

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import problem  # noqa: E402

from formation_jax import simulate  # noqa: E402

# right-hand-side evaluations per step (FSAL methods: one fewer than their stages)
EVALS_PER_STEP = {"Tsit5": 6, "Dopri5": 6, "Dopri8": 12, "Vern6": 8, "Vern7": 10}
SOLVERS = tuple(EVALS_PER_STEP)


def cpu_time(fn, rounds):
    out, ts = None, []
    for _ in range(rounds):
        c0 = time.process_time()
        out = jax.block_until_ready(fn())
        ts.append(time.process_time() - c0)
    return out, float(np.median(ts))


def fj_solver(d, ts, solver, tol):
    st = simulate.SolverSettings(solver=solver, rtol=tol, atol=tol, max_steps=200_000)

    def one(y):
        tr = simulate.solve(d, y, ts, st)
        return tr.ys["eta"][-1], tr.num_steps, tr.success

    return jax.jit(jax.vmap(one))


def run_design(design, a):
    sc = problem.scenario(design)
    d = sc.design
    y0s_np = problem.starts(sc.y0, a.n)
    y0s = {k: jnp.asarray(v) for k, v in y0s_np.items()}
    r = np.asarray(sc.y0["eta"]).shape[0]
    t_eval = np.array([0.0, problem.T_FINAL])
    ts = jnp.asarray(t_eval)
    rows, meta = [], {"design": design, "N": a.n, "t_final": problem.T_FINAL}

    if design == "design1":
        import peer_numba as pn

        U0 = pn.flat(y0s_np)
        rhs, _, _ = pn.make_rhs(d)
        runners = {m: pn.make_batch_runner(m) for m in ("lsoda", "dop853")}
        for run in runners.values():
            run(rhs.address, U0[:2], t_eval, 1e-6, 1e-6, np.zeros(1))  # numba compile
        t0 = time.perf_counter()
        ref, ok = runners["dop853"](rhs.address, U0, t_eval, 1e-12, 1e-12, np.zeros(1))
        ref_xy = ref[:, : 3 * r].reshape(a.n, r, 3)[..., :2]
        meta["reference"] = f"numbalsoda DOP853 at 1e-12 ({time.perf_counter() - t0:.1f} s, all ok: {bool(ok.all())})"
    else:
        t0 = time.perf_counter()
        f = fj_solver(d, ts, "Vern7", 1e-11)
        eta, steps, ok = jax.block_until_ready(f(y0s))
        ref_xy = np.asarray(eta)[..., :2]
        meta["reference"] = (f"formation_jax Vern7 at 1e-11 ({time.perf_counter() - t0:.1f} s incl. compile, "
                             f"{int(np.max(steps))} steps max, all ok: {bool(np.all(ok))})")
    print(json.dumps(meta), flush=True)

    def err(eta_xy):
        return float(np.max(np.abs(np.asarray(eta_xy)[..., :2] - ref_xy[: np.asarray(eta_xy).shape[0]])))

    for tol in a.tols:
        if design == "design1":
            for m, run in runners.items():
                data = np.zeros(1)
                run(rhs.address, U0, t_eval, tol, tol, data)  # counts the evaluations
                (out, _), c = cpu_time(lambda: run(rhs.address, U0, t_eval, tol, tol, np.zeros(1)), a.rounds)
                rows.append({"system": f"numbalsoda {m.upper()}", "tol": tol, "cpu_ms_per_scenario": 1e3 * c / a.n,
                             "evals_per_scenario": float(data[0]) / a.n,
                             "error_m": err(out[:, : 3 * r].reshape(a.n, r, 3))})
                print(json.dumps(rows[-1]), flush=True)
        else:
            rows.append(scipy_lsoda(d, y0s_np, tol, a.lsoda_n, err))
            print(json.dumps(rows[-1]), flush=True)
        for solver in a.solvers:
            f = fj_solver(d, ts, solver, tol)
            c0 = time.perf_counter()
            jax.block_until_ready(f(y0s))
            compile_s = time.perf_counter() - c0
            (eta, steps, ok), c = cpu_time(lambda: f(y0s), a.rounds)
            steps = np.asarray(steps)
            rows.append({"system": solver, "tol": tol, "cpu_ms_per_scenario": 1e3 * c / a.n,
                         "evals_per_scenario": EVALS_PER_STEP[solver] * float(np.mean(steps)),
                         "steps_mean": float(np.mean(steps)), "steps_max": int(np.max(steps)),
                         "error_m": err(eta), "all_ok": bool(np.all(ok)), "first_call_s": compile_s})
            print(json.dumps(rows[-1]), flush=True)
    return meta, rows


def scipy_lsoda(d, y0s_np, tol, n, err):
    """scipy's LSODA over the jitted vector field of one scenario, the first n starts."""
    from jax.flatten_util import ravel_pytree
    from scipy.integrate import solve_ivp

    y0 = {k: jnp.asarray(v[0]) for k, v in y0s_np.items()}
    flat0, unravel = ravel_pytree(y0)
    vf = jax.jit(lambda t, u: ravel_pytree(d.vector_field(t, unravel(u)))[0])
    nfev, finals = [], []
    for i in range(n):
        u0 = np.asarray(ravel_pytree({k: jnp.asarray(v[i]) for k, v in y0s_np.items()})[0])
        sol = solve_ivp(lambda t, u: np.asarray(vf(t, u)), (0.0, problem.T_FINAL), u0, method="LSODA",
                        rtol=tol, atol=tol, t_eval=[problem.T_FINAL])
        nfev.append(sol.nfev + sol.njev * u0.size)  # finite-difference Jacobians cost n evaluations each
        finals.append(np.asarray(unravel(jnp.asarray(sol.y[:, -1]))["eta"]))
    return {"system": f"scipy LSODA ({n} starts)", "tol": tol, "cpu_ms_per_scenario": None,
            "evals_per_scenario": float(np.mean(nfev)), "error_m": err(np.stack(finals))}


def table(meta, rows):
    lines = [f"{meta['design']}, N = {meta['N']}, reference: {meta['reference']}", "",
             "| tol | system | CPU ms / scenario | evals / scenario | steps mean (max) | max final position error [m] |",
             "|---|---|---|---|---|---|"]
    for x in rows:
        cpu = f"{x['cpu_ms_per_scenario']:.2f}" if x.get("cpu_ms_per_scenario") is not None else "-"
        st = f"{x['steps_mean']:.0f} ({x['steps_max']})" if "steps_mean" in x else "-"
        lines.append(f"| {x['tol']:.0e} | {x['system']} | {cpu} | {x['evals_per_scenario']:.0f} | {st} | {x['error_m']:.1e} |")
    return "\n".join(lines)


def plot(results, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker  # noqa: F401

    fig, axes = plt.subplots(1, len(results), figsize=(6.2 * len(results), 4.8), squeeze=False)
    for ax, (meta, rows) in zip(axes[0], results):
        for name in dict.fromkeys(x["system"] for x in rows):
            pts = sorted(((x["cpu_ms_per_scenario"] if meta["design"] == "design1" else x["evals_per_scenario"],
                           x["error_m"]) for x in rows if x["system"] == name and
                          (x["cpu_ms_per_scenario"] is not None or meta["design"] != "design1")), key=lambda p: p[0])
            if pts:
                ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=name)
        xl = "CPU ms per scenario (one core)" if meta["design"] == "design1" else "right-hand-side evaluations per scenario"
        ax.set(xlabel=xl, ylabel="max final position error [m]",
               title=f"{meta['design']}: work-precision, N = {meta['N']}, 0..{meta['t_final']:.0f} s")
        ax.grid(True, which="both", alpha=0.3)
        # within one decade the minor ticks carry the values
        ax.xaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.xaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--design", choices=["design1", "design2", "both"], default="both")
    ap.add_argument("--tols", type=float, nargs="+", default=[1e-4, 1e-5, 1e-6, 1e-7, 1e-8])
    ap.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=SOLVERS)
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--lsoda-n", type=int, default=5, help="starts for Design 2's scipy LSODA row")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--plot-only", action="store_true", help="redraw work_precision.png from the JSON files")
    ap.add_argument("--tag", default="", help="suffix of the files written and read (results_work_precision_"
                    "<design>_<tag>.json, work_precision_<tag>.png), so that a new run keeps the earlier ones")
    a = ap.parse_args()
    if a.quick:
        a.tols, a.n, a.rounds = [1e-5, 1e-6, 1e-7], 50, 1
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    designs = ("design1", "design2") if a.design == "both" else (a.design,)
    suffix = f"_{a.tag}" if a.tag else ""
    for design in designs if not a.plot_only else ():
        meta, rows = run_design(design, a)
        meta.update(date=started, command="python " + " ".join(sys.argv), load=os.getloadavg(),
                    affinity=sorted(os.sched_getaffinity(0)))
        (HERE / f"results_work_precision_{design}{suffix}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
        print(table(meta, rows), flush=True)
    # the diagram holds every design measured so far (one JSON file each)
    results = []
    for design in ("design1", "design2"):
        f = HERE / f"results_work_precision_{design}{suffix}.json"
        if not f.exists():  # a tagged run of one design: the other design's latest untagged file
            f = HERE / f"results_work_precision_{design}.json"
        if f.exists():
            j = json.loads(f.read_text())
            results.append((j["meta"], j["rows"]))
            if a.plot_only:
                print(table(j["meta"], j["rows"]))
    plot(results, HERE / f"work_precision{suffix}.png")
    print(f"wrote results_work_precision_*{suffix}.json and work_precision{suffix}.png")


if __name__ == "__main__":
    main()
