"""`ergoplan verify`: the gate before anything touches metal.

    run_checks(plan_folder, job=None, overrides=None, as_built=None) -> VerifyReport
    verify_compiled(plan_folder, job) -> VerifyReport      what `compile` calls at its end
    write_report(report, folder) -> Path                   PNG pictures and report.html
    render_table(report, console)                          the rich table, one line per check

Checks and their figures are described in checks.py (plan), integrity.py (files), coverage.py
(density fidelity) and asbuilt.py (logs).
"""

from __future__ import annotations

from pathlib import Path

from .checks import resolve_thresholds, run_checks
from .model import Check, Pictures, Thresholds, VerifyReport, Where
from .table import render_table


def verify_compiled(plan_folder: Path, job) -> VerifyReport:
    """All checks on a freshly compiled plan, with the job's thresholds and its hash compared."""
    return run_checks(Path(plan_folder), job=job)


def write_report(report: VerifyReport, folder: Path) -> Path:
    """Write the pictures and report.html into folder (created if needed); returns report.html's path."""
    from .report import write_report as _write

    return _write(report, Path(folder))


__all__ = ["Check", "Pictures", "Thresholds", "VerifyReport", "Where", "render_table", "resolve_thresholds",
           "run_checks", "verify_compiled", "write_report"]
