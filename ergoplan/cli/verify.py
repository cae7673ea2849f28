"""`ergoplan verify PLAN`: integrity, safety, dynamics, robots, coverage and task-division checks.

Exit 0 when every check passes, 1 when any fails, 2 when the plan folder (or a log folder, or the
job) is unusable, or with --chain a link of the chain is missing or does not match.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import CheckFailed
from . import common
from . import options as opt
from .common import print_json
from .main import app


@app.command()
def verify(plan: Annotated[Path, opt.plan_folder("The plan folder (manifest.json and per-robot files).")],
           job_file: Path = typer.Option(None, "--job", help="The job YAML: its hash must match the plan's, "
                                                             "and its acceptance thresholds apply."),
           as_built: Annotated[Path, opt.as_built("Also check robot logs (firmware ERGL logs or "
                                                  "robot-<id>-poses.csv / robot-<id>-dimples.csv).")] = None,
           report_dir: Path = typer.Option(None, "--report", metavar="DIR",
                                           help="Write PNG pictures and report.html into DIR."),
           json_output: opt.Json = False,
           max_ergodic_metric: float = typer.Option(None, "--max-ergodic-metric",
                                                    help="Override acceptance.max_ergodic_metric."),
           min_safe_margin_mm: float = typer.Option(None, "--min-safe-margin-mm",
                                                    help="Override acceptance.min_safe_margin_mm."),
           allow_contacts: bool = typer.Option(None, "--allow-contacts/--no-allow-contacts",
                                               help="Override acceptance.allow_contacts."),
           max_tv_distance: float = typer.Option(None, "--max-tv-distance",
                                                 help="Override acceptance.max_tv_distance."),
           feature_mm: float = typer.Option(None, "--feature-mm",
                                            help="Smoothing sigma (mm) of the density figures "
                                                 "(default: the Fourier resolution W/2K, H/2K)."),
           on_plan_mm: float = typer.Option(None, "--on-plan-mm",
                                            help="As-built: a dimple farther than this from the plan is "
                                                 "off plan (default 2)."),
           min_placed_fraction: float = typer.Option(None, "--min-placed-fraction",
                                                     help="Override acceptance.min_placed_fraction (as built)."),
           max_as_built_ratio: float = typer.Option(None, "--max-as-built-ratio",
                                                    help="Override acceptance.max_as_built_ratio (as built)."),
           max_tracking_p95_mm: float = typer.Option(None, "--max-tracking-p95-mm",
                                                     help="Override acceptance.max_tracking_p95_mm (as built)."),
           min_dimple_spacing_mm: float = typer.Option(None, "--min-dimple-spacing-mm",
                                                       help="Gate the least dimple spacing at this (mm; "
                                                            "overrides acceptance.min_dimple_spacing_mm)."),
           chain: bool = typer.Option(None, "--chain/--no-chain",
                                      help="PLAN is a continuation (`ergoplan replan`): also check the whole "
                                           "chain of plans and logs it continues, against the job (--as-built: "
                                           "PLAN's own logs; without it, its planned dimples). Default: on "
                                           "for a continuation plan; --no-chain checks PLAN alone.",
                                      show_default=False),
           links: list[Path] = typer.Option(None, "--link", metavar="DIR",
                                            help="With --chain: a plan or log folder of the chain that is not "
                                                 "beside PLAN (repeatable; implies --chain)."),
           quiet: opt.Quiet = False) -> None:
    """Check a plan folder (and optionally what was built) against the job's acceptance thresholds."""
    from ..job import load_job
    from ..verify import render_table, run_checks, write_report

    job = load_job(job_file) if job_file is not None else None
    overrides = {"max_ergodic_metric": max_ergodic_metric, "min_safe_margin_mm": min_safe_margin_mm,
                 "allow_contacts": allow_contacts, "max_tv_distance": max_tv_distance,
                 "feature_mm": feature_mm, "on_plan_mm": on_plan_mm, "min_placed_fraction": min_placed_fraction,
                 "max_as_built_ratio": max_as_built_ratio, "max_tracking_p95_mm": max_tracking_p95_mm,
                 "min_dimple_spacing_mm": min_dimple_spacing_mm}
    from ..verify.chain import is_continuation

    if chain is None:
        chain = bool(links) or is_continuation(plan)
    report = run_checks(plan, job=job, overrides=overrides, as_built=as_built, chain=chain, links=links or ())
    html_path = write_report(report, report_dir) if report_dir is not None else None
    if json_output:
        document = report.to_dict()
        document["report"] = str(html_path) if html_path else None
        print_json(document)
    else:
        render_table(report, common.out_console)
        if html_path and not quiet:
            common.err_console.print(f"report: {html_path}", markup=False)
    if not report.passed:
        names = ", ".join(c.name for c in report.failures)
        raise CheckFailed(f"{len(report.failures)} check{'s' * (len(report.failures) != 1)} failed: {names}")
