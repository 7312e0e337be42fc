"""The reproduction summary (markdown): for each case, a link to its folder, the thesis's
reported magnitudes beside the measured ones, and its figures; then the solver statistics."""

from __future__ import annotations

import math
import os
from pathlib import Path


def _cell(x) -> str:
    """A markdown table cell: pipes inside it are escaped."""
    return str(x).replace("|", "\\|")


def _target(path, start) -> str:
    """A link target relative to the summary's folder, with '/' separators (<...> if it has spaces)."""
    rel = Path(os.path.relpath(path, start)).as_posix()
    return f"<{rel}>" if " " in rel else rel


NOT_EVALUATED = "not evaluated (window beyond the horizon)"


def beyond_horizon(sc, m: dict, key: str, until=None) -> bool:
    """Whether a criterion's time window reaches past the run's last output time, so that
    the run (e.g. shortened with --set simulation.t_final) cannot evaluate it. `until`: the
    end of the window in the thesis's run [s] (a value at the end of its figure), "window"
    (the case's report.window), "coordination" (after the coordination time, which the run
    must reach); without it, a "<name>_max_after" criterion needs the run to pass its
    start (report.after or the first fault)."""
    t_end = float(sc.ts[-1])
    if until == "window":
        return t_end < float(sc.options["window"][1])
    if until == "coordination":
        return not math.isfinite(m.get("coordination_time_s", float("nan")))
    if isinstance(until, (int, float)):
        return t_end < float(until)
    if key.endswith("_after"):
        return not m.get("after_s", float("nan")) < t_end
    return False


def threshold_rows(sc, m: dict) -> list[tuple]:
    """Rows for the case's thesis-reported quantities (sc.thesis: key -> (text, bound[, until])).

    bound: None (the value is shown), a number b (criterion value <= b) or (">=", b)
    (criterion value >= b, e.g. a wind-up that must exceed the cured case's bound). until:
    where the criterion's window ends (`beyond_horizon`); a run too short for it says
    NOT_EVALUATED instead of passing or failing. A value that is missing or not finite (a
    solve that stopped early) fails its criterion."""
    rows = []
    for key, (thesis, bound, *until) in sc.thesis.items():
        val = m.get(key, float("nan"))
        if bound is not None and beyond_horizon(sc, m, key, *until):
            op, b = bound if isinstance(bound, tuple) else ("<=", bound)
            rows.append((sc.case, f"{key} ({op} {b:g})", thesis, NOT_EVALUATED, ""))
            continue
        if bound is None:
            ok, crit = "", ""
        else:
            op, b = bound if isinstance(bound, tuple) else ("<=", bound)
            good = (val >= b) if op == ">=" else (val <= b)
            ok, crit = ("yes" if math.isfinite(val) and good else "NO"), f" ({op} {b:g})"
        rows.append((sc.case, key + crit, thesis, f"{val:.3g}", ok))
    return rows


def fault_rows(sc, m: dict, notes: dict | None = None) -> list[tuple]:
    """Rows of the fault-case metrics present in `m` (metrics/fault_case.py), with the
    thesis's words from `notes` (row kind -> text: "limit", "speed", "drift", "formation",
    "path", "solve")."""
    notes = notes or {}
    rows = []
    if "after_s" not in m:
        return rows
    c = sc.case
    if not m["solved_to_end"]:
        rows.append((c, "solve", notes.get("solve", ""), f"stopped at t = {m['solved_until_s']:.0f} s (metrics over the solved part)", "NO"))
    if "limited_vessels" in m:
        vs = ", ".join(map(str, m["limited_vessels"]))
        rows.append((c, f"max surge of vessel {vs} over the run vs u_max", notes.get("limit", f"u_max = {m['u_max']:g} m/s"),
                     ", ".join(f"{m['surge_max_limited'][v - 1]:.6f}" for v in m["limited_vessels"]) + f" (u_max {m['u_max']:g})",
                     "yes" if m["surge_excess_max"] <= 1e-4 else "NO"))
        rows.append((c, f"speed of the formation after {m['after_s']:g} s: mean; while vessel {vs} at u_max; otherwise",
                     notes.get("speed", "the speed the saturating vessel allows"),
                     f"{m['formation_speed_mean_after']:.2f}; {m['formation_speed_while_limited']:.2f} "
                     f"({100 * m['limited_fraction_after']:.0f} % of the time); {m['formation_speed_while_free']:.2f} m/s "
                     f"(U_d = {m['U_d_end']:g})", ""))
    if "failed_vessels" in m:
        vs = ", ".join(map(str, m["failed_vessels"]))
        x, y = m["failed_position_at_fault"]
        drift = "; ".join(f"{t:.0f} s: {sp:.2f} m/s, {crs:.0f} deg" for t, _, _, sp, crs in m["failed_drift"]
                          if math.isfinite(t))  # a sample past the solved part is NaN
        rows.append((c, f"vessel {vs} at the blackout ({m['failed_at_s']:g} s): north, east", notes.get("position", ""),
                     f"{x:.0f} m, {y:.0f} m", ""))
        rows.append((c, f"drift of vessel {vs}: speed over ground, course", notes.get("drift", ""), drift, ""))
        lo, hi = m["failed_course_range_deg"]
        rows.append((c, f"course range of vessel {vs} after the blackout; 1/u slope vs d_u/m_11", "",
                     f"{lo:.0f}-{hi:.0f} deg; {m['failed_inverse_surge_slope']:.4g} vs "
                     f"{m.get('failed_inverse_surge_slope_model', float('nan')):.4g} 1/m", ""))
        rows.append((c, "spacing error | |p_i - p_j| - |l_i - l_j| |: max after the blackout; at the end",
                     notes.get("formation", "formation kept around the drifting vessel"),
                     f"{m['spacing_error_max_after']:.2f} m; {m['spacing_error_end']:.2f} m", ""))
        rows.append((c, "relative heading error: max after the blackout; at the end", notes.get("heading", ""),
                     f"{m['relative_heading_error_max_after']:.3g} rad; {m['relative_heading_error_end']:.3g} rad", ""))
        rows.append((c, "path-following weight: at the blackout; min after", notes.get("path", "the others abandon the path"),
                     f"{m['path_following_at_fault']:.3g}; {m['path_following_min_after']:.3g}", ""))
    return rows


def write_summary(entries, path) -> str:
    """entries: list of (case folder, Scenario, metrics, figure files); the folders and
    figures are linked relative to the summary's own folder."""
    start = Path(path).parent
    lines = [
        "# formation_jax: reproduction of the thesis's simulation cases",
        "",
        "Measured by `formation-jax reproduce`. 'criterion' is the acceptance bound the test suite uses;",
        "'ok' says whether the measured value meets it. Each case's folder holds its trajectory.nc,",
        "metrics.json, the config.toml that made it, and its figures.",
    ]
    for folder, sc, m, files in entries:
        name = Path(folder).name
        lines += [
            "",
            f"## {sc.case}: {sc.title}",
            "",
            f"Folder [{name}/]({_target(folder, start)}/) "
            f"([config.toml]({_target(Path(folder) / 'config.toml', start)}), "
            f"[metrics.json]({_target(Path(folder) / 'metrics.json', start)}))",
            "",
            "| quantity | thesis reports | measured | ok |",
            "|---|---|---|---|",
        ]
        for row in sc.module.summary_rows(sc, m):
            lines.append("| " + " | ".join(_cell(x) for x in row[1:]) + " |")
        if files:
            lines += [""] + [f"![{sc.case} {Path(f).stem}]({_target(f, start)})" for f in files]
    lines += [
        "",
        "## Solver statistics",
        "",
        "| case | config | solver | steps | rejected | wall time [s] (incl. compile) | success |",
        "|---|---|---|---|---|---|---|",
    ]
    for folder, sc, m, files in entries:
        s = m["solver"]
        lines.append(
            f"| {sc.case} | [{Path(folder).name}/config.toml]({_target(Path(folder) / 'config.toml', start)}) | "
            f"{s['solver']} (rtol {s['rtol']:g}, atol {s['atol']:g}) | {s['steps']} | "
            f"{s['rejected_steps']} | {s['wall_time_s']:.2f} | {'yes' if s['success'] else 'NO'} |"
        )
    Path(path).write_text("\n".join(lines) + "\n")
    return str(path)
