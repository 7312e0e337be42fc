"""Where one block of a Design 1 study spends its time: the engine's block against plain
jit(vmap(solve)) solves of the same scenarios (CPU ms per scenario, median of 5).

    taskset -c 1 python benchmarks/bench_study_block.py [CONFIG] [WIDTH]

CONFIG defaults to configs/studies/design1_blackout.toml, WIDTH to 64 (the block's lanes).
Rows: the engine's block as the study runs it (shared constants compiled in, observations,
outcome accumulators and metrics); vmap(solve) of the stacked designs (every leaf traced)
with the study's output times and with the final state only; the config's own design closed
over (its fault for every lane) and the same without its fault. Then the config's design
closed over with the study's varying design leaves (the fault's start and mask, the
potential's a) traced per lane, built up one cost at a time: the same values in every lane
(no lane waits for another) or the block's own (the lanes wait for the slowest); final state
only, the 1001 output times saved, the summary (observations, outcome accumulators, safety
metrics), the per-design report metrics; and the evaluation at the output times alone.
"""

from __future__ import annotations

import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from formation_jax import closed_loop, simulate  # noqa: E402
from formation_jax.experiments import batch  # noqa: E402
from formation_jax.experiments.runner import MonteCarloSource, build_block, engine_for  # noqa: E402
from formation_jax.experiments.study_command import prepare  # noqa: E402
from formation_jax.faults import NoFaults  # noqa: E402


def timed(name, fn, k, reps=5):
    jax.block_until_ready(fn())
    cs = []
    for _ in range(reps):
        c0 = time.process_time()
        jax.block_until_ready(fn())
        cs.append(time.process_time() - c0)
    print(f"{name}: {1e3 * np.median(cs) / k:.2f} ms per scenario", flush=True)


def steps(f, ys):
    o = f(ys)
    return f"{float(jnp.mean(o.num_steps)):.0f} ({int(jnp.max(o.num_steps))})"


def main():
    config = sys.argv[1] if len(sys.argv) > 1 else "configs/studies/design1_blackout.toml"
    k = int(sys.argv[2]) if len(sys.argv) > 2 else 64
    cfg, study, base = prepare(config, k)
    static, arrays, y, _, _ = build_block(MonteCarloSource(cfg, study), range(k), base)
    sc = base.scenario
    eng = engine_for(base, k, study.safety_distance)
    timed("the engine's block", lambda: eng.solve(static, batch.combine, arrays, y), k)
    designs = jax.vmap(lambda a: batch.combine(static, a))(jax.tree_util.tree_map(jnp.asarray, arrays))
    ys = jax.tree_util.tree_map(jnp.asarray, y)
    final = jnp.array([0.0, float(sc.ts[-1])])
    for label, ts in (("output times", jnp.asarray(sc.ts)), ("final state only", final)):
        f = jax.jit(jax.vmap(lambda d, y0, ts=ts: simulate.solve(d, y0, ts, sc.settings).ys["eta"][-1]))
        timed(f"vmap(solve), stacked designs, {label}", lambda f=f: f(designs, ys), k)
    g = jax.jit(jax.vmap(lambda d, y0: simulate.solve(d, y0, final, sc.settings)))
    print("  steps mean (max):", steps(lambda y_: g(designs, y_), ys))
    for label, d in (("its fault", sc.design), ("without faults", eqx.tree_at(lambda d: d.faults, sc.design, NoFaults()))):
        f = jax.jit(jax.vmap(lambda y0, d=d: simulate.solve(d, y0, final, sc.settings)))
        timed(f"vmap(solve), the config's design closed over, {label}, final state only",
              lambda f=f: f(ys).ys["eta"][-1], k)
        print("  steps mean (max):", steps(f, ys))
    decompose(sc, arrays, ys, k, final)


def decompose(sc, arrays, ys, k, final):
    d0 = sc.design
    at = {".faults.items[0].start": lambda d: d.faults.items[0].start,
          ".faults.items[0].mask": lambda d: d.faults.items[0].mask, ".potential.a": lambda d: d.potential.a}
    own = {jax.tree_util.keystr(p): jnp.asarray(x) for p, x in jax.tree_util.tree_flatten_with_path(arrays)[0]}
    names = [n for n in at if n in own]
    same = [jnp.broadcast_to(jnp.asarray(at[n](d0)), own[n].shape) for n in names]
    block = [own[n] for n in names]

    def design(v):
        d = d0
        for n, x in zip(names, v):
            d = eqx.tree_at(at[n], d, x)
        return d

    kinds = {
        "final state only": lambda d, y0: simulate.solve(d, y0, final, sc.settings).ys["eta"][-1],
        "output times saved": lambda d, y0: simulate.solve(d, y0, sc.ts, sc.settings).ys["eta"][-1],
        "summary": lambda d, y0: simulate.solve_summary(d, y0, sc.ts, sc.settings, 20.0, 0.1),
        "summary and report": lambda d, y0: simulate.solve_summary(d, y0, sc.ts, sc.settings, 20.0, 0.1,
                                                                   report=(sc.design_name, dict(sc.options))),
    }
    print(f"the config's design closed over, {', '.join(names)} traced:")
    for kind, fn in kinds.items():
        f = jax.jit(jax.vmap(lambda y0, *v, fn=fn: fn(design(v), y0)))
        for label, vals in (("the same values in every lane", same), ("the block's own values", block)):
            timed(f"  {kind}, {label}", lambda f=f, vals=vals: f(ys, *vals), k)
    tr = jax.jit(jax.vmap(lambda y0: simulate.solve(d0, y0, sc.ts, sc.settings).ys))(ys)
    g = jax.jit(jax.vmap(lambda xs: closed_loop.evaluate_and_observe_at(d0, sc.ts, xs)[1]))
    timed("  the Observations at the output times alone", lambda: g(tr), k)


if __name__ == "__main__":
    main()
