"""Start-up of `formation-jax run`: end to end, cold and warm, and where the time goes.

For each config, in fresh processes (pinned by the caller, e.g. `taskset -c 1`):

* `cold`  - `formation-jax run CONFIG` with an empty cache folder (FORMATION_JAX_CACHE):
            trace + export + XLA compile + solve + write;
* `warm`  - the same command again: the exported solve is deserialized and XLA's
            executable comes from the persistent cache;
* `warm, --no-plots` - the same without the figures.

Then one instrumented warm run in a fresh process splits the time into: importing
formation_jax and the case modules, building the scenario (config checks), the exported
solve (deserialize + compile-from-cache + run), the diagnostics (dataset, metrics) and
writing (NetCDF, JSON, figures).

    taskset -c 1 python benchmarks/bench_startup.py [--configs configs/design1_case1.toml ...] [--json FILE]
    python benchmarks/bench_startup.py --structures     # no solve: which configs share one exported solve

`--structures` builds every Design 1/2 thesis config and prints the key of its exported `run`
solve (aot.py: the design's pytree structure and static fields, the leaves' shapes, the solver
settings): configs with the same key share one trace, export and XLA compilation.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CHAPTER3 = [f"configs/design{d}_case{c}.toml" for d, c in ((1, 1), (1, 2), (1, 3), (2, 1), (3, 1), (3, 2))]
# every Design 1/2 thesis config (Chapter 3 cases and Chapter 4 fault cases)
DESIGN12 = sorted(str(p.relative_to(ROOT)) for p in (ROOT / "configs").glob("design[12]_*.toml"))

PHASES = r"""
import json, sys, time
t0 = time.perf_counter()
from formation_jax.cases import load_scenario
from formation_jax.pipeline import run, write_outputs
t1 = time.perf_counter()
sc = load_scenario(sys.argv[1])
t2 = time.perf_counter()
from formation_jax import aot
solved = aot.solve_and_signals(sc.design, sc.y0, sc.ts, sc.settings)
t3 = time.perf_counter()
res = run(sc)  # the same exported solve again (in-process) + dataset + metrics
t4 = time.perf_counter()
write_outputs(sc, res, sys.argv[2], plots=True)
t5 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "build": t2 - t1, "exported_solve": t3 - t2, "from_cache": solved.from_cache,
                  "solve_only": float(solved.trajectory.wall_time), "run_again": t4 - t3, "write": t5 - t4}))
"""


def timed(cmd, env):
    t = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    return dt, r.stdout


def structures(configs):
    """The exported-solve key of each config, and what separates configs of one design."""
    import equinox as eqx
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, str(ROOT))
    from formation_jax import aot
    from formation_jax.cases import load_scenario

    print("| config | key | output times | leaves | faults | path | Schedule static fields (formation, speed) |")
    print("|---|---|---|---|---|---|---|")
    for cfg in configs:
        sc = load_scenario(ROOT / cfg)
        dyn, _ = eqx.partition((sc.design, sc.y0, np.asarray(sc.ts, float)), eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(dyn)
        key = aot._key("run", treedef, [jax.numpy.asarray(x) for x in leaves], sc.settings)
        d = sc.design
        faults = ", ".join(type(f).__name__ for f in d.faults.items) or "none"
        text = str(treedef)
        import re

        paths = sorted(set(re.findall(r"CustomNode\((Ellipse|SineWave|Line|Circle|Straight)\[", text)))
        scheds = re.findall(r"Schedule\[\(Missing, (\d+)\)\]", text)
        print(f"| {cfg} | {key[:8]} | {len(sc.ts)} | {len(leaves)} | {faults} | {', '.join(paths)} | {', '.join(scheds)} |")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--configs", nargs="+", default=DESIGN12)
    ap.add_argument("--json", default=str(HERE / "results_startup.json"))
    ap.add_argument("--structures", action="store_true", help="only print which configs share an exported solve")
    args = ap.parse_args()
    if args.structures:
        return structures(args.configs)
    rows = []
    for cfg in args.configs:
        with tempfile.TemporaryDirectory() as tmp:
            env = dict(os.environ, FORMATION_JAX_CACHE=str(Path(tmp) / "cache"), PYTHONPATH=str(ROOT))
            run = [sys.executable, "-m", "formation_jax.cli", "run", str(ROOT / cfg), "--quiet", "--out"]
            cold, _ = timed(run + [str(Path(tmp) / "a")], env)
            warm, _ = timed(run + [str(Path(tmp) / "b")], env)
            warm_np, _ = timed(run + [str(Path(tmp) / "c"), "--no-plots"], env)
            _, out = timed([sys.executable, "-c", PHASES, str(ROOT / cfg), str(Path(tmp) / "d")], env)
            ph = json.loads(out.strip().splitlines()[-1])
        row = {"config": cfg, "cold_s": cold, "warm_s": warm, "warm_no_plots_s": warm_np, **ph}
        rows.append(row)
        print(f"{cfg}: cold {cold:.1f} s, warm {warm:.1f} s, warm --no-plots {warm_np:.1f} s | import {ph['import']:.2f}"
              f" build {ph['build']:.2f} exported solve {ph['exported_solve']:.2f} (solve {ph['solve_only']:.2f},"
              f" cache hit {ph['from_cache']}) write {ph['write']:.2f}", flush=True)
    print("\n| config | cold [s] | warm [s] | warm, --no-plots [s] | import | build | exported solve (of it: solve) | write (figures incl.) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['config']} | {r['cold_s']:.1f} | {r['warm_s']:.1f} | {r['warm_no_plots_s']:.1f} | {r['import']:.2f} |"
              f" {r['build']:.2f} | {r['exported_solve']:.2f} ({r['solve_only']:.2f}) | {r['write']:.2f} |")
    Path(args.json).write_text(json.dumps({"rows": rows, "load_average": os.getloadavg()}, indent=1) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
