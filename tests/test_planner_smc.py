"""The SMC baseline: same records and limits as the ergodic planner, and its filter keeps the tool in."""

from __future__ import annotations

import numpy as np
import shapely

from ergoplan.planners import smc
from ergoplan.planners.base import (RobotModel, SafetyChecker, max_sagitta_mm, plan_metrics, problem_from_polygons,
                                    step_pose, tool_point, wheel_speeds)

from planner_helpers import SQUARE, hole_problem, outside_count, tool_on_points

SMALL_SQUARE = [[74, 74], [126, 74], [126, 126], [74, 126]]   # less the 2 mm margin: 48 mm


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
    """A robot at rest with its tool 0.4 mm inside the region's edge, facing into the region, drives
    away from the edge instead of staying pinned to it."""
    problem = problem_from_polygons(500, 500, SQUARE, K=8, start_poses=[[42.4, 250.0, 0.0]], duration_s=20.0)
    traj = smc.plan(problem).trajectories[0]
    assert traj.tool_on[:-1].all()
    assert outside_count(problem.region, tool_on_points(traj, problem.robot)) == 0
    assert traj.pose[:, 0].max() - 42.0 > 20.0


def _small_region_problem(duration_s: float, start_x_mm: float = 76.02):
    """One 75 mm robot on a 48 mm square tool region (smaller than its body), density rising to the
    left edge x = 76 mm; the tool starts start_x_mm - 76 mm inside that edge, facing into the region."""
    centres = (np.arange(50) + 0.5) * 4.0
    inside = (centres > 74) & (centres < 126)
    ramp = np.where(inside, 1.0 + 9.0 * (126 - centres) / 52, 0.0)
    return problem_from_polygons(200, 200, SMALL_SQUARE, density=np.outer(inside, ramp), K=12,
                                 start_poses=[[start_x_mm, 100.0, 0.0]], duration_s=duration_s)


def _arc_points(pose: np.ndarray, wheels: np.ndarray, dt_s: float, robot, samples: int) -> np.ndarray:
    """Tool points (n, samples + 1, 2) along each step's exact arc, ends included."""
    f = np.linspace(0.0, 1.0, samples + 1)
    poses = step_pose(pose[:, None, :], wheels[:, None, :] * (f[None, :, None] * dt_s), 1.0, robot.wheel_base_mm)
    return tool_point(poses, robot.tool_offset_mm)


def _signed_distance(region, points: np.ndarray) -> np.ndarray:
    d = shapely.distance(shapely.points(points), region.boundary)
    return np.where(shapely.contains_xy(region, points[:, 0], points[:, 1]), d, -d)


def test_smc_leaves_the_edge_of_a_region_smaller_than_its_body():
    """The tool starts 0.02 mm from the edge, closer than half of any candidate step's arc: the
    distance bound alone kept it there for the whole run (the gradient job's stall); the exact test
    lets it drive into the region, and the dimples' metric falls as the run goes on."""
    metrics = []
    for duration in (10.0, 60.0):
        problem = _small_region_problem(duration)
        result = smc.plan(problem)
        metrics.append(plan_metrics(result, problem).dimple_metric)
    traj = result.trajectories[0]
    assert traj.tool_on[:-1].all()
    assert np.ptp(traj.tool_xy[:, 0]) > 30.0 and np.ptp(traj.tool_xy[:, 1]) > 30.0
    assert metrics[1] < 0.1 * metrics[0]


def test_smc_tool_path_is_inside_the_region_whenever_the_tool_is_on():
    """Exact arcs of every tool-on step, 64 points each, and the dimples: inside the exact region
    (shapely), on a region smaller than the body where the tool keeps close to the edges."""
    problem = _small_region_problem(60.0)
    traj = smc.plan(problem).trajectories[0]
    robot, on = problem.robot, traj.tool_on[:-1]
    wheels = wheel_speeds(traj, robot)[:-1]
    arcs = _arc_points(traj.pose[:-1][on], wheels[on], problem.timestep_s, robot, 64).reshape(-1, 2)
    points = np.concatenate([arcs, traj.dimples[:, 1:]])
    assert on.sum() > 250
    assert _signed_distance(problem.region, points).min() >= -1e-9
    assert _signed_distance(problem.region, arcs).min() < 0.5      # it did work near the edge


def test_smc_exact_arc_test_agrees_with_dense_sampling():
    """The filter's chord-and-sagitta decision against the arcs' exact distance sampled densely:
    it never admits an arc that leaves the region, and admits every arc that keeps more than twice
    the largest sagitta inside."""
    problem = _small_region_problem(1.0)
    robot, dt = problem.robot, problem.timestep_s
    filt = smc._Filter(problem, SafetyChecker(problem))
    rng = np.random.default_rng(3)
    n = 4000
    starts = np.column_stack([rng.uniform(76.0, 80.0, n), rng.uniform(78.0, 122.0, n), rng.uniform(-np.pi, np.pi, n)])
    wheels = rng.uniform(-robot.max_wheel_speed_mm_s, robot.max_wheel_speed_mm_s, (n, 2))
    arcs = _arc_points(starts, wheels, dt, robot, 400)
    sampled = _signed_distance(problem.region, arcs.reshape(-1, 2)).reshape(n, -1).min(axis=1)
    clear = filt._chords_clear(arcs[:, 0], arcs[:, -1], wheels)
    assert np.all(sampled[clear] >= 0.0)
    assert np.all(clear[sampled > 2 * max_sagitta_mm(robot, dt)])
    assert 0.2 < clear.mean() < 0.8


def _exact_admissible(filt, poses: np.ndarray, cands: np.ndarray, tool_on: np.ndarray) -> np.ndarray:
    """The filter's decision with every row decided from the exact distances (no bounds)."""
    seq = filt._brake_sequences(cands)
    xy, th, v, w = filt._paths(poses, seq)
    ok = np.all((xy[:, :, 1:] >= filt.centre_lo) & (xy[:, :, 1:] <= filt.centre_hi[:, None, None]), axis=(0, 2))
    tx, ty, half = filt._tool_paths(xy[0], xy[1], th, v, w)
    d = filt.c.distance(np.stack([tx, ty], axis=-1).reshape(-1, 2)).reshape(tx.shape)
    ok[tool_on] &= filt._decide(tx[tool_on], ty[tool_on], seq[tool_on], half[tool_on], d[tool_on], d[tool_on])[0]
    return ok


def test_smc_distance_bounds_decide_as_the_exact_distances():
    """On a convex region, one with holes and one with a many-sided boundary, from tool points on and
    just inside the boundary (down to 1e-13 mm) and elsewhere, with and without a tool offset: the
    filter's bound-based decisions equal those from the exact distances, row for row."""
    circle = shapely.Point(250, 250).buffer(60, quad_segs=32).exterior.coords[:-1]
    offset_robot = RobotModel(29.6, 75.0, 200.0, 75.0, (12.0, -5.0))
    problems = [_small_region_problem(1.0), hole_problem(),
                problem_from_polygons(500, 500, SQUARE, holes=[circle], K=6, duration_s=1.0),
                problem_from_polygons(500, 500, SQUARE, holes=[circle], K=6, duration_s=1.0, robot=offset_robot)]
    rng = np.random.default_rng(5)
    for problem in problems:
        checker = SafetyChecker(problem)
        filt = smc._Filter(problem, checker)
        boundary = problem.region.boundary
        admitted = 0
        for trial in range(60):
            along = rng.uniform(0, boundary.length, 30)
            near = shapely.get_coordinates(shapely.line_interpolate_point(boundary, along))
            angle = rng.uniform(0, 2 * np.pi, 30)
            shift = rng.choice([0.0, 1e-13, 1e-9, 1e-6, 1e-3, 0.1, 1.0, 5.0], 30)[:, None]
            points = near + shift * np.column_stack([np.cos(angle), np.sin(angle)]) if trial % 2 else \
                rng.uniform(problem.region.bounds[:2], problem.region.bounds[2:], (30, 2))
            points = points[checker.distance(points) >= 0][:4]
            if len(points) == 0:
                continue
            poses = np.column_stack([points, rng.uniform(-np.pi, np.pi, len(points))])
            # the tool point at the pose's centre: these poses are tool points shifted back by the offset
            ox, oy = problem.robot.tool_offset_mm
            c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
            poses[:, 0] -= c * ox - s * oy
            poses[:, 1] -= s * ox + c * oy
            u_prev = rng.uniform(-75, 75, (len(points), 2)) * rng.choice([0.0, 0.05, 1.0], (len(points), 1))
            cands, owner = smc._candidates(u_prev, checker.a_dt, 75.0)
            on = checker.distance(tool_point(poses[owner], problem.robot.tool_offset_mm)) >= 0
            ok = filt.admissible(poses[owner], cands, on)[0]
            assert np.array_equal(ok, _exact_admissible(filt, poses[owner], cands, on))
            admitted += ok.sum()
        assert admitted > 0


def test_smc_fast_tables_are_the_library_numbers():
    """SMC's per-step cosine recurrence and candidate grid (plain Python floats, for speed) give exactly
    ergodic.axis_cosines' numbers and np.linspace's over the robots' wheel columns."""
    from ergoplan.ergodic import axis_cosines

    rng = np.random.default_rng(8)
    values = rng.uniform(0, 500, 8)
    lengths = np.repeat([500.0, 300.0], 4)
    expected = np.concatenate([axis_cosines(values[:4], 24, 500.0), axis_cosines(values[4:], 24, 300.0)])
    assert np.array_equal(smc._axis_cosines(values, 24, lengths), expected)
    lo = rng.uniform(-75, 0, (3, 2))
    hi = lo + np.array([[40.0, 40.0], [0.0, 12.5], [7.0, 0.0]])
    grid = smc._grid_axis(lo, hi)
    for wheel in range(2):     # the robots' wheel columns at once, as the planner called it before
        assert np.array_equal(grid[:, :, wheel], np.linspace(lo[:, wheel], hi[:, wheel], smc.GRID, axis=1))
