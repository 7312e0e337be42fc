"""The reproduction summary table (markdown): the thesis's reported magnitudes beside the measured ones."""

from __future__ import annotations

from pathlib import Path


def _cell(x) -> str:
    """A markdown table cell: pipes inside it are escaped."""
    return str(x).replace("|", "\\|")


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
    """entries: list of (config stem, Scenario, metrics)."""
    lines = [
        "# formation_jax: reproduction of the thesis's simulation cases",
        "",
        "Measured by `formation-jax reproduce`. 'criterion' is the acceptance bound the test suite uses;",
        "'ok' says whether the measured value meets it.",
        "",
        "| case | quantity | thesis reports | measured | ok |",
        "|---|---|---|---|---|",
    ]
    for stem, sc, m in entries:
        for row in sc.module.summary_rows(sc, m):
            lines.append("| " + " | ".join(_cell(x) for x in row) + " |")
    lines += ["", "## Solver statistics", "", "| case | config | solver | steps | rejected | wall time [s] (incl. compile) | success |", "|---|---|---|---|---|---|---|"]
    for stem, sc, m in entries:
        s = m["solver"]
        lines.append(
            f"| {sc.case} | {stem}.toml | {s['solver']} (rtol {s['rtol']:g}, atol {s['atol']:g}) | {s['steps']} | "
            f"{s['rejected_steps']} | {s['wall_time_s']:.2f} | {'yes' if s['success'] else 'NO'} |"
        )
    Path(path).write_text("\n".join(lines) + "\n")
    return str(path)
