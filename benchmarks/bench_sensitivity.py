"""Cost of a gradient relative to a forward solve, forward and reverse mode, per design.

    taskset -c 1 python benchmarks/bench_sensitivity.py [design1 design2 design3] > benchmarks/results_sensitivity.json

For each design: the outcome solve alone (`metric_value`), the forward-mode gradient
(jacfwd + diffrax.ForwardMode) and the reverse-mode gradient (grad +
RecursiveCheckpointAdjoint) of sync_energy with respect to 4 scalars (a gain entry,
a heading, b_N, a potential/gain scalar), all at the gradient tolerances of
`experiments.sensitivity.gradient_settings`. Reported: the compile (first call) and
the best of 3 steady-state calls, in seconds, and the ratios to the solve.
"""

from __future__ import annotations

import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

from pathlib import Path  # noqa: E402

import equinox as eqx  # noqa: E402

from formation_jax.experiments.sensitivity import metric_value, problem, value_and_gradient  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
CASES = {
    "design1": ("configs/design1_case1.toml", 100.0, ["gains.K_d[3]", "initial.eta[1,3]", "disturbance.b[1]", "gains.potential.a"]),
    "design2": ("configs/design2_case1.toml", 100.0, ["gains.K_dv[3]", "initial.eta[1,3]", "disturbance.b[1]", "gains.potential.a"]),
    "design3": ("configs/design3_case1.toml", 20.0, ["gains.K_d[3]", "initial.eta[1,3]", "disturbance.b[1]", "gains.Delta"]),
}


def timed(f, *args):
    t = time.perf_counter()
    jax.block_until_ready(f(*args))
    first = time.perf_counter() - t
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        best = min(best, time.perf_counter() - t)
    return first, best


def bench(name):
    cfg, t1, wrt = CASES[name]
    pb = problem(ROOT / cfg, "sync_energy", wrt, t_final=t1)
    v = pb.values()
    out = {"config": cfg, "t_final": t1, "wrt": wrt, "rtol": pb.settings.rtol, "solver": pb.settings.solver}
    f = metric_value(pb)
    out["solve_compile_s"], out["solve_s"] = timed(f, v)
    for mode in ("forward", "reverse"):
        g = eqx.filter_jit(value_and_gradient(pb, mode))
        c, s = timed(lambda vv: g(vv, None)[:2], v)
        out[f"{mode}_compile_s"], out[f"{mode}_s"] = c, s
        out[f"{mode}_over_solve"] = s / out["solve_s"]
    print(json.dumps({name: out}), file=sys.stderr, flush=True)
    return out


if __name__ == "__main__":
    names = sys.argv[1:] or list(CASES)
    res = {"load_average_at_start": os.getloadavg(), "cpu_affinity": sorted(os.sched_getaffinity(0))}
    for n in names:
        res[n] = bench(n)
    res["load_average_at_end"] = os.getloadavg()
    print(json.dumps(res, indent=2))
