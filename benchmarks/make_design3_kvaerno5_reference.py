"""The Kvaerno5 reference of D3-1: the config run through `pipeline.run` with Kvaerno5 + Newton
at rtol = atol = 1e-10 (Newton tolerances 1e-6), saved every 1 s over its 1200 s, and the
metrics of that run (the thesis-criteria rows of the summary come from them).

    taskset -c 0 python benchmarks/make_design3_kvaerno5_reference.py
    -> benchmarks/design3_case1_kvaerno5_1e10.npz  (every state component at every output time)
       benchmarks/design3_case1_kvaerno5_1e10.json (the run's metrics.json)

It takes ~1.5 minutes (19984 steps, 314 rejected, on one core). tests/test_rosenbrock.py compares the configs'
Rodas5P run with these files in the default suite, and recomputes them in the heavy tier
(`bash scripts/test.sh -m heavy`), where the recomputation must equal the stored files to the
tolerance. Not timed (no lock needed).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
HERE = Path(__file__).resolve().parent
CONFIG = HERE.parent / "configs" / "design3_case1.toml"
NPZ, JSON = HERE / "design3_case1_kvaerno5_1e10.npz", HERE / "design3_case1_kvaerno5_1e10.json"
# the reference settings, as --set overrides of the config
SETTINGS = ("simulation.solver=Kvaerno5", 'simulation.root_finder="Newton"', "simulation.rtol=1e-10",
            "simulation.atol=1e-10", "simulation.newton_rtol=1e-6", "simulation.newton_atol=1e-6",
            "simulation.max_steps=1000000")


def reference():
    """(scenario, {state: array (T, ...)}, metrics dict) of the reference run."""
    from formation_jax.cases import load_scenario
    from formation_jax.pipeline import run

    sc = load_scenario(CONFIG, SETTINGS)
    res = run(sc)
    ys = {k: np.asarray(v) for k, v in res.trajectory.ys.items()}
    return sc, ys, json.loads(json.dumps(res.metrics))


def main():
    t0 = time.perf_counter()
    print("solving D3-1 with Kvaerno5 at 1e-10 (about 1.5 minutes) ...", flush=True)
    _, ys, metrics = reference()
    np.savez_compressed(NPZ, **ys)
    JSON.write_text(json.dumps(metrics, indent=1, sort_keys=True) + "\n")
    print(f"wrote {NPZ.name} and {JSON.name} ({time.perf_counter() - t0:.0f} s; "
          f"{metrics['solver']['steps']} steps, {metrics['solver']['rejected_steps']} rejected)")


if __name__ == "__main__":
    main()
