"""Benchmark: what one Rodas5P step of D3-1 costs, piece by piece (issue 17).

Every piece runs N times inside one jitted `lax.fori_loop` (as inside diffrax's loop: no
dispatch per call); reported is the CPU time per call (time.process_time, median of the
rounds), at the D3-1 state at t = 100 s (configs/design3_case1.toml; --case 2: D3-2's,
configs/design3_case2.toml, with the heading filter (3.188)):

  f              the closed loop's right-hand side (flat state)
  J jacfwd       df/d(y, t) by jax.jacfwd (26 tangents)
  J innermost    the same by scenario_axis.jacfwd (the tangents innermost), what
                 solvers/rosenbrock.py forms
  J jacrev       the same by reverse mode (25 cotangents)
  J w/o omega    jacfwd over the 23 columns other than omega_zeta's (whose columns are
                 constant: omega_zeta enters the loop linearly) -- what exploiting that
                 structure could save at most
  LU + 8 solves  lu_factor of a 25 x 25 matrix and 8 dependent lu_solves (the stages)
  inv + 8 matvec the same with an explicit inverse
  step           one Rosenbrock(RODAS5P).step (stages in a fori_loop, as shipped); step - J
                 jacfwd is the rest: 7 more evaluations of f, the LU, the stages, dense output

    flock /tmp/bench.lock taskset -c 1 python benchmarks/bench_design3_step.py [--n 200] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

jax.config.update("jax_enable_x64", True)
from pathlib import Path  # noqa: E402

from formation_jax import scenario_axis  # noqa: E402
from formation_jax.cases import load_scenario  # noqa: E402
from formation_jax.simulate import simulate  # noqa: E402
from formation_jax.solvers import RODAS5P, Rosenbrock  # noqa: E402

HERE = Path(__file__).resolve().parent


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", default=None)
    ap.add_argument("--case", type=int, default=1, help="1: D3-1, 2: D3-2")
    a = ap.parse_args()
    sc = load_scenario(HERE.parent / "configs" / f"design3_case{a.case}.toml")
    d = sc.design
    tr = simulate(d, sc.y0, jnp.linspace(0.0, 100.0, 11), sc.settings)
    y = jax.tree_util.tree_map(lambda v: v[-1], tr.ys)
    x, unravel = ravel_pytree(y)
    t = jnp.asarray(100.0)
    z0 = jnp.concatenate([x, t[None]])
    n = x.size

    def f(z):
        return ravel_pytree(d.vector_field(z[-1], unravel(z[:-1])))[0]

    om = [i for i, lab in enumerate(_labels(y)) if lab.startswith("omega_zeta")]
    keep = np.array([i for i in range(n + 1) if i not in om])

    def j_partial(z):
        return jax.jacfwd(lambda w: f(z.at[keep].set(w)))(z[keep])

    A0 = jnp.eye(n) / 0.2 - jax.jacfwd(f)(z0)[:, :n]
    B0 = jnp.asarray(np.random.default_rng(1).normal(size=(8, n)))

    def lu8(z):
        lu = jax.scipy.linalg.lu_factor(A0 + z[0] * 1e-12)
        k = B0[0]
        for i in range(8):
            k = jax.scipy.linalg.lu_solve(lu, B0[i] + 1e-3 * k)
        return k

    def inv8(z):
        wi = jnp.linalg.inv(A0 + z[0] * 1e-12)
        k = B0[0]
        for i in range(8):
            k = wi @ (B0[i] + 1e-3 * k)
        return k

    term = diffrax.ODETerm(d.vector_field)
    solver = Rosenbrock(RODAS5P)

    def step(z):
        return ravel_pytree(solver.step(term, z[-1], z[-1] + 1.0, unravel(z[:-1]), None, None, False)[0])[0]

    def j_innermost(z):
        return scenario_axis.jacfwd(f)(z)[0]

    pieces = {"f": f, "J jacfwd": jax.jacfwd(f), "J innermost": j_innermost, "J jacrev": jax.jacrev(f),
              "J w/o omega": j_partial, "LU + 8 solves": lu8, "inv + 8 matvec": inv8, "step": step}
    N = a.n

    def looped(g):
        def loop(z):
            return jax.lax.fori_loop(0, N, lambda i, c: c + 1e-12 * jnp.sum(g(z + c * 1e-12 + i * 1e-9)),
                                     jnp.zeros(()))
        return jax.jit(loop)

    comp = {}
    for k, g in pieces.items():
        comp[k] = looped(g)
        c0 = time.perf_counter()
        jax.block_until_ready(comp[k](z0))
        print(f"compiled {k}: {time.perf_counter() - c0:.1f} s", flush=True)
    cpu = {k: [] for k in pieces}
    load0 = os.getloadavg()[0]
    for _ in range(a.rounds):
        for k, g in comp.items():
            c0 = time.process_time()
            jax.block_until_ready(g(z0))
            cpu[k].append((time.process_time() - c0) / N * 1e6)
    print(f"\n| piece (D3-{a.case} at t = 100 s) | CPU us per call (median of {a.rounds} rounds of {N}) | min |")
    print("|---|---|---|")
    rows = {}
    for k, v in cpu.items():
        rows[k] = {"median_us": float(np.median(v)), "min_us": float(np.min(v))}
        print(f"| {k} | {np.median(v):.0f} | {np.min(v):.0f} |")
    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load": [load0, os.getloadavg()[0]]}
    print(f"load average {load0:.1f} at start, {os.getloadavg()[0]:.1f} at end")
    if a.json:
        Path(a.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")


def _labels(y):
    """One label per entry of the flat state (ravel_pytree order: sorted keys)."""
    out = []
    for k in sorted(y):
        out += [f"{k}{i}" for i in range(int(np.size(y[k])))]
    return out


if __name__ == "__main__":
    main()
