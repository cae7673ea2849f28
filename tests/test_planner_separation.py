"""Robot bodies stay apart: the per-round separation repair, and its distance helper against brute force."""

import numpy as np

from ergoplan.planners._separation import conflicts, segment_pair_distance
from ergoplan.planners.base import problem_from_polygons
from ergoplan.planners.ergodic import plan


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


def test_four_robots_in_a_small_arena_never_touch():
    problem = problem_from_polygons(300.0, 300.0, [[20, 20], [280, 20], [280, 280], [20, 280]], K=6,
                                    n_robots=4, duration_s=30.0, seed=2)
    result = plan(problem)
    centres = np.stack([t.pose[:, :2] for t in result.trajectories])
    closest = min(float(segment_pair_distance(centres[i, :-1], centres[i, 1:], centres[j, :-1],
                                              centres[j, 1:]).min())
                  for i in range(4) for j in range(i))
    assert closest >= problem.robot.diameter_mm
