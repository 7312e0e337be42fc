"""Benchmark: work-precision diagram of the Design 1 throughput problem (issue 10).

For each tolerance rtol = atol = tol: CPU seconds per scenario (time.process_time, batch
of N starts, median of --rounds) against the max final position error vs numbalsoda
DOP853 at 1e-12, for formation_jax (jit(vmap(simulate.solve)) with Tsit5 and Dopri8, and
simulate.solve_many with Tsit5) and numbalsoda LSODA / DOP853 (numba right-hand side,
benchmarks/peer_numba.py). Writes results_work_precision.json and work_precision.png.

    taskset -c 1 python benchmarks/bench_work_precision.py             # tols 1e-4..1e-8, N = 200
    taskset -c 1 python benchmarks/bench_work_precision.py --quick     # tols 1e-5..1e-7, N = 50
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import peer_numba as pn  # noqa: E402
import problem  # noqa: E402

from formation_jax import simulate  # noqa: E402


def cpu_time(fn, rounds):
    out, ts = None, []
    for _ in range(rounds):
        c0 = time.process_time()
        out = jax.block_until_ready(fn())
        ts.append(time.process_time() - c0)
    return out, float(np.median(ts))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tols", type=float, nargs="+", default=[1e-4, 1e-5, 1e-6, 1e-7, 1e-8])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=str(HERE / "results_work_precision.json"))
    a = ap.parse_args()
    if a.quick:
        a.tols, a.n, a.rounds = [1e-5, 1e-6, 1e-7], 50, 1
    sc = problem.scenario("design1")
    d, N, r = sc.design, a.n, 3
    y0s_np = problem.starts(sc.y0, N)
    y0s = {k: jnp.asarray(v) for k, v in y0s_np.items()}
    U0 = pn.flat(y0s_np)
    rhs, _, _ = pn.make_rhs(d)
    t_eval = np.array([0.0, problem.T_FINAL])
    ts = jnp.asarray(t_eval)
    runners = {m: pn.make_batch_runner(m) for m in ("lsoda", "dop853")}
    ref, _ = runners["dop853"](rhs.address, U0, t_eval, 1e-12, 1e-12, np.zeros(1))
    ref_xy = ref[:, : 3 * r].reshape(N, r, 3)[..., :2]

    def err(eta):
        return float(np.max(np.abs(np.asarray(eta)[..., :2] - ref_xy)))

    rows = []
    for tol in a.tols:
        for m, run in runners.items():
            (out, _), c = cpu_time(lambda: run(rhs.address, U0, t_eval, tol, tol, np.zeros(1)), a.rounds)
            rows.append({"system": m, "tol": tol, "cpu_s_per_scenario": c / N,
                         "error_m": err(out[:, : 3 * r].reshape(N, r, 3))})
            print(json.dumps(rows[-1]), flush=True)
        for name, solver in (("fj_vmap[Tsit5]", "Tsit5"), ("fj_vmap[Dopri8]", "Dopri8"), ("fj_many[Tsit5]", "Tsit5")):
            st = simulate.SolverSettings(solver=solver, rtol=tol, atol=tol, max_steps=200_000)
            if name.startswith("fj_many"):
                f = jax.jit(lambda y, st=st: simulate.solve_many(lambda p: d, jnp.zeros(N), y, ts, st).final_state["eta"])
            else:
                f = jax.jit(jax.vmap(lambda y, st=st: simulate.solve(d, y, ts, st).ys["eta"][-1]))
            jax.block_until_ready(f(y0s))
            eta, c = cpu_time(lambda: f(y0s), a.rounds)
            rows.append({"system": name, "tol": tol, "cpu_s_per_scenario": c / N, "error_m": err(eta)})
            print(json.dumps(rows[-1]), flush=True)
    Path(a.json).write_text(json.dumps({"meta": {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "N": N,
                                                  "command": "python " + " ".join(sys.argv)}, "rows": rows}, indent=2))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for name in dict.fromkeys(x["system"] for x in rows):
        pts = [(x["cpu_s_per_scenario"], x["error_m"]) for x in sorted(rows, key=lambda x: -x["tol"]) if x["system"] == name]
        ax.loglog([p[0] * 1e3 for p in pts], [p[1] for p in pts], "o-", label=name)
    ax.set(xlabel="CPU ms per scenario", ylabel="max final position error [m] vs 1e-12",
           title="Design 1 benchmark problem: work-precision")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(HERE / "work_precision.png", dpi=110)
    print(f"wrote {a.json} and work_precision.png")


if __name__ == "__main__":
    main()
