"""The `sensitivity` and `tune` commands (docs/sensitivity.md).

    formation-jax sensitivity CONFIG --metric NAME --wrt PATH [PATH ...] [--n N] --out DIR
        -> DIR/sensitivity.json, DIR/sensitivity.csv, DIR/tornado.png; prints the table
    formation-jax tune CONFIG --metric NAME --wrt PATH [PATH ...] [--n N] --out DIR
        -> DIR/tuned.toml (passes `validate`), DIR/tune.json; prints held-out before/after

Every output folder is written whole, by the output rule of formation_jax.outputs:
a bad input or a failed solve leaves nothing on disk.
"""

from __future__ import annotations

import csv
import json

from .exits import EXIT_OK
from ..feedback import Feedback


def _check_n(n):
    from ..config import ConfigError

    if n < 0:
        raise ConfigError(f"--n = {n} must be >= 0 (0: the config's own scenario)")


def _load(args, feedback):
    from ..cases import load_scenario
    from ..outputs import check_folder

    with feedback.phase("reading the config (and loading JAX)"):
        sc = load_scenario(args.config, args.set)
    check_folder(args.out, args.command, args.overwrite)  # refused before the solves, not after them
    return sc


def format_table(res) -> str:
    rows = res.rows()
    head = f"{'parameter':<28} {'value':>12} {'d metric/d p':>14} {'elasticity':>11}"
    if res.n:
        head += f" {'std':>11} {'q05':>11} {'q95':>11}"
    lines = [f"{res.metric} = {res.value:.6g}" + (f" (mean over {res.n} scenarios)" if res.n else "") + f", {res.mode} mode", head]
    for r in sorted(rows, key=lambda r: -abs(r["elasticity"]) if r["elasticity"] == r["elasticity"] else 0):
        line = f"{r['path'] + r['index']:<28} {r['value']:>12.5g} {r['gradient']:>14.5g} {r['elasticity']:>11.4g}"
        if res.n:
            line += f" {r['std']:>11.4g} {r['q05']:>11.4g} {r['q95']:>11.4g}"
        lines.append(line)
    for w in res.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def tornado(res, path):
    """Horizontal bars of the elasticities d ln metric / d ln p, largest |.| on top;
    with a batch, whiskers span the 5-95 % quantiles across the scenarios."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = [r for r in res.rows() if r["value"] != 0]
    rows.sort(key=lambda r: abs(r["elasticity"]))
    labels = [r["path"] + r["index"] for r in rows]
    e = np.array([r["elasticity"] for r in rows])
    fig, ax = plt.subplots(figsize=(7, 0.4 * len(rows) + 1.5))
    ax.barh(labels, e, color=np.where(e >= 0, "tab:red", "tab:blue"))
    if res.n:
        lo = np.array([r["q05"] * r["value"] / res.value for r in rows])
        hi = np.array([r["q95"] * r["value"] / res.value for r in rows])
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        ax.errorbar(e, labels, xerr=[np.maximum(e - lo, 0), np.maximum(hi - e, 0)], fmt="none", ecolor="k", lw=0.8)
    ax.axvline(0, color="k", lw=0.6)
    ax.set_xlabel(f"elasticity d ln {res.metric} / d ln p")
    ax.set_title(f"{res.metric} = {res.value:.4g} ({res.mode} mode" + (f", {res.n} scenarios)" if res.n else ")"), fontsize=10)
    ax.grid(True, axis="x", lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cmd_sensitivity(args):
    from ..experiments.sensitivity import sensitivity
    from ..outputs import write_folder

    _check_n(args.n)
    feedback = Feedback.for_args(args)
    sc = _load(args, feedback)
    what = f"{args.n} scenarios" if args.n else "the config's scenario"
    with feedback.phase(f"differentiating {args.metric} over {what} (compiling the gradient solve first: 30-100 s)"):
        res = sensitivity(sc, args.metric, args.wrt, mode=args.mode, n=args.n, seed=args.seed, t_final=args.t_final)
    print(format_table(res))

    def write(tmp):
        (tmp / "sensitivity.json").write_text(json.dumps(res.to_json(), indent=2) + "\n")
        rows = res.rows()
        with open(tmp / "sensitivity.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        tornado(res, tmp / "tornado.png")

    write_folder(args.out, write, "sensitivity", args.overwrite)
    print(f"wrote {args.out}/sensitivity.json, sensitivity.csv, tornado.png ({res.wall_time_s:.1f} s incl. compile)")
    return EXIT_OK


def cmd_tune(args):
    from ..cases import build_scenario
    from ..config import ConfigError
    from ..config import dump_toml as dumps
    from ..experiments.sensitivity import tune, tuned_config
    from ..outputs import write_folder

    _check_n(args.n)
    if args.n_heldout is not None and args.n_heldout < 1:
        raise ConfigError(f"--n-heldout = {args.n_heldout} must be at least 1")
    feedback = Feedback.for_args(args)
    sc = _load(args, feedback)
    with feedback.phase(f"tuning: the held-out batch, then {args.steps} Adam steps (the first compiles: 30-100 s)") as ph:

        def log(msg):
            ph.update(f"tuning: {msg.strip()}")
            if not feedback.enabled and not args.quiet:
                print(msg)

        res = tune(sc, args.metric, args.wrt, n=args.n, n_heldout=args.n_heldout, steps=args.steps,
                   learning_rate=args.lr, mode=args.mode, seed=args.seed, t_final=args.t_final, log=log)
    cfg = tuned_config(sc, res.tuned)
    text = "# tuned by: formation-jax tune " + " ".join(
        [args.config, *[f"--set {s}" for s in args.set], "--metric", args.metric, "--wrt", *args.wrt, "--n", str(args.n),
         "--steps", str(args.steps), "--lr", str(args.lr)] + (["--t-final", str(args.t_final)] if args.t_final else [])
    ) + "\n" + dumps(cfg)
    build_scenario(cfg, text)  # the tuned config must validate (a ConfigError here is reported, nothing written)
    rel = (res.heldout_after - res.heldout_before) / res.heldout_before
    print(f"held-out mean {res.metric} ({res.n_heldout} scenarios): {res.heldout_before:.6g} -> {res.heldout_after:.6g} "
          f"({100 * rel:+.2f} %)")
    for k in res.tuned:
        print(f"  {k}: {_short(res.initial[k])} -> {_short(res.tuned[k])}")

    def write(tmp):
        (tmp / "tuned.toml").write_text(text)
        (tmp / "tune.json").write_text(json.dumps(res.to_json(), indent=2) + "\n")

    write_folder(args.out, write, "tune", args.overwrite)
    print(f"wrote {args.out}/tuned.toml, tune.json ({res.wall_time_s:.1f} s incl. compile)")
    return EXIT_OK


def _short(v):
    import numpy as np

    return np.array2string(np.asarray(v), precision=5, separator=", ")
