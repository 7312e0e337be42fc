"""Benchmark: batched throughput of Designs 1 and 2 against numbalsoda (issue 10).

Problem (benchmarks/problem.py): D1-1 without reference filters (constant formation,
U_d = 3 m/s), 0..1000 s, rtol = atol = 1e-6, final state only, N starts perturbed
uniformly by +-20 m and +-0.3 rad. Design 2 likewise from D2-1.

Systems, timed in interleaved rounds in one process (only same-run ratios count on a
shared machine):
  fj_many[S]     formation_jax.simulate.solve_many (one shared-step solve of the batch,
                 scenario axis innermost) with solver S, jit-compiled once
  fj_vmap        jit(vmap(simulate.solve)): one diffrax solve per scenario, vmapped
  fj_montecarlo  experiments.batch.solve_batch (the Monte Carlo engine itself)
  lsoda, dop853  numbalsoda with a numba right-hand side, the loop over starts inside
                 numba (benchmarks/peer_numba.py; Design 1 only)
  scipy_rk45     scipy solve_ivp(RK45) over the NumPy right-hand side of baseline_numpy.py,
                 on a few starts (per-scenario time extrapolated)

Throughput is given per wall second and per CPU second of the process (time.process_time):
on a loaded machine the process is descheduled for much of the wall time, and the CPU
time is the fairer measure; on a quiet machine the two agree.

Accuracy: max over starts of the final position error against numbalsoda DOP853 at
rtol = atol = 1e-12 (the numba right-hand side is checked equal to formation_jax's
vector field first). Also reported: evaluations per scenario, idle lanes of fj_vmap,
the vector field's CPU cost per scenario-evaluation (standalone, same layout; the time
split divides it by the CPU time per scenario), flops per
evaluation (XLA cost analysis) and the fraction of the core's FP64 peak.

    taskset -c 1 python benchmarks/bench_throughput.py            # full (N = 1000, 5 rounds)
    taskset -c 1 python benchmarks/bench_throughput.py --quick    # N = 200, 2 rounds
    taskset -c 1 python benchmarks/bench_throughput.py --design design2
Runs against older checkouts too (then without fj_many): PYTHONPATH=<old tree>.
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

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import problem  # noqa: E402

from formation_jax import simulate  # noqa: E402
from formation_jax.experiments import batch  # noqa: E402

STAGES = {"Tsit5": 6, "Dopri5": 6, "Dopri8": 12, "Bosh3": 3, "Heun": 2}
PEAK_FLOPS_PER_CYCLE = 32  # FP64, AVX-512: 2 FMA units x 8 lanes x 2 flops


def cpu_ghz():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("cpu MHz"):
                return float(line.split(":")[1]) / 1e3
    except OSError:
        pass
    return float("nan")


def load():
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def same_design(base, p):
    """Monte Carlo `vary`: every scenario is the base design (only the starts differ)."""
    return base


def no_summary(design, traj):
    return {}


def position_error(eta_final, ref_flat, r):
    ref = ref_flat[:, : 3 * r].reshape(-1, r, 3)
    return float(np.max(np.abs(np.asarray(eta_final)[..., :2] - ref[..., :2])))


def vf_cost(design, y0s, layout, reps):
    """Median CPU seconds per scenario-evaluation of the jit(vmap) vector field, and its XLA flops."""
    N = jax.tree_util.tree_leaves(y0s)[0].shape[0]
    t = jnp.asarray(10.0)
    if layout == "last":
        x = jax.tree_util.tree_map(lambda a: jnp.moveaxis(jnp.asarray(a), 0, -1), y0s)
        f = jax.jit(jax.vmap(lambda y: design.vector_field(t, y), in_axes=-1, out_axes=-1))
    else:
        x = jax.tree_util.tree_map(jnp.asarray, y0s)
        f = jax.jit(jax.vmap(lambda y: design.vector_field(t, y)))
    comp = f.lower(x).compile()
    ca = comp.cost_analysis()
    ca = ca[0] if isinstance(ca, list) else ca
    jax.block_until_ready(f(x))
    ts = []
    for _ in range(reps):
        t0 = time.process_time()
        jax.block_until_ready(f(x))
        ts.append(time.process_time() - t0)
    return float(np.median(ts)) / N, float(ca.get("flops", np.nan)) / N, float(ca.get("transcendentals", np.nan)) / N


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--design", default="design1", choices=["design1", "design2"])
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--solvers", nargs="+", default=["Tsit5", "Dopri5", "Dopri8"])
    ap.add_argument("--chunk", type=int, default=1000, help="chunk size of fj_montecarlo")
    ap.add_argument("--many-tols", type=float, nargs="*", default=[],
                    help="also run fj_many[Tsit5] at these rtol = atol (equal-accuracy comparisons)")
    ap.add_argument("--no-vmap", action="store_true", help="skip fj_vmap (per-scenario diffrax solves)")
    ap.add_argument("--scipy", type=int, default=2, help="scipy RK45 starts (0 = skip)")
    ap.add_argument("--quick", action="store_true", help="N = 200, 2 rounds, solvers Tsit5 Dopri8")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if args.quick:
        args.n, args.rounds, args.solvers = min(args.n, 200), 2, [s for s in args.solvers if s in ("Tsit5", "Dopri8")]
    out_json = Path(args.json or HERE / f"results_throughput_{args.design}{'_quick' if args.quick else ''}.json")

    sc = problem.scenario(args.design)
    d = sc.design
    r = int(np.asarray(sc.y0["eta"]).shape[0])
    N = args.n
    y0s_np = problem.starts(sc.y0, N)
    y0s = {k: jnp.asarray(v) for k, v in y0s_np.items()}
    ts = jnp.array([0.0, problem.T_FINAL])
    tol = problem.TOL
    have_many = hasattr(simulate, "solve_many")
    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "design": args.design, "N": N,
            "rounds": args.rounds, "machine": f"{platform.machine()}, {os.cpu_count()} cores, affinity "
            f"{sorted(os.sched_getaffinity(0))}", "cpu_ghz": cpu_ghz(), "load_start": load(), "jax": jax.__version__,
            "command": "python " + " ".join(sys.argv), "fj_solve_many": have_many}
    print(json.dumps(meta), flush=True)

    # ---------------------------------------------------------------- peers
    runners, reference, peer_evals = {}, None, {}
    if args.design == "design1":
        import peer_numba as pn

        rhs, field, neq = pn.make_rhs(d)
        # the peer's right-hand side equals formation_jax's vector field
        U0 = pn.flat(y0s_np)
        rng = np.random.default_rng(1)
        worst = 0.0
        vf = jax.jit(lambda t, y: d.vector_field(t, y))
        for i in range(20):
            u = U0[i].copy()
            u[3 * r:6 * r] = rng.normal(0, 1, 3 * r) * np.tile([2.0, 0.5, 0.02], r)
            tt = float(rng.uniform(0, 1000))
            du = np.empty(neq)
            field(tt, u, du)
            y = {"eta": jnp.asarray(u[:3 * r].reshape(r, 3)), "nu": jnp.asarray(u[3 * r:6 * r].reshape(r, 3)),
                 "theta": jnp.asarray(u[6 * r])}
            ref = pn.flat(jax.tree_util.tree_map(np.asarray, vf(jnp.asarray(tt), y)))
            worst = max(worst, float(np.max(np.abs(du - ref) / (1e-3 + np.abs(ref)))))
        meta["peer_rhs_max_rel_diff"] = worst
        print(f"numba right-hand side vs formation_jax vector field: max rel. diff {worst:.1e}", flush=True)
        assert worst < 1e-9, "the numba peer does not implement the same closed loop"
        t_eval = np.array([0.0, problem.T_FINAL])
        for name in ("lsoda", "dop853"):
            run = pn.make_batch_runner(name)
            data = np.zeros(1)
            run(rhs.address, U0[:2], t_eval, tol, tol, data)  # compile
            runners[name] = (run, data)
        t0 = time.perf_counter()
        data = np.zeros(1)
        reference, ok = runners["dop853"][0](rhs.address, U0, t_eval, 1e-12, 1e-12, data)
        meta["reference"] = f"numbalsoda DOP853 rtol = atol = 1e-12 ({time.perf_counter() - t0:.1f} s, all ok: {bool(ok.all())})"
    else:
        # Design 2: the reference is formation_jax itself at 1e-10 (Dopri8, shared step; 1e-12 took
        # longer than the whole benchmark budget on the loaded machine; the errors measured at
        # rtol = 1e-6 are ~1e-3..1e-2 m, four orders above this reference's)
        st = simulate.SolverSettings(solver="Dopri8", rtol=1e-10, atol=1e-10, max_steps=400_000)
        if have_many:
            f = jax.jit(lambda y: simulate.solve_many(lambda p: d, jnp.zeros(N), y, ts, st).final_state)
        else:
            f = jax.jit(jax.vmap(lambda y: jax.tree_util.tree_map(lambda a: a[-1], simulate.solve(d, y, ts, st).ys)))
        fin = f(y0s)
        reference = np.concatenate([np.asarray(fin["eta"]).reshape(N, -1)], axis=1)
        meta["reference"] = "formation_jax Dopri8 rtol = atol = 1e-10 (no numba peer for Design 2)"
    print(meta["reference"], flush=True)

    # ---------------------------------------------------------- formation_jax
    systems = {}
    compile_s = {}

    def add(name, fn, eta_of, steps_of=None):
        t0 = time.perf_counter()
        out = fn()
        jax.block_until_ready(out)
        compile_s[name] = time.perf_counter() - t0
        systems[name] = (fn, eta_of, steps_of)
        print(f"compiled {name}: {compile_s[name]:.1f} s", flush=True)

    params = jnp.zeros(N)
    if have_many:
        for s in args.solvers:
            st = simulate.SolverSettings(solver=s, rtol=tol, atol=tol, max_steps=100_000)
            f = jax.jit(lambda y, st=st: simulate.solve_many(lambda p: d, params, y, ts, st))
            add(f"fj_many[{s}]", lambda f=f: f(y0s), lambda o: o.final_state["eta"],
                lambda o: (np.asarray(o.num_steps), np.asarray(o.num_rejected_steps)))
        for mt in args.many_tols:
            st = simulate.SolverSettings(solver="Tsit5", rtol=mt, atol=mt, max_steps=100_000)
            f = jax.jit(lambda y, st=st: simulate.solve_many(lambda p: d, params, y, ts, st))
            add(f"fj_many[Tsit5@{mt:g}]", lambda f=f: f(y0s), lambda o: o.final_state["eta"],
                lambda o: (np.asarray(o.num_steps), np.asarray(o.num_rejected_steps)))
    st = simulate.SolverSettings(solver="Tsit5", rtol=tol, atol=tol, max_steps=100_000)
    if not args.no_vmap:
        fv = jax.jit(jax.vmap(lambda y: simulate.solve(d, y, ts, st)))
        add("fj_vmap", lambda: fv(y0s), lambda o: o.ys["eta"][:, -1],
            lambda o: (np.asarray(o.num_steps), np.asarray(o.num_rejected_steps)))

    def mc():
        return batch.solve_batch(d, same_design, params, y0s, ts, st, chunk_size=min(args.chunk, N),
                                      summary=no_summary)

    add("fj_montecarlo", mc, lambda o: o.final_state["eta"], lambda o: (o.num_steps, o.num_rejected_steps))
    for name, (run, data) in runners.items():
        systems[name] = (lambda run=run, data=data: run(rhs.address, U0, t_eval, tol, tol, data),
                         lambda o: o[0][:, :3 * r].reshape(-1, r, 3), None)

    # interleaved rounds
    times = {k: [] for k in systems}
    cpu = {k: [] for k in systems}
    outs = {}
    for rnd in range(args.rounds):
        for name, (fn, _, _) in systems.items():
            if name in runners:
                runners[name][1][0] = 0.0
            t0, c0 = time.perf_counter(), time.process_time()
            o = fn()
            jax.block_until_ready(o)
            times[name].append(time.perf_counter() - t0)
            cpu[name].append(time.process_time() - c0)
            outs[name] = o
            if name in runners:
                peer_evals[name] = runners[name][1][0] / N
        print(f"round {rnd + 1}: " + ", ".join(f"{k} {N / times[k][-1]:.0f}/s (cpu {N / cpu[k][-1]:.0f}/s)"
                                                for k in systems), flush=True)

    rows = []
    for name, (fn, eta_of, steps_of) in systems.items():
        med = float(np.median(times[name]))
        row = {"system": name, "scenarios_per_s": N / med, "scenarios_per_cpu_s": N / float(np.median(cpu[name])),
               "min_per_s": N / max(times[name]),
               "max_per_s": N / min(times[name]), "compile_s": compile_s.get(name),
               "max_final_position_error_m": position_error(eta_of(outs[name]), reference, r)}
        if steps_of is not None:
            steps, rej = steps_of(outs[name])
            solver = name[name.find("[") + 1:-1].split("@")[0] if "[" in name else "Tsit5"
            row.update(mean_steps=float(np.mean(steps)), max_steps=int(np.max(steps)),
                       mean_rejected=float(np.mean(rej)), evals_per_scenario=STAGES[solver] * float(np.max(steps)))
            if name == "fj_vmap":
                row["idle_lane_fraction"] = 1.0 - float(np.mean(steps)) / float(np.max(steps))
        if name in peer_evals:
            row["evals_per_scenario"] = peer_evals[name]
        rows.append(row)
    ref_rate = next((row["scenarios_per_s"] for row in rows if row["system"] == "lsoda"), None)
    ref_cpu = next((row["scenarios_per_cpu_s"] for row in rows if row["system"] == "lsoda"), None)
    for row in rows:
        row["ratio_vs_lsoda"] = row["scenarios_per_s"] / ref_rate if ref_rate else None
        row["cpu_ratio_vs_lsoda"] = row["scenarios_per_cpu_s"] / ref_cpu if ref_cpu else None

    # the vector field alone and the time split
    reps = 5 if args.quick else 15
    for layout in ("lead", "last"):
        per, flops, trans = vf_cost(d, y0s, layout, reps)
        meta[f"vf_us_per_eval_{layout}"] = 1e6 * per
        meta["vf_flops_per_eval"], meta["vf_transcendentals_per_eval"] = flops, trans
    ghz = meta["cpu_ghz"]
    for row in rows:
        if row["system"].startswith("fj_") and "evals_per_scenario" in row:
            layout = "last" if row["system"].startswith("fj_many") else "lead"
            t_per = 1.0 / row["scenarios_per_cpu_s"]
            vf_t = row["evals_per_scenario"] * meta[f"vf_us_per_eval_{layout}"] * 1e-6
            row["vector_field_fraction"] = min(vf_t / t_per, 1.0)
            row["fp64_peak_fraction"] = (row["evals_per_scenario"] * meta["vf_flops_per_eval"] / t_per) / (
                PEAK_FLOPS_PER_CYCLE * ghz * 1e9)
    if args.scipy and args.design == "design1":
        from baseline_numpy import from_design
        from scipy.integrate import solve_ivp

        base = from_design(d, l=np.asarray(d.formation.initial), U_d=float(d.speed.U_d.initial), beta_rate=None)
        t0, c0 = time.perf_counter(), time.process_time()
        errs = []
        for i in range(args.scipy):
            s = solve_ivp(base.rhs, (0.0, problem.T_FINAL), U0[i], method="RK45", rtol=tol, atol=tol)
            errs.append(np.max(np.abs(s.y[:3 * r, -1].reshape(r, 3)[:, :2] - reference[i, :3 * r].reshape(r, 3)[:, :2])))
        per = (time.perf_counter() - t0) / args.scipy
        per_cpu = (time.process_time() - c0) / args.scipy
        rows.append({"system": f"scipy_rk45 ({args.scipy} starts)", "scenarios_per_s": 1.0 / per,
                     "scenarios_per_cpu_s": 1.0 / per_cpu, "cpu_ratio_vs_lsoda": (1.0 / per_cpu) / ref_cpu if ref_cpu else None,
                     "max_final_position_error_m": float(max(errs)),
                     "ratio_vs_lsoda": (1.0 / per) / ref_rate if ref_rate else None})
    meta["load_end"] = load()

    print()
    print(f"| system | scenarios/s (median of {args.rounds}; range) | vs LSODA | per CPU-s | vs LSODA (CPU) | "
          "max final position error [m] | evals/scenario | steps (rejected) | compile [s] |")
    print("|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        rng = f" ({row['min_per_s']:.0f}-{row['max_per_s']:.0f})" if "min_per_s" in row else ""
        ratio = f"{row['ratio_vs_lsoda']:.2f}" if row.get("ratio_vs_lsoda") else "-"
        ev = f"{row['evals_per_scenario']:.0f}" if "evals_per_scenario" in row else "-"
        stp = f"{row['max_steps']} ({row['mean_rejected']:.0f})" if "max_steps" in row else "-"
        comp = f"{row['compile_s']:.1f}" if row.get("compile_s") else "-"
        cps = f"{row['scenarios_per_cpu_s']:.0f}" if "scenarios_per_cpu_s" in row else "-"
        cr = f"{row['cpu_ratio_vs_lsoda']:.2f}" if row.get("cpu_ratio_vs_lsoda") else "-"
        print(f"| {row['system']} | {row['scenarios_per_s']:.0f}{rng} | {ratio} | {cps} | {cr} | "
              f"{row['max_final_position_error_m']:.1e} | {ev} | {stp} | {comp} |")
    print()
    print(f"vector field alone: {meta['vf_us_per_eval_lead']:.2f} us/scenario-eval (scenario axis first), "
          f"{meta['vf_us_per_eval_last']:.2f} us (innermost); {meta['vf_flops_per_eval']:.0f} flops, "
          f"{meta['vf_transcendentals_per_eval']:.0f} transcendentals per evaluation (XLA cost analysis)")
    for row in rows:
        if "vector_field_fraction" in row:
            extra = f", idle lanes {row['idle_lane_fraction']:.0%}" if "idle_lane_fraction" in row else ""
            print(f"{row['system']}: vector field {row['vector_field_fraction']:.0%} of the time{extra}, "
                  f"{row['fp64_peak_fraction']:.2%} of FP64 peak")
    print(f"load average: {meta['load_start']:.1f} at start, {meta['load_end']:.1f} at end")
    out_json.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"wrote {out_json}")


if __name__ == "__main__":
    main()
