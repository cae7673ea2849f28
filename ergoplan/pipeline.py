"""job -> density -> planning problem -> planner -> plan files: the one-way flow that `compile` runs."""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import time
from dataclasses import dataclass, replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from . import __version__
from .density import Density, compile_density
from .ergodic import FourierBasis, density_coefficients, ergodic_metric
from .errors import InputError
from .job_model import Job
from .manifest import Dimpling, Domain, Fourier, JobRef, Manifest, RobotModelEntry
from .plan_writer import StreamingPlanWriter, check_plan_destination, move_into_place, region_geojson
from .planners.base import PlanningError, PlanningProblem, PlanResult, RobotModel
from .planners.base import plan_metrics as base_plan_metrics
from .planners.dimple_gate import gated
from .planners.output import PlanOutput, trajectory_result
from .region import signed_distance_field

SDF_CELLS = 250


@dataclass(frozen=True)
class CompiledPlan:
    """What compile produced: the manifest as written, the planner's result (its trajectories went to
    the files) and the folder."""

    manifest: Manifest
    result: PlanResult
    density: Density
    basis: FourierBasis
    build_info: dict
    folder: Path


def sdf_cell_mm(width_mm: float, height_mm: float) -> float:
    """Distance-field resolution: SDF_CELLS cells along the longer side (2 mm on a 500 mm sheet): fine
    enough for the margin, coarse enough for a small CasADi table."""
    return max(width_mm, height_mm) / SDF_CELLS


def build_problem(job: Job, density: Density) -> PlanningProblem:
    """The planner's whole input, as arrays: no YAML, no files. The planners see the robot's limits
    scaled by its headroom fraction (so every planner keeps the rest for feedback) and a separation of
    one body diameter plus the clearance."""
    wp = job.workpiece
    basis = FourierBasis(job.plan.fourier_terms, wp.width_mm, wp.height_mm)
    phi_k = density_coefficients(density.values, basis)
    sdf = signed_distance_field(density.region, wp.width_mm, wp.height_mm, sdf_cell_mm(wp.width_mm, wp.height_mm))
    r = job.robots
    robot = RobotModel(r.wheel_base_mm, r.headroom_fraction * r.max_wheel_speed_mm_s,
                       r.headroom_fraction * r.max_accel_mm_s2, r.diameter_mm, r.tool_offset_mm)
    return PlanningProblem(
        width_mm=wp.width_mm, height_mm=wp.height_mm, basis=basis, phi_k=phi_k, sdf=sdf, robot=robot,
        start_poses=np.array(r.start, dtype=float), duration_s=job.dimpling.duration_s,
        timestep_s=job.plan.timestep_s, horizon_s=job.plan.horizon_s, execute_s=job.plan.execute_s,
        rate_hz=job.dimpling.rate_hz, communication=job.plan.communication, seed=job.plan.seed,
        min_separation_mm=r.diameter_mm + r.clearance_mm, region=density.region, target_density=density.values,
        min_dimple_spacing_mm=job.min_dimple_spacing_mm)


def _ergodic(cluster, checkpoint, resume, checkpoint_every_s, refine_sweeps):
    from .planners.ergodic import ErgodicSettings, plan as ergodic_plan

    settings = ErgodicSettings(workers=min(2, os.cpu_count() or 1), cluster=cluster, checkpoint=checkpoint,
                               resume=resume, checkpoint_every_s=checkpoint_every_s, refine_sweeps=refine_sweeps)

    def plan(problem, progress=None, output=None):
        return ergodic_plan(problem, progress=progress, settings=settings, output=output)
    return plan


def _smc(*_):
    from .planners.smc import plan
    return plan


def _raster(*_):
    from .planners.raster import plan
    return plan


def _stipple(*_):
    from .planners.stipple import plan
    return plan


PLANNERS = {"ergodic": _ergodic, "smc": _smc, "raster": _raster, "stipple": _stipple}  # method -> planner factory (imports lazily)


def planner_for(method: str, cluster: str | None = None, checkpoint: str | None = None, resume: bool = False,
                checkpoint_every_s: float = 60.0, refine_sweeps: int = 1):
    """The planner function `plan(problem, progress, output)` for a method; the ergodic one solves on
    both cores, or on a Dask cluster, saves its state to `checkpoint` as it goes (`resume`: start from
    there) and refines the run `refine_sweeps` times. An unknown method is an input error."""
    if method not in PLANNERS:
        raise InputError(f"method {method!r}: not a planner; expected one of {', '.join(PLANNERS)}")
    if resume and method != "ergodic":
        raise PlanningError(f"--resume is for the ergodic planner ({method} plans take seconds: compile again)")
    return PLANNERS[method](cluster, checkpoint, resume, checkpoint_every_s, refine_sweeps)


def partial_folder(folder: Path) -> Path:
    """Where a compile of `folder` writes while it runs, with its checkpoint: beside the plan folder,
    which appears only when the plan is complete."""
    return folder.with_name(folder.name + ".partial")


def checkpoint_path(folder: Path) -> Path:
    return partial_folder(folder) / "checkpoint"


def plan_metrics(result: PlanResult, problem: PlanningProblem) -> dict:
    """Ergodic metric of the dimples and of the time-weighted tool-on paths (collective and per robot),
    and heterogeneity: the planners' own figures (planners.base.plan_metrics), as manifest fields."""
    basis, phi_k = problem.basis, problem.phi_k
    collective = base_plan_metrics(result, problem)
    robots = []
    for index, d in enumerate(result.dimple_counts):
        robots.append({"id": index + 1, "dimples": int(d),
                       "ergodic_metric_dimples": ergodic_metric(result.dimple_coefficients[index], phi_k, basis)
                       if d else None,
                       "ergodic_metric_trajectory": ergodic_metric(result.trajectory_coefficients[index], phi_k,
                                                                   basis)})
    finite = lambda v: v if v == v else None  # noqa: E731  (NaN when nothing was dimpled)
    return {"ergodic_metric_dimples": finite(collective.dimple_metric),
            "ergodic_metric_trajectory": finite(collective.trajectory_metric),
            "heterogeneity": collective.heterogeneity, "dimples": collective.dimples, "per_robot": robots}


def compile_job(job: Job, folder: Path, method: str | None = None, progress=None, cluster: str | None = None,
                resume: bool = False, checkpoint_every_s: float | None = 60.0, overwrite: bool = False
                ) -> CompiledPlan:
    """Plan a validated job into the plan folder `folder`. Records and dimples stream into
    `<folder>.partial` as the planner goes (with the planner's checkpoint every checkpoint_every_s of
    wall time, None: never); the finished folder is renamed into place. An interrupted compile leaves
    the partial folder only if it holds a checkpoint to `resume` from."""
    folder = Path(folder)
    check_plan_destination(folder, overwrite)
    density = compile_density(job)
    problem = build_problem(job, density)
    method = method or job.plan.method
    step_ms = int(round(job.plan.timestep_s * 1000))
    partial = partial_folder(folder)
    checkpoint = checkpoint_path(folder) if checkpoint_every_s is not None else None
    planner = planner_for(method, cluster, None if checkpoint is None else str(checkpoint), resume,
                          checkpoint_every_s or 0.0, job.plan.refine_sweeps)
    if not resume:
        shutil.rmtree(partial, ignore_errors=True)
        partial.mkdir()
    elif checkpoint is None or not checkpoint.is_file():
        raise PlanningError(f"{checkpoint or partial}: no checkpoint to resume from")
    writer = StreamingPlanWriter(partial, range(1, problem.n_robots + 1), step_ms, density.region, fresh=not resume)
    started = time.perf_counter()
    try:
        result = run_planner(planner, method, problem, writer, job.plan.dimple_gate, progress)
        wall_s = time.perf_counter() - started
        manifest = writer.finish(_manifest_base(job, problem, density, result, step_ms), density.values)
        build_info = {"created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                      "wall_s": round(wall_s, 3), "solver_wall_s": round(float(result.stats.wall_s), 3),
                      "host": platform.node(), "python": platform.python_version(), "plan_id": manifest.plan_id}
        if checkpoint is not None:
            checkpoint.unlink(missing_ok=True)
        move_into_place(partial, folder, build_info, overwrite)
    except BaseException:
        writer.close_files()
        if checkpoint is None or not checkpoint.is_file():
            shutil.rmtree(partial, ignore_errors=True)
        raise
    return CompiledPlan(manifest, result, density, problem.basis, build_info, folder)


GATED_METHODS = ("ergodic", "smc", "raster")        # the path planners: the stipple places dimples itself


def run_planner(planner, method: str, problem: PlanningProblem, writer, dimple_gate: bool, progress=None
                ) -> PlanResult:
    """The planner's result streamed to `writer`; with `dimple_gate` (for GATED_METHODS) the plan is held in
    memory until the gate has run, then written."""
    if dimple_gate and method in GATED_METHODS:
        return gate_result(problem, planner(problem, progress=progress, output=PlanOutput(problem)),
                           PlanOutput(problem, writer))
    return planner(problem, progress=progress, output=PlanOutput(problem, writer))


def gate_result(problem: PlanningProblem, result: PlanResult, output: PlanOutput) -> PlanResult:
    """The result with the dimple gate applied (planners/dimple_gate.py), passed through `output`."""
    started = time.perf_counter()
    trajectories, dropped = gated(problem, result.trajectories)
    note = (f"dimple gate: {dropped} of {sum(len(t.dimples) for t in result.trajectories)} dimples dropped "
            f"(metric at K = {2 * problem.basis.K})")
    stats = replace(result.stats, wall_s=result.stats.wall_s + time.perf_counter() - started,
                    notes=tuple(result.stats.notes) + (note,))
    return trajectory_result(problem, trajectories, result.method, stats, output, result.unreached)


def _manifest_base(job: Job, problem: PlanningProblem, density: Density, result: PlanResult, step_ms: int
                   ) -> Manifest:
    """The manifest's fields before the per-file entries; the region is the density's (built once)."""
    import casadi   # heavy: loaded when a plan is written, not when the CLI starts

    metrics = plan_metrics(result, problem)
    metrics["area_coverage"] = (metrics["dimples"] * math.pi * job.dimpling.dimple_diameter_mm ** 2 / 4
                                / density.region.area)
    resolved = json.loads(job.resolved)
    r = job.robots
    return Manifest(
        ergoplan_version=__version__,
        casadi_version=casadi.__version__,
        job=JobRef(job.name, job.job_hash, resolved),
        domain=Domain(job.workpiece.width_mm, job.workpiece.height_mm),
        safe_region=region_geojson(density.region),
        fourier=Fourier(job.plan.fourier_terms),
        timestep_ms=step_ms,
        method=result.method,
        communication=problem.communication,
        seed=job.plan.seed,
        dimpling=Dimpling(job.dimpling.rate_hz, job.dimpling.dimple_diameter_mm),
        robot_model=RobotModelEntry(r.diameter_mm, r.wheel_base_mm, r.max_wheel_speed_mm_s, r.max_accel_mm_s2,
                                    tuple(r.tool_offset_mm), r.headroom_fraction, r.clearance_mm),
        acceptance=resolved["acceptance"],
        metrics=_rounded(metrics),
        solver=result.stats.manifest_entry(),
    )


def _rounded(value):
    """Metrics in the manifest at 12 significant digits: stable text across platforms' last bits."""
    if isinstance(value, float):
        return float(f"{value:.12g}")
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value
