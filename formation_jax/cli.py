"""The `formation-jax` command.

    formation-jax run CONFIG --out DIR      one case -> DIR/trajectory.nc, metrics.json, config.toml, *.png
    formation-jax reproduce --out DIR       every thesis case in configs/ + DIR/summary.md
    formation-jax validate CONFIG...        check configs only
    formation-jax show CONFIG               the merged, validated config with its defaults, as TOML
    formation-jax plot RUN_DIR              redraw a run's figures from its trajectory.nc (no solve)
    formation-jax compare RUN_A RUN_B ...   overlay runs and tabulate their metrics
    formation-jax stiffness CONFIG          eigenvalues of the closed-loop Jacobian along the run
    formation-jax animate RUN_DIR           RUN_DIR/animation.gif (+ .mp4 where ffmpeg exists)
    formation-jax montecarlo CONFIG --n N --out DIR          a Monte Carlo study ([montecarlo] section)
    formation-jax sweep CONFIG --grid PATH=LO:HI:N --out DIR  a grid of config values in one batch
    formation-jax sensitivity CONFIG ...    gradients/elasticities of an outcome metric (sensitivity_cli.py)
    formation-jax tune CONFIG ...           gradient-based tuning over a batch (sensitivity_cli.py)

Every command that reads a config takes `--set key.path=value` (repeatable), checked
like the file. Exit codes: 0 success, 1 a solve failed, 2 bad input (one sentence,
no traceback, nothing written).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

SET_HELP = (
    "override one config value, e.g. gains.potential.a=4000, 'initial.eta=[[0,0,0],[10,0,0],[20,0,0]]', "
    "simulation.solver=Dopri5 or gains.K_d[1,1]=2e4 (indices 1-based; the value is read as TOML, else as a string); repeatable"
)


PROGRESS_HELP = (
    "draw a progress bar during each solve; the bar is a host callback, so such a solve is traced "
    "and compiled afresh instead of coming from the exported-solve cache (formation_jax.aot)"
)


def default_configs_dir() -> Path:
    here = Path(__file__).resolve().parent.parent / "configs"
    return here if here.is_dir() else Path("configs")


def _err(msg):
    print(f"formation-jax: error: {msg}", file=sys.stderr)


def cmd_validate(args):
    from .cases import load_scenario

    from .config import load_config

    for c in args.configs:
        sc = load_scenario(c, args.set)
        extra = ""
        if "montecarlo" in load_config(c, args.set)[0]:
            from .experiments.montecarlo_study import prepare

            _, study, _ = prepare(c, overrides=args.set)
            extra = f"; [montecarlo]: {len(study.items)} varied values, n = {study.n}"
        print(f"{c}: ok ({sc.design_name}, case {sc.case}, {len(sc.ts)} output times, solver {sc.settings.solver}{extra})")
    return EXIT_OK


def cmd_show(args):
    from .cases import resolved_config
    from .config import dump_toml, load_config

    cfg, _ = load_config(args.config, args.set)
    sys.stdout.write(dump_toml(resolved_config(cfg)))
    return EXIT_OK


def _say(args):
    """print, or nothing with --quiet."""
    return (lambda *a, **k: None) if getattr(args, "quiet", False) else print


def cmd_run(args):
    from .cases import load_scenario
    from .pipeline import run, write_outputs

    sc = load_scenario(args.config, args.set)
    say = _say(args)
    say(f"{sc.case}: {sc.title} [{sc.design_name}, {sc.settings.solver}] t = {sc.ts[0]:g}..{sc.ts[-1]:g} s")
    res = run(sc, progress=args.progress)
    files = write_outputs(sc, res, args.out, plots=not args.no_plots)
    s = res.metrics["solver"]
    say(f"{sc.case}: {s['steps']} steps ({s['rejected_steps']} rejected), {s['wall_time_s']:.2f} s wall (incl. compile)")
    say(f"wrote {args.out}/trajectory.nc, metrics.json, config.toml" + (f" and {len(files)} figures" if files else ""))
    if getattr(args, "animate", False):
        _animate(args.out)
    return EXIT_OK


def _animate(run_dir, out=None, fps=10, stride=None):
    from .animation import animate

    for f in animate(run_dir, out=out, fps=fps, stride=stride):
        print(f"wrote {f}")


def cmd_animate(args):
    _animate(args.run_dir, args.out, args.fps, args.stride)
    return EXIT_OK


def add_animate_parsers(sub, run_parser):
    """`animate RUN_DIR` and `run --animate` (kept in one place)."""
    run_parser.add_argument("--animate", action="store_true", help="also write animation.gif (+ .mp4) into --out")
    a = sub.add_parser("animate", help="GIF (and MP4 where ffmpeg exists) of a run folder")
    a.add_argument("run_dir", help="a folder written by `formation-jax run`")
    a.add_argument("--out", help="GIF file (default RUN_DIR/animation.gif); the MP4 goes beside it")
    a.add_argument("--fps", type=int, default=10, help="frames per second (default 10)")
    a.add_argument("--stride", type=int, help="draw every K-th saved time (default: at most 200 frames)")
    a.set_defaults(fn=cmd_animate)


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
    scenarios = [(c, load_scenario(c, args.set)) for c in configs]  # validate all before running any
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    for c, sc in scenarios:
        t0 = time.perf_counter()
        print(f"[{sc.case}] {sc.title} ({c.name}, {sc.settings.solver}) ...", flush=True)
        res = run(sc, progress=args.progress, check=False)
        ok = bool(res.metrics["solver"]["success"])
        files = write_outputs(sc, res, out / c.stem, plots=True)
        entries.append((out / c.stem, sc, res.metrics, files))
        s = res.metrics["solver"]
        print(
            f"[{sc.case}] {'ok' if ok else 'SOLVE FAILED'}: {s['steps']} steps, {s['rejected_steps']} rejected, "
            f"{time.perf_counter() - t0:.1f} s (solve {s['wall_time_s']:.1f} s incl. compile)",
            flush=True,
        )
    path = write_summary(entries, out / "summary.md")
    print(f"wrote {path}")
    return EXIT_OK if all(e[2]["solver"]["success"] for e in entries) else EXIT_FAILED


def cmd_plot(args):
    from .run_folder import read_run, redraw_figures

    files = redraw_figures(read_run(args.run_dir), only=args.only, out=args.out)
    print(f"wrote {len(files)} figures: " + ", ".join(files))
    return EXIT_OK


def cmd_compare(args):
    from .compare import write_comparison
    from .run_folder import read_run

    files = write_comparison([read_run(d) for d in args.runs], args.out)
    md = next(f for f in files if f.endswith("compare.md"))
    print(Path(md).read_text().split("\n![")[0].rstrip())
    print(f"\nwrote {md} and {len(files) - 1} figures")
    return EXIT_OK


def cmd_stiffness(args):
    from .cases import load_scenario
    from .experiments.stiffness import format_report, stiffness_report

    sc = load_scenario(args.config, args.set)
    rep = stiffness_report(sc, n_times=args.samples)
    print(format_report(rep))
    if args.json:
        Path(args.json).write_text(json.dumps(rep, indent=2, default=float))
    return EXIT_OK


def cmd_montecarlo(args):
    import numpy as np

    from .experiments.montecarlo_study import montecarlo

    out = Path(args.out)
    ds = montecarlo(args.config, args.n, out, chunk=args.chunk, seed=args.seed, overrides=args.set,
                    progress=not args.quiet, worst=args.worst, worst_metric=args.worst_metric, report=not args.no_report)
    if ds is None:  # another process of a multi-process run: process 0 writes the outputs
        return EXIT_OK
    n, ok = ds.sizes["scenario"], int(ds["success"].values.sum())
    k = int(np.nansum(ds["collision"].values > 0.5))
    print(f"{n} scenarios, {ok} solved, {n - ok} failed; {k} of {ok} collide (safety distance {ds.attrs['safety_distance']:g} m)")
    print(f"wrote {out}/scenarios.csv, scenarios.nc" + ("" if args.no_report else ", report.md") + " and the worst runs in worst/")
    return EXIT_OK


def cmd_sweep(args):
    from .experiments.sweep import sweep

    ds = sweep(args.config, args.grid, args.out, metric=args.metric, overrides=args.set, progress=not args.quiet)
    n, ok = ds.sizes["scenario"], int(ds["success"].values.sum())
    print(f"{n} grid points, {ok} solved, {n - ok} failed")
    print(f"wrote {args.out}/sweep.csv, sweep.nc and sweep_{args.metric}.png")
    return EXIT_OK


def add_set_argument(parser):
    """The `--set key.path=value` option (repeatable) of every command that reads a config."""
    parser.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE", help=SET_HELP)


def _sub(sub, name, help, example):
    return sub.add_parser(
        name, help=help, description=help[0].upper() + help[1:] + ".", epilog=f"example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def build_parser():
    p = argparse.ArgumentParser(
        prog="formation-jax",
        description=__doc__,
        epilog="`formation-jax COMMAND --help` describes each command.\n\n"
        "example:\n  formation-jax run configs/design1_case1.toml --set gains.potential.a=4000 --out runs/a4000",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    r = _sub(sub, "run", "simulate one config", "formation-jax run configs/design1_case1.toml --set simulation.t_final=200 --out runs/d1c1")
    r.add_argument("config")
    r.add_argument("--out", required=True, help="output folder (replaced atomically)")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--quiet", action="store_true", help="print less")
    r.add_argument("--progress", action="store_true", help=PROGRESS_HELP)
    add_set_argument(r)
    r.set_defaults(fn=cmd_run)
    rp = _sub(sub, "reproduce", "run every thesis case into figures and a summary report", "formation-jax reproduce --only design1 --out runs/thesis")
    rp.add_argument("--out", required=True)
    rp.add_argument("--configs", help="folder of configs (default: the repository's configs/)")
    rp.add_argument("--only", nargs="*", help="run only configs whose name contains one of these")
    rp.add_argument("--quiet", action="store_true", help="print less")
    rp.add_argument("--progress", action="store_true", help=PROGRESS_HELP)
    add_set_argument(rp)
    rp.set_defaults(fn=cmd_reproduce)
    v = _sub(sub, "validate", "check configs without running them", "formation-jax validate configs/*.toml")
    v.add_argument("configs", nargs="+")
    add_set_argument(v)
    v.set_defaults(fn=cmd_validate)
    sh = _sub(sub, "show", "print the merged, validated config with its defaults filled in, as TOML",
              "formation-jax show configs/design1_case1.toml --set gains.potential.a=4000 > a4000.toml")
    sh.add_argument("config")
    add_set_argument(sh)
    sh.set_defaults(fn=cmd_show)
    pl = _sub(sub, "plot", "redraw a run folder's figures from its trajectory.nc (no solve)",
              "formation-jax plot runs/d1c1 --only north_east")
    pl.add_argument("run_dir", metavar="RUN_DIR")
    pl.add_argument("--only", action="append", metavar="NAME", help="only this figure, e.g. north_east (repeatable)")
    pl.add_argument("--out", help="write the figures here instead of into RUN_DIR")
    pl.set_defaults(fn=cmd_plot)
    c = _sub(sub, "compare", "overlay runs of one design (paths, error norms, speeds) and tabulate their metrics",
             "formation-jax compare runs/thesis/design1_case1 runs/a4000 --out runs/cmp")
    c.add_argument("runs", nargs="+", metavar="RUN_DIR")
    c.add_argument("--out", required=True, help="folder for compare.md and the figures (replaced atomically)")
    c.set_defaults(fn=cmd_compare)
    s = _sub(sub, "stiffness", "closed-loop Jacobian eigenvalues along the trajectory", "formation-jax stiffness configs/design3_case1.toml --samples 6")
    s.add_argument("config")
    s.add_argument("--samples", type=int, default=12)
    s.add_argument("--json", help="also write the report as JSON")
    add_set_argument(s)
    s.set_defaults(fn=cmd_stiffness)
    m = _sub(sub, "montecarlo", "a Monte Carlo study declared by the config's [montecarlo] section (docs/montecarlo.md)",
             "formation-jax montecarlo configs/studies/design1_blackout.toml --n 1000 --out runs/mc1")
    m.add_argument("config")
    m.add_argument("--n", type=int, help="number of scenarios (default: montecarlo.n)")
    m.add_argument("--out", required=True, help="study folder; rerun the same command after an interruption to finish it")
    m.add_argument("--chunk", type=int, help="scenarios per chunk file (default: montecarlo.chunk or 64)")
    m.add_argument("--seed", type=int, help="override montecarlo.seed")
    m.add_argument("--worst", type=int, help="K: re-run and keep the K worst scenarios (default: montecarlo.worst)")
    m.add_argument("--worst-metric", help="the metric that ranks the worst scenarios (default: montecarlo.worst_metric)")
    m.add_argument("--no-report", action="store_true")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    add_set_argument(m)
    m.set_defaults(fn=cmd_montecarlo)
    w = _sub(sub, "sweep", "a grid of config values solved as one vmapped batch",
             "formation-jax sweep configs/design1_case1.toml --grid gains.potential.a=1000:6000:6 "
             "--grid 'gains.K_d[1,1]=2e4:8e4:4' --out runs/sw1 --metric min_distance")
    w.add_argument("config")
    w.add_argument("--grid", action="append", required=True, metavar="PATH=LO:HI:N", help="an axis of the grid (repeatable); or PATH=v1,v2,...")
    w.add_argument("--out", required=True)
    w.add_argument("--metric", default="min_distance", help="the metric of the plot (default min_distance)")
    w.add_argument("--quiet", action="store_true")
    add_set_argument(w)
    w.set_defaults(fn=cmd_sweep)
    add_animate_parsers(sub, r)
    from .sensitivity_cli import add_parsers as add_sensitivity_parsers

    add_sensitivity_parsers(sub)
    return p


def main(argv=None):
    from .config import ConfigError
    from .experiments.distributed import ProcessLost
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
    except (SolveFailed, ProcessLost) as e:
        _err(str(e))
        return EXIT_FAILED
    except KeyboardInterrupt:
        _err("interrupted; the finished chunks are kept: run the same command again to continue")
        return 130


if __name__ == "__main__":
    sys.exit(main())
