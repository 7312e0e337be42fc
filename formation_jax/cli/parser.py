"""The argument parser of `formation-jax`: every command with its description, an
example and help text on every option. Imports nothing heavy (no JAX, no NumPy), so
`--help` answers at once."""

from __future__ import annotations

import argparse

from . import commands as C
from . import gradients as G

DESCRIPTION = """\
formation-jax: simulate, study and differentiate the three formation-control designs of
Thorvaldsen (NTNU, 2011) for fully actuated marine surface vessels.

Every command that reads a config takes --set key.path=value (repeatable), checked like
the file. Every command that writes takes --overwrite: an output folder is written only
if it is new, or a folder this command wrote before (its .formation-jax marker);
anything else is refused unless --overwrite. A file is never replaced by a folder.

Exit codes: 0 success, 1 a solve failed, 2 bad input (one sentence on stderr, nothing
written), 130 interrupted."""

SET_HELP = (
    "override one config value, e.g. gains.potential.a=4000, 'initial.eta=[[0,0,0],[10,0,0],[20,0,0]]', "
    "simulation.solver=Dopri5 or 'gains.K_d[1,1]=2e4' (indices 1-based; the value is read as TOML, else as a string); repeatable"
)
PROGRESS_HELP = (
    "draw diffrax's progress bar during each solve; the bar is a host callback, so such a solve is traced "
    "and compiled afresh instead of coming from the exported-solve cache (formation_jax.aot)"
)
OVERWRITE_HELP = "replace the output even if this command did not write it (never a file by a folder)"
QUIET_HELP = "print only errors: no phase lines, no summary lines (progress is also off when not on a terminal)"
WRT_HELP = "config paths of the parameters (indices 1-based), e.g. gains.K_d 'gains.K_d[1,1]' gains.potential.a 'faults[1].start'"
METRIC_HELP = ("the outcome metric, e.g. sync_energy, path_energy, control_energy, terminal_sync_error, "
               "peak_formation_error_smooth (a wrong name lists all; docs/sensitivity.md)")


def add_set_argument(parser):
    """The `--set key.path=value` option (repeatable) of every command that reads a config."""
    parser.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE", help=SET_HELP)


def _sub(sub, name, help, example, description=None):
    text = description or (help[0].upper() + help[1:] + ".")
    return sub.add_parser(
        name, help=help, description=text, epilog=f"example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def _overwrite(p):
    p.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)


def _run_parsers(sub):
    r = _sub(sub, "run", "simulate one config into a run folder",
             "formation-jax run configs/design1_case1.toml --set simulation.t_final=200 --out runs/d1c1",
             "Simulate one config into DIR: trajectory.nc, metrics.json, config.toml and the figures.\n"
             "On a terminal, phase lines show what takes the time (compiling, solving, writing).")
    r.add_argument("config", help="a config file (TOML)")
    r.add_argument("--out", required=True, metavar="DIR", help="the run folder (written whole at the end)")
    r.add_argument("--no-plots", action="store_true", help="write no figures (they can be drawn later by `plot`)")
    r.add_argument("--animate", action="store_true", help="also write animation.gif (+ .mp4 where ffmpeg exists) into DIR")
    r.add_argument("--quiet", action="store_true", help=QUIET_HELP)
    r.add_argument("--progress", action="store_true", help=PROGRESS_HELP)
    _overwrite(r)
    add_set_argument(r)
    r.set_defaults(fn=C.cmd_run)

    rp = _sub(sub, "reproduce", "run every thesis case into figures and a summary report",
              "formation-jax reproduce --only design1 --out runs/thesis",
              "Run every config of a folder (default: the repository's configs/) into DIR/<config>/ and\n"
              "write DIR/summary.md. DIR is written whole at the end: an interrupted reproduction leaves\n"
              "the old DIR (or none).")
    rp.add_argument("--out", required=True, metavar="DIR", help="the folder of the run folders and summary.md")
    rp.add_argument("--configs", metavar="FOLDER", help="folder of configs (default: the repository's configs/)")
    rp.add_argument("--only", nargs="*", metavar="NAME", help="run only configs whose file name contains one of these")
    rp.add_argument("--quiet", action="store_true", help=QUIET_HELP)
    rp.add_argument("--progress", action="store_true", help=PROGRESS_HELP)
    _overwrite(rp)
    add_set_argument(rp)
    rp.set_defaults(fn=C.cmd_reproduce)


def _config_parsers(sub):
    v = _sub(sub, "validate", "check configs without running them", "formation-jax validate configs/*.toml",
             "Check configs (and their [montecarlo] sections) without running them; a folder stands for\n"
             "its *.toml files.")
    v.add_argument("configs", nargs="+", metavar="CONFIG", help="config files, or folders of them")
    add_set_argument(v)
    v.set_defaults(fn=C.cmd_validate)

    sh = _sub(sub, "show", "print the merged, validated config with its defaults filled in, as TOML",
              "formation-jax show configs/design1_case1.toml --set gains.potential.a=4000 > a4000.toml")
    sh.add_argument("config", help="a config file (TOML)")
    add_set_argument(sh)
    sh.set_defaults(fn=C.cmd_show)


def _folder_parsers(sub):
    pl = _sub(sub, "plot", "redraw a run folder's figures from its trajectory.nc (no solve)",
              "formation-jax plot runs/d1c1 --only north_east")
    pl.add_argument("run_dir", metavar="RUN_DIR", help="a folder written by `run` or `reproduce`")
    pl.add_argument("--only", action="append", metavar="NAME", help="only this figure, e.g. north_east (repeatable)")
    pl.add_argument("--out", metavar="DIR", help="write the figures into this folder (written whole) instead of RUN_DIR")
    _overwrite(pl)
    pl.set_defaults(fn=C.cmd_plot)

    c = _sub(sub, "compare", "overlay runs of one design (paths, error norms, speeds) and tabulate their metrics",
             "formation-jax compare runs/thesis/design1_case1 runs/a4000 --out runs/cmp")
    c.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders of one design and number of vessels")
    c.add_argument("--out", required=True, metavar="DIR", help="folder for compare.md and the figures (written whole)")
    _overwrite(c)
    c.set_defaults(fn=C.cmd_compare)

    a = _sub(sub, "animate", "a GIF (and an MP4 where ffmpeg exists) of a run folder",
             "formation-jax animate runs/d1c1 --fps 15 --stride 2",
             "Animate a run folder: hulls, trails, the formation frame, p_d(theta) and failed vessels\n"
             "marked, as RUN_DIR/animation.gif (and animation.mp4 where ffmpeg exists). No solve.")
    a.add_argument("run_dir", metavar="RUN_DIR", help="a folder written by `run` or `reproduce`")
    a.add_argument("--out", metavar="FILE", help="the GIF file (default RUN_DIR/animation.gif); the MP4 goes beside it")
    a.add_argument("--fps", type=int, default=10, help="frames per second (default 10)")
    a.add_argument("--stride", type=int, help="draw every K-th saved time (default: at most 200 frames)")
    _overwrite(a)
    a.set_defaults(fn=C.cmd_animate)


def _study_parsers(sub):
    s = _sub(sub, "stiffness", "closed-loop Jacobian eigenvalues along the trajectory",
             "formation-jax stiffness configs/design3_case1.toml --samples 6")
    s.add_argument("config", help="a config file (TOML)")
    s.add_argument("--samples", type=int, default=12, help="saved times at which to evaluate the Jacobian (default 12)")
    s.add_argument("--json", metavar="FILE", help="also write the report as JSON to FILE")
    _overwrite(s)
    add_set_argument(s)
    s.set_defaults(fn=C.cmd_stiffness)

    m = _sub(sub, "montecarlo", "a Monte Carlo study declared by the config's [montecarlo] section (docs/montecarlo.md)",
             "formation-jax montecarlo configs/studies/design1_blackout.toml --n 1000 --out runs/mc1")
    m.add_argument("config", help="a config file with a [montecarlo] section")
    m.add_argument("--n", type=int, help="number of scenarios (default: montecarlo.n)")
    m.add_argument("--out", required=True, metavar="DIR",
                   help="study folder; rerun the same command after an interruption to finish it")
    m.add_argument("--chunk", type=int, help="scenarios per chunk file (default: montecarlo.chunk or 64)")
    m.add_argument("--seed", type=int, help="override montecarlo.seed")
    m.add_argument("--worst", type=int, help="K: re-run and keep the K worst scenarios (default: montecarlo.worst)")
    m.add_argument("--worst-metric", help="the metric that ranks the worst scenarios (default: montecarlo.worst_metric)")
    m.add_argument("--worst-figures", action="store_true",
                   help="also draw each worst run's own figures (default: montecarlo.worst_figures, false; "
                        "formation-jax plot DIR/worst/FOLDER draws them later)")
    m.add_argument("--rare", metavar="'METRIC < X'",
                   help="also estimate P(METRIC < X) (or >) by subset simulation, for probabilities too small to "
                        "sample (default: montecarlo.rare; docs/worst_case.md)")
    m.add_argument("--rare-n", type=int, metavar="N",
                   help="samples per subset level, a multiple of 10 (default: montecarlo.rare_n, else --n; level 1 is "
                        "the first N scenarios of the study)")
    m.add_argument("--no-report", action="store_true", help="write the table and the worst runs but no report.md")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.add_argument("--overwrite", action="store_true",
                   help="discard what DIR holds (another study, another command's output) and start afresh")
    add_set_argument(m)
    m.set_defaults(fn=C.cmd_montecarlo)

    w = _sub(sub, "sweep", "a grid of config values solved as one vmapped batch",
             "formation-jax sweep configs/design1_case1.toml --grid gains.potential.a=1000:6000:6 "
             "--grid 'gains.K_d[1,1]=2e4:8e4:4' --out runs/sw1 --metric min_distance")
    w.add_argument("config", help="a config file (TOML)")
    w.add_argument("--grid", action="append", required=True, metavar="PATH=LO:HI:N",
                   help="an axis of the grid (repeatable); or PATH=v1,v2,...")
    w.add_argument("--out", required=True, metavar="DIR", help="the sweep folder (resumable like a study)")
    w.add_argument("--metric", default="min_distance", help="the metric of the plot (default min_distance)")
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    w.add_argument("--overwrite", action="store_true",
                   help="discard what DIR holds (another sweep, another command's output) and start afresh")
    add_set_argument(w)
    w.set_defaults(fn=C.cmd_sweep)

    x = _sub(sub, "worst", "the worst case of the scenario space a config's [montecarlo] section declares (docs/worst_case.md)",
             "formation-jax worst configs/design1_blackout.toml --metric min_distance_after_fault --budget 1000 --out runs/w1",
             "Search the space of the config's [[montecarlo.vary]] entries for the scenario with the smallest\n"
             "(or largest) value of a metric: CMA-ES over the continuous entries (a normal one within --sigmas\n"
             "standard deviations), every combination of the choice entries, whole populations solved as one\n"
             "vmapped batch on the study engine, then gradient steps of the smooth metric where one exists\n"
             "(min_distance_smooth, min_distance_after_fault_smooth, peak_formation_error_smooth). The budget\n"
             "counts solves (a gradient over k scalars counts 1 + k). Writes the worst scenario's config\n"
             "(worst.toml) and run folder, the search table, a convergence plot and report.md, beside a plain\n"
             "Monte Carlo study of the same solves.")
    x.add_argument("config", help="a config file with a [montecarlo] section")
    x.add_argument("--metric", required=True,
                   help="a metric of the study table, e.g. min_distance_after_fault, min_distance, "
                        "peak_formation_error_after_fault (a wrong name lists all)")
    d = x.add_mutually_exclusive_group()
    d.add_argument("--maximize", action="store_true", default=None,
                   help="search the largest value (default: the metric's worst, smallest for distances, largest otherwise)")
    d.add_argument("--minimize", action="store_false", dest="maximize", help="search the smallest value")
    x.add_argument("--budget", type=int, required=True, help="the number of solves the search may use, e.g. 1000")
    x.add_argument("--out", required=True, metavar="DIR", help="the output folder (written whole at the end)")
    x.add_argument("--seed", type=int, help="override montecarlo.seed (the search and the plain study)")
    x.add_argument("--sigmas", type=float, default=3.0,
                   help="search a normal entry within mean +- this many standard deviations (default 3)")
    x.add_argument("--no-refine", action="store_true", help="no gradient refinement (CMA-ES only)")
    x.add_argument("--quiet", action="store_true", help="no progress bar")
    _overwrite(x)
    add_set_argument(x)
    x.set_defaults(fn=C.cmd_worst)


def _gradient_common(p, n_default: int, n_help: str):
    p.add_argument("config", help="a config file (TOML)")
    p.add_argument("--metric", required=True, help=METRIC_HELP)
    p.add_argument("--wrt", nargs="+", required=True, metavar="PATH", help=WRT_HELP)
    p.add_argument("--n", type=int, default=n_default, help=n_help)
    p.add_argument("--mode", default="auto", help="auto (default: forward for few parameters), forward or reverse")
    p.add_argument("--seed", type=int, default=0, help="seed of the perturbed initial states (default 0)")
    p.add_argument("--t-final", type=float, default=None, metavar="SECONDS",
                   help="a shorter horizon than the config's simulation.t_final [s]")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (written whole at the end)")
    p.add_argument("--quiet", action="store_true", help=QUIET_HELP)
    _overwrite(p)
    add_set_argument(p)


def _gradient_parsers(sub):
    s = _sub(sub, "sensitivity", "gradients and elasticities of an outcome metric with respect to config paths",
             "formation-jax sensitivity configs/design1_case1.toml --metric sync_energy "
             "--wrt gains.K_d gains.potential.a --t-final 100 --out runs/sens",
             "Differentiate an outcome metric (accumulated during the solve) with respect to config\n"
             "values: DIR/sensitivity.json, sensitivity.csv and a tornado plot of the elasticities.\n"
             "With --n, the mean over n perturbed initial states, with quantiles (docs/sensitivity.md).")
    _gradient_common(s, 0, "scenarios with perturbed initial states (default 0: the config's own)")
    s.set_defaults(fn=G.cmd_sensitivity, command="sensitivity")

    t = _sub(sub, "tune", "minimize an outcome metric over a batch of scenarios by gradient descent",
             "formation-jax tune configs/design1_case1.toml --metric sync_energy --wrt gains.potential.a "
             "--t-final 100 --steps 10 --out runs/tuned",
             "Minimize the mean of an outcome metric over a training batch of perturbed scenarios by\n"
             "Adam steps on the config values, checked on a held-out batch: DIR/tuned.toml (a config\n"
             "that passes `validate`) and DIR/tune.json (docs/sensitivity.md).")
    _gradient_common(t, 4, "scenarios of the training batch, with perturbed initial states (default 4)")
    t.add_argument("--n-heldout", type=int, default=None, help="held-out scenarios (default: --n)")
    t.add_argument("--steps", type=int, default=20, help="Adam steps (default 20)")
    t.add_argument("--lr", type=float, default=0.05, help="Adam learning rate in the free coordinates, > 0 (default 0.05)")
    t.set_defaults(fn=G.cmd_tune, command="tune")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="formation-jax",
        description=DESCRIPTION,
        epilog="`formation-jax COMMAND --help` describes each command.\n\n"
        "example:\n  formation-jax run configs/design1_case1.toml --set gains.potential.a=4000 --out runs/a4000",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    # Every command's namespace has `quiet` and `out` (a command without the option keeps these).
    p.set_defaults(quiet=False, out=None)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _run_parsers(sub)
    _config_parsers(sub)
    _folder_parsers(sub)
    _study_parsers(sub)
    _gradient_parsers(sub)
    return p
