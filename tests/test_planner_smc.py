"""The SMC baseline: same records and limits as the ergodic planner, and its filter keeps the tool in."""

from __future__ import annotations

import numpy as np

from ergoplan.planners import smc
from ergoplan.planners.base import plan_metrics, problem_from_polygons, wheel_speeds

from planner_helpers import SQUARE, hole_problem, outside_count, tool_on_points


def test_smc_never_leaves_the_region():
    """Pulled across a hole for 30 s, started next to it: no tool-on path point or dimple outside."""
    problem = hole_problem(duration_s=30.0)
    result = smc.plan(problem)
    traj = result.trajectories[0]
    assert traj.tool_on[:-1].all() and result.stats.failures == 0
    assert outside_count(problem.region, tool_on_points(traj, problem.robot)) == 0


def test_smc_respects_wheel_and_acceleration_limits():
    problem = problem_from_polygons(500, 500, SQUARE, K=8, n_robots=3, duration_s=20.0)
    result = smc.plan(problem)
    robot = problem.robot
    for traj in result.trajectories:
        wheels = wheel_speeds(traj, robot)
        assert np.abs(wheels).max() <= robot.max_wheel_speed_mm_s + 1e-9
        steps = np.diff(np.vstack([np.zeros((1, 2)), wheels]), axis=0)   # from rest, to the final stop
        assert np.all(wheels[-1] == 0)
        assert np.abs(steps).max() <= robot.max_accel_mm_s2 * problem.timestep_s + 1e-9
        assert traj.pose[:, :2].min() >= robot.radius_mm


def test_smc_covers_better_over_time():
    """The collective metric falls as the run gets longer (the law drives it down, Mathew & Mezic)."""
    metrics = []
    for duration in (10.0, 60.0):
        problem = problem_from_polygons(500, 500, SQUARE, K=8, n_robots=2, duration_s=duration)
        metrics.append(plan_metrics(smc.plan(problem), problem).trajectory_metric)
    assert metrics[1] < 0.5 * metrics[0]


def test_smc_leaves_the_edge_it_stopped_at():
    """A robot at rest with its tool 0.4 mm inside the region's edge may only take steps whose arc is
    at most 0.8 mm: it creeps away (then speeds up) instead of staying pinned to the edge for good."""
    problem = problem_from_polygons(500, 500, SQUARE, K=8, start_poses=[[42.4, 250.0, 0.0]], duration_s=20.0)
    traj = smc.plan(problem).trajectories[0]
    assert traj.tool_on[:-1].all()
    assert outside_count(problem.region, tool_on_points(traj, problem.robot)) == 0
    assert traj.pose[:, 0].max() - 42.0 > 20.0


def test_smc_without_creeping_steps_stays_pinned(monkeypatch):
    """The same start without the creeping steps: the grid's shortest straight step is too long."""
    monkeypatch.setattr(smc, "CREEP_MM_S", ())
    problem = problem_from_polygons(500, 500, SQUARE, K=8, start_poses=[[42.4, 250.0, 0.0]], duration_s=20.0)
    traj = smc.plan(problem).trajectories[0]
    assert traj.pose[:, 0].max() - 42.0 < 1.0
