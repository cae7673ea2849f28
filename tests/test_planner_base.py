"""Shared planner pieces: exact arcs, dimple phase, problem validation."""

from __future__ import annotations

import numpy as np
import pytest

from ergoplan.planners.base import (PlanningProblem, RobotModel, dimple_times, max_sagitta_mm,
                                    problem_from_polygons, step_pose)

from planner_helpers import SQUARE

ROBOT = RobotModel(29.6, 75.0, 200.0, 75.0, (0.0, 0.0))


def test_exact_arc_matches_fine_euler_integration():
    rng = np.random.default_rng(3)
    for _ in range(20):
        pose = np.array([100.0, 200.0, rng.uniform(-3, 3)])
        wheels = rng.uniform(-75, 75, 2)
        fine = pose.copy()
        h = 0.2 / 20000
        v, w = 0.5 * (wheels[0] + wheels[1]), (wheels[1] - wheels[0]) / 29.6
        for _ in range(20000):
            fine = fine + h * np.array([v * np.cos(fine[2] + 0.5 * w * h), v * np.sin(fine[2] + 0.5 * w * h), w])
        assert np.allclose(step_pose(pose, wheels, 0.2, 29.6), fine, atol=1e-6)


def test_sagitta_bound_is_the_worst_arc():
    """A brute-force bulge over many arcs stays within the bound (an arc from vR=75, vL=0 is near it)."""
    bound = max_sagitta_mm(ROBOT, 0.2)
    pose = np.zeros(3)
    worst = 0.0
    for vl in np.linspace(-75, 75, 31):
        for vr in np.linspace(-75, 75, 31):
            end = step_pose(pose, [vl, vr], 0.2, 29.6)[:2]
            mids = np.array([step_pose(pose, [vl * f, vr * f], 0.2, 29.6)[:2] for f in np.linspace(0, 1, 41)])
            chord = end / max(np.linalg.norm(end), 1e-12)
            dev = np.abs(mids[:, 0] * chord[1] - mids[:, 1] * chord[0]) if np.linalg.norm(end) > 1e-9 else 0 * mids[:, 0]
            worst = max(worst, float(np.max(dev)))
    assert worst <= bound + 1e-9
    assert bound < 0.6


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
