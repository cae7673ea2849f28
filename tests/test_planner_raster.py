"""The raster planner: safety, limits, bands, density following, holes, determinism.

Every figure is checked against an independent computation: shapely on the exact region for
containment, re-integration of the held commands for the poses, dimple counts in bins against the
target's own integrals."""

import dataclasses

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from ergoplan.ergodic import ergodic_metric, point_coefficients
from ergoplan.planners import raster
from ergoplan.planners.raster.profile import drive, stop_speed
from ergoplan.region import effective_tool_region, rasterize
from ergoplan.planners.base import (RobotModel, problem_from_polygons, step_pose, tool_point,
                                    wheel_speeds)

SQUARE = [(40, 40), (260, 40), (260, 260), (40, 260)]
HOLE = [(130, 130), (170, 130), (170, 170), (130, 170)]


def masked(values, holes=()):
    """A density grid over the 300 mm square workpiece, zero outside the effective region (as the
    density stage masks it)."""
    n = values.shape[0]
    region = effective_tool_region(SQUARE, list(holes), 2.0, 300, 300, 75.0, (0.0, 0.0))
    return values * rasterize(region, 0, 0, 300 / n, n, n)


def ramp(n=150, low=1.0, high=4.0):
    """Density rising linearly in x from `low` at x = 0 to `high` at x = 300 mm."""
    x = (np.arange(n) + 0.5) * (300 / n)
    return masked(np.tile(low + (high - low) * x / 300, (n, 1)))


def dense_points(trajectory, robot, dt, spacing_mm=0.2):
    """Tool points along every held command's exact arc, at most spacing_mm apart, records included."""
    wheels = wheel_speeds(trajectory, robot)[:-1]
    out = [trajectory.tool_xy]
    length = np.hypot(*(trajectory.tool_xy[1:] - trajectory.tool_xy[:-1]).T)
    sub = int(max(2, np.ceil(length.max() / spacing_mm)))
    for f in np.linspace(0, 1, sub + 1)[1:-1]:
        poses = step_pose(trajectory.pose[:-1], wheels * f * dt, 1.0, robot.wheel_base_mm)
        out.append(tool_point(poses, robot.tool_offset_mm))
    return np.concatenate(out)


@pytest.fixture(scope="module")
def square_plan():
    problem = problem_from_polygons(300, 300, SQUARE, density=ramp(), K=8, n_robots=2, duration_s=240,
                                    start_poses=[[60, 60, 0.0], [240, 240, np.pi]])
    return problem, raster.plan(problem)


@pytest.fixture(scope="module")
def hole_plan():
    problem = problem_from_polygons(300, 300, SQUARE, holes=[HOLE], density=masked(np.ones((150, 150)), [HOLE]),
                                    K=8, n_robots=2, duration_s=240,
                                    start_poses=[[60, 60, 0.0], [240, 240, np.pi]])
    return problem, raster.plan(problem)


def assert_inside(problem, result):
    region = problem.region
    for tr in result.trajectories:
        pts = dense_points(tr, problem.robot, problem.timestep_s)
        assert shapely.contains_xy(region.buffer(1e-6), pts[:, 0], pts[:, 1]).all()
        if len(tr.dimples):
            assert shapely.contains_xy(region, tr.dimples[:, 1], tr.dimples[:, 2]).all()


def assert_limits(problem, result):
    robot, dt = problem.robot, problem.timestep_s
    for tr, start in zip(result.trajectories, problem.start_poses):
        assert len(tr.t_s) == problem.steps + 1
        np.testing.assert_allclose(tr.t_s, np.arange(problem.steps + 1) * dt)
        np.testing.assert_allclose(tr.pose[0], start)
        wheels = wheel_speeds(tr, robot)
        assert np.abs(wheels).max() <= robot.max_wheel_speed_mm_s + 1e-9
        change = np.diff(np.vstack([np.zeros((1, 2)), wheels]), axis=0)   # from rest at the start
        assert np.abs(change).max() <= robot.max_accel_mm_s2 * dt + 1e-9
        assert np.all(wheels[-1] == 0) and not tr.tool_on[-1]
        # the poses are the held commands integrated exactly
        again = step_pose(tr.pose[:-1], wheels[:-1], dt, robot.wheel_base_mm)
        np.testing.assert_allclose(again, tr.pose[1:], atol=1e-6)


def test_square_inside_and_within_limits(square_plan):
    problem, result = square_plan
    assert result.method == "raster"
    assert_inside(problem, result)
    assert_limits(problem, result)


def test_hole_plan_inside_and_within_limits(hole_plan):
    assert_inside(*hole_plan)
    assert_limits(*hole_plan)


def test_rows_split_between_robots(square_plan):
    problem, result = square_plan
    rows = [np.unique(np.round(tr.dimples[:, 2], 6)) for tr in result.trajectories]
    assert all(len(r) > 10 for r in rows)
    gap = np.abs(rows[0][:, None] - rows[1][None, :]).min()
    spacing = np.median(np.diff(rows[0]))
    assert gap >= 0.9 * spacing                 # no shared row, not even a neighbouring one
    assert rows[0].max() < rows[1].min() or rows[1].max() < rows[0].min()   # contiguous bands
    # similar amounts of work
    counts = [len(tr.dimples) for tr in result.trajectories]
    assert min(counts) > 0.8 * max(counts)


def test_density_follows_gradient(square_plan):
    problem, result = square_plan
    d = np.concatenate([tr.dimples[:, 1:] for tr in result.trajectories])
    region = problem.region
    x0, _, x1, _ = region.bounds
    edges = np.linspace(x0, x1, 4)
    counts = np.histogram(d[:, 0], bins=edges)[0]
    # the target's own mass in the same thirds (ramp 1 -> 4 over x in [0, 300])
    density = lambda x: 1.0 + 3.0 * x / 300.0
    mass = np.array([(density(a) + density(b)) / 2 * (b - a) for a, b in zip(edges[:-1], edges[1:])])
    np.testing.assert_allclose(counts / counts.sum(), mass / mass.sum(), rtol=0.05)
    # and along a single robot's rows, dense end against sparse end (10 mm bins)
    left = np.sum(d[:, 0] < x0 + 10) / 10
    right = np.sum(d[:, 0] > x1 - 10) / 10
    expected = density(x1 - 5) / density(x0 + 5)
    assert right / left == pytest.approx(expected, rel=0.25)


def test_no_dimple_in_the_hole_and_both_sides_covered(hole_plan):
    problem, result = hole_plan
    d = np.concatenate([tr.dimples[:, 1:] for tr in result.trajectories])
    hole = Polygon(HOLE)
    assert not shapely.contains_xy(hole.buffer(2.0), d[:, 0], d[:, 1]).any()
    beside = (d[:, 1] > 135) & (d[:, 1] < 165)
    assert np.sum(beside & (d[:, 0] < 125)) > 50 and np.sum(beside & (d[:, 0] > 175)) > 50
    # uniform target: the strip beside the hole gets about as many dimples per area as the one above
    # it (not exactly: at K = 8 the target the planner sees, phi_k, dips smoothly around the hole)
    above = (d[:, 1] > 180) & (d[:, 1] < 210)
    per_area_beside = np.sum(beside & (d[:, 0] < 125)) / (30 * (125 - 42))
    per_area_above = np.sum(above & (d[:, 0] < 125)) / (30 * (125 - 42))
    assert per_area_beside == pytest.approx(per_area_above, rel=0.3)


def test_deterministic(square_plan):
    problem, first = square_plan
    second = raster.plan(problem)
    for a, b in zip(first.trajectories, second.trajectories):
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.speed_mm_s, b.speed_mm_s)
        np.testing.assert_array_equal(a.tool_on, b.tool_on)
        np.testing.assert_array_equal(a.dimples, b.dimples)


def test_fills_the_duration_and_fits_the_region_target(square_plan):
    problem, result = square_plan
    last_move = max(np.flatnonzero(np.abs(tr.speed_mm_s) + np.abs(tr.turn_rad_s) > 0).max()
                    for tr in result.trajectories)
    assert last_move >= 0.98 * problem.steps            # the busiest robot works to the end
    assert result.dimple_coefficients.shape == (2, problem.basis.K, problem.basis.K)
    d = np.concatenate([tr.dimples[:, 1:] for tr in result.trajectories])
    metric = ergodic_metric(point_coefficients(d, problem.basis), problem.phi_k, problem.basis)
    # i.i.d. samples of the target with as many points would be at ~ sum(Lambda_k) / n
    assert metric < 0.1 * np.sum(problem.basis.lambda_k) / len(d)


def test_distance_field_only_and_tool_offset():
    """Without the exact region the distance field decides; with a tool offset rows keep the tool
    circle inside. Both stay in the region."""
    robot = RobotModel(29.6, 75.0, 200.0, 75.0, (0.0, 6.0))
    problem = problem_from_polygons(300, 300, SQUARE, holes=[HOLE], density=masked(np.ones((150, 150)), [HOLE]),
                                    K=6, robot=robot, duration_s=150, start_poses=[[100, 70, 0.0]],
                                    sdf_grid_mm=1.0)
    result = raster.plan(problem)
    assert_inside(problem, result)
    assert_limits(problem, result)
    bare = dataclasses.replace(problem, region=None)
    result = raster.plan(bare)
    for tr in result.trajectories:
        pts = dense_points(tr, problem.robot, problem.timestep_s)
        assert problem.sdf.sample(pts).min() >= -1e-6
        assert len(tr.dimples) > 0.3 * problem.duration_s * problem.rate_hz
    assert_limits(bare, result)


def test_stop_speed_lands_exactly():
    for remaining in (0.01, 7.9, 8.0, 8.1, 24.1, 100.0, 1000.0):
        v = stop_speed(remaining, 40.0, 0.2)
        covered = 0.2 * sum(max(v - j * 40.0, 0.0) for j in range(200))
        assert covered == pytest.approx(remaining, rel=1e-12)
    speeds = drive(123.4, 75.0, 40.0, 0.2, 0.0, 40.0)
    assert sum(speeds) * 0.2 == pytest.approx(123.4, rel=1e-12)
    assert speeds[0] <= 40.0 and speeds[-1] <= 40.0 and max(speeds) <= 75.0
    assert np.abs(np.diff(speeds)).max() <= 40.0 + 1e-9


def dumbbell(neck_mm):
    """Two 220 x 90 mm lobes, one above the other, joined by a vertical neck neck_mm wide at x = 150."""
    h = neck_mm / 2
    return [(40, 40), (260, 40), (260, 130), (150 + h, 130), (150 + h, 170), (260, 170), (260, 260),
            (40, 260), (40, 170), (150 - h, 170), (150 - h, 130), (40, 130)]


@pytest.mark.parametrize("neck_mm,reason", [(3.0, "no robot starts in its part of the region"),
                                            (6.0, "no clear path reaches it from the robot's other rows")],
                         ids=["island", "narrow-neck"])
def test_reports_the_rows_it_cannot_reach(neck_mm, reason):
    """One robot in the lower lobe; the upper lobe is cut off by the margin (3 mm neck: an island) or
    joined by a 2 mm neck no transit fits through (6 mm). Every stretch of row outside the lower lobe
    is reported, and their length is the rows' own length there by shapely (each trimmed by the
    0.1 mm clearance at both ends), and about the upper lobe's area over the spacing."""
    problem = problem_from_polygons(300, 300, dumbbell(neck_mm), K=8, duration_s=120, start_poses=[[60, 60, 0.0]])
    assert problem.region.geom_type == ("MultiPolygon" if neck_mm < 4 else "Polygon")
    result = raster.plan(problem)
    s, clearance = result.spacing_mm, raster.RasterSettings().clearance_mm
    assert result.row_axis == 0
    _, y0, _, y1 = problem.region.bounds
    expected, lower = {}, set()                    # row -> length outside the lower lobe; rows in it
    for j in range(int(round((y1 - y0) / s))):
        r = y0 + (j + 0.5) * s
        hit = problem.region.intersection(shapely.LineString([(0, r), (300, r)]))
        for piece in getattr(hit, "geoms", [hit]):
            if r < 128 and piece.length > 0:
                lower.add(j)
            elif piece.length > 2 * clearance:
                expected[j] = expected.get(j, 0.0) + piece.length - 2 * clearance
    assert len(expected) >= 9
    got = {}
    for u in result.unreached:
        got[u.row] = got.get(u.row, 0.0) + u.length_mm
        assert u.length_mm == pytest.approx(np.hypot(*np.subtract(u.end_mm, u.start_mm)))
        assert u.reason == (reason if u.start_mm[1] > 170 else "shorter than half the row spacing")
    assert got.keys() == expected.keys()
    assert [got[j] for j in sorted(got)] == pytest.approx([expected[j] for j in sorted(expected)], abs=1e-6)
    upper = shapely.box(0, 170, 300, 300).intersection(problem.region)
    width = upper.bounds[2] - upper.bounds[0]
    assert abs(result.unreached_mm - upper.area / s) < width        # the rows' count is that of strips +- 1
    assert result.unreached_rows == len(expected)
    assert result.stats.notes and f"{result.unreached_mm:.1f} mm of row not covered" in result.stats.notes[0]
    # and what is reachable is covered: the lower lobe's rows all carry dimples, nothing lies above it
    dimples = result.trajectories[0].dimples
    assert dimples[:, 2].max() < 130
    rows_hit = np.unique(np.floor((dimples[:, 2] - y0) / s)).astype(int)
    assert set(rows_hit) == lower and len(lower) >= 9


def test_covers_every_row_reports_nothing(square_plan, hole_plan):
    for _, result in (square_plan, hole_plan):
        assert result.unreached == () and result.unreached_mm == 0 and not result.stats.notes


def test_a_path_too_long_at_full_speed_is_planned_again_with_wider_rows(monkeypatch):
    """A long sheet, three robots, a minute: at the spacing the time model picks, the lawnmower takes
    longer than the run even at full speed (its turns are more than the model counts), so the raster
    plans again with rows 1.25x apart and fits."""
    W, H = 1000, 300
    density = np.tile(0.2 + np.linspace(0, 1, 60)[None, :], (30, 1))
    problem = problem_from_polygons(W, H, [(0, 0), (W, 0), (W, H), (0, H)], density=density, K=16, n_robots=3,
                                    duration_s=60.0, start_poses=[[60, 60, 0.0], [500, 60, 0.0], [940, 60, 0.0]])
    monkeypatch.setattr(raster.planner, "WIDER_ROWS_ATTEMPTS", 0)
    with pytest.raises(raster.planner.DoesNotFit):
        raster.plan(problem)
    monkeypatch.undo()
    planner = raster.planner.Planner(problem, raster.RasterSettings())
    _, first_mm, _, _ = raster.planner.choose_spacing(problem, planner.space, planner.frame, planner.settings,
                                                      planner.coeffs, planner.times)
    result = raster.plan(problem)
    assert result.spacing_mm > 1.1 * first_mm            # 1.25x asked, then fitted to the region
    assert sum(len(tr.dimples) for tr in result.trajectories) > 0
    for tr in result.trajectories:
        assert tr.t_s[-1] <= problem.duration_s + 1e-9
        assert not tr.tool_on[-1] and tr.speed_mm_s[-1] == 0.0
