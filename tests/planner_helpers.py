"""Shared builders and independent checks for the planner tests (exact shapely geometry, dense paths)."""

from __future__ import annotations

import numpy as np
import shapely

from ergoplan.planners.base import RobotTrajectory, problem_from_polygons, step_pose, tool_point, wheel_speeds

SQUARE = [[40, 40], [460, 40], [460, 460], [40, 460]]
HOLE = [[220, 180], [320, 180], [320, 320], [220, 320]]


def right_heavy_density(n: int = 50) -> np.ndarray:
    """Dense beyond the hole (x > 330 mm), sparse elsewhere: pulls a robot across the hole."""
    x = (np.arange(n) + 0.5) * 500 / n
    return np.tile(np.where(x > 330, 1.0, 0.05), (n, 1))


def hole_problem(**kw):
    args = dict(holes=[HOLE], density=right_heavy_density(), K=6, n_robots=1, duration_s=12.0,
                start_poses=[[205.0, 235.0, 0.15]])
    args.update(kw)
    return problem_from_polygons(500, 500, SQUARE, **args)


def dense_path(traj: RobotTrajectory, robot, substeps: int = 16) -> np.ndarray:
    """Tool points along the exact arcs between records and along the straight chords."""
    wheels = wheel_speeds(traj, robot)[:-1]
    dt = np.diff(traj.t_s)
    pts = []
    for f in np.linspace(0.0, 1.0, substeps + 1)[1:-1]:
        poses = step_pose(traj.pose[:-1], wheels * (f * dt)[:, None], 1.0, robot.wheel_base_mm)
        pts.append(tool_point(poses, robot.tool_offset_mm))
        pts.append((1 - f) * traj.tool_xy[:-1] + f * traj.tool_xy[1:])
    return np.concatenate(pts)


def tool_on_points(traj: RobotTrajectory, robot) -> np.ndarray:
    """Waypoints and dense path points of the steps whose tool flag is on."""
    on = traj.tool_on[:-1]
    sub = RobotTrajectory(traj.t_s, traj.pose, traj.tool_xy, traj.speed_mm_s, traj.turn_rad_s,
                          traj.tool_on, traj.dimples)
    path = dense_path(sub, robot).reshape(-1, len(on), 2)[:, on].reshape(-1, 2)
    return np.concatenate([traj.tool_xy[:-1][on], traj.tool_xy[1:][on], path, traj.dimples[:, 1:]])


def outside_count(region, points: np.ndarray) -> int:
    return int((~shapely.contains_xy(region, points[:, 0], points[:, 1])).sum())
