"""Continuation planning: the rest of a job from where the robots are, with what they placed as history.

`continuation_problem(plan, logs, robot_ids)` builds the planning problem from the parent plan folder
alone (its manifest: domain, safe region, Fourier K, robot model, timing; its target density) and the
as-built logs: each kept robot starts at its last logged pose, the dimple budget is the parent's
planned dimples less the placed ones (of every robot, the lost ones too), shared among the kept robots
at the dimpling rate, and the placed dimples' coefficients are the plan's history (weighing placed /
rate_hz seconds of tool-on time), so that placed plus planned aims at the target. A robot left out
stands where its log ends (it died there, or waits for a battery): its disc, grown by a body and the
clearance, leaves the region the others plan in, so they neither plan through it nor jam on it (unless
`lifted`: an operator took it off the workpiece). The
planner is the ergodic one (its receding horizon starts from the history, and keeps the robots apart) or
SMC (seconds, but it does not separate the robots); the new manifest names its parent plan id and the
SHA-256 of every log it continues from.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
from shapely.geometry import Point

from . import __version__
from .ergodic import FourierBasis, density_coefficients, point_coefficients
from .errors import InputError
from .manifest import Manifest
from .pipeline import (_rounded, move_into_place, partial_folder, plan_metrics, planner_for, run_planner,
                       sdf_cell_mm)
from .plan import load_plan, sha256
from .plan_writer import StreamingPlanWriter, check_plan_destination
from .planners.base import PlanningProblem, RobotModel
from .region import signed_distance_field
from .verify.asbuilt import read_logs

METHODS = ("ergodic", "smc")  # planners that take a history (the first is the default)


def _last_pose(log) -> np.ndarray:
    if not len(log.poses):
        raise InputError(f"{log.source}: robot {log.robot_id} logged no pose: where it is is not known")
    return np.asarray(log.poses[-1, 1:4], float)


def standing_obstacles(region, lost_poses: list[np.ndarray], kept_starts: np.ndarray, diameter_mm: float,
                       clearance_mm: float, tool_offset_mm) -> tuple[object, list[dict]]:
    """The region less a disc around each robot left standing: a kept robot's centre must stay a body
    diameter plus the clearance from it, and its tool |offset| further (radius shrunk where a kept robot
    already stands closer, so that every kept start stays outside). -> (region, [{x_mm, y_mm, radius_mm}])."""
    reach = float(np.hypot(*tool_offset_mm))
    cut, obstacles = region, []
    for pose in lost_poses:
        centre = np.asarray(pose[:2], float)
        want = diameter_mm + clearance_mm + reach
        nearest = float(np.min(np.hypot(*(kept_starts[:, :2] - centre).T))) if len(kept_starts) else math.inf
        radius = min(want, nearest - reach - 1.0)
        if radius <= 0:
            continue
        cut = cut.difference(Point(*centre).buffer(radius, 64))
        obstacles.append({"x_mm": round(float(centre[0]), 3), "y_mm": round(float(centre[1]), 3),
                          "radius_mm": round(radius, 3)})
    return cut, obstacles


def log_hashes(folder: Path, logs: dict) -> list[dict]:
    return [{"robot": rid, "file": Path(log.source).name,
             "sha256": sha256(Path(log.source).read_bytes())} for rid, log in sorted(logs.items())]


def continuation_problem(plan_folder: Path, log_folder: Path, robot_ids: list[int] | None = None,
                         earlier_xy: np.ndarray | None = None, lifted: bool = False, standing_poses=()):
    """-> (PlanningProblem, kept robot ids, parent plan, logs, summary dict). earlier_xy: dimples placed
    under the parent's own ancestors (a chain of continuations), history too but not of this budget.
    lifted: the robots left out were taken off the workpiece, so the others may plan where they stood.
    standing_poses: (x_mm, y_mm, heading_rad) of robots left standing under those ancestors (not in these
    logs), cut out like the ones left out here (unless lifted). A robot left out whose log has no pose
    is not cut out: where it stands is not known."""
    plan = load_plan(plan_folder)
    logs = read_logs(log_folder)
    m = plan.manifest
    planned_ids = m.robot_ids
    binaries = {e.id: e.files["binary"].sha256 for e in m.robots}     # load_plan checked the files against them
    for rid, log in logs.items():
        if rid not in planned_ids:
            raise InputError(f"{log.source}: robot {rid} is not in the plan (robots {planned_ids})")
        if log.plan_sha256 is not None and log.plan_sha256 != binaries[rid]:
            raise InputError(f"{log.source}: robot {rid}'s log is of another plan than {plan.plan_id}")
    kept = sorted(robot_ids) if robot_ids else sorted(logs)
    missing = [rid for rid in kept if rid not in logs]
    if missing:
        raise InputError(f"--robots: robot {', '.join(map(str, missing))} has no log in {log_folder}: "
                         "its pose is not known")
    if not kept:
        raise InputError("no robots to continue with")
    W, H, K = plan.width_mm, plan.height_mm, plan.fourier_terms
    basis = FourierBasis(K, W, H)
    phi_k = density_coefficients(plan.target, basis)
    region = plan.region
    rm = m.robot_model
    clearance = 2.0 if rm.clearance_mm is None else float(rm.clearance_mm)
    starts = np.array([_last_pose(logs[rid]) for rid in kept])
    left_out = [_last_pose(log) for rid, log in sorted(logs.items()) if rid not in kept and len(log.poses)]
    lost = [] if lifted else left_out + [np.asarray(p, float) for p in standing_poses]
    region, obstacles = standing_obstacles(region, lost, starts, float(rm.diameter_mm), clearance, rm.offset_mm)
    robot = RobotModel(float(rm.wheel_base_mm), rm.headroom * float(rm.max_wheel_speed_mm_s),
                       rm.headroom * float(rm.max_accel_mm_s2), float(rm.diameter_mm), rm.offset_mm)
    rate = m.rate_hz
    planned = m.planned_dimples
    placed_xy = np.concatenate([log.dimples[:, 1:3] for log in logs.values()]) if logs else np.zeros((0, 2))
    remaining = max(0, planned - len(placed_xy))
    step_s = m.step_ms / 1000.0
    resolved_plan = m.job.resolved.get("plan", {})
    horizon_s = float(resolved_plan.get("horizon_s", 2.0))
    execute_s = float(resolved_plan.get("execute_s", 1.0))
    duration_s = max(step_s, math.ceil(remaining / rate / len(kept) / step_s) * step_s)
    history = placed_xy if earlier_xy is None else np.concatenate([np.reshape(earlier_xy, (-1, 2)), placed_xy])
    prior = point_coefficients(history, basis) if len(history) else None
    problem = PlanningProblem(
        width_mm=W, height_mm=H, basis=basis, phi_k=phi_k,
        sdf=signed_distance_field(region, W, H, sdf_cell_mm(W, H)), robot=robot,
        start_poses=starts, duration_s=duration_s,
        timestep_s=step_s, horizon_s=max(horizon_s, step_s), execute_s=min(execute_s, max(horizon_s, step_s)),
        rate_hz=rate, communication=m.communication or "full", seed=int(m.seed or 0),
        min_separation_mm=float(rm.diameter_mm) + clearance, region=region,
        prior_coefficients=prior, prior_time_s=len(history) / rate, prior_points=history,
        target_density=np.asarray(plan.target, float))
    summary = {"parent_planned_dimples": planned, "placed_dimples": int(len(placed_xy)),
               "remaining_dimples": int(remaining), "robots": kept, "duration_s": duration_s,
               "standing_robots": obstacles}
    return problem, kept, plan, logs, summary


def ancestry(plan_folder: Path, named=()) -> tuple[np.ndarray | None, list[np.ndarray]]:
    """What a continuation of `plan_folder` takes from the plans before it, when it is itself a continuation
    (else (None, [])): the dimples placed under its ancestors (their continued logs, found as `verify --chain`
    finds them, `named` folders first) and the last logged pose of every robot left out before it (not one
    of its robots), latest first, as `run --on-fault replan` takes them from its run folder."""
    from .verify.chain import find_chain
    from .verify.integrity import open_plan

    opened = open_plan(Path(plan_folder))
    if not opened.usable or not opened.manifest.extra.get("parent_plan_id"):
        return None, []
    links = find_chain(Path(plan_folder), opened, named)
    earlier = [log.dimples[:, 1:3] for link in links[:-1] for log in link.logs.values()]
    current = {r.robot_id for r in opened.robots}
    poses = {}
    for link in reversed(links[:-1]):
        for rid, log in link.logs.items():
            if rid not in current and rid not in poses and len(log.poses):
                poses[rid] = log.poses[-1, 1:4]
    return (np.concatenate(earlier) if earlier else None), [poses[rid] for rid in sorted(poses)]


def write_continuation(plan_folder: Path, log_folder: Path, out: Path, robot_ids=None, overwrite=False,
                       earlier_xy: np.ndarray | None = None, method: str = METHODS[0], lifted: bool = False,
                       standing_poses=(), dimple_gate: bool | None = None) -> Manifest:
    """Plan the rest with `method` (one of METHODS) and write it as a plan folder at `out`; returns the
    new manifest. dimple_gate: apply the dimple gate, with the placed dimples as fixed (None: as the
    parent's job says)."""
    if method not in METHODS:
        raise InputError(f"--method {method!r}: the continuation planners are {', '.join(METHODS)}")
    out = Path(out)
    check_plan_destination(out, overwrite)
    problem, kept, parent, logs, summary = continuation_problem(plan_folder, log_folder, robot_ids, earlier_xy, lifted,
                                                               standing_poses)
    step_ms = parent.manifest.step_ms
    if dimple_gate is None:
        dimple_gate = bool(parent.manifest.job.resolved.get("plan", {}).get("dimple_gate", False))
    summary["dimple_gate"] = dimple_gate
    partial = partial_folder(out)
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir()
    writer = StreamingPlanWriter(partial, kept, step_ms, parent.region)
    try:
        result = run_planner(planner_for(method), method, problem, writer, dimple_gate)
        metrics = plan_metrics(result, problem)
        for row, rid in zip(metrics.get("per_robot", []), kept):
            row["id"] = rid
        content = parent.manifest.with_fields(
            ergoplan_version=__version__, method=result.method, metrics=_rounded(metrics),
            solver=result.stats.manifest_entry(),
            parent_plan_id=parent.plan_id, continues_logs=log_hashes(Path(log_folder), logs), continuation=summary)
        manifest = writer.finish(content, parent.target)
        move_into_place(partial, out, {"plan_id": manifest.plan_id, "parent_plan_id": parent.plan_id}, overwrite)
    except BaseException:
        writer.close_files()
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return manifest
