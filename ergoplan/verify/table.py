"""The verify table: one line per check with its figure, threshold, verdict and where."""

from __future__ import annotations

from rich import box
from rich.table import Table
from rich.text import Text

from .model import Check, VerifyReport

WIDE_COLUMNS = 140
STATUS_STYLE = {"pass": "green", "FAIL": "bold red", "info": "cyan", "skip": "dim"}


def format_figure(value: float | None, unit: str) -> str:
    """A figure with its unit, readable at a glance (fractions as percentages)."""
    if value is None:
        return "-"
    if unit == "fraction":
        return f"{value:.2%}" if abs(value) >= 0.01 or value == 0 else f"{value * 100:.3g}%"
    if unit == "problems":
        return f"{int(value)}"
    if unit == "dimples":
        return f"{int(value)}"
    text = f"{value:.4g}" if abs(value) < 1e4 else f"{value:,.0f}"
    return f"{text} {unit}".strip()


def threshold_text(check: Check) -> str:
    if check.compare in ("<=", ">="):
        return f"{check.compare} {format_figure(check.threshold, check.unit)}"
    if check.compare == "info" and check.threshold is not None:
        return f"target {format_figure(check.threshold, check.unit)}"
    return ""


def render_table(report: VerifyReport, console) -> None:
    """Print the report's checks as a rich table and a one-line verdict. On a console narrower than
    WIDE_COLUMNS the detail column moves below the table (for the checks that failed or only report)."""
    title = f"verify {report.folder}" + (f" (plan {report.plan_id})" if report.plan_id else "")
    if report.as_built:
        title += f", as built: {report.as_built}"
    wide = console.width >= WIDE_COLUMNS
    table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False)
    table.add_column("check", style="bold", no_wrap=True)
    table.add_column("status", no_wrap=True)
    table.add_column("figure", justify="right", no_wrap=True)
    table.add_column("threshold", no_wrap=True)
    if wide:
        table.add_column("detail", ratio=1)
    for c in report.checks:
        row = [c.name, Text(c.status, style=STATUS_STYLE[c.status]), format_figure(c.figure, c.unit),
               threshold_text(c)]
        table.add_row(*row, *([Text(c.detail)] if wide else []))
    console.print(table)
    if not wide:
        for c in report.checks:
            if c.status in ("FAIL", "info"):
                console.print(Text.assemble((f"{c.name}: ", STATUS_STYLE[c.status]), c.detail))
    failures = report.failures
    if failures:
        console.print(Text(f"FAILED: {len(failures)} of {len(report.checks)} checks: "
                           + ", ".join(c.name for c in failures), style="bold red"))
    else:
        t = report.thresholds
        source = f" (thresholds from the {t.source})" if t else ""
        console.print(Text(f"passed: all {len(report.checks)} checks{source}", style="bold green"))
