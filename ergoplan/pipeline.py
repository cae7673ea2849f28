"""job -> density -> planning problem -> planner -> plan files: the one-way flow that `compile` runs."""

from __future__ import annotations

import json
import math
import os
import platform
import time
from dataclasses import dataclass
from datetime import datetime, timezone

import numpy as np

from . import __version__
from .density import Density, compile_density
from .ergodic import FourierBasis, density_coefficients, ergodic_metric
from .job import Job
from .plan import CONVENTION, RobotPlan, build_plan_files, make_records, region_geojson
from .planners.base import PlanningError, PlanningProblem, PlanResult, RobotModel
from .planners.base import plan_metrics as base_plan_metrics
from .region import signed_distance_field

SDF_CELLS = 250


@dataclass(frozen=True)
class CompiledPlan:
    """Everything compile produced, in memory, before it is written."""

    manifest: dict
    files: dict[str, bytes]
    result: PlanResult
    density: Density
    basis: FourierBasis
    build_info: dict


def sdf_cell_mm(width_mm: float, height_mm: float) -> float:
    """Distance-field resolution: SDF_CELLS cells along the longer side (2 mm on a 500 mm sheet): fine
    enough for the margin, coarse enough for a small CasADi table."""
    return max(width_mm, height_mm) / SDF_CELLS


def build_problem(job: Job, density: Density) -> PlanningProblem:
    """The planner's whole input, as arrays: no YAML, no files."""
    wp = job.workpiece
    basis = FourierBasis(job.plan.fourier_terms, wp.width_mm, wp.height_mm)
    phi_k = density_coefficients(density.values, basis)
    sdf = signed_distance_field(density.region, wp.width_mm, wp.height_mm, sdf_cell_mm(wp.width_mm, wp.height_mm))
    r = job.robots
    robot = RobotModel(r.wheel_base_mm, r.max_wheel_speed_mm_s, r.max_accel_mm_s2, r.diameter_mm, r.tool_offset_mm)
    return PlanningProblem(
        width_mm=wp.width_mm, height_mm=wp.height_mm, basis=basis, phi_k=phi_k, sdf=sdf, robot=robot,
        start_poses=np.array(r.start, dtype=float), duration_s=job.dimpling.duration_s,
        timestep_s=job.plan.timestep_s, horizon_s=job.plan.horizon_s, execute_s=job.plan.execute_s,
        rate_hz=job.dimpling.rate_hz, communication=job.plan.communication, seed=job.plan.seed,
        region=density.region)


def planner_for(method: str, cluster: str | None = None, checkpoint: str | None = None, resume: bool = False,
                checkpoint_every_s: float = 60.0):
    """The planner function for a method; the ergodic one solves on both cores, or on a Dask cluster,
    and saves its state to `checkpoint` as it goes (`resume`: start from there)."""
    if resume and method != "ergodic":
        raise PlanningError(f"--resume is for the ergodic planner ({method} plans take seconds: compile again)")
    if method == "ergodic":
        from .planners.ergodic import ErgodicSettings, plan as ergodic_plan

        settings = ErgodicSettings(workers=min(2, os.cpu_count() or 1), cluster=cluster, checkpoint=checkpoint,
                                   resume=resume, checkpoint_every_s=checkpoint_every_s)

        def plan(problem, progress=None):
            return ergodic_plan(problem, progress=progress, settings=settings)
    elif method == "smc":
        from .planners.smc import plan
    else:
        from .planners.raster import plan
    return plan


def plan_metrics(result: PlanResult, problem: PlanningProblem) -> dict:
    """Ergodic metric of the dimples and of the time-weighted tool-on paths (collective and per robot),
    and heterogeneity: the planners' own figures (planners.base.plan_metrics), as manifest fields."""
    basis, phi_k = problem.basis, problem.phi_k
    collective = base_plan_metrics(result, problem)
    robots = []
    for index, traj in enumerate(result.trajectories):
        d = len(traj.dimples)
        robots.append({"id": index + 1, "dimples": int(d),
                       "ergodic_metric_dimples": ergodic_metric(result.dimple_coefficients[index], phi_k, basis)
                       if d else None,
                       "ergodic_metric_trajectory": ergodic_metric(result.trajectory_coefficients[index], phi_k,
                                                                   basis)})
    finite = lambda v: v if v == v else None  # noqa: E731  (NaN when nothing was dimpled)
    return {"ergodic_metric_dimples": finite(collective.dimple_metric),
            "ergodic_metric_trajectory": finite(collective.trajectory_metric),
            "heterogeneity": collective.heterogeneity, "dimples": collective.dimples, "per_robot": robots}


def compile_job(job: Job, method: str | None = None, progress=None, cluster: str | None = None,
                checkpoint: str | None = None, resume: bool = False, checkpoint_every_s: float = 60.0) -> CompiledPlan:
    """Plan a validated job and build its files in memory (nothing is written here but the planner's
    checkpoint, when one is asked for)."""
    import casadi

    density = compile_density(job)
    problem = build_problem(job, density)
    method = method or job.plan.method
    started = time.perf_counter()
    result = planner_for(method, cluster, checkpoint, resume, checkpoint_every_s)(problem, progress=progress)
    wall_s = time.perf_counter() - started
    step_ms = int(round(job.plan.timestep_s * 1000))
    robots = []
    for index, traj in enumerate(result.trajectories):
        records = make_records(traj.t_s, traj.pose, traj.speed_mm_s, traj.turn_rad_s, traj.tool_on)
        d = traj.dimples
        dimples = np.column_stack([np.round(d[:, 0] * 1000.0), d[:, 1], d[:, 2]]) if len(d) else np.zeros((0, 3))
        robots.append(RobotPlan(index + 1, records, dimples))
    metrics = plan_metrics(result, problem)
    budget = job.budget()
    metrics["area_coverage"] = (metrics["dimples"] * math.pi * job.dimpling.dimple_diameter_mm ** 2 / 4
                                / budget.safe_area_mm2)
    manifest_base = {
        "ergoplan_version": __version__,
        "casadi_version": casadi.__version__,
        "job": {"name": job.name, "hash": job.job_hash, "resolved": json.loads(job.resolved)},
        "domain": {"width_mm": job.workpiece.width_mm, "height_mm": job.workpiece.height_mm,
                   "origin": "lower-left corner, x right, y up",
                   "units": {"length": "mm", "time_in_files": "ms", "angle": "rad"}},
        "safe_region": region_geojson(density.region),
        "fourier": {"K": job.plan.fourier_terms, "convention": CONVENTION},
        "timestep_ms": step_ms,
        "method": result.method,
        "communication": problem.communication,
        "seed": job.plan.seed,
        "dimpling": {"rate_hz": job.dimpling.rate_hz, "dimple_diameter_mm": job.dimpling.dimple_diameter_mm},
        "robot_model": {"diameter_mm": job.robots.diameter_mm, "wheel_base_mm": job.robots.wheel_base_mm,
                        "max_wheel_speed_mm_s": job.robots.max_wheel_speed_mm_s,
                        "max_accel_mm_s2": job.robots.max_accel_mm_s2,
                        "tool_offset_mm": list(job.robots.tool_offset_mm)},
        "acceptance": json.loads(job.resolved)["acceptance"],
        "metrics": _rounded(metrics),
        "solver": {"solves": int(result.stats.solves), "failures": int(result.stats.failures)},
    }
    manifest, files = build_plan_files(manifest_base, robots, density.values, step_ms, density.region)
    build_info = {"created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                  "wall_s": round(wall_s, 3), "solver_wall_s": round(float(result.stats.wall_s), 3),
                  "host": platform.node(), "python": platform.python_version(), "plan_id": manifest["plan_id"]}
    return CompiledPlan(manifest, files, result, density, problem.basis, build_info)


def _rounded(value):
    """Metrics in the manifest at 12 significant digits: stable text across platforms' last bits."""
    if isinstance(value, float):
        return float(f"{value:.12g}")
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value
