"""The ergodic planner's finishing window (the last seconds re-planned on the exact final metric) and
its refinement sweeps (the whole run, block by block, the same way)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ergoplan.ergodic import coefficient_sums, ergodic_metric
from ergoplan.planners import ergodic
from ergoplan.planners._separation import min_pair_distances
from ergoplan.planners.base import SafetyChecker, problem_from_polygons, wheel_speeds

from planner_helpers import SQUARE, outside_count, tool_on_points

WINDOW_S = 10.0
REFINE_S = 30.0


def two_robots(duration_s: float = 150.0):
    x = (np.arange(50) + 0.5) * 10.0
    density = np.exp(-((x[None, :] - 330) ** 2 + (x[:, None] - 200) ** 2) / (2 * 90.0 ** 2)) + 0.1
    return problem_from_polygons(500, 500, SQUARE, density=density, K=8, n_robots=2, duration_s=duration_s,
                                 start_poses=[[150, 150, 0.4], [350, 350, 3.5]])


def collective_metric(problem, trajectories) -> float:
    """The tool-on trajectory metric from the records alone (ergoplan.ergodic on the tool points)."""
    pts = np.concatenate([t.tool_xy[1:][t.tool_on[:-1]] for t in trajectories])
    return ergodic_metric(coefficient_sums(pts, problem.basis) / len(pts), problem.phi_k, problem.basis)


@pytest.fixture(scope="module")
def plans():
    problem = two_robots()
    plain = ergodic.plan(problem, settings=ergodic.ErgodicSettings(finish_s=0.0))
    finished = ergodic.plan(problem, settings=ergodic.ErgodicSettings(finish_s=WINDOW_S, refine_sweeps=0))
    return problem, plain, finished


@pytest.fixture(scope="module")
def refined(plans):
    problem, _, finished = plans
    return ergodic.plan(problem, settings=ergodic.ErgodicSettings(finish_s=WINDOW_S, refine_s=REFINE_S))


def dimple_metric(problem, trajectories) -> float:
    pts = np.concatenate([t.dimples[:, 1:] for t in trajectories])
    return ergodic_metric(coefficient_sums(pts, problem.basis) / len(pts), problem.phi_k, problem.basis)


def test_window_is_whole_rounds_at_the_end_and_only_for_long_enough_runs():
    settings = ergodic.ErgodicSettings(finish_s=20.0)
    assert ergodic.finishing_window(two_robots(900.0), settings) == 100
    assert ergodic.finishing_window(two_robots(900.0), dataclasses.replace(settings, finish_s=20.4)) == 105
    assert ergodic.finishing_window(two_robots(99.0), settings) == 0          # a window over a fifth of the run
    assert ergodic.finishing_window(two_robots(900.0), dataclasses.replace(settings, finish_s=1.0)) == 0
    assert ergodic.finishing_window(two_robots(900.0), dataclasses.replace(settings, finish_s=0.0)) == 0
    default = ergodic.ErgodicSettings()                     # 60 s, or a fifth of a shorter run, not under 20 s
    assert [ergodic.finishing_window(two_robots(t), default) for t in (900.0, 300.0, 150.0, 100.0, 99.0)] == \
        [300, 300, 150, 100, 0]
    odd = two_robots(300.3)                                 # 1502 steps: rounds start at multiples of 5
    window = ergodic.finishing_window(odd, ergodic.ErgodicSettings(finish_s=WINDOW_S))
    assert (odd.steps - window) % odd.execute_steps == 0 and window >= 50


def test_finishing_lowers_the_final_metric_and_leaves_the_run_before_it_alone(plans):
    problem, plain, finished = plans
    start = problem.steps - ergodic.finishing_window(problem, ergodic.ErgodicSettings(finish_s=WINDOW_S))
    changed = False
    for a, b in zip(plain.trajectories, finished.trajectories):
        for name in ("pose", "tool_xy"):                       # records up to the window's first pose
            assert np.array_equal(getattr(a, name)[:start + 1], getattr(b, name)[:start + 1]), name
        for name in ("speed_mm_s", "turn_rad_s", "tool_on"):   # the commands before it
            assert np.array_equal(getattr(a, name)[:start], getattr(b, name)[:start]), name
        changed |= not np.array_equal(a.pose, b.pose)
    assert changed
    before, after = collective_metric(problem, plain.trajectories), collective_metric(problem, finished.trajectories)
    # measured 0.89x (5.0e-4 against 5.6e-4) since the distance field is SciPy's exact EDT; under 0.5x with
    # OpenCV's field, whose last bits differ: what the window gains depends on where the run stands
    assert after < 0.95 * before
    assert plain.stats.solves < finished.stats.solves


def test_the_window_keeps_every_limit_the_receding_plan_keeps(plans):
    problem, plain, finished = plans
    robot, dt = problem.robot, problem.timestep_s
    for traj in finished.trajectories:
        wheels = wheel_speeds(traj, robot)[:-1]
        assert np.all(np.abs(wheels) <= robot.max_wheel_speed_mm_s + 1e-9)
        assert np.all(np.abs(np.diff(wheels, axis=0)) <= robot.max_accel_mm_s2 * dt + 1e-6)
        assert np.all(np.abs(wheels[-1]) <= robot.max_accel_mm_s2 * dt + 1e-6)     # stops at the end
        assert outside_count(problem.region, tool_on_points(traj, robot)) == 0
    gap = min_pair_distances(np.stack([t.pose[:, :2] for t in finished.trajectories]))[0, 1]
    plain_gap = min_pair_distances(np.stack([t.pose[:, :2] for t in plain.trajectories]))[0, 1]
    assert gap >= min(problem.separation_mm, plain_gap) - 1e-9


def test_refine_blocks_tile_the_run_and_only_runs_with_a_window():
    blocks = ergodic.refine_blocks(two_robots(900.0), ergodic.ErgodicSettings())
    assert len(blocks) == 15 and blocks[0][0] == 0 and blocks[-1][1] == two_robots(900.0).steps
    assert all(b0[1] == b1[0] and b0[1] - b0[0] == 300 for b0, b1 in zip(blocks, blocks[1:]))
    assert [len(ergodic.refine_blocks(two_robots(t), ergodic.ErgodicSettings())) for t in (150.0, 99.0)] == [2, 0]
    assert ergodic.refine_blocks(two_robots(900.0), ergodic.ErgodicSettings(refine_sweeps=0)) == []


def test_refinement_lowers_the_dimples_final_metric_below_the_window_alone(plans, refined):
    problem, _, finished = plans
    before, after = dimple_metric(problem, finished.trajectories), dimple_metric(problem, refined.trajectories)
    assert after < 0.95 * before
    assert sum(len(t.dimples) for t in refined.trajectories) == sum(len(t.dimples) for t in finished.trajectories)
    assert refined.stats.solves > finished.stats.solves


def test_refined_records_are_their_commands_driven_and_keep_every_limit(plans, refined):
    problem = plans[0]
    robot, dt = problem.robot, problem.timestep_s
    checker = SafetyChecker(problem)
    for traj, start in zip(refined.trajectories, problem.start_poses):
        wheels = wheel_speeds(traj, robot)[:-1]
        driven = checker.simulate(np.asarray(start, float), wheels)    # pinned block ends re-drive the rest
        assert np.max(np.abs(driven - traj.pose[1:])) < 1e-6
        assert np.all(np.abs(wheels) <= robot.max_wheel_speed_mm_s + 1e-9)
        assert np.all(np.abs(np.diff(wheels, axis=0)) <= robot.max_accel_mm_s2 * dt + 1e-6)   # across blocks too
        assert np.all(np.abs(wheels[-1]) <= robot.max_accel_mm_s2 * dt + 1e-6)
        assert outside_count(problem.region, tool_on_points(traj, robot)) == 0
    gap = min_pair_distances(np.stack([t.pose[:, :2] for t in refined.trajectories]))[0, 1]
    plain_gap = min_pair_distances(np.stack([t.pose[:, :2] for t in plans[1].trajectories]))[0, 1]
    assert gap >= min(problem.separation_mm, plain_gap) - 1e-9


def test_finishing_and_refining_on_two_solver_processes_give_the_same_plan(plans, refined):
    problem = plans[0]
    finished = refined
    again = ergodic.plan(problem, settings=ergodic.ErgodicSettings(finish_s=WINDOW_S, refine_s=REFINE_S, workers=2))
    for a, b in zip(finished.trajectories, again.trajectories):
        assert np.array_equal(a.pose, b.pose) and np.array_equal(a.dimples, b.dimples)
