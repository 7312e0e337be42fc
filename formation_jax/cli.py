"""The `formation-jax` command.

    formation-jax run CONFIG --out DIR      one case -> DIR/trajectory.nc, metrics.json, *.png
    formation-jax reproduce --out DIR       every thesis case in configs/ + DIR/summary.md
    formation-jax validate CONFIG...        check configs only
    formation-jax stiffness CONFIG          eigenvalues of the closed-loop Jacobian along the run
    formation-jax sensitivity CONFIG ...    gradients/elasticities of an outcome metric (sensitivity_cli.py)
    formation-jax tune CONFIG ...           gradient-based tuning over a batch (sensitivity_cli.py)

Exit codes: 0 success, 1 a solve failed, 2 bad input (one sentence, no traceback,
nothing written).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def _enable_cache():
    import jax

    cache = os.environ.get("FORMATION_JAX_CACHE", str(Path.home() / ".cache" / "formation_jax" / "jax"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def default_configs_dir() -> Path:
    here = Path(__file__).resolve().parent.parent / "configs"
    return here if here.is_dir() else Path("configs")


def _err(msg):
    print(f"formation-jax: error: {msg}", file=sys.stderr)


def cmd_validate(args):
    from .cases import load_scenario

    for c in args.configs:
        sc = load_scenario(c)
        print(f"{c}: ok ({sc.design_name}, case {sc.case}, {len(sc.ts)} output times, solver {sc.settings.solver})")
    return EXIT_OK


def cmd_run(args):
    from .cases import load_scenario
    from .pipeline import run, write_outputs

    sc = load_scenario(args.config)
    _enable_cache()
    print(f"{sc.case}: {sc.title} [{sc.design_name}, {sc.settings.solver}] t = {sc.ts[0]:g}..{sc.ts[-1]:g} s")
    res = run(sc, progress=not args.quiet)
    files = write_outputs(sc, res, args.out, plots=not args.no_plots)
    s = res.metrics["solver"]
    print(f"{sc.case}: {s['steps']} steps ({s['rejected_steps']} rejected), {s['wall_time_s']:.2f} s wall (incl. compile)")
    print(f"wrote {args.out}/trajectory.nc, metrics.json" + (f" and {len(files)} figures" if files else ""))
    return EXIT_OK


def cmd_reproduce(args):
    from .cases import load_scenario
    from .pipeline import run, write_outputs
    from .summary import write_summary

    cdir = Path(args.configs) if args.configs else default_configs_dir()
    configs = sorted(cdir.glob("*.toml"))
    if args.only:
        configs = [c for c in configs if any(o in c.stem for o in args.only)]
    if not configs:
        raise FileNotFoundError(f"no *.toml configs found in {cdir}")
    scenarios = [(c, load_scenario(c)) for c in configs]  # validate all before running any
    _enable_cache()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    for c, sc in scenarios:
        t0 = time.perf_counter()
        print(f"[{sc.case}] {sc.title} ({c.name}, {sc.settings.solver}) ...", flush=True)
        res = run(sc, progress=not args.quiet, check=False)
        ok = bool(res.metrics["solver"]["success"])
        write_outputs(sc, res, out / c.stem, plots=True)
        entries.append((c.stem, sc, res.metrics))
        s = res.metrics["solver"]
        print(
            f"[{sc.case}] {'ok' if ok else 'SOLVE FAILED'}: {s['steps']} steps, {s['rejected_steps']} rejected, "
            f"{time.perf_counter() - t0:.1f} s (solve {s['wall_time_s']:.1f} s incl. compile)",
            flush=True,
        )
    path = write_summary(entries, out / "summary.md")
    print(f"wrote {path}")
    return EXIT_OK if all(e[2]["solver"]["success"] for e in entries) else EXIT_FAILED


def cmd_stiffness(args):
    from .cases import load_scenario
    from .experiments.stiffness import format_report, stiffness_report

    sc = load_scenario(args.config)
    _enable_cache()
    rep = stiffness_report(sc, n_times=args.samples)
    print(format_report(rep))
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=2, default=float))
    return EXIT_OK


def build_parser():
    p = argparse.ArgumentParser(prog="formation-jax", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="simulate one config")
    r.add_argument("config")
    r.add_argument("--out", required=True, help="output folder (replaced atomically)")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(fn=cmd_run)
    rp = sub.add_parser("reproduce", help="run every thesis case into figures and a summary table")
    rp.add_argument("--out", required=True)
    rp.add_argument("--configs", help="folder of configs (default: the repository's configs/)")
    rp.add_argument("--only", nargs="*", help="run only configs whose name contains one of these")
    rp.add_argument("--quiet", action="store_true")
    rp.set_defaults(fn=cmd_reproduce)
    v = sub.add_parser("validate", help="check configs without running them")
    v.add_argument("configs", nargs="+")
    v.set_defaults(fn=cmd_validate)
    s = sub.add_parser("stiffness", help="closed-loop Jacobian eigenvalues along the trajectory")
    s.add_argument("config")
    s.add_argument("--samples", type=int, default=12)
    s.add_argument("--json", help="also write the report as JSON")
    s.set_defaults(fn=cmd_stiffness)
    from .sensitivity_cli import add_parsers as add_sensitivity_parsers

    add_sensitivity_parsers(sub)
    return p


def main(argv=None):
    from .config import ConfigError
    from .pipeline import SolveFailed

    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except ConfigError as e:
        _err(str(e))
        return EXIT_BAD_INPUT
    except FileNotFoundError as e:
        _err(str(e))
        return EXIT_BAD_INPUT
    except SolveFailed as e:
        _err(str(e))
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
