"""The metrics a study or sweep table carries: every safety metric (safety.py), every
outcome metric (smooth.py), every convergence metric (convergence.py) and, given the
scenario, every per-design metric (scenario.py) of a scenario, the same numbers a single
run writes into metrics.json; with a healthy twin also each metric of the same scenario
without its faults (NAME_healthy, measured over the faulty scenario's window) and the
difference NAME_vs_healthy = NAME - NAME_healthy (positive: larger than healthy); the fault-case metrics
have no healthy counterpart.

    columns(healthy, scenario)   the metric columns (pairs as NAME_1, NAME_2; a per-vessel
                                 vector as NAME_1, ..., NAME_r)
    row(safety, outcomes, convergence, design_metrics)  {column: float scalar} (pure JAX,
                                 inside the vmapped solve)
    from_metrics(m, scenario)    the same columns from a run's metrics.json dict
"""

from __future__ import annotations

import math

import numpy as np

from . import scenario as per_design
from .convergence import NAMES as CONVERGENCE
from .safety import BOOLEAN, PAIRS, SUMMARY_FIELDS
from .smooth import NAMES

# the metrics.json keys of the safety, outcome and convergence families (every scenario's columns)
KEYS = tuple(SUMMARY_FIELDS) + tuple(NAMES) + tuple(CONVERGENCE)

# not compared with a healthy twin: where, when and which pair is no "how much worse"
NOT_RELATIVE = ("fault_start", "min_distance_time", "min_distance_after_fault_time") + tuple(
    f"{p}_{k}" for p in PAIRS for k in (1, 2))
SMALLER_IS_WORSE = ("min_distance", "min_distance_after_fault", "min_distance_smooth", "min_distance_after_fault_smooth")


def columns(healthy: bool = False, scenario=None) -> list[str]:
    out = []
    for name in SUMMARY_FIELDS:
        out += [f"{name}_1", f"{name}_2"] if name in PAIRS else [name]
    out += list(NAMES) + list(CONVERGENCE)
    skip = set()
    if scenario is not None:
        out += per_design.column_names(scenario)
        skip = set(per_design.fault_case_column_names(scenario))
    if healthy:
        rel = [c for c in out if c not in NOT_RELATIVE and c not in skip]
        out += [f"{c}_healthy" for c in rel] + [f"{c}_vs_healthy" for c in rel]
    return out


def row(safety, outcomes, convergence, design_metrics=None) -> dict:
    return {**safety.columns(), **outcomes.columns(), **convergence.columns(),
            **per_design.columns(design_metrics or {})}


def with_healthy(row_faulty: dict, row_healthy: dict, skip=()) -> dict:
    """The faulty row with the healthy twin's columns and the differences, except for the
    columns NOT_RELATIVE and `skip` (the fault-case metrics: a healthy twin has no fault)."""
    out = dict(row_faulty)
    for c, v in row_faulty.items():
        if c not in NOT_RELATIVE and c not in skip:
            out[f"{c}_healthy"] = row_healthy[c]
            out[f"{c}_vs_healthy"] = v - row_healthy[c]
    return out


def smaller_is_worse(column: str) -> bool:
    """True for a distance (and its difference from healthy): its worst value is its smallest."""
    base = column.removesuffix("_vs_healthy").removesuffix("_healthy")
    return base in SMALLER_IS_WORSE


def from_metrics(m: dict, scenario=None) -> dict:
    """{column: float} of a metrics.json dict (booleans 0/1, pairs split, NaN kept); with
    `scenario`, its per-design metrics too."""
    out = {}
    for name in SUMMARY_FIELDS:
        v = m[name]
        if name in PAIRS:
            out[f"{name}_1"], out[f"{name}_2"] = float(v[0]), float(v[1])
        elif name in BOOLEAN:
            out[name] = float(v) if not (isinstance(v, float) and math.isnan(v)) else math.nan
        else:
            out[name] = float(v)
    out.update({k: float(m[k]) for k in NAMES + CONVERGENCE})
    if scenario is not None:  # a fault-case group that does not apply is not in metrics.json: NaN in a table
        shapes = per_design.metric_shapes(scenario)
        out.update({k: float(v) for k, v in per_design.columns(
            {k: np.asarray(m[k], float) if k in m else np.full(shape, np.nan) for k, shape in shapes.items()}).items()})
    return out


# units of the columns (axis labels, the report's tables); "" for counts and flags
_UNITS = {
    "min_distance": "m", "min_distance_time": "s", "fault_start": "s", "min_distance_after_fault": "m",
    "min_distance_after_fault_time": "s", "peak_formation_error_after_fault": "", "peak_path_error_after_fault": "",
    "recoordination_time": "s", "time_at_limit": "s", "coordination_time": "s", "path_convergence_time": "s",
    "control_energy": "N² s", "min_distance_smooth": "m", "min_distance_after_fault_smooth": "m",
}


def unit(column: str) -> str:
    """The unit of a table column ("" for a flag, a pair, or a gain-weighted quantity: the
    energies and terminal errors are weighted by L1, P, L). The formation and path errors
    |z|_inf, |q|_inf are the largest entry of a vector of metres and radians: "m or rad"."""
    base = column.removesuffix("_vs_healthy").removesuffix("_healthy")
    if base in ("peak_formation_error_after_fault", "peak_path_error_after_fault") or base.startswith(
            ("formation_error_", "path_error_")):
        return "m or rad"
    return _UNITS.get(base, "")
