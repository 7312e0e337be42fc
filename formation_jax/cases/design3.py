"""Design 3 at the edge: config -> LosManeuvering, metrics, figures, summary rows.

Config tables: design, case, title, [simulation] (as every design, plus
`root_finder` = "Chord" | "VeryChord" | "Newton" for the Kvaerno stages and
`root_find_max_steps`; an error with the Rosenbrock solvers Rodas5P, Rodas4, Ros3P), [vessels], [formation] (l, [[formation.steps]],
relative_heading, omega_l, sigma3), [path], [speed] (U_d, [[speed.steps]]),
[gains] (A1, P1 or Q1, K_d, A_zeta, L, mu_theta, mu_zeta, rho, k_zeta3, Delta,
sigma1, sigma2), [initial] (eta, nu, theta, zeta, omega_zeta), optional
[disturbance], [faults], [report].
"""

from __future__ import annotations

import numpy as np

from .. import config as C
from ..activation import Exponential
from ..designs.los_maneuvering import LosManeuvering
from ..vessel import stack
from . import Scenario
from .design1 import header
from .fault_config import build_faults


# What the thesis reports, and the acceptance used by the tests and the summary.
THESIS = {
    "D3-1": {
        "z1_inf_end_max": ("~1e-4 at the end (Fig. 3.20a)", 1e-3, 1200.0),  # the last 100 s of the case's 1200 s run (configs/design3_case1.toml)
        "zeta3_tilde_end_max": ("~1e-5 at the end (Fig. 3.20b)", 1e-4, 1200.0),
        "cross_track_end_max": ("~1e-3 at the end (Fig. 3.21)", 1e-2, 1200.0),
        "along_track_end_max": ("~1e-2 at the end (Fig. 3.21)", 1e-1, 1200.0),
        "frame_travel_before_coordination_m": ("F moves only after |z1|_inf converged (Figs. 3.20, 3.23)", 10.0, "coordination"),
    },
    "D3-2": {
        "max_abs_sway_after_coordination": ("no sway shortly after coordination (Fig. 3.25b)", 0.05, "coordination"),
        "z1_inf_end_max": ("|z1|_inf converges (Fig. 3.26a)", 1e-2, 1200.0),
    },
    # Chapter 4 (Sec. 4.2.2, 4.2.3); docs/chapter4.md
    "D3-sat": {
        "z1_inf_max_after": ("<= 1.65 after 500 s (Fig. 4.9a)", 1.65),
        "zeta3_tilde_max_after": ("<= 0.01 rad after 500 s (Fig. 4.9b)", 0.01),
        "along_track_max_after": ("|s| <= 0.35 m after 500 s (Fig. 4.10)", 0.35),
        "cross_track_max_after": ("|e| <= 0.3 m after 500 s (Fig. 4.10)", 0.3),
    },
    "D3-blackout": {
        "spacing_error_end": ("positions kept (Fig. 4.20)", None),
        "relative_heading_error_end": ("relative headings not kept (Fig. 4.20)", None),
    },
    "D3-swap": {
        "frame_turn_rad": ("F rotates by pi (Sec. 4.2.3)", None),
        "min_distance": ("no collision (Sec. 4.2.3); criterion: the 10 m safety distance", (">=", 10.0)),
    },
}

NOTES = {
    "D3-sat": {"speed": "F travels at the speed vessel 3 allows (Figs. 4.11a, 4.12)"},
    "D3-blackout": {
        "formation": "the formation is kept in terms of position (Figs. 4.20, 4.21a)",
        "heading": "the relative headings are not kept",
        "path": "",
    },
}


# ------------------------------------------------------------------- build
def _decreasing_to_zero(act, field):
    """sigma_1 and sigma_3 must satisfy (3.148a)-(3.148b): sigma(0) = 1 and sigma -> 0."""
    if not isinstance(act, Exponential) or float(act.floor) != 0.0:
        raise C.ConfigError(
            f"{field} must tend to 0 for large errors (3.148b); use {{kind = \"exp\", rate = ...}} with floor = 0"
        )
    return act


def build_gains(g: C.Section, r: int):
    """The parameters of Table 3.3, validated."""
    out = {}
    A1 = C.per_vessel_matrix(g, "A1", r, kind=None)
    for k, A in enumerate(A1):
        C.check_hurwitz(A, g.field("A1") if r == 1 else f"{g.field('A1')}[{k + 1}]")
    if g.has("P1") and g.has("Q1"):
        raise C.ConfigError(f"{g.field('P1')} and {g.field('Q1')} are both given; give P1, or Q1 to compute P1 from A1")
    if g.has("Q1"):
        Q1 = C.per_vessel_matrix(g, "Q1", r, kind="spd")
        P1 = np.stack([C.lyapunov_P(A, Q) for A, Q in zip(A1, Q1)])
    else:
        P1 = C.per_vessel_matrix(g, "P1", r, kind="spd")
        for k, (A, P) in enumerate(zip(A1, P1)):
            C.check_lyapunov_pair(A, P, g.field("P1") if r == 1 else f"{g.field('P1')}[{k + 1}]")
    out["A1"], out["P1"] = A1, P1
    out["K_d"] = C.per_vessel_matrix(g, "K_d", r, kind="spd")
    out["A_zeta"] = C.gain_matrix(g, "A_zeta", 3, "spd")
    out["L"] = C.block_diagonal_gain(g, "L", r, "vessels")
    for key in ("mu_theta", "mu_zeta", "rho", "k_zeta3", "Delta"):
        out[key] = g.number(key, positive=True)
    out["sigma1"] = _decreasing_to_zero(C.build_activation(g.raw("sigma1"), g.field("sigma1")), g.field("sigma1"))
    out["sigma2"] = C.build_activation(g.raw("sigma2"), g.field("sigma2"))
    g.finish()
    return out


def build_formation(fsec: C.Section, r: int):
    formation = C.build_schedule(fsec, "l", (r, 3), "steps", default_order=3, default_bandwidth=0.05)
    rel = fsec.boolean("relative_heading", False)
    extra = {"relative_heading": rel}
    if rel:
        extra["omega_l"] = fsec.number("omega_l", 100.0, positive=True)
        extra["sigma3"] = _decreasing_to_zero(
            C.build_activation(fsec.raw("sigma3", {"kind": "exp", "rate": 0.2}), fsec.field("sigma3")),
            fsec.field("sigma3"),
        )
        headings = np.concatenate([np.asarray(formation.initial)[:, 2], np.asarray(formation.deltas)[..., 2].ravel()])
        if np.any(headings != 0):
            raise C.ConfigError(
                f"{fsec.field('l')}: the relative headings psi_ci (third column) are computed by algorithm (3.188) "
                "when relative_heading = true; set them to 0"
            )
    else:
        for key in ("omega_l", "sigma3"):
            if fsec.has(key):
                raise C.ConfigError(f"{fsec.field(key)} is only used with relative_heading = true")
    fsec.finish()
    return formation, extra


def build_speed(sec: C.Section):
    U_d = C.build_schedule(sec, "U_d", None, "steps", default_order=2, default_bandwidth=0.05)
    if np.any(np.asarray(U_d.levels) <= 0):
        raise C.ConfigError(f"{sec.field('U_d')}: the desired speed of F must stay > 0 (Assumption 6)")
    sec.finish()
    return U_d


def check_path_bounds(path, field):
    """Assumption 7: p_1 <= |p_d^theta| <= p_2 over the path's sample range (zero tangent is
    already rejected by config.build_path); also reject a non-finite curvature."""
    from ..paths import sample

    lo, hi = path.sample_range()
    th = np.linspace(float(lo), float(hi), 2001)
    d2 = np.asarray(sample(path, "d2", th))
    if not np.all(np.isfinite(d2)):
        k = int(np.argmax(~np.isfinite(d2).all(axis=1)))
        raise C.ConfigError(
            f"{field}: the second derivative of the path is not finite at theta = {float(th[k]):g}; "
            "Design 3 needs a C^3 path (Assumption 7)"
        )


def build(sec: C.Section, text: str = "") -> Scenario:
    case, title = header(sec)
    ts, settings = C.build_simulation(sec.section("simulation"), LosManeuvering.default_solver)
    vessels = C.build_vessels(sec.section("vessels"))
    r = len(vessels)
    formation, fextra = build_formation(sec.section("formation"), r)
    psec = sec.section("path")
    path = C.build_path(psec)
    check_path_bounds(path, psec.where)
    U_d = build_speed(sec.section("speed"))
    gains = build_gains(sec.section("gains"), r)
    b = C.build_disturbance(sec.section("disturbance", None))
    faults = build_faults(sec, r, "design3")
    isec = sec.section("initial")
    eta0 = isec.array("eta", (r, 3))
    nu0 = isec.array("nu", (r, 3), np.zeros((r, 3)))
    theta0 = isec.number("theta")
    zeta0 = isec.array("zeta", (3,))
    om0 = isec.array("omega_zeta", (3,), np.zeros(3))
    isec.finish()
    options = C.report_options(sec.section("report", None), {"coordination_threshold": 1.0, "path_threshold": 1.0, "settle_margin": 100.0, "end_window": 100.0, "after": None})
    sec.finish()
    design = LosManeuvering(
        vessels=stack(vessels),
        path=path,
        formation=formation,
        U_d=U_d,
        disturbance=np.asarray(b),
        faults=faults,
        **gains,
        **fextra,
    )
    y0 = design.initial_state(eta0, nu0, theta0, zeta0, om0)
    return Scenario("design3", case, title, design, y0, ts, settings, text, THESIS.get(case, {}), options)


# ------------------------------------------------------------------ metrics
def metrics(sc: Scenario, ds, conv: dict) -> dict:
    """What metrics.json adds to the metrics of metrics/ (README, 'Output format'): the
    thesis's names for the convergence metrics `conv` (metrics.convergence):
    z1_inf_initial, z1_inf_final and coordination_time_s are formation_error_initial,
    formation_error_final, coordination_time; and the end window. The per-design metrics
    (the end-window maxima, the frame's start and turn) and the fault-case metrics are
    metrics.scenario's."""
    from ..metrics.convergence import report_names

    return report_names(sc.design_name, conv) | {"end_window_s": float(sc.options["end_window"])}


def summary_rows(sc: Scenario, m: dict) -> list[tuple]:
    """(case, quantity, thesis, measured, ok) rows for the reproduction table."""
    from ..summary import fault_rows, threshold_rows

    rows = threshold_rows(sc, m) + fault_rows(sc, m, NOTES.get(sc.case))
    thr = sc.options["coordination_threshold"]
    rows.append((sc.case, f"coordination time |z1|_inf < {thr:g} m", "", f"{m['coordination_time_s']:.0f} s", ""))
    rows.append((sc.case, "F moves at U_d/2 (sigma_1 >= 0.5) from", "after coordination", f"{m['frame_start_time_s']:.0f} s", ""))
    rows.append((sc.case, "|zeta3 - psi_los| at coordination", "still large (LOS turn after coordination)", f"{m['zeta3_tilde_at_coordination']:.3g}", ""))
    rows.append((sc.case, "surge speed of F at end vs U_d", "U_d", f"{m['frame_surge_final']:.4f} vs {m['U_d_final']:.4f}", ""))
    rows.append((sc.case, "max |sway| per vessel", "", ", ".join(f"{v:.2f}" for v in m["max_abs_sway"]), ""))
    rows.append((sc.case, "min distance between vessels", "", f"{m['min_distance']:.1f} m at {m['min_distance_time']:.0f} s (vessels {m['min_distance_pair'][0]} and {m['min_distance_pair'][1]})", ""))
    return rows


# ------------------------------------------------------------------ figures
def error_norms(ds) -> dict:
    """The error norms its errors figure shows (label -> (T,) array); `formation-jax compare` overlays them."""
    return {r"$|z_1|_\infty$ [m or rad]": np.max(np.abs(ds.z1.values), axis=(1, 2)),
            r"$|\zeta_3 - \psi_{los}|$ [rad]": ds.zeta3_tilde.values}


def figures(sc: Scenario, ds, outdir) -> list[str]:
    import matplotlib.pyplot as plt

    from .. import plotting as P

    ds = P.finite_part(ds)  # a solve that stopped early is plotted up to where it got
    t = ds.time.values
    failures, events, limits = P.fault_annotations(sc.design.faults)
    files = []
    d = sc.design
    eta_d = ds.eta_d.values  # (T, r, 3)
    n_ships = 9

    def formation_bar(ax, idx):
        # the "formation bar" of Fig. 3.19: the desired positions eta_di joined by a line
        for k in idx:
            ax.plot(eta_d[k, :, 1], eta_d[k, :, 0], "-", color="tab:red", lw=1.5, alpha=0.8)
            ax.plot(eta_d[k, :, 1], eta_d[k, :, 0], "k.", ms=4)
        ax.plot(ds.zeta.values[:, 1], ds.zeta.values[:, 0], ":", color="k", lw=0.8, label="zeta (FRP of F)")

    fig, ax = plt.subplots(figsize=(8, 8))
    P.north_east(ax, ds.eta.values, path_xy=P.path_xy(d.path, ds.theta.values), pd=ds.path_point.values,
                 n_ships=n_ships, extra=formation_bar)
    P.mark_failures(ax, ds.eta.values, t, failures)
    ax.set_title(f"{sc.case}: north-east positions and the formation bar (Figs. 3.19, 3.24, 4.8, 4.20)", fontsize=10)
    files.append(P.save(fig, outdir / "north_east.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    P.log_series(ax, t, error_norms(ds), ylabel=P.NORM_AXIS,
                 title=f"{sc.case}: formation and LOS heading errors (Figs. 3.20, 3.26, 4.9, 4.21a)")
    P.bound_lines(ax, P.after_bounds(sc, {"z1_inf": r"$|z_1|_\infty$ max", "zeta3_tilde": r"$|\zeta_3 - \psi_{los}|$ max"}), t[-1])
    P.event_lines(ax, events)
    files.append(P.save(fig, outdir / "errors.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    P.log_series(ax, t, {"$|e|$ cross-track": ds.cross_track.values, "$|s|$ along-track": ds.along_track.values},
                 ylabel="[m]", title=f"{sc.case}: cross- and along-track errors of F (Figs. 3.21, 4.10)")
    P.bound_lines(ax, P.after_bounds(sc, {"cross_track": "$|e|$ max", "along_track": "$|s|$ max"}), t[-1])
    P.event_lines(ax, events)
    files.append(P.save(fig, outdir / "track_errors.png"))

    fig = P.surge_limits(P.speeds(ds.nu.values, t, title_prefix=f"{sc.case}: vessels' "), limits, t)
    for ax in fig.axes:
        P.event_lines(ax, events)
    files.append(P.save(fig, outdir / "speeds.png"))

    # headings relative to F against the prescribed psi_ci (blackout: not kept, Sec. 4.2.2.2; swap: turn by pi)
    fig, ax = plt.subplots(figsize=(8, 4))
    rel = ds.eta.values[:, :, 2] - ds.zeta.values[:, None, 2]
    rel = (rel + np.pi) % (2 * np.pi) - np.pi
    for i in range(rel.shape[1]):
        ax.plot(t, rel[:, i], color=P.color(i), lw=1.0, label=f"psi_{i + 1} - zeta_3")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[rad]")
    ax.set_title(f"{sc.case}: headings relative to F (prescribed: psi_ci)", fontsize=10)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    P.event_lines(ax, events)
    files.append(P.save(fig, outdir / "relative_headings_F.png"))

    fv = ds.frame_velocity.values
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    axes[0].plot(t, fv[:, 0], lw=1.0, label="surge of F")
    axes[0].plot(t, ds.U_d.values, "k--", lw=0.8, label="U_d")
    axes[1].plot(t, fv[:, 1], lw=1.0, label="sway of F")
    axes[0].set_ylabel("u_F [m/s]")
    axes[1].set_ylabel("v_F [m/s]")
    axes[1].set_xlabel("time [s]")
    axes[0].set_title(f"{sc.case}: surge and sway of the formation reference frame F (Fig. 3.23)", fontsize=10)
    for a in axes:
        a.grid(True, lw=0.3)
        a.legend(fontsize=8)
    files.append(P.save(fig, outdir / "frame_speeds.png"))

    if d.relative_heading:
        fig, ax = plt.subplots(figsize=(8, 4))
        for i in range(ds.psi_c.values.shape[1]):
            ax.plot(t, ds.psi_c.values[:, i, 0], color=P.color(i), lw=1.0, label=f"psi_c{i + 1}")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("[rad]")
        ax.set_title(f"{sc.case}: relative headings from algorithm (3.188)", fontsize=10)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
        files.append(P.save(fig, outdir / "relative_headings.png"))
    return files
