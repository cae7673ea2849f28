"""The report's picture data of a verify run: paths, dimples and the coverage figures, as arrays.

Drawn by report.py; built here from the motions and the coverage result, for the plan and for
what was built alike.
"""

from __future__ import annotations

import numpy as np

from .coverage_checks import CoverageResult
from .model import Pictures, RobotPicture


def build_pictures(W, H, region, target, cov: CoverageResult, motions, dimples, worst, source, logged=None,
                   diameter_mm: float = 0.0) -> Pictures:
    """What the report draws: each robot's sampled tool path, tool flag, dimples and start, the
    smoothed densities and metric histories of `cov`, the worst safety point; logged: robot id ->
    logged centre path (as-built)."""
    robots = []
    for m in motions:
        speed = float(np.max(m.tool_speed())) if len(m) else 0.0
        _, xy, on = m.sample(max(1.0 / max(speed, 1e-9), 0.02)) if len(m) else (None, np.zeros((0, 2)), np.zeros(0, bool))
        d = dimples.get(m.robot_id, np.zeros((0, 3)))
        d = np.column_stack([d[:, 0] / 1000.0, d[:, 1:3]]) if len(d) else np.zeros((0, 3))
        start = m.pose[0, :2] if len(m) else np.zeros(2)
        robots.append(RobotPicture(m.robot_id, xy, on, d, start, None if logged is None else logged.get(m.robot_id)))
    return Pictures(W, H, region, target, cov.target_smoothed, cov.dimples_smoothed, cov.sigma_mm, tuple(robots),
                    cov.metric_t_s, cov.metric_collective, cov.metric_per_robot, cov.heterogeneity,
                    tuple((t.name, t.achieved, t.expected) for t in cov.terciles), worst, source, diameter_mm)
