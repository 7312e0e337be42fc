"""Design 2 at the edge: config -> ClosedLoopGuidance, metrics, figures, summary rows.

Config tables: design, case, title, [simulation], [vessels] (the real vessels),
optional [virtual_vessels] (their models; default: the real ones), [graph],
[formation] (+ [[formation.steps]]), [path], [speed] (+ [[speed.steps]]),
[gains], [initial], optional [disturbance], [[faults]], [report].

[gains] holds the guidance gains of Design 1 with the virtual vessels' damping
gain K_dv (instead of K_d): K_dv, A, P (or Q), L1, L2, potential, sigma1,
sigma2, beta; and the tracking gains of the real vessels: K_d, K_p, Gamma,
Lambda (each one matrix/diagonal for all vessels or one per vessel).

A [[faults]] table with kind = "estimator_freeze" switches the bias estimator
(3.81) of its vessels off over its window (Sec. 4.2.2).

[initial]: eta, nu, theta; eta_v, nu_v default to eta, nu (the virtual vessels
start on the real ones); b_hat defaults to 0.
"""

from __future__ import annotations

import numpy as np

from .. import config as C
from ..designs.closed_loop_guidance import ClosedLoopGuidance
from ..designs.group_agreement import GroupAgreement
from ..faults import NoFaults
from ..vessel import stack
from . import Scenario
from .fault_config import build_faults
from .design1 import build_guidance_gains, build_mission, header

# What the thesis reports (Sec. 3.3.8, Figs. 3.14-3.17), and the acceptance used by the tests and the summary.
THESIS = {
    "D2-1": {
        "z_inf_final": ("~1e-7 (Fig. 3.14)", 1e-6, 1000.0),  # at the end of the case's 1000 s run (the thesis states no length)
        "q_inf_final": ("~1e-5 (Fig. 3.14)", 1e-4, 1000.0),
        "s1_inf_final": ("~1e-7 (Fig. 3.15)", 1e-6, 1000.0),
        "b_tilde_inf_final": ("~1e-2, against b of size 1e6 (Fig. 3.16)", 1e-2, 1000.0),
        "surge2_error_final": ("u_2 -> U_d = 4 m/s (Fig. 3.17a)", 1e-4, 1000.0),
    },
    # Chapter 4 (Sec. 4.2.2); docs/chapter4.md
    "D2-sat": {
        "z_inf_max_after": ("<= 3.3 after 500 s, estimator of vessel 3 off (Fig. 4.5)", 3.3),
        "q_inf_max_after": ("<= 3.0 after 500 s, estimator of vessel 3 off (Fig. 4.5)", 3.0),
    },
    "D2-sat-windup": {
        "z_inf_max_after": ("estimator on: wind-up destabilizes the loop; above the cured case's 3.3", (">=", 3.3)),
        "q_inf_max_after": ("above the cured case's 3.0", (">=", 3.0)),
    },
    "D2-blackout": {
        "z_inf_max_after": ("formation kept reasonably well, less smooth (Fig. 4.17)", None),
    },
}

NOTES = {
    "D2-sat": {"speed": "formation and path kept, stop-and-go oscillation (Fig. 4.7a)"},
    "D2-sat-windup": {"speed": "the saturation destabilizes the loop", "solve": "may blow up"},
    "D2-blackout": {
        "formation": "formation kept reasonably well (Fig. 4.16); errors from vessel 1's tracking error (Fig. 4.18)",
        "path": "",
    },
}


# ------------------------------------------------------------ validators
def tracking_gains(g: C.Section, r: int):
    """K_d, K_p, Gamma, Lambda of (3.76)-(3.81), checked as Table 3.2 'Parameters' requires."""
    K_d = C.per_vessel_matrix(g, "K_d", r, kind="spd")
    Gamma = C.per_vessel_matrix(g, "Gamma", r, kind="spd")
    K_p = C.per_vessel_matrix(g, "K_p", r, kind=None)
    Lam = C.per_vessel_matrix(g, "Lambda", r, kind=None)
    for k in range(r):
        fp = g.field("K_p") + (f"[{k + 1}]" if r > 1 and not np.array_equal(K_p[k], K_p[0]) else "")
        check_kp(K_p[k], fp)
    for k in range(r):
        fl = g.field("Lambda") + (f"[{k + 1}]" if r > 1 and not np.array_equal(Lam[k], Lam[0]) else "")
        if not np.all(np.isfinite(Lam[k])):
            raise C.ConfigError(f"{fl} has non-finite entries")
        KL = K_p[k] @ Lam[k]
        ev = np.linalg.eigvalsh(0.5 * (KL + KL.T))
        if ev.min() <= 0:
            raise C.ConfigError(
                f"{fl}: K_p Lambda has eigenvalue {ev.min():.3g} (symmetric part); "
                "(3.77) needs K_p Lambda positive definite"
            )
    return {"K_d": K_d, "Gamma": Gamma, "K_p": K_p, "Lambda": Lam}


def check_kp(K, field):
    """(3.76): K_p = diag(k_p, k_p, k_psi) with k_p, k_psi > 0 (so that K_p S^T is skew-symmetric)."""
    off = K - np.diag(np.diag(K))
    kp, kq, kpsi = np.diag(K)
    if np.any(off != 0) or kp != kq or kp <= 0 or kpsi <= 0 or not np.all(np.isfinite(K)):
        if np.any(off != 0):
            shown = "[" + ", ".join("[" + ", ".join(f"{x:g}" for x in row) + "]" for row in K) + "]"
        else:
            shown = "diag(" + ", ".join(f"{x:g}" for x in np.diag(K)) + ")"
        raise C.ConfigError(
            f"{field} = {shown} is not of the form diag(k_p, k_p, k_psi) with k_p, k_psi > 0 that (3.76) requires"
        )


def build(sec: C.Section, text: str = "") -> Scenario:
    case, title = header(sec)
    ts, settings = C.build_simulation(sec.section("simulation"), ClosedLoopGuidance.default_solver)
    vessels = C.build_vessels(sec.section("vessels"))
    r = len(vessels)
    vsec = sec.section("virtual_vessels", None)
    virtual = vessels if vsec is None else C.build_vessels(vsec, r_default=r)
    B, leader, path, formation, speed = build_mission(sec, r)
    g = sec.section("gains")
    gains = build_guidance_gains(g, r, B.shape[1], K_d_key="K_dv")
    track = tracking_gains(g, r)
    g.finish()
    b = C.build_disturbance(sec.section("disturbance", None))
    faults = build_faults(sec, r, "design2", np.asarray(B))
    isec = sec.section("initial")
    eta0 = isec.array("eta", (r, 3))
    nu0 = isec.array("nu", (r, 3), np.zeros((r, 3)))
    theta0 = isec.number("theta")
    eta_v0 = isec.array("eta_v", (r, 3), eta0)
    nu_v0 = isec.array("nu_v", (r, 3), nu0)
    b_hat0 = isec.array("b_hat", (r, 3), np.zeros((r, 3)))
    isec.finish()
    options = C.report_options(
        sec.section("report", None), {"coordination_threshold": 0.1, "path_threshold": 1.0, "tracking_threshold": 0.1, "after": None}
    )
    sec.finish()
    guidance = GroupAgreement(
        vessels=stack(virtual),
        B=np.asarray(B),
        path=path,
        formation=formation,
        speed=speed,
        disturbance=np.zeros(3),
        faults=NoFaults(),
        leader=leader,
        **gains,
    )
    design = ClosedLoopGuidance(
        guidance=guidance,
        vessels=stack(vessels),
        disturbance=np.asarray(b),
        faults=faults,
        **track,
    )
    y0 = design.initial_state(eta0, nu0, theta0, eta_v0, nu_v0, b_hat0)
    return Scenario("design2", case, title, design, y0, ts, settings, text, THESIS.get(case, {}), options)


# ------------------------------------------------------------------ metrics
def metrics(sc: Scenario, ds, conv: dict) -> dict:
    """What metrics.json adds to the metrics of metrics/ (README, 'Output format'): the
    thesis's names for the convergence metrics `conv` and the true bias b. The per-design
    metrics, tracking and estimation errors included, and the fault-case metrics are
    metrics.scenario's."""
    from ..metrics.convergence import report_names

    return report_names(sc.design_name, conv) | {"b_true": np.asarray(sc.design.disturbance).tolist()}


def summary_rows(sc: Scenario, m: dict) -> list[tuple]:
    """(case, quantity, thesis, measured, ok) rows for the reproduction table."""
    from ..summary import fault_rows, threshold_rows

    rows = threshold_rows(sc, m) + fault_rows(sc, m, NOTES.get(sc.case))
    if np.all(np.isfinite(m["b_tilde_inf_max_after_per_vessel"])):
        frozen = m.get("frozen_vessels", [])
        what = (f"estimator of vessel(s) {', '.join(map(str, frozen))} frozen at {m['frozen_at_s']:g} s" if frozen
                else "estimators on")
        rows.append((sc.case, f"max inf-norm of b_tilde_i after {m['after_s']:g} s, per vessel ({what})",
                     "the saturating vessel's estimate charges up" if "limited_vessels" in m else "",
                     ", ".join(f"{v:.3g}" for v in m["b_tilde_inf_max_after_per_vessel"]), ""))
        rows.append((sc.case, f"max inf-norm of s_1i after {m['after_s']:g} s, per vessel", "real vessels out of formation from time to time (Fig. 4.6)",
                     ", ".join(f"{v:.3g}" for v in m["s1_inf_max_after_per_vessel"]), ""))
    rows.append((sc.case, "inf-norm of s_1i at end, per vessel", "~1e-7", ", ".join(f"{v:.2g}" for v in m["s1_inf_final_per_vessel"]), ""))
    rows.append((sc.case, "inf-norm of b_tilde_i at end, per vessel", "~1e-2", ", ".join(f"{v:.2g}" for v in m["b_tilde_inf_final_per_vessel"]), ""))
    rows.append((sc.case, "inf-norm of b_tilde relative to b, at end", "~1e-8", f"{m['b_tilde_relative_final']:.2g}", ""))
    rows.append((sc.case, "surge speed of vessel 2 at end vs U_d", "converges to U_d", f"{m['surge_final'][min(1, len(m['surge_final']) - 1)]:.6f} vs {m['U_d_final']:.4f}", ""))
    rows.append((sc.case, "coordination time (inf-norm of z < %g)" % sc.options["coordination_threshold"], "", f"{m['coordination_time_s']:.0f} s", ""))
    rows.append((sc.case, "V (3.93): initial, final, max increase between saves", "non-increasing (3.96)", f"{m['lyapunov_initial']:.3g}, {m['lyapunov_final']:.2g}, {m['lyapunov_max_increase']:.2g}", ""))
    rows.append((sc.case, "min distance between vessels", "", f"{m['min_distance']:.1f} m at {m['min_distance_time']:.0f} s (vessels {m['min_distance_pair'][0]} and {m['min_distance_pair'][1]})", ""))
    return rows


# ------------------------------------------------------------------ figures
def error_norms(ds) -> dict:
    """The error norms its errors figure shows (label -> (T,) array); `formation-jax compare` overlays them."""
    from ..plotting import sync_path_norms

    return sync_path_norms(ds)


def figures(sc: Scenario, ds, outdir) -> list[str]:
    """Figs. 3.13-3.17: north-east plot, |z|/|q|, |s_1i| per vessel, |b_tilde_i| per vessel, surge and sway."""
    import matplotlib.pyplot as plt

    from .. import plotting as P

    ds = P.finite_part(ds)  # a solve that stopped early (the wind-up may) is plotted up to where it got
    t = ds.time.values
    failures, events, limits = P.fault_annotations(sc.design.faults)
    files = []
    path_xy = P.path_xy(sc.design.path, ds.theta.values)

    def virtual_tracks(ax, idx):
        eta_v = ds.eta_v.values
        for i in range(eta_v.shape[1]):
            ax.plot(eta_v[:, i, 1], eta_v[:, i, 0], color=P.color(i), lw=0.8, ls=":", alpha=0.8)

    fig, ax = plt.subplots(figsize=(8, 7))
    P.north_east(ax, ds.eta.values, path_xy=path_xy, pd=ds.p_d.values, n_ships=9, extra=virtual_tracks)
    P.mark_failures(ax, ds.eta.values, t, failures)
    ax.set_title(f"{sc.case}: north-east positions, virtual vessels dotted (Figs. 3.13, 4.4, 4.16)", fontsize=10)
    files.append(P.save(fig, outdir / "north_east.png"))

    bounds = P.after_bounds(sc, {"z_inf": P.Z_INF + " max", "q_inf": P.Q_INF + " max"})
    files.append(P.sync_path_errors(ds, outdir / "errors.png", f"{sc.case}: synchronization and path errors (Figs. 3.14, 4.5, 4.17)",
                                    bounds=bounds, events=events))
    for var, fname, label, fig_no, unit in (
        ("s1", "tracking_errors.png", r"$|s_{1i}|_\infty$", "3.15", P.NORM_UNIT),
        ("b_tilde", "bias_errors.png", r"$|\tilde b_i|_\infty$", "3.16", "[N or N m]"),
    ):
        title = f"{sc.case}: {label} per vessel (Fig. {fig_no})"
        files.append(P.per_vessel_log(t, np.max(np.abs(ds[var].values), axis=2), title, outdir / fname, unit))

    fig = P.surge_limits(P.speeds(ds.nu.values, t, title_prefix=f"{sc.case}: "), limits, t)
    fig.axes[0].set_title(f"{sc.case}: surge and sway speeds (Figs. 3.17, 4.7, 4.19)", fontsize=10)
    for ax in fig.axes:
        P.event_lines(ax, events)
    files.append(P.save(fig, outdir / "speeds.png"))

    # the bias estimates against the true b (the wind-up of Sec. 4.2.2.1)
    b = np.asarray(sc.design.disturbance)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for j, (ax, name) in enumerate(zip(axes, ("b_N [N]", "b_E [N]", "b_psi [N m]"))):
        for i in range(ds.b_hat.shape[1]):
            ax.plot(t, ds.b_hat.values[:, i, j], color=P.color(i), lw=1.0, label=f"b_hat, vessel {i + 1}")
        ax.axhline(b[j], color="k", ls="--", lw=0.8, label="b (true)")
        ax.set_ylabel(name)
        ax.grid(True, lw=0.3)
        P.event_lines(ax, events)
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"{sc.case}: bias estimates b_hat_i (3.81) and the true b", fontsize=10)
    axes[-1].set_xlabel("time [s]")
    files.append(P.save(fig, outdir / "bias_estimates.png"))
    return files
