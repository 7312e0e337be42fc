"""Where one block of a Design 1 study spends its time: the engine's block against plain
jit(vmap(solve)) solves of the same scenarios (CPU ms per scenario, median of 5).

    taskset -c 1 python benchmarks/bench_study_block.py [CONFIG] [WIDTH]

CONFIG defaults to configs/studies/design1_blackout.toml, WIDTH to 64 (the block's lanes).
Rows: the engine's block as the study runs it (shared constants compiled in, observations,
outcome accumulators and metrics); vmap(solve) of the stacked designs (every leaf traced)
with the study's output times and with the final state only; the config's own design closed
over (its fault for every lane) and the same without its fault.
"""

from __future__ import annotations

import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from formation_jax import simulate  # noqa: E402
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


if __name__ == "__main__":
    main()
