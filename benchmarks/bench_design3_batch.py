"""Benchmark: batched Design 3 throughput per core (issue 10).

D3-1 (configs/design3_case1.toml) with its chosen settings (or --solver / --tol), N starts perturbed by +-20 m / +-0.3 rad (benchmarks/problem.py), final
state only, over --t-final seconds: jit(vmap(simulate.solve)) — one step sequence per
scenario, the loop running until the slowest is done. Reported per CPU second of the
process (and per wall second), with the steps and rejected steps per scenario and the
compile time; N = 1 is the single-solve rate for comparison.

    taskset -c 1 python benchmarks/bench_design3_batch.py [--sizes 1 8 32] [--t-final 300]
        [--solver Kvaerno5|Rodas5P|...] [--tol 1e-6]   (default: the config's solver and tolerances)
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
from formation_jax.cases import load_scenario  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument("--t-final", type=float, default=300.0)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--json", default=str(HERE / "results_design3_batch.json"))
    ap.add_argument("--solver", default=None, help="another solver than the config's (e.g. Kvaerno5, Rodas5P)")
    ap.add_argument("--tol", type=float, default=None, help="rtol = atol (default: the config's)")
    ap.add_argument("--config", default="design3_case1.toml")
    a = ap.parse_args()
    sc = load_scenario(HERE.parent / "configs" / a.config)
    st = sc.settings
    if a.solver is not None:
        import dataclasses

        kw = dict(solver=a.solver)
        if a.solver.startswith("Kvaerno"):  # the Kvaerno settings of docs/design3_stiffness.md
            kw.update(root_finder="Newton", newton_rtol=1e-3, newton_atol=1e-3)
        st = dataclasses.replace(st, **kw)
    if a.tol is not None:
        import dataclasses

        st = dataclasses.replace(st, rtol=a.tol, atol=a.tol)
    ts = jnp.array([0.0, a.t_final])
    rows = []

    def final(y):
        sol = simulate.solve(sc.design, y, ts, st)
        return sol.num_steps, sol.num_rejected_steps, sol.success

    f = jax.jit(jax.vmap(final))
    for n in a.sizes:
        y0s = {k: jnp.asarray(v) for k, v in problem.starts(sc.y0, n).items()}
        t0 = time.perf_counter()
        comp = f.lower(y0s).compile()
        compile_s = time.perf_counter() - t0
        steps, rej, ok = jax.block_until_ready(comp(y0s))
        walls, cpus = [], []
        for _ in range(a.reps):
            w0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(comp(y0s))
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        row = {"N": n, "per_cpu_s": n / float(np.median(cpus)), "per_wall_s": n / float(np.median(walls)),
               "steps_mean": float(np.mean(steps)), "steps_max": int(np.max(steps)),
               "rejected_mean": float(np.mean(rej)), "all_ok": bool(np.all(ok)), "compile_s": compile_s}
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"\nD3-1 over {a.t_final:g} s, {st.solver} (root finder {st.root_finder} if Kvaerno), rtol = {st.rtol:g}")
    print("| N | scenarios per CPU-s | per wall-s | steps mean (max) | rejected mean | compile [s] |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['N']} | {r['per_cpu_s']:.2f} | {r['per_wall_s']:.2f} | {r['steps_mean']:.0f} ({r['steps_max']}) |"
              f" {r['rejected_mean']:.1f} | {r['compile_s']:.1f} |")
    Path(a.json).write_text(json.dumps({"t_final": a.t_final, "settings": str(st), "rows": rows,
                                        "load_average": os.getloadavg(), "affinity": sorted(os.sched_getaffinity(0))},
                                       indent=1) + "\n")


if __name__ == "__main__":
    main()
