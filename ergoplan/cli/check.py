"""`ergoplan check JOB`: validate a job and summarize what it asks for."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated


from . import common
from . import options as opt
from .common import print_json, warn
from .main import app

if TYPE_CHECKING:
    from ..job_model import Job


def job_summary(job: Job) -> dict:
    """The figures a user checks before planning: sizes, fleet, budget, Fourier terms."""
    budget = job.budget()
    return {
        "job": job.name,
        "file": str(job.source),
        "job_hash": job.job_hash,
        "workpiece_mm": [job.workpiece.width_mm, job.workpiece.height_mm],
        "safe_area_mm2": round(budget.safe_area_mm2, 3),
        "holes": len(job.safe_region.holes),
        "robots": job.robots.count,
        "robot_diameter_mm": job.robots.diameter_mm,
        "headroom_fraction": job.robots.headroom_fraction,
        "clearance_mm": job.robots.clearance_mm,
        "duration_s": budget.duration_s,
        "rate_hz": job.dimpling.rate_hz,
        "expected_dimples": budget.expected_dimples,
        "area_coverage": budget.area_coverage,
        "fourier_terms": job.plan.fourier_terms,
        "timestep_s": job.plan.timestep_s,
        "method": job.plan.method,
        "communication": job.plan.communication,
        "warnings": list(job.warnings),
    }


@app.command()
def check(job_file: opt.JobFile, json_output: opt.Json = False,
          quiet: Annotated[bool, opt.quiet("No warnings on stderr.")] = False) -> None:
    """Validate a job and print its summary (exit 2 with every problem if it is invalid)."""
    from ..job import load_job

    job = load_job(job_file)
    summary = job_summary(job)
    if json_output:
        print_json(summary)
        return
    for message in job.warnings:
        warn(message, quiet)
    table = common.table(title=f"job {job.name}: valid", title_justify="left", show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")
    w, h = summary["workpiece_mm"]
    rows = [
        ("workpiece", f"{w:g} x {h:g} mm"),
        ("safe area", f"{summary['safe_area_mm2']:,.0f} mm^2 ({summary['holes']} holes)"),
        ("robots", f"{summary['robots']} x {summary['robot_diameter_mm']:g} mm, plans use "
                   f"{summary['headroom_fraction']:.0%} of the wheel limits, bodies {summary['clearance_mm']:g} mm apart"),
        ("duration", f"{summary['duration_s']:g} s ({summary['duration_s'] / 60:.1f} min)"),
        ("expected dimples", f"{summary['expected_dimples']:,} at {summary['rate_hz']:g} Hz per robot"),
        ("area coverage", f"{summary['area_coverage']:.2%}"),
        ("Fourier terms", f"K = {summary['fourier_terms']} per axis"),
        ("planner", f"{summary['method']}, communication {summary['communication']}, "
                    f"step {summary['timestep_s']:g} s"),
    ]
    for name, value in rows:
        table.add_row(name, value)
    common.out_console.print(table)
