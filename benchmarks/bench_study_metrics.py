"""What a study's metrics cost: the first block (compilation + solve) and a later block
(solve only) of a Monte Carlo study, with and without the healthy twin
(`[montecarlo] compare_healthy`), and with the study summary of HEAD~ (safety only) for
comparison where given. Run on one core under the shared lock, with a fresh JAX cache:

    FORMATION_JAX_CACHE=$(mktemp -d) flock /tmp/bench.lock taskset -c 1 \
        python benchmarks/bench_study_metrics.py configs/studies/design1_blackout.toml --width 16

Prints one JSON line per variant: first_block_s, block_s, scenarios_per_s (of the later blocks).
"""

from __future__ import annotations

import argparse
import json
import time

from formation_jax.experiments.study_command import prepare
from formation_jax.experiments.runner import MonteCarloSource, compute, engine_for


def measure(config, width, blocks, healthy):
    cfg, study, base = prepare(config, n=width * blocks, overrides=[f"montecarlo.width={width}"] +
                               ([f"montecarlo.compare_healthy=true"] if healthy else []))
    # without the twin, the call of HEAD~ too (PYTHONPATH=/work/main: the safety summary alone)
    engine = engine_for(base, width, study.safety_distance, **({"healthy": True} if healthy else {}))
    times = []
    t = time.perf_counter()

    def mark(_k):
        nonlocal t
        now = time.perf_counter()
        times.append(now - t)
        t = now

    list(compute(MonteCarloSource(cfg, study), range(width * blocks), base, engine, on_block=mark))
    later = times[1:]
    return {"config": str(config), "design": base.scenario.design_name, "width": width, "healthy": healthy,
            "first_block_s": round(times[0], 2), "block_s": [round(x, 2) for x in later],
            "scenarios_per_s": round(width * len(later) / sum(later), 2) if later else None}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--blocks", type=int, default=3)
    ap.add_argument("--healthy", choices=["no", "yes", "both"], default="both")
    a = ap.parse_args()
    for h in {"no": [False], "yes": [True], "both": [False, True]}[a.healthy]:
        print(json.dumps(measure(a.config, a.width, a.blocks, h)), flush=True)
