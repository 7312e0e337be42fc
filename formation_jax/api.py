"""The Python API in one place: load a config, change a field, simulate, get a Dataset.

    from formation_jax import api
    cfg = api.load_config("configs/design1_case1.toml")   # a plain dict
    cfg["gains"]["K_d"] = [1e5, 1e5, 2e7]
    ds = api.simulate_config(cfg)                          # xarray.Dataset
"""

from __future__ import annotations

from .cases import Scenario, build_scenario as _build, load_scenario
from .config import ConfigError, load_config as _load
from .pipeline import RunResult, SolveFailed, run

__all__ = ["ConfigError", "SolveFailed", "Scenario", "RunResult", "load_config", "build_scenario", "load_scenario", "run", "simulate_config"]


def load_config(path) -> dict:
    """The parsed TOML config as a dict (edit it, then pass it to build_scenario/simulate_config)."""
    return _load(path)[0]


def build_scenario(cfg: dict) -> Scenario:
    """Validate an (edited) config dict; raises ConfigError with one sentence."""
    import copy

    return _build(copy.deepcopy(cfg), _dump(cfg))


def simulate_config(cfg: dict, progress: bool = False):
    """Validate, simulate and return the results Dataset."""
    return run(build_scenario(cfg), progress=progress).dataset


def _dump(cfg: dict) -> str:
    """The config as TOML (its config.toml in a run folder, which `plot` and `sensitivity` read back)."""
    from .config import dump_toml

    return "# config given as a Python dict\n" + dump_toml(cfg)
