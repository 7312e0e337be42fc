"""Shared test set-up: float64, JAX's persistent compilation cache, shared solves."""

import os

import jax

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get("FORMATION_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", os.path.abspath(_cache))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

# Modules whose module-scoped fixtures solve whole cases: under pytest-xdist
# (`--dist loadgroup`, scripts/test.sh) each runs on one worker, so the fixture is
# solved once rather than once per worker. Other tests are spread one by one.
_ONE_WORKER = {
    "test_aot", "test_batching", "test_chapter4", "test_design1_cases", "test_design1_lyapunov",
    "test_design2_cases", "test_design3_cases", "test_design3_lyapunov", "test_faults", "test_montecarlo",
    "test_montecarlo_study", "test_run_folders", "test_sensitivity", "test_sensitivity_cli",
}


def pytest_collection_modifyitems(config, items):
    import pytest

    for item in items:
        name = item.module.__name__.rsplit(".", 1)[-1]
        if name in _ONE_WORKER:
            item.add_marker(pytest.mark.xdist_group(name))
