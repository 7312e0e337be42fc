"""formation_jax: batched, differentiable formation control of marine surface vessels.

Implements the three formation-control designs of Thorvaldsen (NTNU, 2011) as pure
JAX functions over equinox pytrees, integrated with diffrax.
"""

import os

# Runtime checks inside compiled code (equinox's error_if, reached through diffrax)
# return NaN instead of raising through a host callback: solves then have no host
# callbacks, so their executables can be kept in JAX's persistent compilation cache
# and exported (formation_jax.aot). Failures are not lost: every solve reports
# diffrax's RESULTS and a success flag that also checks the state is finite. Set
# EQX_ON_ERROR=raise before importing formation_jax (and equinox) to debug.
if "EQX_ON_ERROR" not in os.environ:
    os.environ["EQX_ON_ERROR"] = "nan"
    import sys as _sys

    if "equinox" in _sys.modules:  # imported before us: equinox read its default ("raise") already
        import equinox._errors as _eqx_errors

        _eqx_errors.EQX_ON_ERROR = "nan"

# JAX is configured without importing it (so that `formation-jax --help` and the light
# modules answer at once): through the environment variables JAX reads when it is first
# imported, or, if it was imported before us, through jax.config.
#   jax_enable_x64 = True, always.
#   JAX's persistent compilation cache, for the library as for the CLI: every executable
#   (however small) is written under $FORMATION_JAX_CACHE (default ~/.cache/formation_jax/jax)
#   unless the user has chosen a cache directory already (jax config or
#   JAX_COMPILATION_CACHE_DIR). The exported solves (formation_jax.aot) live there too.
_CACHE = os.environ.get("FORMATION_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "formation_jax", "jax"))
if "jax" in __import__("sys").modules:
    import jax

    jax.config.update("jax_enable_x64", True)
    if not jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", _CACHE)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
else:
    os.environ["JAX_ENABLE_X64"] = "True"
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
        os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"

# XLA's CPU code generator: the classic fusion emitters instead of the newer MLIR ones
# (--xla_cpu_use_fusion_emitters=false). Measured on this package's solves (jaxlib 0.10.2,
# benchmarks/RESULTS.md, "Tracing once, and XLA's CPU emitters"): compiling a Design 1
# `run` 9.3 -> 5.1 s, and the batched Design 1 solve 1.5x faster per CPU-s. Added to
# XLA_FLAGS unless that already sets the flag (set it to true there to keep XLA's default);
# only for jaxlib >= 0.10, which knows the flag (XLA stops on a flag it does not know); and
# only effective if the JAX backend has not started before formation_jax is imported.
_EMITTERS = "--xla_cpu_use_fusion_emitters"


def _jaxlib_at_least(major, minor):
    from importlib import metadata

    try:
        parts = metadata.version("jaxlib").split(".")
        return (int(parts[0]), int(parts[1])) >= (major, minor)
    except Exception:  # noqa: BLE001 - unknown version: leave XLA's defaults alone
        return False


def _add_xla_flag(name, value):
    """`name=value` appended to XLA_FLAGS unless XLA_FLAGS names `name` already."""
    if name not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {name}={value}".strip()


_XLA_010 = _jaxlib_at_least(0, 10)
if _XLA_010:
    _add_xla_flag(_EMITTERS, "false")

# XLA's CPU runtime runs a compiled program as a sequence of thunks (one per fused loop,
# dot, custom call, ...), each dispatched at a cost of the order of what a fused loop over
# one scenario's 3-vectors computes; a while loop whose state is below a byte threshold is
# instead compiled whole into one function (XLA's SmallWhileLoopHoistingPass), with no
# dispatch inside. The default threshold is below one solve's loop state, so a single
# scenario's solve (a `run`, a study's lanes) paid the dispatch on every operation of every
# evaluation. Raised to 1 MB (the option xla_cpu_small_while_loop_byte_threshold of
# --xla_backend_extra_options): a single Design 1 solve ran 10x faster per CPU-s
# (benchmarks/RESULTS.md, "One compiled function per small loop"). Added unless XLA_FLAGS
# sets --xla_backend_extra_options already; effective under the same conditions as above.
SMALL_LOOP_BYTES = 1_000_000
if _XLA_010:
    _add_xla_flag("--xla_backend_extra_options", f"xla_cpu_small_while_loop_byte_threshold={SMALL_LOOP_BYTES}")

__version__ = "0.1.0"
