"""Convergence metrics of one scenario (pure JAX, one implementation for a batch and a run).

From the same `closed_loop.Observation` series as the safety metrics (safety.py), at the
output times ts; the formation error is |z|_inf (Designs 1, 2) or |z_1|_inf (Design 3),
the path error |q|_inf (Designs 1, 2) or max(|e|, |s|) (Design 3), as in `Control`:

    formation_error_initial     the formation error at ts[0]
    formation_error_final       ... at the last output time
    formation_error_max         its largest value over the output times
    path_error_final            the path error at the last output time
    path_error_max              its largest value over the output times
    coordination_time           ts[0] + safety.settle_time_after(ts, formation error, ts[0],
                                coordination_threshold) [s]: the first output time after which
                                the formation error stays below the threshold; inf if it is
                                not below it at the last output time
    path_error_at_coordination  the path error interpolated at coordination_time (NaN if inf)
    path_convergence_time       as coordination_time, for the path error and path_threshold [s]

A study's table carries these columns (table.py) and a single run's metrics.json the same
numbers under the same names. The thesis-report names of metrics.json are these numbers
too (DESIGN_NAMES): z_inf_final of Designs 1 and 2 is formation_error_final, and so on.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

from .safety import settle_time_after


class Convergence(eqx.Module):
    """The convergence metrics of one scenario (see the module docstring)."""

    formation_error_initial: Float[Array, ""]
    formation_error_final: Float[Array, ""]
    formation_error_max: Float[Array, ""]
    path_error_final: Float[Array, ""]
    path_error_max: Float[Array, ""]
    coordination_time: Float[Array, ""]
    path_error_at_coordination: Float[Array, ""]
    path_convergence_time: Float[Array, ""]

    def as_dict(self) -> dict:
        return {name: float(getattr(self, name)) for name in NAMES}

    def columns(self) -> dict:
        return {name: jnp.asarray(getattr(self, name), float) for name in NAMES}


NAMES = tuple(Convergence.__dataclass_fields__)

# The thesis-report names of metrics.json for the same numbers, per design (the summary
# table's criteria and the docs use these): {design name: {report name: convergence name}}
_GUIDANCE = {"z_inf_final": "formation_error_final", "z_inf_max": "formation_error_max",
             "q_inf_final": "path_error_final", "q_inf_max": "path_error_max",
             "coordination_time_s": "coordination_time", "path_convergence_time_s": "path_convergence_time",
             "q_inf_at_coordination": "path_error_at_coordination"}
DESIGN_NAMES = {
    "design1": _GUIDANCE,
    "design2": _GUIDANCE,
    "design3": {"z1_inf_initial": "formation_error_initial", "z1_inf_final": "formation_error_final",
                "coordination_time_s": "coordination_time"},
}


def converge(ts, obs, coordination_threshold=0.1, path_threshold=1.0) -> Convergence:
    """Convergence from the observations `obs` (leading time axis) at the output times `ts`."""
    ts = jnp.asarray(ts, float)
    fe, pe = obs.formation_error, obs.path_error
    t_coord = ts[0] + settle_time_after(ts, fe, ts[0], coordination_threshold)
    coordinated = jnp.isfinite(t_coord)
    at = jnp.interp(jnp.where(coordinated, t_coord, ts[0]), ts, pe)
    return Convergence(
        formation_error_initial=fe[0],
        formation_error_final=fe[-1],
        formation_error_max=jnp.max(fe),
        path_error_final=pe[-1],
        path_error_max=jnp.max(pe),
        coordination_time=t_coord,
        path_error_at_coordination=jnp.where(coordinated, at, jnp.nan),
        path_convergence_time=ts[0] + settle_time_after(ts, pe, ts[0], path_threshold),
    )


def report_names(design_name: str, values: dict) -> dict:
    """{thesis-report name: value} of a design from a Convergence.as_dict()."""
    return {k: values[v] for k, v in DESIGN_NAMES.get(design_name, {}).items()}
