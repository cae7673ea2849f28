"""Shared planner pieces: exact arcs, dimple phase, problem validation."""

from __future__ import annotations

import numpy as np
import pytest

from ergoplan.planners.base import (PlanningProblem, RobotModel, dimple_times, max_sagitta_mm,
                                    problem_from_polygons, step_pose)

from planner_helpers import SQUARE

ROBOT = RobotModel(29.6, 75.0, 200.0, 75.0, (0.0, 0.0))


def test_exact_arc_matches_fine_midpoint_integration():
    rng = np.random.default_rng(3)
    poses = np.column_stack([np.full(50, 100.0), np.full(50, 200.0), rng.uniform(-3, 3, 50)])
    wheels = rng.uniform(-75, 75, (50, 2))
    v, w = 0.5 * (wheels[:, 0] + wheels[:, 1]), (wheels[:, 1] - wheels[:, 0]) / 29.6
    fine = poses.copy()
    h = 0.2 / 4000
    for _ in range(4000):
        mid = fine[:, 2] + 0.5 * w * h
        fine = fine + h * np.column_stack([v * np.cos(mid), v * np.sin(mid), w])
    assert np.allclose(step_pose(poses, wheels, 0.2, 29.6), fine, atol=1e-6)


def test_sagitta_bound_covers_every_arc():
    """Brute force: the largest distance of any arc point from its chord stays within the bound."""
    bound = max_sagitta_mm(ROBOT, 0.2)
    g = np.linspace(-75, 75, 25)
    wheels = np.array([(a, b) for a in g for b in g])
    fractions = np.linspace(0, 1, 41)
    pts = np.array([step_pose(np.zeros((len(wheels), 3)), wheels * f, 0.2, 29.6)[:, :2] for f in fractions])
    end = pts[-1]
    length = np.linalg.norm(end, axis=1)
    moving = length > 1e-9
    unit = end[moving] / length[moving, None]
    dev = np.abs(pts[:, moving, 0] * unit[:, 1] - pts[:, moving, 1] * unit[:, 0])
    assert dev.max() <= bound + 1e-9
    assert 0.3 < bound < 0.6


def test_dimple_phase_is_fixed_at_time_zero():
    assert np.allclose(dimple_times(1.0, 2.0, 3.9), np.arange(4, 8) / 3.9)
    assert np.allclose(np.concatenate([dimple_times(0, 1, 3.9), dimple_times(1, 2, 3.9)]), dimple_times(0, 2, 3.9))


def test_problem_validation_lists_every_problem():
    good = problem_from_polygons(500, 500, SQUARE, K=4, duration_s=2)
    with pytest.raises(ValueError) as err:
        PlanningProblem(good.width_mm, good.height_mm, good.basis, good.phi_k, good.sdf, good.robot,
                        good.start_poses, duration_s=2, timestep_s=0.2, horizon_s=0.5, communication="some")
    message = str(err.value)
    assert "communication must be one of ('full', 'none'), got 'some'" in message
    assert "horizon_s must be a whole number of timesteps" in message
