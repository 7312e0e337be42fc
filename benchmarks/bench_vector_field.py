"""The vector field alone: CPU us per scenario-evaluation, XLA flops and the HLO op census.

    PYTHONPATH=<tree> flock /tmp/bench.lock taskset -c 1 python benchmarks/bench_vector_field.py DESIGN [N] [LAYOUT ...]

DESIGN: design1 or design2 (the issue-10 benchmark problem, benchmarks/problem.py); N random
starts (default 1000); LAYOUT "lead" (scenario axis first, as vmap(solve) has it; default) or
"last" (scenario axis innermost, as simulate.solve_many has it). jit(vmap(vector_field)),
median CPU time of 20 calls. Runs against older checkouts too (PYTHONPATH=<old tree>), so a
before/after comparison is one lock hold.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, str(Path(__file__).resolve().parent))
import problem  # noqa: E402


def main():
    design = sys.argv[1] if len(sys.argv) > 1 else "design1"
    N = int(sys.argv[2]) if len(sys.argv) > 2 else 1000
    sc = problem.scenario(design)
    d = sc.design
    y0s = {k: jnp.asarray(v) for k, v in problem.starts(sc.y0, N).items()}
    t = jnp.asarray(10.0)
    for layout in sys.argv[3:] or ("lead",):
        # t is an argument (traced), as in a solve
        if layout == "last":
            xs = jax.tree_util.tree_map(lambda a: jnp.moveaxis(a, 0, -1), y0s)
            f = jax.jit(jax.vmap(d.vector_field, in_axes=(None, -1), out_axes=-1))
        else:
            xs = y0s
            f = jax.jit(jax.vmap(d.vector_field, in_axes=(None, 0)))
        comp = f.lower(t, xs).compile()
        ca = comp.cost_analysis()
        ca = ca[0] if isinstance(ca, list) else ca
        hlo = comp.as_text()
        jax.block_until_ready(f(t, xs))
        ts = []
        for _ in range(20):
            c0 = time.process_time()
            jax.block_until_ready(f(t, xs))
            ts.append(time.process_time() - c0)
        print(f"{design} {layout}: {1e6 * np.median(ts) / N:.3f} us/eval  flops {ca.get('flops', 0) / N:.0f}  "
              f"trans {ca.get('transcendentals', 0) / N:.0f}  hlo chars {len(hlo)}  fusions {hlo.count('kind=k')}  "
              f"dots {hlo.count(' dot(')} transposes {hlo.count(' transpose(')} copies {hlo.count(' copy(')} "
              f"gathers {hlo.count(' gather(')}")


if __name__ == "__main__":
    main()
