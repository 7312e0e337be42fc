"""Benchmark: throughput against batch size and formation size, and memory per scenario (issue 10).

Design 1 on the benchmark problem (benchmarks/problem.py) with r vessels: a tree graph
(vessel k+1 linked to vessel floor(k/2)+1, a binary tree), the formation a line abreast
40 m apart, the starts of D1-1 extended on a 40 m grid, perturbed by +-20 m / +-0.3 rad.
Horizon --t-final (default 200 s, so the r = 100 runs fit the time budget).

For each (r, N): scenarios per CPU second and per wall second of
  many   simulate.solve_many (shared step, scenario axis innermost)
  vmap   jit(vmap(simulate.solve)) (one step sequence per scenario)
and the compiled executable's temporary memory per scenario (XLA memory analysis).

    taskset -c 1 python benchmarks/bench_scaling.py                # full: N = 1..16384 at r = 3; r = 3..100 at N = 32
    taskset -c 1 python benchmarks/bench_scaling.py --quick
Writes results_scaling.json and scaling.png.

    flock /tmp/bench.lock taskset -c 1 python benchmarks/bench_scaling.py --fleets [--fleet-n 32] [--fleet-t 100]

runs the fleet configs instead (configs/fleets/{line,vee,tree}_{10,30,100}.toml, each over
0..--fleet-t s, final state only, N starts perturbed +-20 m / +-0.3 rad, jit(vmap(solve)) with
the config's own solver and tolerances): scenarios per CPU second, steps per scenario, and the
flops and transcendentals per evaluation of the compiled vector field of one scenario (XLA's
cost analysis). Writes results_fleets.json and prints the Markdown table of RESULTS.md.
"""

from __future__ import annotations

import argparse
import copy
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
from formation_jax.cases import build_scenario  # noqa: E402
from formation_jax.config import load_config  # noqa: E402


def scenario_r(r, t_final):
    cfg, _ = load_config(problem.CONFIGS["design1"])
    cfg = copy.deepcopy(cfg)
    cfg["formation"].pop("steps", None)
    cfg["speed"].pop("steps", None)
    cfg["speed"]["U_d"] = 3.0
    cfg["simulation"].update(rtol=problem.TOL, atol=problem.TOL, t_final=t_final, dt_save=t_final)
    cfg["vessels"]["count"] = r
    cfg["graph"] = {"edges": [[k // 2 + 1, k + 1] for k in range(1, r)], "leader": 1}
    cfg["formation"]["l"] = [[0.0, 40.0 * (i - (r - 1) / 2), 0.0] for i in range(r)]
    eta0 = np.asarray([[80.3, 831.0, -0.733], [27.6, 782.1, -1.047], [-94.3, 753.3, -1.571]])
    eta = [list(eta0[i % 3] + np.array([40.0 * (i // 3), 40.0 * (i // 3), 0.0])) for i in range(r)]
    cfg["initial"] = {"eta": eta, "nu": [[0.0, 0.0, 0.0]] * r, "theta": cfg["initial"]["theta"]}
    gains = cfg["gains"]
    if isinstance(gains.get("L1"), list) and len(gains["L1"]) == 3:
        pass  # L0 repeated per link by the config layer
    return build_scenario(cfg)


def measure(d, y0, N, t_final, reps, kinds):
    y0s = {k: jnp.asarray(v) for k, v in problem.starts(y0, N).items()}
    ts = jnp.array([0.0, t_final])
    st = simulate.SolverSettings(solver="Tsit5", rtol=problem.TOL, atol=problem.TOL, max_steps=100_000)
    out = {}
    for kind in kinds:
        if kind == "many":
            f = jax.jit(lambda y: simulate.solve_many(lambda p: d, jnp.zeros(N), y, ts, st).final_state)
        else:
            f = jax.jit(jax.vmap(lambda y: jax.tree_util.tree_map(lambda a: a[-1], simulate.solve(d, y, ts, st).ys)))
        t0 = time.perf_counter()
        comp = f.lower(y0s).compile()
        compile_s = time.perf_counter() - t0
        mem = comp.memory_analysis()
        temp = getattr(mem, "temp_size_in_bytes", float("nan")) if mem is not None else float("nan")
        jax.block_until_ready(comp(y0s))
        walls, cpus = [], []
        for _ in range(reps):
            w0, c0 = time.perf_counter(), time.process_time()
            jax.block_until_ready(comp(y0s))
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        out[kind] = {"per_cpu_s": N / float(np.median(cpus)), "per_wall_s": N / float(np.median(walls)),
                     "temp_bytes_per_scenario": temp / N, "compile_s": compile_s}
    return out


def vf_cost(d, y0):
    """XLA's cost analysis of the compiled vector field of one scenario."""
    y = {k: jnp.asarray(v) for k, v in y0.items()}
    comp = jax.jit(lambda t, y: d.vector_field(t, y)).lower(jnp.asarray(1.0), y).compile()
    ca = comp.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return {"flops_per_eval": float(ca.get("flops", float("nan"))),
            "transcendentals_per_eval": float(ca.get("transcendentals", float("nan"))),
            "hlo_chars": len(comp.as_text())}


def fleets(a):
    from formation_jax.cases import load_scenario

    rows = []
    for kind in a.fleet_kinds:
        for r in a.fleet_rs:
            cfg = problem.ROOT / "configs" / "fleets" / f"{kind}_{r}.toml"
            sc = load_scenario(cfg, [f"simulation.t_final={a.fleet_t}", f"simulation.dt_save={a.fleet_t}"])
            d, st = sc.design, sc.settings
            y0s = {k: jnp.asarray(v) for k, v in problem.starts(sc.y0, a.fleet_n).items()}
            ts = jnp.asarray(sc.ts)

            def one(y):
                tr = simulate.solve(d, y, ts, st)
                return tr.ys["eta"][-1], tr.num_steps, tr.success

            f = jax.jit(jax.vmap(one))
            t0 = time.perf_counter()
            comp = f.lower(y0s).compile()
            compile_s = time.perf_counter() - t0
            _, steps, ok = jax.block_until_ready(comp(y0s))
            cpus = []
            for _ in range(a.fleet_reps):
                c0 = time.process_time()
                jax.block_until_ready(comp(y0s))
                cpus.append(time.process_time() - c0)
            row = {"config": f"fleets/{kind}_{r}", "r": r, "N": a.fleet_n, "t_final": a.fleet_t, "solver": st.solver,
                   "tol": st.rtol, "per_cpu_s": a.fleet_n / float(np.median(cpus)), "steps_mean": float(np.mean(steps)),
                   "steps_max": int(np.max(steps)), "all_ok": bool(np.all(ok)), "compile_s": compile_s, **vf_cost(d, sc.y0)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load": os.getloadavg(),
            "affinity": sorted(os.sched_getaffinity(0)), "command": "python " + " ".join(sys.argv)}
    Path(a.fleet_json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"\n{meta['date']}, load {meta['load'][0]:.1f}, `{meta['command']}`\n")
    print("| config | r | scenarios per CPU-s | steps mean (max) | flops / evaluation | flops / (evaluation x r) "
          "| transcendentals / evaluation | compiled vector field [chars of HLO] | compile [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for x in rows:
        print(f"| {x['config']} | {x['r']} | {x['per_cpu_s']:.1f} | {x['steps_mean']:.0f} ({x['steps_max']}) | "
              f"{x['flops_per_eval']:.0f} | {x['flops_per_eval'] / x['r']:.0f} | {x['transcendentals_per_eval']:.0f} | "
              f"{x['hlo_chars']} | {x['compile_s']:.1f} |")
    print(f"wrote {a.fleet_json}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--t-final", type=float, default=200.0)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 4, 16, 64, 256, 1024, 4096, 16384])
    ap.add_argument("--rs", type=int, nargs="+", default=[3, 10, 30, 100])
    ap.add_argument("--n-for-r", type=int, default=32)
    ap.add_argument("--vmap-max", type=int, default=4096, help="largest N for the vmap variant")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", default=str(HERE / "results_scaling.json"))
    ap.add_argument("--fleets", action="store_true", help="the fleet configs instead (module docstring)")
    ap.add_argument("--fleet-kinds", nargs="+", default=["line", "vee", "tree"])
    ap.add_argument("--fleet-rs", type=int, nargs="+", default=[10, 30, 100])
    ap.add_argument("--fleet-n", type=int, default=32)
    ap.add_argument("--fleet-t", type=float, default=100.0)
    ap.add_argument("--fleet-reps", type=int, default=2)
    ap.add_argument("--fleet-json", default=str(HERE / "results_fleets.json"))
    a = ap.parse_args()
    if a.fleets:
        return fleets(a)
    if a.quick:
        a.sizes, a.rs, a.n_for_r, a.t_final = [1, 16, 256, 1024], [3, 10, 30], 64, 100.0
    rows = []
    sc = scenario_r(3, a.t_final)
    for N in a.sizes:
        kinds = ["many"] + (["vmap"] if N <= a.vmap_max else [])
        m = measure(sc.design, sc.y0, N, a.t_final, 3 if N <= 1024 else 1, kinds)
        for k, v in m.items():
            rows.append({"r": 3, "N": N, "kind": k, **v})
            print(json.dumps(rows[-1]), flush=True)
    for r in a.rs:
        scr = scenario_r(r, a.t_final)
        m = measure(scr.design, scr.y0, a.n_for_r, a.t_final, 1, ["many", "vmap"])
        for k, v in m.items():
            rows.append({"r": r, "N": a.n_for_r, "kind": k, "sweep": "r", **v})
            print(json.dumps(rows[-1]), flush=True)
    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "t_final": a.t_final,
            "load": os.getloadavg()[0], "command": "python " + " ".join(sys.argv)}
    Path(a.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for kind in ("many", "vmap"):
            pts = [(x["N"], x["per_cpu_s"]) for x in rows if x["kind"] == kind and "sweep" not in x]
            if pts:
                ax[0].loglog(*zip(*pts), "o-", label=kind)
            pts = [(x["r"], x["per_cpu_s"]) for x in rows if x["kind"] == kind and x.get("sweep") == "r"]
            if pts:
                ax[1].loglog(*zip(*pts), "o-", label=kind)
        ax[0].set(xlabel="batch size N", ylabel="scenarios per CPU second", title=f"Design 1, r = 3, {a.t_final:g} s")
        ax[1].set(xlabel="vessels r (tree graph)", ylabel="scenarios per CPU second", title=f"N = {a.n_for_r}")
        for x in ax:
            x.legend()
            x.grid(True, which="both", alpha=0.3)
        fig.tight_layout()
        fig.savefig(HERE / "scaling.png", dpi=110)
    except Exception as e:  # the numbers are in the JSON either way
        print(f"no plot: {e}")
    print(f"wrote {a.json}")


if __name__ == "__main__":
    main()
