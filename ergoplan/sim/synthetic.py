"""Plans without the planner: timed records from simple motions, packed into a real plan folder.

For tests, benchmarks and the de-correlation study: `wander_trajectory` is a smooth random walk
kept inside a rectangle (robots planned this way ignore each other, so in a small arena they meet
often); `plan_from_trajectories` builds the same files `compile` writes (through
`ergoplan.plan_writer.build_plan_files`), so the simulator and `verify` read them like any plan.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
from shapely.geometry import box

from .. import __version__
from ..manifest import Dimpling, Domain, Fourier, JobRef, Manifest, RobotModelEntry
from ..plan import Plan, RobotPlan
from ..plan_writer import build_plan_files, dimples_ms, make_records, region_geojson, write_plan_folder
from ..planners.base import RobotModel, dimples_on_path, tool_point

PAPER_ROBOT = RobotModel(wheel_base_mm=29.6, max_wheel_speed_mm_s=75.0, max_accel_mm_s2=200.0, diameter_mm=75.0)


def _integrate(pose, v, w, dt):
    x, y, th = pose
    if abs(w) < 1e-9:
        return np.array([x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th])
    th2 = th + w * dt
    r = v / w
    return np.array([x + r * (math.sin(th2) - math.sin(th)), y - r * (math.cos(th2) - math.cos(th)), th2])


def wander_trajectory(start_pose, duration_s: float, box_mm, seed: int, step_s: float = 0.2,
                      speed_mm_s=(15.0, 45.0), turn_rad_s: float = 1.0, robot: RobotModel = PAPER_ROBOT):
    """(t_s, pose (M, 3), speed (M,), turn (M,)): smooth random speed and turn held per step, steered
    back towards the middle of box_mm = (x0, y0, x1, y1) whenever the centre nears its edge."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = box_mm
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    inset = 0.2 * min(x1 - x0, y1 - y0)
    m = int(round(duration_s / step_s)) + 1
    pose = np.zeros((m, 3))
    speed = np.zeros(m)
    turn = np.zeros(m)
    pose[0] = start_pose
    v, w = float(np.mean(speed_mm_s)), 0.0
    for i in range(m - 1):
        v = float(np.clip(v + rng.uniform(-4, 4), *speed_mm_s))
        w = float(np.clip(w + rng.uniform(-0.25, 0.25), -turn_rad_s, turn_rad_s))
        x, y, th = pose[i]
        if not (x0 + inset < x < x1 - inset and y0 + inset < y < y1 - inset):
            want = math.atan2(cy - y, cx - x)
            err = math.atan2(math.sin(want - th), math.cos(want - th))
            w = float(np.clip(2.0 * err, -turn_rad_s, turn_rad_s))
        half = 0.5 * w * robot.wheel_base_mm
        scale = min(1.0, robot.max_wheel_speed_mm_s / max(abs(v - half), abs(v + half), 1e-9))
        v, w = v * scale, w * scale
        speed[i], turn[i] = v, w
        pose[i + 1] = _integrate(pose[i], v, w, step_s)
    return np.arange(m) * step_s, pose, speed, turn


def plan_from_trajectories(trajectories, width_mm: float, height_mm: float, *, region=None,
                           target: np.ndarray | None = None, rate_hz: float = 3.9, step_s: float = 0.2,
                           robot: RobotModel = PAPER_ROBOT, fourier_terms: int = 12, name: str = "synthetic",
                           tool_on=None, folder: Path | None = None, overwrite: bool = True) -> Plan:
    """A plan from per-robot (t_s, pose, speed, turn) tuples. Written to `folder` when given.

    The records are what the robot reads (float32), so the planned dimples are computed from the
    float32 values again, on the exact arc of each held command, as the planners do."""
    region = region if region is not None else box(0, 0, width_mm, height_mm)
    target = np.ones((50, 50)) if target is None else np.asarray(target, float)
    step_ms = int(round(step_s * 1000))
    robots = []
    for index, (t_s, pose, speed, turn) in enumerate(trajectories):
        on = np.ones(len(t_s), bool) if tool_on is None else np.asarray(tool_on[index], bool)
        speed = np.asarray(speed, float).copy()
        turn = np.asarray(turn, float).copy()
        speed[-1] = turn[-1] = 0.0  # the last record holds still, as the planners emit it
        records = make_records(np.asarray(t_s), np.asarray(pose), speed, turn, on)
        f_pose = np.stack([records["x_mm"], records["y_mm"], records["heading_rad"]], 1).astype(float)
        v = records["speed_mm_s"].astype(float)
        w = records["turn_rad_s"].astype(float)
        half = 0.5 * w * robot.wheel_base_mm
        wheels = np.stack([v - half, v + half], 1)
        d = dimples_on_path(records["t_ms"] / 1000.0, f_pose, wheels, on, rate_hz, robot)
        robots.append(RobotPlan(index + 1, records, dimples_ms(d)))
    resolved = {"robots": {"count": len(robots), "diameter_mm": robot.diameter_mm,
                           "wheel_base_mm": robot.wheel_base_mm, "max_wheel_speed_mm_s": robot.max_wheel_speed_mm_s,
                           "max_accel_mm_s2": robot.max_accel_mm_s2, "tool_offset_mm": list(robot.tool_offset_mm)},
                "dimpling": {"rate_hz": rate_hz}, "acceptance": {"max_ergodic_metric": 1.0, "min_safe_margin_mm": 0.0}}
    content = Manifest(
        ergoplan_version=__version__,
        job=JobRef(name, hashlib.sha256(f"synthetic:{name}".encode()).hexdigest(), resolved),
        domain=Domain(width_mm, height_mm),
        safe_region=region_geojson(region),
        fourier=Fourier(fourier_terms),
        timestep_ms=step_ms,
        method="synthetic",
        communication="none",
        seed=0,
        dimpling=Dimpling(rate_hz, 0.17),
        robot_model=RobotModelEntry(robot.diameter_mm, robot.wheel_base_mm, robot.max_wheel_speed_mm_s,
                                    robot.max_accel_mm_s2, tuple(robot.tool_offset_mm)),
        acceptance=resolved["acceptance"],
        metrics={},
        solver={"solves": 0, "failures": 0},
    )
    manifest, files = build_plan_files(content, robots, target, step_ms, region)
    if folder is not None:
        write_plan_folder(Path(folder), files, {"synthetic": True}, overwrite)
    return Plan(manifest, tuple(robots), target, Path(folder) if folder is not None else None)


def tool_path(pose: np.ndarray, robot: RobotModel = PAPER_ROBOT) -> np.ndarray:
    return tool_point(pose, robot.tool_offset_mm)


def segments_trajectory(start_pose, segments, step_s: float = 0.2):
    """(t_s, pose, speed, turn) from (speed_mm_s, turn_rad_s, steps) segments, each held per step."""
    cmds = [(v, w) for v, w, n in segments for _ in range(int(n))]
    m = len(cmds) + 1
    pose = np.zeros((m, 3))
    pose[0] = start_pose
    speed = np.zeros(m)
    turn = np.zeros(m)
    for i, (v, w) in enumerate(cmds):
        speed[i], turn[i] = v, w
        pose[i + 1] = _integrate(pose[i], v, w, step_s)
    return np.arange(m) * step_s, pose, speed, turn


def crossing_rasters(width_mm: float = 300.0, lanes: int = 6, lane_steps: int = 30, speed_mm_s: float = 30.0,
                     turn_steps: int = 8, step_s: float = 0.2):
    """Four boustrophedon rasters that cross each other at right angles all the time (forced collisions).

    Robots 1 and 2 raster horizontal lanes of the lower and upper half in step (85+ mm apart, so they
    never touch each other); robots 3 and 4 do the same pattern turned by 90 degrees about the arena's
    centre, so each vertical robot crosses each horizontal one again and again. Returns the four
    trajectories and the covered square (x0, y0, x1, y1), which a uniform target should fill."""
    lane_len = speed_mm_s * lane_steps * step_s
    w = math.pi / (turn_steps * step_s)
    v_turn = 0.5 * speed_mm_s
    spacing = 2.0 * v_turn / w
    segments = []
    for k in range(lanes):
        segments.append((speed_mm_s, 0.0, lane_steps))
        if k < lanes - 1:
            segments.append((v_turn, w if k % 2 == 0 else -w, turn_steps))
    x0 = 0.5 * (width_mm - lane_len)
    half = lanes * spacing + 15.0
    y_lo = 0.5 * width_mm - half
    horizontal = [segments_trajectory((x0, y_lo, 0.0), segments, step_s),
                  segments_trajectory((x0, y_lo + half, 0.0), segments, step_s)]
    c = 0.5 * width_mm
    out = list(horizontal)
    for t, pose, v, om in horizontal:   # the same, turned by 90 degrees about the centre
        turned = np.stack([2 * c - pose[:, 1], pose[:, 0], pose[:, 2] + 0.5 * math.pi], 1)
        out.append((t, turned, v, om))
    allxy = np.concatenate([p[:, :2] for _, p, _, _ in out])
    lo, hi = allxy.min(0), allxy.max(0)
    return out, (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def box_target(width_mm: float, height_mm: float, covered, cells: int = 60) -> np.ndarray:
    """A uniform target over the rectangle covered = (x0, y0, x1, y1), zero elsewhere (cell-centred grid)."""
    xs = (np.arange(cells) + 0.5) * width_mm / cells
    ys = (np.arange(cells) + 0.5) * height_mm / cells
    x0, y0, x1, y1 = covered
    inside = ((ys[:, None] >= y0) & (ys[:, None] <= y1)) & ((xs[None, :] >= x0) & (xs[None, :] <= x1))
    return inside.astype(float)


def crossing_pair(width_mm: float = 400.0, lanes: int = 4, lane_steps: int = 33, speed_mm_s: float = 30.0,
                  step_s: float = 0.2):
    """Two robots whose plans collide: both cross the arena's centre at the same moment at right angles,
    then each rasters a band of its own (top / bottom), far from the other.

    A forced collision every run: with no response the pair stays jammed at the centre; a response that
    resolves the crossing lets both finish their bands. Returns the two trajectories and the two bands
    (x0, y0, x1, y1) the rasters cover, for a uniform target over them."""
    c = 0.5 * width_mm
    d = 100.0
    cross_steps = int(round(2 * d * math.sqrt(2) / (speed_mm_s * step_s)))
    v_cross = 2 * d * math.sqrt(2) / (cross_steps * step_s)
    w_turn = (0.75 * math.pi) / (6 * step_s)       # 135 degrees in 6 steps
    w_u = math.pi / (8 * step_s)
    v_u = 0.5 * speed_mm_s
    spacing = 2 * v_u / w_u
    lane_len = speed_mm_s * lane_steps * step_s

    def raster(sign):
        segs = []
        for k in range(lanes):
            segs.append((speed_mm_s, 0.0, lane_steps))
            if k < lanes - 1:
                segs.append((v_u, (-w_u if k % 2 == 0 else w_u) * sign, 8))
        return segs

    a = segments_trajectory((c - d, c - d, 0.25 * math.pi),
                            [(v_cross, 0.0, cross_steps), (0.0, w_turn, 6)] + raster(1), step_s)
    b = segments_trajectory((c - d, c + d, -0.25 * math.pi),
                            [(v_cross, 0.0, cross_steps), (0.0, -w_turn, 6)] + raster(-1), step_s)
    top = (c + d - lane_len, c + d, c + d, c + d + (lanes - 1) * spacing)
    bottom = (c + d - lane_len, c - d - (lanes - 1) * spacing, c + d, c - d)
    return [a, b], [top, bottom]
