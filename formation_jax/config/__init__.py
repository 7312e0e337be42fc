"""Configs: TOML -> validated dicts and typed objects. Every check of user input lives
here (or in the per-design builders of `formation_jax.cases`, which use these helpers).

A bad input raises `ConfigError` with one sentence that names the field, the value and
what would be valid. Nothing here touches JAX tracing: configs are validated once, at
the edge, in NumPy. One module per job:

    errors       ConfigError, UnknownPathError
    numbers      numbers and arrays, with pi expressions ("-7pi/30")
    matrices     symmetric / definite / Hurwitz conditions on config fields
    section      Section: a table with typed, validating getters; unknown keys refused
    files        reading TOML, the `extends` chain, merging, `--set` overrides
    paths        the one config-path grammar (1-based: gains.K_d[1,1], faults[1].start)
    defaults     a config with every default its builder used written in
    toml_writer  a config dict back to TOML text
    builders     the builders the designs share (vessels, path, graph, gains, ...)
"""

from .builders import (  # noqa: F401
    block_diagonal_gain,
    build_activation,
    build_disturbance,
    build_graph,
    build_path,
    build_potential,
    build_schedule,
    build_simulation,
    build_vessels,
    check_lyapunov_pair,
    gain_matrix,
    per_vessel_matrix,
    report_options,
)
from .defaults import with_defaults  # noqa: F401
from .errors import ConfigError, UnknownPathError  # noqa: F401
from .files import load_config, load_text, merge_configs  # noqa: F401
from .matrices import check_hurwitz, check_psd, check_spd, check_symmetric, lyapunov_P  # noqa: F401
from .numbers import parse_array, parse_number  # noqa: F401
from .section import MISSING, Section  # noqa: F401
from .toml_writer import dump_toml, toml_value  # noqa: F401
