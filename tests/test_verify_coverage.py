"""Coverage figures of `verify` against independent computations with known answers."""

import math

import numpy as np
import pytest
from scipy.special import erf
from shapely.geometry import box

from ergoplan.ergodic import FourierBasis, density_coefficients
from ergoplan.verify import run_checks
from ergoplan.verify.coverage_checks import coverage_checks
from ergoplan.verify.coverage import (feature_sigma_mm, metric_over_time, smooth, smoothed_densities,
                                      tercile_coverage, tv_distance, visited_fraction)
from ergoplan.verify.model import Thresholds
from ergoplan.verify.motion import Motion
from ergoplan.verify.synthetic import scene_plan

W = H = 200.0
THRESHOLDS = Thresholds(1.0, 0.0, False, 1.0)


def bump_density(n=256):
    c = (np.arange(n) + 0.5) * W / n
    gx, gy = np.meshgrid(c, c)
    return 0.3 + np.exp(-((gx - 70) ** 2 + (gy - 120) ** 2) / (2 * 35.0 ** 2)), gx, gy


def sample_grid(values, n_points, rng):
    """i.i.d. points from the piecewise-constant density of a cell-centred grid."""
    ny, nx = values.shape
    p = values.ravel() / values.sum()
    cell = rng.choice(len(p), size=n_points, p=p)
    iy, ix = np.divmod(cell, nx)
    return np.stack([(ix + rng.random(n_points)) * W / nx, (iy + rng.random(n_points)) * H / ny], 1)


def still_motion():
    """A robot that holds still for 1 s (the coverage figures of interest here are the dimples')."""
    return Motion(1, np.zeros(1), np.ones(1), np.array([[100.0, 100.0, 0.0]]), np.zeros(1), np.zeros(1),
                  np.ones(1, bool))


def brute_force_F(k1, k2, x, y):
    h = (1 / math.sqrt(2)) ** ((k1 > 0) + (k2 > 0))
    return np.cos(k1 * math.pi * x / W) * np.cos(k2 * math.pi * y / H) / h


def test_metric_of_points_sampled_from_the_target_is_its_expected_value():
    """For N i.i.d. samples of phi, E[metric] = sum_k Lambda_k Var_phi(F_k) / N, Var computed here by
    brute-force quadrature (no ergoplan code), the metric by verify's coverage check."""
    values, gx, gy = bump_density(128)
    K, N, reps = 6, 400, 60
    phi = values / values.sum()
    expected = 0.0
    for k1 in range(K):
        for k2 in range(K):
            f = brute_force_F(k1, k2, gx, gy)
            var = (phi * f * f).sum() - (phi * f).sum() ** 2
            expected += (1 + k1 * k1 + k2 * k2) ** -1.5 * var / N
    basis = FourierBasis(K, W, H)
    rng = np.random.default_rng(7)
    region = box(0, 0, W, H)
    metrics = []
    for _ in range(reps):
        pts = sample_grid(values, N, rng)
        dimples = {1: np.column_stack([np.zeros(N), pts])}
        cov = coverage_checks(dimples, [still_motion()], values, basis, region, 0.17, THRESHOLDS)
        metrics.append(next(c.figure for c in cov.checks if c.name == "coverage.dimple-metric"))
    # the mean of 60 draws: its standard error is about 5 % here
    assert np.mean(metrics) == pytest.approx(expected, rel=0.15)


def test_tv_of_the_target_against_itself_is_zero_and_of_disjoint_densities_one():
    values, _, _ = bump_density(64)
    assert tv_distance(values, 3.0 * values) == pytest.approx(0.0, abs=1e-15)
    left = np.zeros((10, 10))
    left[:, :5] = 1
    assert tv_distance(left, 1 - left) == pytest.approx(1.0, abs=1e-12)


def test_tv_between_two_overlapping_uniform_bands():
    """Uniform on the left 60 % vs the right 60 %: they share 20 % of 60 %, TV = 1 - 1/3 = 2/3."""
    p = np.zeros((50, 100))
    q = np.zeros((50, 100))
    p[:, :60] = 1
    q[:, 40:] = 1
    assert tv_distance(p, q) == pytest.approx(2 / 3, abs=1e-12)


def test_tv_between_two_shifted_gaussians_is_the_analytic_value():
    """N(mu1, s) vs N(mu2, s) (in x; same in y): TV = erf(|mu1 - mu2| / (2 sqrt2 s))."""
    n = 800
    c = (np.arange(n) + 0.5) * W / n
    gx, gy = np.meshgrid(c, c)
    s = 12.0
    p = np.exp(-((gx - 90) ** 2 + (gy - 100) ** 2) / (2 * s * s))
    q = np.exp(-((gx - 110) ** 2 + (gy - 100) ** 2) / (2 * s * s))
    assert tv_distance(p, q) == pytest.approx(erf(20 / (2 * math.sqrt(2) * s)), abs=1e-4)


def test_smoothing_a_point_gives_the_gaussian_of_the_feature_scale():
    n = 200
    grid = np.zeros((n, n))
    grid[100, 100] = 1.0                              # cell centred at (100.5, 100.5) mm
    sigma = feature_sigma_mm(W, H, 10)                # W / 2K = 10 mm
    assert sigma == (10.0, 10.0)
    out = smooth(grid, sigma, W, H)
    c = np.arange(n) + 0.5
    gx, gy = np.meshgrid(c, c)
    analytic = np.exp(-((gx - 100.5) ** 2 + (gy - 100.5) ** 2) / (2 * 100.0))
    np.testing.assert_allclose(out, analytic / analytic.sum(), atol=1e-6)
    assert out.sum() == pytest.approx(1.0)


def test_tv_of_samples_from_the_target_falls_with_their_number():
    values, _, _ = bump_density(100)
    rng = np.random.default_rng(3)
    sigma = feature_sigma_mm(W, H, 8)
    tvs = [tv_distance(*smoothed_densities(values, sample_grid(values, n, rng), W, H, sigma)) for n in (500, 50_000)]
    assert tvs[1] < 0.05 < tvs[0] and tvs[1] < tvs[0] / 5


def test_terciles_of_a_two_level_target_with_uniform_dimples():
    """Left half twice as dense as the right: on a regular lattice of dimples each half gets half the
    dimples, the target asks for 2/3 on the left: ratios 3/4 and 3/2, coverage N a / A in both."""
    target = np.ones((40, 40))
    target[:, :20] = 2.0
    xs = (np.arange(100) + 0.5) * 2.0
    gx, gy = np.meshgrid(xs, xs)
    pts = np.stack([gx.ravel(), gy.ravel()], 1)
    d = 0.5
    out = {t.name: t for t in tercile_coverage(target, pts, W, H, d)}
    assert set(out) == {"medium", "low"}                           # two levels: no cell above the upper tercile
    a = math.pi * d * d / 4
    n = len(pts)
    assert out["medium"].achieved == pytest.approx(n * a / (W * H), rel=1e-12)
    assert out["medium"].expected == pytest.approx(n * a * (2 / 3) / (W * H / 2), rel=1e-12)
    assert out["medium"].ratio == pytest.approx(0.75)
    assert out["low"].ratio == pytest.approx(1.5)
    assert out["medium"].dimples == n // 2


def test_terciles_of_samples_from_the_target_match_it():
    values, _, _ = bump_density(90)
    pts = sample_grid(values, 60_000, np.random.default_rng(11))
    out = tercile_coverage(values, pts, W, H, 0.17)
    assert [t.name for t in out] == ["high", "medium", "low"]
    for t in out:
        assert t.ratio == pytest.approx(1.0, abs=0.03)


def test_metric_over_time_ends_at_the_dimple_metric(tmp_path):
    scene_plan(tmp_path / "p")
    report = run_checks(tmp_path / "p")
    p = report.pictures
    assert p.metric_collective[-1] == pytest.approx(report.check("coverage.dimple-metric").figure, rel=1e-12)
    assert p.metric_per_robot.shape == (2, len(p.metric_t_s))


def test_metric_over_time_against_direct_computation():
    basis = FourierBasis(5, W, H)
    values, _, _ = bump_density(50)
    phi = density_coefficients(values, basis)
    rng = np.random.default_rng(0)
    d1 = np.column_stack([np.sort(rng.random(30) * 10), rng.random((30, 2)) * W])
    d2 = np.column_stack([np.sort(rng.random(20) * 10), rng.random((20, 2)) * W])
    times = np.array([2.0, 5.0, 10.0])
    collective, per_robot = metric_over_time([d1, d2], basis, phi, times)
    from ergoplan.ergodic import ergodic_metric, point_coefficients
    for j, t in enumerate(times):
        both = np.vstack([d1[d1[:, 0] <= t, 1:], d2[d2[:, 0] <= t, 1:]])
        assert collective[j] == pytest.approx(ergodic_metric(point_coefficients(both, basis), phi, basis))
        assert per_robot[1, j] == pytest.approx(ergodic_metric(point_coefficients(d2[d2[:, 0] <= t, 1:], basis),
                                                               phi, basis))


def test_visited_fraction_of_a_path_in_one_half():
    mask = np.ones((10, 10), bool)
    xs = np.linspace(1, 99, 500)                     # along y = 50..., x in the left half of a 200 mm sheet
    pts = np.stack([xs, np.full_like(xs, 55.0)], 1)
    assert visited_fraction(pts, mask, W, H) == pytest.approx(5 / 100)


def test_heterogeneity_and_area_per_robot_on_the_scene(tmp_path):
    scene_plan(tmp_path / "p")
    report = run_checks(tmp_path / "p")
    het = report.pictures.heterogeneity
    assert het.shape == (2, 2) and het[0, 1] == het[1, 0] > 0 and het[0, 0] == 0
    assert report.check("task.heterogeneity").figure == pytest.approx(het[0, 1])
    area = report.check("task.area-per-robot")
    each = [w.value for w in area.items]
    assert len(each) == 2 and all(0 < v < 0.5 for v in each)
    assert area.figure == pytest.approx(sum(each), rel=1e-9)       # the two circles never share a cell
