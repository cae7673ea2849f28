"""Stipple on lanes: the raster's path cut at its rests, re-timed to keep the robots apart, fired by
herding; checked against the raster itself, by brute force over the cuts and by dense arc sampling."""

import math

import numpy as np
import pytest
import shapely

from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients
from ergoplan.planners.base import make_trajectory, problem_from_polygons, segment_dimples, wheel_speeds
from ergoplan.planners.raster import plan as raster_plan
from ergoplan.planners.stipple import StippleSettings, eroded, plan
from ergoplan.planners.stipple.drive import Detours, centre_path, move
from ergoplan.planners.stipple.fleet import drive_fleet
from ergoplan.planners.stipple.lanes import LaneDriver, lane_fleet, rest_segments

from test_planner_stipple import SQUARE, least_centre_gap, ring_density


@pytest.fixture(scope="module")
def one_robot():
    problem = problem_from_polygons(500, 500, SQUARE, density=ring_density(), K=12, duration_s=120.0,
                                    start_poses=[[60, 60, 0.0]])
    lanes_problem = eroded(problem, StippleSettings().lanes_margin_mm)      # where the lanes are planned
    return problem, raster_plan(lanes_problem), plan(problem)


def test_cuts_are_where_rest_steps_keep_the_acceleration_limit(one_robot):
    problem, raster, _ = one_robot
    wheels = wheel_speeds(raster.trajectories[0], problem.robot)[:-1]
    a_dt = problem.robot.max_accel_mm_s2 * problem.timestep_s
    segments = rest_segments(wheels, a_dt)
    assert len(segments) > 10 and np.array_equal(np.vstack(segments), wheels)
    waited = np.vstack([np.vstack([s, np.zeros((3, 2))]) for s in segments])
    assert np.abs(np.diff(np.vstack([np.zeros((1, 2)), waited]), axis=0)).max() <= a_dt * (1 + 1e-9)


def test_one_robot_fires_on_the_raster_path_and_beats_its_gating(one_robot):
    problem, raster, lanes = one_robot
    assert "raster's lanes" in lanes.stats.notes[0]
    tr = raster.trajectories[0]
    wheels = wheel_speeds(tr, problem.robot)[:-1]
    _, every_instant, _ = segment_dimples(tr.t_s, tr.pose[None], wheels[None], np.ones((1, len(wheels)), bool),
                                          problem.rate_hz, problem.robot)
    ours = lanes.trajectories[0].dimples[:, 1:3]
    gap = np.hypot(*(ours[:, None, :] - every_instant[0][None]).transpose(2, 0, 1)).min(axis=1)
    assert gap.max() < 1e-6                                   # alone, nothing waits: the raster's own instants
    theirs = tr.dimples[:, 1:3]
    assert len(ours) == len(theirs)
    inside = shapely.distance(problem.region.boundary, shapely.points(ours))
    assert shapely.contains_xy(problem.region, ours[:, 0], ours[:, 1]).all()
    assert inside.min() >= StippleSettings().lanes_margin_mm - 1e-6     # room for the tracking error
    metric = {name: ergodic_metric(point_coefficients(pts, problem.basis), problem.phi_k, problem.basis)
              for name, pts in (("lanes", ours), ("raster", theirs))}
    assert metric["lanes"] < 0.7 * metric["raster"]


def straight_moves(problem, index, targets) -> np.ndarray:
    """Wheel speeds driving robot `index` rest to rest through `targets`, padded with rest to the run."""
    pose, legs = np.array(problem.start_poses[index], float), []
    for target in targets:
        c, _ = move(pose, np.asarray(target, float), problem)
        pose = centre_path(pose, c, problem)[0][-1]
        legs.append(c)
    wheels = np.vstack(legs)
    return np.vstack([wheels, np.zeros((problem.steps - len(wheels), 2))])


def simulated(problem, index, wheels, tool_on=False):
    """The trajectory of robot `index` under `wheels`, its tool on throughout if `tool_on` (a lane that fires)."""
    poses, _ = centre_path(np.array(problem.start_poses[index], float), wheels, problem)
    return make_trajectory(problem.timestep_s, poses, wheels, np.full(len(poses), tool_on), problem.rate_hz,
                           problem.robot)


def passes_through(trajectory, xy) -> bool:
    return bool(np.hypot(*(trajectory.pose[:, :2] - np.asarray(xy)).T).min() < 1e-6)


def test_crossing_lanes_wait_at_their_rests_and_keep_apart():
    problem = problem_from_polygons(500, 500, SQUARE, density=np.ones((50, 50)), K=6, n_robots=2, duration_s=60.0,
                                    start_poses=[[100, 250, 0.0], [250, 100, math.pi / 2]])
    wheels = [straight_moves(problem, 0, [(200, 250), (300, 250), (400, 250)]),
              straight_moves(problem, 1, [(250, 200), (250, 300), (250, 400)])]
    alone = [simulated(problem, i, w, tool_on=True) for i, w in enumerate(wheels)]
    drivers = [LaneDriver(problem, i, tr) for i, tr in enumerate(alone)]
    assert least_centre_gap(problem, alone) < problem.robot.diameter_mm
    drives = drive_fleet(problem, drivers)
    assert all(d.finished for d in drivers) and not any(d.jumps for d in drivers)
    assert least_centre_gap(problem, [d.trajectory for d in drives]) >= problem.separation_mm - 1e-6
    for d, a in zip(drives, alone):
        assert passes_through(d.trajectory, a.pose[-1, :2])          # the same path, later
        fleet_wheels = wheel_speeds(d.trajectory, problem.robot)
        assert np.abs(np.diff(fleet_wheels, axis=0)).max() <= problem.robot.max_accel_mm_s2 * problem.timestep_s + 1e-9


def test_robots_in_a_standoff_make_way_and_both_finish_their_lanes():
    """Each robot drives up to one line, then along it towards the other: waiting alone never ends (each
    stands on the other's lane), so one drives aside, out of the way, and comes back to its lane."""
    problem = problem_from_polygons(500, 500, SQUARE, density=np.ones((50, 50)), K=6, n_robots=2, duration_s=60.0,
                                    start_poses=[[60, 100, math.pi / 2], [440, 400, -math.pi / 2]])
    wheels = [straight_moves(problem, 0, [(60, 250), (440, 250)]),
              straight_moves(problem, 1, [(440, 250), (60, 250)])]
    alone = [simulated(problem, i, w, tool_on=True) for i, w in enumerate(wheels)]
    patient = lane_fleet(problem, alone, Detours(problem), patience_s=1e6)
    drive_fleet(problem, patient)
    assert not any(d.finished for d in patient)
    drivers = lane_fleet(problem, alone, Detours(problem), patience_s=2.0)
    drives = drive_fleet(problem, drivers)
    assert all(d.finished for d in drivers) and sum(d.jumps for d in drivers) >= 1
    assert least_centre_gap(problem, [d.trajectory for d in drives]) >= problem.separation_mm - 1e-6
    for d, a in zip(drives, alone):
        assert passes_through(d.trajectory, a.pose[-1, :2])          # every lane driven to its end
        fleet_wheels = wheel_speeds(d.trajectory, problem.robot)
        assert np.abs(np.diff(fleet_wheels, axis=0)).max() <= problem.robot.max_accel_mm_s2 * problem.timestep_s + 1e-9


def test_the_plan_is_the_route_that_matches_the_target_better_at_k64(one_robot):
    problem, _, chosen = one_robot
    rest = plan(problem, settings=StippleSettings(lanes=False))
    basis = FourierBasis(64, 500, 500)
    phi = density_coefficients(ring_density(), basis)

    def sharp(result):
        points = np.concatenate([tr.dimples[:, 1:3] for tr in result.trajectories])
        return ergodic_metric(point_coefficients(points, basis), phi, basis)
    assert "the lanes kept" in chosen.stats.notes[1]
    assert sharp(chosen) < sharp(rest)
