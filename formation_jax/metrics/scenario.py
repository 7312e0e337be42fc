"""The per-design metrics of one scenario (pure JAX, one implementation for a run's
metrics.json and a study's or sweep's table).

They are reductions of the states and the closed loop's signals (`design.evaluate`) at the
output times ts: a single run computes them on its saved trajectory (pipeline.run), a
study or a sweep inside its vmapped solve on the states it saved at the same times
(simulate.solve_summary). Definitions (the per-design rows of the README's "Output
format"; t the output times, x[-1] the value at the last one):

Designs 1 and 2 (the group-agreement guidance layer, (3.50)-(3.60)):
    theta_rate_error_final   |theta_dot - v_s| at the end
    surge_final              u_i at the end, per vessel [m/s]
    U_d_final                U_d at the end [m/s]
    max_abs_sway             max over t of |v_i|, per vessel [m/s]
Design 1:
    z_pos_inf_initial        max |z| over the links' north and east entries at ts[0] [m]
    path_speed_mean_window   mean |p_d^theta theta_dot| over the report window [m/s] (NaN if
                             no output time falls in it)
Design 2 (s_1 = nu - nu_r (3.98), b_tilde = b - b_hat; |.| the inf-norm over the 3 DOF):
    s1_inf_final, s1_inf_final_per_vessel, s1_inf_max_per_vessel, b_tilde_inf_final,
    b_tilde_inf_final_per_vessel, b_tilde_relative_final (|b_tilde|/|b|; NaN if b = 0),
    b_hat_final (r, 3), tracking_time_s (the settling time of max_i |s_1i| below
    tracking_threshold, metrics.safety.settle_time_after), surge2_error_final (|u_2 - U_d|
    at the end), max_abs_tau (3,), lyapunov_initial, lyapunov_final,
    lyapunov_max_increase (the largest rise of V between two output times, >= 0),
    s1_inf_max_after_per_vessel, b_tilde_inf_max_after_per_vessel (max over t >= t_after:
    report.after, or the fault start; NaN without either)
Design 3 (t_c the coordination time, metrics.convergence; "after coordination": t >= t_c +
settle_margin; the end window: t >= t[-1] - end_window; t_move the first time sigma_1 >
0.5, NaN if never):
    z1_inf_end_max, zeta3_tilde_end_max, cross_track_end_max, along_track_end_max
    zeta3_tilde_final, cross_track_final, along_track_final, frame_surge_final, U_d_final
    sigma1_max_while_uncoordinated   max sigma_1 while |z_1|_inf >= coordination_threshold (0 if never)
    frame_travel_before_coordination_m   trapezoid of U_d sigma_1 over t <= t_c (all t if t_c = inf)
    frame_start_time_s       t_move
    zeta3_tilde_at_coordination   |zeta3_tilde| interpolated at t_c (NaN if t_c = inf)
    max_abs_sway_after_coordination, frame_sway_max_abs_after_coordination (NaN if empty)
    max_abs_sway             per vessel
    frame_turn_rad, vessel_turn_rad   zeta_3 and psi_i at t_move (the last output time if
                             F never moves) minus at ts[0]; vessel_turn_rad per vessel
Every design also gets the fault-case metrics of its chain (fault_case.py) of its error
series (ERRORS: |z|_inf, |q|_inf; Design 3 |z_1|_inf, |zeta3_tilde|, |s|, |e|).

    series(design, ts, xs)                 {name: (T, ...)}: the states xs and the signals
    design_metrics(name, design, options, ts, s, conv)   {name: array}
    columns(values)                        {column: scalar}: a vector NAME as NAME_1, ...,
                                           a matrix as NAME_i_j (1-based)
    metric_names(sc), column_names(sc)     of a Scenario's design, without solving
    fault_case_columns(name, values)       the fault-case ones (a healthy twin skips them)
    as_json(values, sc)                    metrics.json's form of them

`options` is the scenario's [report] dict (thresholds and windows, static numbers).
"""

from __future__ import annotations

import itertools
import weakref

import jax
import jax.numpy as jnp
import numpy as np

from . import fault_case
from ..closed_loop import evaluate_at
from .reduce import max_where, mean_where, nearest_index, solved_rows
from .safety import settle_time_after
from .windows import after_start

NAN = jnp.nan


def series(design, ts, xs) -> dict:
    """The states `xs` (leaves with a leading time axis) and every signal of
    `design.evaluate` at the output times `ts`, by name."""
    sig = evaluate_at(design, ts, xs)
    sig.pop("derivative", None)
    return {**xs, **sig}


def guidance(s) -> dict:
    """Designs 1 and 2: the guidance layer's final values and the largest sway."""
    return {
        "theta_rate_error_final": jnp.abs(s["theta_dot"][-1] - s["v_s"][-1]),
        "surge_final": s["nu"][-1, :, 0],
        "U_d_final": s["U_d"][-1],
        "max_abs_sway": jnp.max(jnp.abs(s["nu"][:, :, 1]), axis=0),
    }


def guidance_fault_case(design, formation, options, ts, s) -> dict:
    """Designs 1 and 2: the fault-case metrics (fault_case.py) of the guidance layer's error
    norms |z|_inf and |q|_inf, the speed of p_d(theta), the weight sigma_2 beta and l_i(t)."""
    errors = {"z_inf": jnp.max(jnp.abs(s["z"]), axis=(1, 2)), "q_inf": jnp.max(jnp.abs(s["q"]), axis=1)}
    return fault_case.metrics(design, options, ts, s, errors, s["path_speed"], s["sigma2"] * s["beta"],
                              jax.vmap(formation)(ts))


def design1(design, options, ts, s, conv) -> dict:
    w0, w1 = options.get("window", [100.0, 300.0])
    return guidance(s) | guidance_fault_case(design, design.formation, options, ts, s) | {
        "z_pos_inf_initial": jnp.max(jnp.abs(s["z"][0, :, :2])),
        "path_speed_mean_window": mean_where(jnp.abs(s["path_speed"]), (ts >= w0) & (ts <= w1)),
    }


def design2(design, options, ts, s, conv) -> dict:
    s1 = jnp.max(jnp.abs(s["s1"]), axis=2)  # (T, r)
    bt = jnp.max(jnp.abs(s["b_tilde"]), axis=2)
    b = jnp.asarray(design.disturbance, float)
    out = guidance(s) | guidance_fault_case(design, design.guidance.formation, options, ts, s)
    surge, U = out["surge_final"], out["U_d_final"]
    lyap = s["lyapunov"]
    rise = jnp.max(jnp.diff(lyap), initial=0.0) if lyap.shape[0] > 1 else jnp.asarray(0.0)
    w = (ts >= after_start(design.faults, options.get("after"))) & solved_rows(s["eta"], s["nu"])
    return out | {
        "s1_inf_final": jnp.max(s1[-1]),
        "s1_inf_final_per_vessel": s1[-1],
        "s1_inf_max_per_vessel": jnp.max(s1, axis=0),
        "b_tilde_inf_final": jnp.max(bt[-1]),
        "b_tilde_inf_final_per_vessel": bt[-1],
        "b_tilde_relative_final": jnp.where(jnp.any(b != 0), jnp.max(bt[-1]) / jnp.maximum(jnp.max(jnp.abs(b)), 1e-300),
                                            NAN),
        "b_hat_final": s["b_hat"][-1],
        "tracking_time_s": ts[0] + settle_time_after(ts, jnp.max(s1, axis=1), ts[0], options["tracking_threshold"]),
        "surge2_error_final": jnp.abs(surge[min(1, surge.shape[0] - 1)] - U),
        "max_abs_tau": jnp.max(jnp.abs(s["tau"]), axis=(0, 1)),
        "lyapunov_initial": lyap[0],
        "lyapunov_final": lyap[-1],
        "lyapunov_max_increase": rise,
        "s1_inf_max_after_per_vessel": max_where(s1, w),
        "b_tilde_inf_max_after_per_vessel": max_where(bt, w),
    }


def design3(design, options, ts, s, conv) -> dict:
    z1 = jnp.max(jnp.abs(s["z1"]), axis=(1, 2))
    zt, e, st = jnp.abs(s["zeta3_tilde"]), jnp.abs(s["cross_track"]), jnp.abs(s["along_track"])
    s1, fv = s["sigma1"], s["frame_velocity"]
    t_c = jnp.asarray(conv.coordination_time, float)
    unc = z1 >= options["coordination_threshold"]
    after = ts >= t_c + options["settle_margin"]  # false throughout when t_c = inf
    end = ts >= ts[-1] - options["end_window"]
    moving = s1 > 0.5
    t_move = jnp.where(jnp.any(moving), ts[jnp.argmax(moving)], NAN)
    # trapezoid of U_d sigma_1 over t <= t_c (the whole run if t_c = inf)
    v = s["U_d"] * s1
    t_end = jnp.where(jnp.isfinite(t_c), t_c, ts[-1])
    seg = (ts[1:] <= t_end)
    travel = jnp.sum(jnp.where(seg, 0.5 * (v[1:] + v[:-1]) * jnp.diff(ts), 0.0))
    k = nearest_index(ts, t_move)
    sway = jnp.abs(s["nu"][:, :, 1])
    l = jax.vmap(design.formation)(ts)
    if "psi_c" in s:  # relative headings from algorithm (3.188): the filter states
        l = l.at[:, :, 2].set(s["psi_c"][:, :, 0])
    faults = fault_case.metrics(design, options, ts, s, {"z1_inf": z1, "zeta3_tilde": zt, "along_track": st,
                                                         "cross_track": e}, fv[:, 0], s1, l)
    return faults | {
        "z1_inf_end_max": max_where(z1, end),
        "zeta3_tilde_end_max": max_where(zt, end),
        "cross_track_end_max": max_where(e, end),
        "along_track_end_max": max_where(st, end),
        "zeta3_tilde_final": zt[-1],
        "cross_track_final": e[-1],
        "along_track_final": st[-1],
        "sigma1_max_while_uncoordinated": max_where(s1, unc, empty=0.0),
        "frame_travel_before_coordination_m": travel,
        "frame_start_time_s": t_move,
        "zeta3_tilde_at_coordination": jnp.where(jnp.isfinite(t_c), jnp.interp(t_c, ts, zt), NAN),
        "max_abs_sway_after_coordination": max_where(jnp.max(sway, axis=1), after),
        "max_abs_sway": jnp.max(sway, axis=0),
        "frame_surge_final": fv[-1, 0],
        "frame_sway_max_abs_after_coordination": max_where(jnp.abs(fv[:, 1]), after),
        "U_d_final": s["U_d"][-1],
        "frame_turn_rad": s["zeta"][k, 2] - s["zeta"][0, 2],
        "vessel_turn_rad": s["eta"][k, :, 2] - s["eta"][0, :, 2],
    }


_DESIGNS = {"design1": design1, "design2": design2, "design3": design3}
# the error series of each design's fault-case metrics (fault_case.py)
ERRORS = {"design1": ("z_inf", "q_inf"), "design2": ("z_inf", "q_inf"),
          "design3": ("z1_inf", "zeta3_tilde", "along_track", "cross_track")}


def design_metrics(design_name: str, design, options: dict, ts, s, conv) -> dict:
    """The per-design metrics (module docstring) of one scenario from its series `s`
    (`series`) at `ts`, with its Convergence `conv` and [report] `options`, by name in
    alphabetical order. Pure JAX."""
    ts = jnp.asarray(ts, float)
    values = _DESIGNS[design_name](design, options, ts, s, conv)
    return {k: jnp.asarray(values[k], float) for k in sorted(values)}  # sorted, as a pytree of them is


def columns(values: dict) -> dict:
    """{column: scalar}: scalars as they are, a vector NAME as NAME_1, ..., NAME_k and a
    matrix as NAME_i_j (1-based), in a table's column order."""
    out = {}
    for name, v in values.items():
        shape = np.shape(v)
        if not shape:
            out[name] = v
            continue
        for idx in itertools.product(*(range(n) for n in shape)):
            out[name + "".join(f"_{i + 1}" for i in idx)] = v[idx]
    return out


_SHAPES = {}  # id(Scenario) -> (weak reference to it, {name: shape}): traced once per scenario


def _shapes(sc) -> dict:
    """{name: shape} of the per-design metrics of a Scenario (traced, not solved; kept on
    disk per structure, `_stored_shapes`)."""
    hit = _SHAPES.get(id(sc))
    if hit is None or hit[0]() is not sc:
        hit = _SHAPES[id(sc)] = (weakref.ref(sc), _stored_shapes(sc))
    return hit[1]


def _stored_shapes(sc) -> dict:
    """`_trace_shapes` of the Scenario's structure, from the cache folder (aot.cache_root()
    / "shapes") if a process has traced it before. A warm study or sweep loads its block
    program from disk and would otherwise trace the closed loop only for these shapes
    (~1 s). The key is the exported programs' (aot.structure_key: this package's source, the
    design's and the initial state's structure and leaf shapes) with the design's name and
    the [report] options, which decide which metrics there are."""
    import json

    import equinox as eqx

    from .. import aot

    dyn, static = eqx.partition((sc.design, sc.y0), eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dyn)
    extra = sc.design_name + json.dumps(sc.options, sort_keys=True, default=repr) + repr(
        jax.tree_util.tree_leaves(static))
    path = aot.cache_root() / "shapes" / f"{aot.structure_key('shapes', treedef, leaves, sc.settings, extra)}.json"
    try:
        return {k: tuple(v) for k, v in json.loads(path.read_text()).items()}
    except (OSError, ValueError, TypeError, AttributeError):  # absent or damaged: traced again
        shapes = _trace_shapes(sc)
    try:
        aot.write_atomic(path, (json.dumps({k: list(v) for k, v in shapes.items()}) + "\n").encode())
    except OSError:  # a read-only cache folder: traced in every process
        pass
    return shapes


def _trace_shapes(sc) -> dict:
    from .convergence import NAMES, Convergence

    ts = jnp.asarray(sc.ts, float)[:3]
    xs = jax.tree_util.tree_map(lambda v: jnp.broadcast_to(jnp.asarray(v), (ts.shape[0],) + jnp.shape(v)), sc.y0)
    conv = Convergence(*(jnp.zeros(()) for _ in NAMES))
    out = jax.eval_shape(lambda: design_metrics(sc.design_name, sc.design, sc.options, ts, series(sc.design, ts, xs),
                                                conv))
    return {k: v.shape for k, v in out.items()}


def metric_names(sc) -> list[str]:
    """The per-design metrics of a Scenario, by name (metrics.json keys)."""
    return list(_shapes(sc))


def metric_shapes(sc) -> dict:
    """{name: shape} of the per-design metrics of a Scenario."""
    return dict(_shapes(sc))


def column_names(sc) -> list[str]:
    """The table columns of a Scenario's per-design metrics (`columns`)."""
    return list(columns({k: np.zeros(shape) for k, shape in _shapes(sc).items()}))


def fault_case_columns(design_name: str, values: dict) -> list[str]:
    """The columns of the fault-case metrics among `values` (name -> array) of a design:
    what a healthy twin, which has no fault, does not compare."""
    names = fault_case.names(ERRORS[design_name])
    return list(columns({k: v for k, v in values.items() if k in names}))


def fault_case_column_names(sc) -> list[str]:
    """`fault_case_columns` of a Scenario, without solving."""
    return fault_case_columns(sc.design_name, {k: np.zeros(shape) for k, shape in _shapes(sc).items()})


def as_json(values: dict, sc) -> dict:
    """The per-design metrics of a Scenario `sc` as metrics.json holds them: plain numbers
    and lists, the fault-case groups that apply to its chain (fault_case.for_json) with
    what the chain says of itself (fault_case.echoes)."""
    faulty = fault_case.names(ERRORS[sc.design_name])
    own = {k: (np.asarray(v).tolist() if np.ndim(v) else float(v)) for k, v in values.items() if k not in faulty}
    return own | fault_case.for_json({k: v for k, v in values.items() if k in faulty},
                                     fault_case.echoes(sc.design.faults, sc.options))
