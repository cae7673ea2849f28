"""The finished tool paths against the region: every record and the executed arcs between records,
densely, by the exact distance where the problem carries the region."""

from __future__ import annotations

import numpy as np

from ..base import PlanningError, PlanningProblem, step_pose, tool_point, tool_step_length_mm, wheel_speeds
from ..free_space import Space


def dense_tool_path(trajectory, problem: PlanningProblem, spacing_mm: float = 0.25) -> np.ndarray:
    """Tool points on the executed arcs, at most `spacing_mm` apart along each step (records included)."""
    robot = problem.robot
    dt = problem.timestep_s
    wheels = wheel_speeds(trajectory, robot)[:-1]
    length = tool_step_length_mm(wheels, dt, robot)
    n = np.maximum(1, np.ceil(length / spacing_mm).astype(int))
    step = np.repeat(np.arange(len(wheels)), n)
    frac = (np.arange(len(step)) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    poses = step_pose(trajectory.pose[step], wheels[step] * (frac * dt)[:, None], 1.0, robot.wheel_base_mm)
    return np.concatenate([tool_point(poses, robot.tool_offset_mm), trajectory.tool_xy])


def check_inside(trajectories, problem: PlanningProblem, space: Space, spacing_mm: float) -> None:
    """Every record and the tool path densely between records inside the region; a point outside is
    an internal error of the planner."""
    for i, tr in enumerate(trajectories):
        pts = dense_tool_path(tr, problem, spacing_mm)
        d = space.distance(pts, 0.0)
        if np.any(d < -1e-6):
            k = int(np.argmin(d))
            raise PlanningError(f"raster: internal error, robot {i}'s tool path leaves the region at "
                                f"({pts[k, 0]:.2f}, {pts[k, 1]:.2f}) mm (distance {d[k]:.3f} mm)")
