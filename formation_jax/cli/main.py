"""`main(argv)`: parse, run the command, map what went wrong to an exit code
(formation_jax.cli.exits) and one line on stderr."""

from __future__ import annotations

import sys

from .exits import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED
from .parser import build_parser

# What an interrupted command leaves on disk (every output is written whole at the end,
# except a study's chunks and the figures `plot` moves one by one into a run folder).
_KEPT = {
    "montecarlo": "the finished chunks are kept in {out}: run the same command again to continue",
    "sweep": "the finished chunks are kept in {out}: run the same command again to continue",
    "plot": "each figure is either the old or the new one",
    "validate": "nothing was written",
    "show": "nothing was written",
}


def _err(msg):
    print(f"formation-jax: error: {msg}", file=sys.stderr)


def interrupted_message(args) -> str:
    kept = _KEPT.get(args.command, "nothing was written (outputs appear whole, at the end)")
    return "interrupted; " + kept.format(out=args.out)


def _solve_failures() -> tuple:
    """The library's run-failure exceptions whose modules are loaded (a solve that failed
    loaded pipeline; a lost process of a study loaded distributed; a command that did
    neither need not import them)."""
    found = []
    for name, cls in (("formation_jax.pipeline", "SolveFailed"), ("formation_jax.experiments.distributed", "ProcessLost")):
        mod = sys.modules.get(name)
        if mod is not None:
            found.append(getattr(mod, cls))
    return tuple(found)


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except KeyboardInterrupt:
        _err(interrupted_message(args))
        return EXIT_INTERRUPTED
    except Exception as e:
        from ..config import ConfigError

        if isinstance(e, (ConfigError, FileNotFoundError)):
            _err(str(e))
            return EXIT_BAD_INPUT
        if isinstance(e, _solve_failures()):
            _err(str(e))
            return EXIT_FAILED
        raise


if __name__ == "__main__":
    sys.exit(main())
