"""Small plans built directly from commands, without a planner: for tests, benchmarks and demos.

`robot_from_commands` drives a robot exactly as the firmware would (each (speed, turn) command held for
one step along its arc) and drops dimples at the constant rate while the tool is on;
`write_synthetic_plan` writes a complete plan folder through the same writer `compile` uses.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from .. import __version__
from ..manifest import Dimpling, Domain, Fourier, JobRef, Manifest, RobotModelEntry
from ..plan import RobotPlan
from ..plan_writer import build_plan_files, make_records, region_geojson, write_plan_folder
from ..region import effective_tool_region
from .motion import Motion

DEFAULT_MODEL = {"diameter_mm": 75.0, "wheel_base_mm": 29.6, "max_wheel_speed_mm_s": 75.0,
                 "max_accel_mm_s2": 200.0, "tool_offset_mm": [0.0, 0.0]}
DEFAULT_ACCEPTANCE = {"max_ergodic_metric": 0.02, "min_safe_margin_mm": 0.0, "allow_contacts": False,
                      "max_tv_distance": 0.35}


def robot_from_commands(robot_id: int, start_pose, commands, step_s: float, tool_on=None,
                        rate_hz: float = 3.9, tool_offset_mm=(0.0, 0.0)) -> RobotPlan:
    """Records of a robot holding commands[i] = (speed_mm_s, turn_rad_s) for step_s each, integrated
    exactly from start_pose (x_mm, y_mm, heading_rad); a final record holds (0, 0). Dimples at n / rate_hz
    where the record's tool flag is on, placed on the exact arc."""
    commands = np.asarray(commands, float).reshape(-1, 2)
    m = len(commands) + 1
    cmd = np.vstack([commands, [0.0, 0.0]])
    tool = np.ones(m, bool) if tool_on is None else np.append(np.asarray(tool_on, bool), False)
    poses = np.zeros((m, 3))
    poses[0] = start_pose
    step_ms = int(round(step_s * 1000))
    for i in range(m - 1):
        one = Motion(robot_id, np.zeros(1), np.array([step_ms / 1000.0]), poses[i:i + 1], cmd[i:i + 1, 0],
                     cmd[i:i + 1, 1], np.ones(1, bool), tuple(tool_offset_mm))
        poses[i + 1] = one.pose_at(np.array([0]), np.array([step_ms / 1000.0]))[0]
    t_s = np.arange(m) * step_ms / 1000.0
    records = make_records(t_s, poses, cmd[:, 0], cmd[:, 1], tool)
    motion = Motion.from_records(robot_id, records, step_ms, tool_offset_mm)
    n = np.arange(int(np.ceil(t_s[-1] * rate_hz - 1e-9)))
    times = n / rate_hz
    idx, tau = motion.index_at(times)
    keep = motion.tool_on[idx]
    xy = motion.tool_at(idx[keep], tau[keep])
    dimples = np.column_stack([np.round(times[keep] * 1000.0), xy]) if keep.any() else np.zeros((0, 3))
    return RobotPlan(robot_id, records, dimples)


def manifest_base(width_mm: float, height_mm: float, region: BaseGeometry, K: int, step_ms: int,
                  robot_model: dict | None = None, acceptance: dict | None = None, job_name: str = "synthetic",
                  job_hash: str | None = None, rate_hz: float = 3.9, dimple_diameter_mm: float = 0.17) -> Manifest:
    """The manifest fields compile writes before the per-robot entries (see pipeline.compile_job);
    robot_model: fields over DEFAULT_MODEL, acceptance: over DEFAULT_ACCEPTANCE."""
    return Manifest(
        ergoplan_version=__version__,
        casadi_version="n/a",
        job=JobRef(job_name, job_hash or hashlib.sha256(job_name.encode()).hexdigest(), {"name": job_name}),
        domain=Domain(float(width_mm), float(height_mm)),
        safe_region=region_geojson(region),
        fourier=Fourier(int(K)),
        timestep_ms=int(step_ms),
        method="synthetic",
        communication="full",
        seed=0,
        dimpling=Dimpling(rate_hz, dimple_diameter_mm),
        robot_model=RobotModelEntry.from_json_dict({**DEFAULT_MODEL, **(robot_model or {})}),
        acceptance={**DEFAULT_ACCEPTANCE, **(acceptance or {})},
        metrics={"ergodic_metric_dimples": None, "ergodic_metric_trajectory": None, "heterogeneity": None,
                 "dimples": 0},
        solver={"solves": 0, "failures": 0},
    )


def write_synthetic_plan(folder: Path, robots: list[RobotPlan], region: BaseGeometry, target: np.ndarray,
                         width_mm: float, height_mm: float, K: int = 8, step_ms: int = 100,
                         overwrite: bool = True, **manifest_fields) -> Manifest:
    """Write a plan folder through plan_writer.build_plan_files / write_plan_folder; returns the manifest."""
    base = manifest_base(width_mm, height_mm, region, K, step_ms, **manifest_fields)
    base = base.with_fields(metrics={**base.metrics, "dimples": int(sum(len(r.dimples) for r in robots))})
    manifest, files = build_plan_files(base, robots, np.asarray(target, float), step_ms, region)
    write_plan_folder(Path(folder), files, {"synthetic": True}, overwrite)
    return manifest


# ---------------------------------------------------------------- a small scene used by tests and demos

SCENE_SIZE_MM = 300.0
SCENE_HOLE = ((140.0, 140.0), (170.0, 140.0), (170.0, 170.0), (140.0, 170.0))
SCENE_CELLS = 60


def scene_region(margin_mm: float = 2.0) -> BaseGeometry:
    """300 x 300 mm sheet, a 30 mm square keep-out in the middle, 75 mm robots, 2 mm margin:
    the effective tool region is [39.5, 260.5]^2 minus [138, 172]^2."""
    w = SCENE_SIZE_MM
    return effective_tool_region([[0, 0], [w, 0], [w, w], [0, w]], [list(SCENE_HOLE)], margin_mm, w, w,
                                 DEFAULT_MODEL["diameter_mm"], (0.0, 0.0))


def scene_target(region: BaseGeometry, cells: int = SCENE_CELLS) -> np.ndarray:
    """A smooth bump centred on the sheet, zero outside the region (cell-centred grid, row 0 at y = 0)."""
    c = (np.arange(cells) + 0.5) * SCENE_SIZE_MM / cells
    gx, gy = np.meshgrid(c, c)
    bump = 0.2 + np.exp(-((gx - 150.0) ** 2 + (gy - 150.0) ** 2) / (2 * 70.0 ** 2))
    return bump * shapely.contains_xy(region, gx, gy)


def circle_commands(radius_mm: float, speed_mm_s: float, loops: float, step_s: float, ramp_steps: int = 4,
                    clockwise: bool = False) -> list[tuple[float, float]]:
    """(speed, turn) commands that drive `loops` times round a circle, ramping speed up and down."""
    sign = -1.0 if clockwise else 1.0
    n = int(round(loops * 2 * np.pi * radius_mm / speed_mm_s / step_s))
    speeds = np.full(n, speed_mm_s)
    ramp = np.arange(1, ramp_steps + 1) / (ramp_steps + 1) * speed_mm_s
    speeds = np.concatenate([ramp, speeds, ramp[::-1]])
    return [(float(v), sign * float(v) / radius_mm) for v in speeds]


def scene_robots(step_s: float = 0.1) -> list[RobotPlan]:
    """Two robots circling (radius 40 mm, 30 mm/s) in the lower-left and upper-right, clear of the
    keep-out, of the sheet's edges and of each other."""
    cmds = circle_commands(40.0, 30.0, 1.25, step_s)
    r1 = robot_from_commands(1, (100.0, 45.0, 0.0), cmds, step_s)
    r2 = robot_from_commands(2, (200.0, 255.0, np.pi), cmds, step_s)
    return [r1, r2]


def scene_plan(folder: Path, robots: list[RobotPlan] | None = None, step_ms: int = 100, **manifest_fields) -> Manifest:
    """Write the scene as a plan folder (generous coverage thresholds: the scene is about safety)."""
    region = scene_region()
    fields = {"acceptance": {"max_ergodic_metric": 1.0, "max_tv_distance": 1.0}, **manifest_fields}
    return write_synthetic_plan(folder, robots if robots is not None else scene_robots(step_ms / 1000.0), region,
                                scene_target(region), SCENE_SIZE_MM, SCENE_SIZE_MM, K=8, step_ms=step_ms, **fields)
