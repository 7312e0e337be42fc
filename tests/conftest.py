"""Shared test set-up: float64, JAX's persistent compilation cache, shared solves, the
unit tier's guard.

Tiers: `-m unit` (no solve: the every-edit tier, under a minute), the default suite
(scripts/test.sh: `-m "not heavy"`, `slow` included), `-m heavy`. A test marked `unit`
that reaches simulate.integrate (the package's one diffeqsolve) fails with "a unit test
ran a solve". FORMATION_JAX_NO_SOLVE=1 puts every test under that guard, module
fixtures included (a way to find more candidates for the tier: the tests that pass under it).
"""

import gc
import os

import jax
import pytest

jax.config.update("jax_enable_x64", True)
_cache = os.environ.get("FORMATION_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", os.path.abspath(_cache))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

# Under pytest-xdist (scripts/test.sh: two workers, `--dist loadgroup`): the modules whose
# module-scoped fixture is a whole study or a pair of subprocesses run on one worker (their
# fixture computed once); the rest are spread test by test. Most other fixtures solve through
# the exported, disk-cached run (formation_jax.aot) or JAX's persistent cache, which the two
# workers share. The longest tests are sent first so that none of them is left for the end.
_ONE_WORKER = {"test_aot", "test_montecarlo_study"}
_FIRST = ("test_sensitivity", "test_notebooks", "test_chapter4", "test_design3_cases", "test_sensitivity_cli",
          "test_montecarlo_study")


def pytest_collection_modifyitems(config, items):
    def module(item):
        return item.module.__name__.rsplit(".", 1)[-1]

    for item in items:
        if module(item) in _ONE_WORKER:
            item.add_marker(pytest.mark.xdist_group(module(item)))
    items.sort(key=lambda it: _FIRST.index(module(it)) if module(it) in _FIRST else len(_FIRST))


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """After each module, drop its compiled programs (jax.clear_caches). A worker of the
    default suite compiles several hundred programs; kept all at once they grew a worker
    to 7 GB, and a worker that had compiled for ~20 minutes aborted inside XLA twice
    (a segmentation fault while compiling, an abort while writing the cache). The next
    module that needs a program again loads it from JAX's persistent cache."""
    yield
    jax.clear_caches()
    gc.collect()


class SolveInUnitTest(AssertionError):
    pass


def _refuse_solves(setattr, who):
    from formation_jax import outcomes, simulate

    def refuse(*args, **kwargs):
        raise SolveInUnitTest(f"a unit test ran a solve ({who()}); mark it otherwise")

    for module in (simulate, outcomes):  # outcomes imported integrate by name
        setattr(module, "integrate", refuse)


def pytest_configure(config):
    if os.environ.get("FORMATION_JAX_NO_SOLVE") == "1":  # module fixtures included
        _refuse_solves(lambda m, k, v: setattr(m, k, v), lambda: os.environ.get("PYTEST_CURRENT_TEST", "?"))


@pytest.fixture(autouse=True)
def _no_solve_in_unit_tests(request, monkeypatch):
    """A test marked unit must not solve (its module-scoped fixtures, instantiated
    before this guard, must not either: unit tests use none that solve)."""
    if request.node.get_closest_marker("unit") is not None:
        _refuse_solves(monkeypatch.setattr, lambda: request.node.nodeid)
    yield
