"""The edge between configs and designs: one module per design.

Each module `cases.designN` provides
    build(cfg: Section, text: str) -> Scenario      # every check of its user input
    metrics(scenario, ds) -> dict                   # documented scalar metrics
    figures(scenario, ds, outdir) -> list[path]     # PNG figures like the thesis's
    error_norms(ds) -> dict[label, (T,) array]      # its errors figure's norms (compare overlays them)
    summary_rows(scenario, metrics) -> list[row]    # (quantity, thesis, measured, ok)
and `load_scenario` picks the module from the config's top-level `design` key.
"""

from __future__ import annotations

import copy
import importlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from ..designs.common import Design
    from ..simulate import SolverSettings

from ..config import ConfigError, Section, dump_toml, load_config, load_text, with_defaults

DESIGNS = {
    "design1": "formation_jax.cases.design1",
    "design2": "formation_jax.cases.design2",
    "design3": "formation_jax.cases.design3",
}


@dataclass
class Scenario:
    """A validated case: the design module (pytree), initial state, output times, solver settings,
    and the config it was built from (`config`, the parsed dict; `config_text`, TOML that reads
    back to it: the file's own text, or the dict written by config.dump_toml)."""

    design_name: str
    case: str
    title: str
    design: Design
    y0: dict
    ts: np.ndarray
    settings: SolverSettings
    config_text: str = ""
    thesis: dict = field(default_factory=dict)  # what the thesis reports for this case
    options: dict = field(default_factory=dict)  # case-specific edge options (e.g. thresholds)
    config: dict = field(default_factory=dict)  # the parsed config (set by build_scenario)

    @property
    def module(self):
        return case_module(self.design_name)


def case_module(design_name: str):
    if design_name not in DESIGNS:
        raise ConfigError(f"design = {design_name!r} is not known; expected one of {', '.join(map(repr, DESIGNS))}")
    try:
        return importlib.import_module(DESIGNS[design_name])
    except ModuleNotFoundError as e:
        raise ConfigError(f"design = {design_name!r} is not available in this version ({e})") from None


def build_scenario(cfg: dict, text: str = "") -> Scenario:
    """Validate a parsed config (dict) and build its Scenario, which keeps a copy of the
    dict and its TOML text (`text`, or the dict written as TOML). A [montecarlo] section
    (a study over this config, experiments.study_spec) is ignored here."""
    sec = Section({k: v for k, v in cfg.items() if k != "montecarlo"}, "")
    name = sec.string("design", choices=tuple(DESIGNS))
    sc = case_module(name).build(sec, text)
    sc.config = copy.deepcopy(cfg)
    sc.config_text = text or dump_toml(cfg)  # after validation: a valid config is always TOML
    return sc


def load_scenario(path, overrides=()) -> Scenario:
    """Read a TOML config file (its `extends` chain resolved, the "key.path=value"
    overrides applied), validate it and build its Scenario."""
    cfg, text = load_config(path, overrides)
    return build_scenario(cfg, text)


def resolved_config(cfg: dict) -> dict:
    """The validated config with every default its design's builder used written in
    (what `formation-jax show` prints); raises ConfigError like build_scenario."""
    return with_defaults(cfg, build_scenario)


def scenario_from_text(text: str) -> Scenario:
    return build_scenario(load_text(text), text)
