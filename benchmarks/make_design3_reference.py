"""Reference trajectory of a Design 3 case: scipy Radau IIA at rtol = atol = 1e-10 with the exact
JAX Jacobian (the independent stiff reference of tests/test_rosenbrock.py and the benchmarks).

    taskset -c 0 python benchmarks/make_design3_reference.py --case 2 --t-final 1200
    -> benchmarks/design3_case2_radau_1200.npz (every state component, every 10 s)

Not timed (no lock needed); D3-1's file is written by bench_design3_bdf.py the same way.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent
from formation_jax.cases import load_scenario  # noqa: E402


def reference(case: int, t_final: float, tol: float = 1e-10):
    sc = load_scenario(HERE.parent / "configs" / f"design3_case{case}.toml")
    d = sc.design
    x0, unravel = ravel_pytree(jax.tree_util.tree_map(jnp.asarray, sc.y0))
    f = jax.jit(lambda t, x: ravel_pytree(d.vector_field(t, unravel(x)))[0])
    J = jax.jit(lambda t, x: jax.jacfwd(lambda z: ravel_pytree(d.vector_field(t, unravel(z)))[0])(x))
    ts = np.linspace(0.0, t_final, int(t_final) // 10 + 1)
    # the jump times (D3-2: the reconfiguration at 500 s) split the integration, as diffrax's jump_ts do
    edges = [0.0] + [float(t) for t in np.asarray(d.jump_times) if 0.0 < t < t_final] + [t_final]
    x, out = np.asarray(x0), []
    for a, b in zip(edges[:-1], edges[1:]):
        te = ts[(ts >= a) & (ts <= b)]
        sol = solve_ivp(lambda t, x: np.asarray(f(float(t), x)), (a, b), x, method="Radau", t_eval=te, rtol=tol, atol=tol,
                        jac=lambda t, x: np.asarray(J(float(t), x)))
        assert sol.status == 0, sol.message
        ys = sol.y.T if not out else sol.y.T[1:] if te[0] == a else sol.y.T
        out.append(ys)
        x = sol.y[:, -1]
    ys = jax.vmap(unravel)(jnp.asarray(np.concatenate(out)))
    return {k: np.asarray(v) for k, v in ys.items()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", type=int, default=2)
    ap.add_argument("--t-final", type=float, default=1200.0)
    a = ap.parse_args()
    t0 = time.perf_counter()
    ys = reference(a.case, a.t_final)
    path = HERE / f"design3_case{a.case}_radau_{int(a.t_final)}.npz"
    np.savez(path, **ys)
    print(f"wrote {path} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
