"""The reproduction summary (markdown): for each case, a link to its folder, the thesis's
reported magnitudes beside the measured ones, and its figures; then the solver statistics."""

from __future__ import annotations

import os
from pathlib import Path


def _cell(x) -> str:
    """A markdown table cell: pipes inside it are escaped."""
    return str(x).replace("|", "\\|")


def _target(path, start) -> str:
    """A link target relative to the summary's folder, with '/' separators (<...> if it has spaces)."""
    rel = Path(os.path.relpath(path, start)).as_posix()
    return f"<{rel}>" if " " in rel else rel


def threshold_rows(sc, m: dict) -> list[tuple]:
    """Rows for the case's thesis-reported quantities (sc.thesis: key -> (text, bound))."""
    rows = []
    for key, (thesis, bound) in sc.thesis.items():
        val = m[key]
        ok = "" if bound is None else ("yes" if val <= bound else "NO")
        crit = "" if bound is None else f" (<= {bound:g})"
        rows.append((sc.case, key + crit, thesis, f"{val:.3g}", ok))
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
