"""`ergoplan verify`: the gate before anything touches metal.

    run_checks(plan_folder, job=None, overrides=None, as_built=None) -> VerifyReport
    verify_compiled(plan_folder, job) -> VerifyReport      what `compile` calls at its end
    resolve_thresholds(manifest, job=None, overrides=None) -> Thresholds
    write_report(report, folder) -> Path                   PNG pictures and report.html
    render_table(report, console)                          the rich table, one line per check

gate.py runs the checks in order; they are described in integrity.py (files), safety.py and
dynamics.py (plan), coverage_checks.py (density fidelity) and asbuilt.py (logs).
"""

from __future__ import annotations

from .gate import run_checks, verify_compiled
from .model import Check, Pictures, Thresholds, VerifyReport, Where
from .report import write_report
from .table import render_table
from .thresholds import resolve_thresholds

__all__ = ["Check", "Pictures", "Thresholds", "VerifyReport", "Where", "render_table", "resolve_thresholds",
           "run_checks", "verify_compiled", "write_report"]
