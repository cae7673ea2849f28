"""The ergodic planner's escape: a robot held in a keep-out's pocket by a deficit across it gets out."""

import numpy as np
import pytest
import shapely

from ergoplan.ergodic import FourierBasis, density_coefficients, reconstruct
from ergoplan.planners._escape import deficit_at, point_along
from ergoplan.planners.base import problem_from_polygons
from ergoplan.planners.ergodic import plan
from ergoplan.planners.ergodic_settings import ErgodicSettings

POCKET = [[150, 60], [260, 60], [260, 240], [150, 240], [150, 210], [230, 210], [230, 90], [150, 90]]


def test_point_along_walks_the_polyline_by_arc_length():
    route = np.array([[0.0, 0.0], [100.0, 0.0], [100.0, 50.0]])
    goal, left = point_along(route, np.array([30.0, 5.0]), 90.0)
    assert goal == pytest.approx([100.0, 20.0]) and left == pytest.approx(120.0)
    goal, left = point_along(route, np.array([99.0, 49.0]), 90.0)
    assert goal == pytest.approx([100.0, 50.0]) and left == pytest.approx(1.0)


def test_deficit_is_the_band_limited_target_minus_the_coverage():
    basis = FourierBasis(8, 400.0, 300.0)
    yy, xx = np.mgrid[0:30, 0:40]
    target = density_coefficients(np.exp(-((xx - 10) ** 2 + (yy - 20) ** 2) / 40.0), basis)
    coverage = density_coefficients(np.ones((30, 40)), basis)
    field = reconstruct(target, basis, (30, 40)) - reconstruct(coverage, basis, (30, 40))
    centres = np.column_stack([(xx.ravel() + 0.5) * 10.0, (yy.ravel() + 0.5) * 10.0])
    ours = deficit_at(centres, target, coverage, basis).reshape(30, 40)
    scale = ours.ravel() @ field.ravel() / (field.ravel() @ field.ravel())
    assert scale > 0 and np.abs(ours - scale * field).max() < 1e-9 * np.abs(ours).max()


@pytest.fixture(scope="module")
def pocket_runs():
    """One robot in a keep-out's pocket whose whole target lies across the pocket's far wall."""
    xs = (np.arange(80) + 0.5) * 5.0
    density = np.where(xs[None, :] > 260, 1.0, 0.0) * np.ones((60, 1))
    problem = problem_from_polygons(400, 300, [[10, 10], [390, 10], [390, 290], [10, 290]], holes=[POCKET],
                                    density=density, K=8, duration_s=60.0, start_poses=[[190, 150, 0.0]])
    return problem, {on: plan(problem, settings=ErgodicSettings(escape_stand_s=6.0 if on else 0.0))
                     for on in (False, True)}


def test_a_robot_held_in_a_pocket_stays_there_without_the_escape(pocket_runs):
    _, runs = pocket_runs
    dimples = runs[False].trajectories[0].dimples[:, 1:3]
    assert np.mean(dimples[:, 0] > 230) == 0.0


def test_the_escape_takes_it_round_to_its_target_inside_the_region(pocket_runs):
    problem, runs = pocket_runs
    result = runs[True]
    dimples = result.trajectories[0].dimples[:, 1:3]
    assert np.mean(dimples[:, 0] > 260) > 0.4
    assert np.all(dimples[-len(dimples) // 3:, 0] > 260)      # out for good
    assert shapely.contains_xy(problem.region, dimples[:, 0], dimples[:, 1]).all()
    assert any("escape" in note for note in result.stats.notes)
