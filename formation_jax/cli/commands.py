"""The commands that run, show, plot, compare, animate and study configs. Each imports
the library parts it needs when it runs (the parser imports this module for --help).
Every output goes through formation_jax.outputs (the output-folder rule, --overwrite)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from .exits import EXIT_FAILED, EXIT_OK
from ..feedback import DESIGN_NAMES as DESIGN_TITLES
from ..feedback import Feedback


def default_configs_dir() -> Path:
    here = Path(__file__).resolve().parent.parent.parent / "configs"
    return here if here.is_dir() else Path("configs")


def _say(args):
    """print, or nothing with --quiet."""
    return (lambda *a, **k: None) if args.quiet else print


def config_files(paths) -> list[Path]:
    """The configs named on the command line; a folder stands for its *.toml files."""
    from ..config import ConfigError

    out = []
    for c in map(Path, paths):
        if c.is_dir():
            found = sorted(c.glob("*.toml"))
            if not found:
                raise ConfigError(f"{c} is a folder with no *.toml configs; name config files or a folder holding them")
            out.extend(found)
        else:
            out.append(c)
    return out


def cmd_validate(args):
    from ..cases import load_scenario
    from ..config import load_config

    for c in config_files(args.configs):
        sc = load_scenario(c, args.set)
        extra = ""
        if "montecarlo" in load_config(c, args.set)[0]:
            from ..experiments.study_command import prepare

            _, study, _ = prepare(c, overrides=args.set)
            extra = f"; [montecarlo]: {len(study.items)} varied values, n = {study.n}"
            if study.rare is not None:
                extra += f", rare event {study.rare.text}"
        print(f"{c}: ok ({sc.design_name}, case {sc.case}, {len(sc.ts)} output times, solver {sc.settings.solver}{extra})")
    return EXIT_OK


def cmd_show(args):
    from ..cases import resolved_config
    from ..config import dump_toml, load_config

    cfg, _ = load_config(args.config, args.set)
    sys.stdout.write(dump_toml(resolved_config(cfg)))
    return EXIT_OK


def solve_and_write(sc, out, feedback: Feedback, *, progress=False, check=True, plots=True, command="run",
                    overwrite=False):
    """pipeline.run then pipeline.write_outputs, with phase lines; returns (result, figure files)."""
    from ..pipeline import run, write_outputs
    from ..plotting import on_save

    design = DESIGN_TITLES.get(sc.design_name, sc.design_name)
    with feedback.phase(f"solving {sc.case} ({design}; a structure not solved before is compiled first, 10-60 s)"):
        res = run(sc, progress=progress, check=check)
    written = []
    with feedback.phase("writing trajectory.nc, metrics.json, config.toml" + (" and the figures" if plots else "")) as ph:

        def saved(path):
            written.append(path)
            ph.update(f"writing the outputs: {len(written)} figure{'s' if len(written) > 1 else ''} ({Path(path).name})")

        with on_save(saved):
            files = write_outputs(sc, res, out, plots=plots, command=command, overwrite=overwrite)
    return res, files


def cmd_run(args):
    from ..cases import load_scenario
    from ..outputs import check_folder

    feedback = Feedback.for_args(args)
    with feedback.phase("reading the config (and loading JAX)"):
        sc = load_scenario(args.config, args.set)
    check_folder(args.out, "run", args.overwrite)  # refused before the solve, not after it
    say = _say(args)
    say(f"{sc.case}: {sc.title} [{sc.design_name}, {sc.settings.solver}] t = {sc.ts[0]:g}..{sc.ts[-1]:g} s")
    res, files = solve_and_write(sc, args.out, feedback, progress=args.progress, plots=not args.no_plots,
                                 overwrite=args.overwrite)
    s = res.metrics["solver"]
    say(f"{sc.case}: {s['steps']} steps ({s['rejected_steps']} rejected), {s['wall_time_s']:.2f} s wall (incl. compile)")
    say(f"wrote {args.out}/trajectory.nc, metrics.json, config.toml" + (f" and {len(files)} figures" if files else ""))
    if args.animate:
        _animate(args.out)
    return EXIT_OK


def _animate(run_dir, out=None, fps=10, stride=None, overwrite=False):
    from ..animation import animate

    for f in animate(run_dir, out=out, fps=fps, stride=stride, overwrite=overwrite):
        print(f"wrote {f}")


def cmd_animate(args):
    _animate(args.run_dir, args.out, args.fps, args.stride, args.overwrite)
    return EXIT_OK


def select_configs(cdir: Path, only) -> list[Path]:
    """The *.toml configs of `cdir` whose name contains one of `only` (all without it)."""
    from ..config import ConfigError

    if not cdir.is_dir():
        raise ConfigError(f"--configs {cdir} is not a folder; give the folder holding the *.toml configs")
    configs = sorted(cdir.glob("*.toml"))
    if not configs:
        raise ConfigError(f"--configs {cdir} holds no *.toml configs")
    if only:
        chosen = [c for c in configs if any(o in c.stem for o in only)]
        if not chosen:
            words = ", ".join(repr(o) for o in only)
            raise ConfigError(
                f"--only {words}: no config name in {cdir} contains {'it' if len(only) == 1 else 'any of them'}; "
                f"the names are {', '.join(c.stem for c in configs)}"
            )
        configs = chosen
    return configs


def cmd_reproduce(args):
    """Every config into DIR/<config>/ and DIR/summary.md: DIR is written whole (one
    folder of this command, formation_jax.outputs), so an interrupted reproduction
    leaves the old DIR (or none)."""
    from ..cases import load_scenario
    from ..outputs import check_folder, write_folder
    from ..summary import write_summary

    cdir = Path(args.configs) if args.configs else default_configs_dir()
    configs = select_configs(cdir, args.only)
    check_folder(args.out, "reproduce", args.overwrite)
    feedback = Feedback.for_args(args)
    say = _say(args)
    with feedback.phase(f"reading {len(configs)} configs (and loading JAX)"):
        scenarios = [(c, load_scenario(c, args.set)) for c in configs]  # validate all before running any
    out = Path(args.out)
    entries, ok = [], []

    def fill(tmp):
        for k, (c, sc) in enumerate(scenarios, start=1):
            t0 = time.perf_counter()
            say(f"[{k}/{len(scenarios)}] [{sc.case}] {sc.title} ({c.name}, {sc.settings.solver}) ...", flush=True)
            res, files = solve_and_write(sc, tmp / c.stem, feedback, progress=args.progress, check=False,
                                         command="reproduce")
            ok.append(bool(res.metrics["solver"]["success"]))
            entries.append((tmp / c.stem, sc, res.metrics, files))
            s = res.metrics["solver"]
            say(f"[{sc.case}] {'ok' if ok[-1] else 'SOLVE FAILED'}: {s['steps']} steps, {s['rejected_steps']} rejected, "
                f"{time.perf_counter() - t0:.1f} s (solve {s['wall_time_s']:.1f} s incl. compile)", flush=True)
        write_summary(entries, tmp / "summary.md")

    write_folder(out, fill, "reproduce", args.overwrite)
    say(f"wrote {out}/summary.md and {len(entries)} run folders")
    return EXIT_OK if all(ok) else EXIT_FAILED


def cmd_plot(args):
    from ..run_folder import read_run, redraw_figures

    files = redraw_figures(read_run(args.run_dir), only=args.only, out=args.out, overwrite=args.overwrite)
    print(f"wrote {len(files)} figures: " + ", ".join(files))
    return EXIT_OK


def cmd_compare(args):
    from ..compare import write_comparison
    from ..run_folder import read_run

    files = write_comparison([read_run(d) for d in args.runs], args.out, overwrite=args.overwrite)
    md = next(f for f in files if f.endswith("compare.md"))
    print(Path(md).read_text().split("\n![")[0].rstrip())
    print(f"\nwrote {md} and {len(files) - 1} figures")
    return EXIT_OK


def cmd_stiffness(args):
    from ..cases import load_scenario
    from ..config import ConfigError
    from ..experiments.stiffness import format_report, stiffness_report
    from ..outputs import check_file, signature, write_file

    if args.samples < 1:
        raise ConfigError(f"--samples = {args.samples} must be a whole number of at least 1 (saved times to evaluate)")
    if args.json:
        check_file(args.json, "stiffness", args.overwrite, option="--json")
    sc = load_scenario(args.config, args.set)
    rep = stiffness_report(sc, n_times=args.samples)
    print(format_report(rep))
    if args.json:
        text = json.dumps({"written_by": signature("stiffness"), **rep}, indent=2, default=float)
        write_file(args.json, lambda tmp: tmp.write_text(text), "stiffness", args.overwrite, option="--json")
    return EXIT_OK


def cmd_montecarlo(args):
    import numpy as np

    from ..experiments.study_command import montecarlo

    out = Path(args.out)
    ds = montecarlo(args.config, args.n, out, chunk=args.chunk, seed=args.seed, overrides=args.set,
                    progress=not args.quiet, worst=args.worst, worst_metric=args.worst_metric, report=not args.no_report,
                    overwrite=args.overwrite, rare=args.rare, rare_n=args.rare_n,
                    worst_figures=True if args.worst_figures else None)
    if ds is None:  # another process of a multi-process run: process 0 writes the outputs
        return EXIT_OK
    n, ok = ds.sizes["scenario"], int(ds["success"].values.sum())
    k = int(np.nansum(ds["collision"].values > 0.5))
    print(f"{n} scenarios, {ok} solved, {n - ok} failed; {k} of {ok} collide (safety distance {ds.attrs['safety_distance']:g} m)")
    if "rare" in ds.attrs:
        r = json.loads(ds.attrs["rare"])
        print(f"P({r['event']}) = {r['p']:.3g} (95 % interval {r['lo']:.3g} to {r['hi']:.3g}, coefficient of variation "
              f"{r['cov']:.2f}) from {r['solves']} solves by subset simulation; plain sampling: {r['plain']['k']} of "
              f"{r['plain']['n']}; rare.json")
    print(f"wrote {out}/scenarios.csv, scenarios.nc" + ("" if args.no_report else ", report.md") + " and the worst runs in worst/")
    return EXIT_OK


def cmd_worst(args):
    from ..experiments.worst_command import worst

    r = worst(args.config, args.metric, args.budget, args.out, maximize=args.maximize, seed=args.seed,
              sigmas=args.sigmas, overrides=args.set, progress=not args.quiet, overwrite=args.overwrite,
              refine=not args.no_refine)
    res, sp = r.search, r.space
    say = _say(args)
    say(f"worst {r.metric} = {res.value:.6g} ({'largest' if res.maximize else 'smallest'}) in {res.solves} solves; "
        f"{sp.describe_combo(res.combo)}")
    if r.plain is not None:
        say(f"plain Monte Carlo with {len(r.plain['index'])} solves (seed {args.seed if args.seed is not None else 'of the config'}): "
            f"worst {r.metric} = {r.plain_best:.6g}")
    say(f"wrote {args.out}/worst.toml, run/, search.csv, points.csv, montecarlo.csv, convergence.png, report.md")
    return EXIT_OK


def cmd_sweep(args):
    from ..experiments.sweep import sweep

    ds = sweep(args.config, args.grid, args.out, metric=args.metric, overrides=args.set, progress=not args.quiet,
               overwrite=args.overwrite)
    n, ok = ds.sizes["scenario"], int(ds["success"].values.sum())
    print(f"{n} grid points, {ok} solved, {n - ok} failed")
    print(f"wrote {args.out}/sweep.csv, sweep.nc and sweep_{args.metric}.png")
    return EXIT_OK
