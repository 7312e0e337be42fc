"""Shared test set-up: float64, JAX's persistent compilation cache, shared solves."""

import os

import jax

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get("FORMATION_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", os.path.abspath(_cache))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
