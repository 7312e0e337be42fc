"""The `formation-jax` command (the console script and `python -m formation_jax.cli`).

    parser.py     the argument parser: every command, its description, example and options
    exits.py      the one exit-code table
    main.py       `main(argv)`: parse, run the command, map errors to exit codes (messages on stderr)
    commands.py   run, reproduce, validate, show, plot, compare, stiffness, animate, montecarlo, sweep
    gradients.py  sensitivity and tune (their table and tornado plot)

What a command shows while it works is formation_jax.feedback.

Nothing here imports JAX at module level: `formation-jax --help` and every
`COMMAND --help` answer without loading it; each command imports what it needs.
"""

from .exits import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from .main import main
from .parser import build_parser

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_FAILED", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED"]
