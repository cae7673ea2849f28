"""Robot bodies stay apart: the per-round separation repair, and its distance helper against brute force."""

import numpy as np
import pytest

from ergoplan.planners._separation import conflicts, segment_pair_distance
from ergoplan.planners.base import problem_from_polygons
from ergoplan.planners.ergodic import ErgodicSettings, plan


def test_segment_distance_matches_dense_sampling():
    rng = np.random.default_rng(0)
    for _ in range(200):
        a0, a1, b0, b1 = rng.uniform(-50, 50, size=(4, 2))
        s = np.linspace(0, 1, 20001)[:, None]
        brute = np.min(np.hypot(*((a0 + s * (a1 - a0)) - (b0 + s * (b1 - b0))).T))
        assert abs(segment_pair_distance(a0, a1, b0, b1) - brute) < 1e-3


def test_conflicts_ignore_pairs_that_do_not_close_in():
    apart = np.array([[[0, 0], [0, 0]], [[100, 0], [100, 0]]], float)
    assert conflicts(apart, 77.0) == []
    closing = np.array([[[0, 0], [20, 0]], [[100, 0], [80, 0]]], float)
    assert conflicts(closing, 77.0) == [(0, 1)]
    start = np.array([[np.inf, 70.0], [70.0, np.inf]])
    holding = np.array([[[0, 0], [0, 5]], [[70, 0], [70, 5]]], float)
    assert conflicts(holding, 77.0, start) == []


def closest_approach_mm(result) -> float:
    """Least centre distance of any two robots over the whole plan, between the records too."""
    centres = np.stack([t.pose[:, :2] for t in result.trajectories])
    n = len(centres)
    return min(float(segment_pair_distance(centres[i, :-1], centres[i, 1:], centres[j, :-1],
                                           centres[j, 1:]).min())
               for i in range(n) for j in range(i))


def test_four_robots_in_a_small_arena_never_touch():
    problem = problem_from_polygons(300.0, 300.0, [[20, 20], [280, 20], [280, 280], [20, 280]], K=6,
                                    n_robots=4, duration_s=30.0, seed=2)
    assert closest_approach_mm(plan(problem)) >= problem.robot.diameter_mm


def test_robots_without_communication_keep_the_separation():
    """Without communication every robot pursues the whole target, so their plans keep crossing; the
    planner still knows every plan, and keeps the bodies the separation apart (brute force over the
    segments), which the robots' tracking error then cannot close into a bump."""
    problem = problem_from_polygons(300.0, 300.0, [[20, 20], [280, 20], [280, 280], [20, 280]], K=6,
                                    n_robots=4, duration_s=30.0, communication="none", seed=2)
    assert closest_approach_mm(plan(problem)) >= problem.separation_mm - 0.5


@pytest.mark.slow
def test_robots_without_communication_make_way_rather_than_gridlock():
    """Four robots without communication, a target concentrated in one disc: each robot wants the
    middle. The robot that yields re-solves with the separation weighed more, so it makes way; with the
    plain weight the four closed in and stood braked 33-51 % of the time (mean 0.44, measured), now
    14-27 % (mean 0.19). The separation holds either way (brute force over the segments)."""
    n = 100
    yy, xx = (np.mgrid[0:n, 0:n] + 0.5) * (400.0 / n)
    density = np.exp(-((xx - 200.0) ** 2 + (yy - 200.0) ** 2) / (2 * 45.0 ** 2))
    problem = problem_from_polygons(400.0, 400.0, [[10, 10], [390, 10], [390, 390], [10, 390]], density=density,
                                    K=10, n_robots=4, duration_s=120.0, communication="none", seed=2)
    result = plan(problem, settings=ErgodicSettings(refine_sweeps=0))     # the receding horizon's own yielding
    assert closest_approach_mm(result) >= problem.separation_mm - 0.5
    standing = [float(np.mean(np.abs(t.speed_mm_s) < 1.0)) for t in result.trajectories]
    assert np.mean(standing) < 0.3, standing
