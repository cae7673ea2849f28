"""`run_checks`: the verify gate, every check on a plan folder in order, and its report.

    integrity -> safety and dynamics of the plan -> coverage -> as-built (with logs) -> chain (with --chain)

    integrity.*     the folder is the plan its manifest describes (integrity.py)
    safety.*, robots.separation     where the tool and the bodies go (safety.py)
    dynamics.*, plan.dimples-on-path    what the plan asks of the wheels and the tool (dynamics.py)
    coverage.*, task.*      density fidelity and task division (coverage_checks.py)
    as-built.*      the same of what the robots logged, and how well they followed (asbuilt.py)
    chain.*         a continuation's whole chain of plans and logs, against the job (chain.py, with --chain)

This module only orchestrates: the checks are pure functions in those modules, the pictures' data
is built in pictures.py.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from ..ergodic import FourierBasis
from .asbuilt import as_built_checks, read_logs
from .chain import chain_checks, find_chain
from .coverage_checks import coverage_checks
from .dynamics import dimples_on_path, wheel_checks
from .integrity import open_plan
from .model import VerifyReport, skip
from .motion import Motion
from .pictures import build_pictures
from .safety import RegionDistance, box_distance, dimple_safety, path_safety, separation, worst_safety
from .thresholds import resolve_thresholds


def run_checks(plan_folder: Path, job=None, overrides: dict | None = None, as_built: Path | None = None,
               chain: bool = False, links=()) -> VerifyReport:
    """Every check on a plan folder (and on as-built logs, if given; and, with chain, on the plan chain a
    continuation plan ends, its links found beside it or among the folders `links`). InputError if it is
    not a plan, or a link of the chain is missing or does not match."""
    folder = Path(plan_folder)
    opened = open_plan(folder, job)
    manifest = opened.manifest
    checks = list(opened.checks)
    if not opened.usable:
        checks.append(skip("safety", "not run: the plan folder cannot be read (see the integrity checks)"))
        document = opened.manifest or opened.document       # typed when it validated, else as parsed
        plan_id = document.get("plan_id") if isinstance(document, Mapping) else None
        thresholds = resolve_thresholds(document, job, overrides) if isinstance(document, Mapping) else None
        return VerifyReport(str(folder), plan_id, tuple(checks), thresholds, None, str(as_built) if as_built else None)

    thresholds = resolve_thresholds(manifest, job, overrides)
    found = find_chain(folder, opened, links) if chain else ()
    last_logs = read_logs(Path(as_built)) if chain and as_built is not None else None
    model = manifest.robot_model
    W, H, region = manifest.width_mm, manifest.height_mm, manifest.region
    sd = RegionDistance(region)
    radius = float(model.diameter_mm) / 2.0
    motions = [Motion.from_records(r.robot_id, r.records, opened.step_ms, model.offset_mm) for r in opened.robots]
    dimples = {r.robot_id: r.dimples for r in opened.robots}
    basis = FourierBasis(manifest.fourier_terms, W, H)

    checks.append(dimple_safety(dimples, sd, thresholds.min_safe_margin_mm))
    path_check = path_safety(motions, sd, thresholds.min_safe_margin_mm, "safety.tool-path",
                             "to the safe region's boundary")
    checks.append(path_check)
    checks.append(path_safety(motions, box_distance(W, H, radius), 0.0, "safety.bodies-on-workpiece",
                              "of room between a body and the workpiece edge", point="centre"))
    checks.extend(wheel_checks(opened.robots, model))
    checks.append(separation(motions, 2 * radius, thresholds.allow_contacts,
                             clearance_mm=float(model.clearance_mm or 0.0)))
    checks.append(dimples_on_path(opened.robots, motions))
    cov = coverage_checks(dimples, motions, opened.target, basis, region, manifest.dimple_diameter_mm, thresholds)
    checks.extend(cov.checks)
    worst = worst_safety(checks, ("safety.tool-path", "safety.dimples"))
    pictures = build_pictures(W, H, region, opened.target, cov, motions, dimples, worst, "plan",
                              diameter_mm=2 * radius)

    if as_built is not None:
        ab_checks, ab_pictures = as_built_checks(Path(as_built), opened, motions, thresholds, basis, region, sd)
        checks.extend(ab_checks)
        if ab_pictures is not None:
            pictures = ab_pictures
    if found:
        checks.extend(chain_checks(found, last_logs, thresholds))
    return VerifyReport(str(folder), manifest.plan_id, tuple(checks), thresholds, pictures,
                        str(as_built) if as_built else None, tuple(link.to_dict() for link in found))


def verify_compiled(plan_folder: Path, job) -> VerifyReport:
    """All checks on a freshly compiled plan, with the job's thresholds and its hash compared."""
    return run_checks(Path(plan_folder), job=job)
