"""Design 1 at the edge: config -> GroupAgreement, metrics, figures, summary rows.

Config tables (see README, 'Config format'): design, case, title, [simulation],
[vessels], [graph], [formation] (+ [[formation.steps]]), [path], [speed]
(+ [[speed.steps]]), [gains], [initial], optional [disturbance], [faults],
[report].
"""

from __future__ import annotations

import numpy as np

from .. import config as C
from ..designs.group_agreement import GroupAgreement
from ..speed import SpeedAssignment
from ..vessel import stack
from . import Scenario
from .fault_config import build_faults

# What the thesis reports, and the acceptance used by the tests and the summary.
THESIS = {
    "D1-1": {
        "z_inf_final": ("~1e-6 (Fig. 3.7a)", 1e-5, 1000.0),  # at the end of the case's 1000 s run (the thesis states no length)
        "q_inf_final": ("~1e-5 (Fig. 3.7a)", 1e-4, 1000.0),
        "theta_rate_error_final": ("~1e-7 (Fig. 3.7b)", 1e-6, 1000.0),
    },
    "D1-2": {
        "path_speed_mean_window": ("theta_dot ~ 0 for t in ~[100, 300] s (Fig. 3.9b)", 0.3, "window"),
    },
    "D1-3": {
        "z_pos_inf_initial": ("large FRP position sync errors from one vessel's heading (Fig. 3.11a)", None),
    },
    # Chapter 4 (Sec. 4.2.2) and Appendix D; docs/chapter4.md
    "D1-sat": {
        "z_inf_max_after": ("<= 1.6 after 500 s (Fig. 4.2a)", 1.6),
        "q_inf_max_after": ("<= 0.85 after 500 s (Fig. 4.2a); an independent physical limit gives 0.90-0.98", 0.85),
    },
    "D1-blackout": {
        "z_inf_max_after": ("formation kept around the drifting vessel (Fig. 4.14)", None),
        "z_inf_end": ("steady sync errors after the blackout (Fig. 4.14)", None),
    },
    "paper-blackout": {
        "failed_east_at_fault": ("~1250 m east at 550 s (Appendix D, Sec. VI)", None),
        "z_inf_max_after": ("sync errors after the blackout 'within reasonable limits' (Fig. 2)", None),
        "z_inf_end": ("steady-state sync errors (Fig. 2)", None),
    },
}

# The thesis's words beside the generic fault rows (summary.fault_rows).
NOTES = {
    "D1-sat": {"speed": "the formation travels at the maximum speed vessel 3 allows (Fig. 4.3a)"},
    "D1-blackout": {
        "formation": "the other two keep the formation around the drifting vessel (Fig. 4.13)",
        "path": "they 'forget' the path after the blackout",
    },
    "paper-blackout": {
        "position": "east ~1250 m at 550 s",
        "drift": "drifts south-east at ~0.6 m/s (time not stated)",
        "formation": "the others follow it (Fig. 1)",
        "path": "the operational vessels abandon the formation mission",
    },
}


def build_formation(sec, r):
    return C.build_schedule(sec, "l", (r, 3), "steps", default_order=3, default_bandwidth=0.05)


def build_speed(sec, path):
    U_d = C.build_schedule(sec, "U_d", None, "steps", default_order=2, default_bandwidth=0.05)
    if float(np.min(np.asarray(U_d.levels))) < 0:
        raise C.ConfigError(f"{sec.field('U_d')}: the desired speed must stay >= 0")
    mu = sec.number("mu_gain", 1.0, positive=True)
    sec.finish()
    return SpeedAssignment(path=path, U_d=U_d, mu_gain=mu)


def build_guidance_gains(g: C.Section, r: int, p: int, K_d_key: str = "K_d"):
    """The gains of Design 1's laws (3.9), (3.19)-(3.22), validated (Table 3.1 'Parameters')."""
    out = {}
    out["K_d"] = C.per_vessel_matrix(g, K_d_key, r, kind="spd")
    A = C.gain_matrix(g, "A", 3, "hurwitz")
    if g.has("P") and g.has("Q"):
        raise C.ConfigError(f"{g.field('P')} and {g.field('Q')} are both given; give P, or Q to compute P from A")
    if g.has("Q"):
        Q = C.gain_matrix(g, "Q", 3, "spd")
        P = C.lyapunov_P(A, Q)
    else:
        P = C.gain_matrix(g, "P", 3, None)
        C.check_lyapunov_pair(A, P, g.field("P"))
    out["A"], out["P"] = A, P
    out["L1"] = C.block_diagonal_gain(g, "L1", p, "links")
    out["L2"] = C.gain_matrix(g, "L2", 3, "psd", np.zeros((3, 3)))
    out["potential"] = C.build_potential(g.raw("potential"), g.field("potential"))
    out["sigma1"] = C.build_activation(g.raw("sigma1"), g.field("sigma1"))
    out["sigma2"] = C.build_activation(g.raw("sigma2"), g.field("sigma2"))
    out["beta"] = C.build_activation(g.raw("beta", {"kind": "one"}), g.field("beta"))
    return out


def build_initial(sec, r, theta_required=True):
    eta = sec.array("eta", (r, 3))
    nu = sec.array("nu", (r, 3), np.zeros((r, 3)))
    theta = sec.number("theta") if theta_required else None
    return eta, nu, theta


def header(sec: C.Section):
    case = sec.string("case", "custom")
    title = sec.string("title", case)
    return case, title


def build_mission(sec: C.Section, r: int):
    """[graph], [path], [formation], [speed] of the group-agreement designs (1 and 2)."""
    B, leader = C.build_graph(sec.section("graph"), r)
    path = C.build_path(sec.section("path"))
    fsec = sec.section("formation")
    formation = build_formation(fsec, r)
    fsec.finish()
    speed = build_speed(sec.section("speed"), path)
    return B, leader, path, formation, speed


def build(sec: C.Section, text: str = "") -> Scenario:
    case, title = header(sec)
    ts, settings = C.build_simulation(sec.section("simulation"), GroupAgreement.default_solver)
    vessels = C.build_vessels(sec.section("vessels"))
    r = len(vessels)
    B, leader, path, formation, speed = build_mission(sec, r)
    g = sec.section("gains")
    gains = build_guidance_gains(g, r, B.shape[1])
    # frame of the damping gain: the thesis's (3.9) ("body") or the paper's (19) of Appendix D ("earth")
    gains["damping_frame"] = g.string("damping_frame", "body", choices=("body", "earth"))
    mu_extra = g.number("mu_gain", None) if g.has("mu_gain") else None
    g.finish()
    if mu_extra is not None:
        raise C.ConfigError(f"{g.field('mu_gain')} belongs in [speed], not [gains]")
    b = C.build_disturbance(sec.section("disturbance", None))
    faults = build_faults(sec, r, "design1", np.asarray(B))
    isec = sec.section("initial")
    eta0, nu0, theta0 = build_initial(isec, r)
    isec.finish()
    options = C.report_options(
        sec.section("report", None), {"coordination_threshold": 0.1, "path_threshold": 1.0, "window": [100.0, 300.0], "after": None}
    )
    sec.finish()
    design = GroupAgreement(
        vessels=stack(vessels),
        B=np.asarray(B),
        path=path,
        formation=formation,
        speed=speed,
        disturbance=np.asarray(b),
        faults=faults,
        leader=leader,
        **gains,
    )
    y0 = design.initial_state(eta0, nu0, theta0)
    return Scenario("design1", case, title, design, y0, ts, settings, text, THESIS.get(case, {}), options)


# ------------------------------------------------------------------ metrics
def metrics(sc: Scenario, ds, conv: dict) -> dict:
    """What metrics.json adds to the metrics of metrics/ (README, 'Output format'): the
    thesis's names for the convergence metrics `conv` (metrics.convergence: the same
    numbers) and the report window. The per-design and fault-case metrics are
    metrics.scenario's, which a study's table carries too."""
    from ..metrics.convergence import report_names

    return report_names(sc.design_name, conv) | {"window_s": list(sc.options.get("window", [100.0, 300.0]))}


def summary_rows(sc: Scenario, m: dict) -> list[tuple]:
    """(case, quantity, thesis, measured, ok) rows for the reproduction table."""
    from ..summary import fault_rows, threshold_rows

    rows = threshold_rows(sc, m) + fault_rows(sc, m, NOTES.get(sc.case))
    rows.append((sc.case, "coordination time |z|_inf < %g" % sc.options["coordination_threshold"], "", f"{m['coordination_time_s']:.0f} s", ""))
    rows.append((sc.case, "|q|_inf when coordinated", "q still large (sync before path)", f"{m['q_inf_at_coordination']:.3g}", ""))
    rows.append((sc.case, "surge speed of vessel 2 at end vs U_d", "follows U_d", f"{m['surge_final'][1]:.4f} vs {m['U_d_final']:.4f}", ""))
    rows.append((sc.case, "max |sway| per vessel", "", ", ".join(f"{v:.2f}" for v in m["max_abs_sway"]), ""))
    rows.append((sc.case, "min distance between vessels", "", f"{m['min_distance']:.1f} m at {m['min_distance_time']:.0f} s (vessels {m['min_distance_pair'][0]} and {m['min_distance_pair'][1]})", ""))
    return rows


# ------------------------------------------------------------------ figures
def error_norms(ds) -> dict:
    """The error norms its errors figure shows (label -> (T,) array); `formation-jax compare` overlays them."""
    from ..plotting import sync_path_norms

    return sync_path_norms(ds)


def figures(sc: Scenario, ds, outdir) -> list[str]:
    import matplotlib.pyplot as plt

    from .. import plotting as P

    ds = P.finite_part(ds)  # a solve that stopped early is plotted up to where it got
    t = ds.time.values
    failures, events, limits = P.fault_annotations(sc.design.faults)
    files = []
    fig, ax = plt.subplots(figsize=(8, 7))
    P.north_east(ax, ds.eta.values, path_xy=P.path_xy(sc.design.path, ds.theta.values), pd=ds.p_d.values, n_ships=9)
    P.mark_failures(ax, ds.eta.values, t, failures)
    ax.set_title(f"{sc.case}: north-east positions (Figs. 3.3, 4.1, 4.13)", fontsize=10)
    files.append(P.save(fig, outdir / "north_east.png"))
    bounds = P.after_bounds(sc, {"z_inf": P.Z_INF + " max", "q_inf": P.Q_INF + " max"})
    files.append(P.sync_path_errors(ds, outdir / "errors.png", f"{sc.case}: synchronization and path errors (Figs. 3.7a, 3.9a, 4.2a, 4.14)",
                                    bounds=bounds, events=events))

    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    axes[0].semilogy(t, np.maximum(np.abs(ds.theta_dot.values - ds.v_s.values), 1e-16), lw=1.0)
    axes[0].set_ylabel(r"$|\dot\theta - v_s|$ [1/s]")
    axes[0].set_title(f"{sc.case}: speed assignment error (Fig. 3.7b) and path speed (Fig. 3.9b)", fontsize=10)
    axes[1].plot(t, ds.theta_dot.values, lw=1.0)
    axes[1].set_ylabel(r"$\dot\theta$ [1/s]")
    axes[1].set_xlabel("time [s]")
    for a in axes:
        a.grid(True, lw=0.3)
    files.append(P.save(fig, outdir / "theta_rate.png"))

    fig = P.surge_limits(P.speeds(ds.nu.values, t, title_prefix=f"{sc.case}: "), limits, t)
    for ax in fig.axes:
        P.event_lines(ax, events)
    files.append(P.save(fig, outdir / "speeds.png"))
    return files
