"""The benchmark's yardsticks are what they claim: iid samples score the sampling noise
sum Lambda_k Var F_k / n, the optimizer's gradient is the metric's, and the optimized set's metric at K
is far below iid's."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.yardsticks import (expected_iid_metric, iid_points, metric_and_gradient,  # noqa: E402
                              optimized_points)
from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients  # noqa: E402

W, H = 300.0, 200.0


def ramp_with_blob(nx=60, ny=40):
    x = (np.arange(nx) + 0.5) / nx
    y = (np.arange(ny) + 0.5) / ny
    X, Y = np.meshgrid(x, y)
    return 0.2 + X + 2.0 * np.exp(-((X - 0.3) ** 2 + (Y - 0.6) ** 2) / 0.02)


def test_iid_metric_is_the_sampling_noise():
    values = ramp_with_blob()
    basis = FourierBasis(10, W, H)
    phi = density_coefficients(values, basis)
    n, draws = 1500, 60
    rng = np.random.default_rng(3)
    metrics = [ergodic_metric(point_coefficients(iid_points(values, W, H, n, rng), basis), phi, basis)
               for _ in range(draws)]
    expected = expected_iid_metric(values, basis, n)
    # the mean of 60 draws: relative standard error ~ 0.06 here
    assert np.mean(metrics) == pytest.approx(expected, rel=0.2)


def test_iid_points_follow_the_region():
    from shapely.geometry import box

    values = np.ones((40, 60))
    region = box(50, 50, 250, 150)
    values[:, :] = 0
    values[10:30, 10:50] = 1.0          # cells 50..250 x 50..150 mm
    pts = iid_points(values, W, H, 500, np.random.default_rng(0), region=region)
    assert len(pts) == 500
    assert np.all((pts[:, 0] >= 50) & (pts[:, 0] <= 250) & (pts[:, 1] >= 50) & (pts[:, 1] <= 150))


def test_gradient_matches_finite_differences():
    values = ramp_with_blob()
    basis = FourierBasis(8, W, H)
    phi = density_coefficients(values, basis)
    pts = iid_points(values, W, H, 50, np.random.default_rng(1))
    e, g = metric_and_gradient(pts, phi, basis)
    h = 1e-4
    for i, axis in [(0, 0), (7, 1), (31, 0), (49, 1)]:
        up, down = pts.copy(), pts.copy()
        up[i, axis] += h
        down[i, axis] -= h
        fd = (metric_and_gradient(up, phi, basis)[0] - metric_and_gradient(down, phi, basis)[0]) / (2 * h)
        assert g[i, axis] == pytest.approx(fd, rel=1e-5, abs=1e-12)


def test_optimized_set_is_far_below_iid_at_K():
    values = ramp_with_blob()
    basis = FourierBasis(8, W, H)
    phi = density_coefficients(values, basis)
    start = iid_points(values, W, H, 400, np.random.default_rng(2))
    result = optimized_points(start, phi, basis, max_iter=500)
    iid = ergodic_metric(point_coefficients(start, basis), phi, basis)
    assert result.start_metric == pytest.approx(iid)
    assert result.metric < 1e-3 * iid
    assert ergodic_metric(point_coefficients(result.points, basis), phi, basis) == pytest.approx(result.metric)
    assert np.all((result.points >= 0) & (result.points <= [W, H]))


def test_peer_horizon_gradient_is_the_adjoint_of_its_model():
    """bench/cirp_peer.py's backward pass against finite differences of its own Euler rollout."""
    from bench.cirp_peer import euler_rollout, horizon_gradient

    rng = np.random.default_rng(0)
    x0, u = rng.random((3, 3)), 0.1 * rng.normal(size=(3, 5, 2))
    g = rng.normal(size=(3, 5, 3))
    dt, b = 0.05, 0.06

    def cost(u):
        s = euler_rollout(x0, u, dt, b)[:, 1:]
        return np.sum(g * s) + np.sum(np.sin(s[..., 2]) ** 2)

    s = euler_rollout(x0, u, dt, b)[:, 1:]
    grad = horizon_gradient(euler_rollout(x0, u, dt, b), u, g[..., :2],
                            g[..., 2] + np.sin(2 * s[..., 2]), dt, b)
    fd = np.zeros_like(u)
    for idx in np.ndindex(u.shape):
        up, down = u.copy(), u.copy()
        up[idx] += 1e-6
        down[idx] -= 1e-6
        fd[idx] = (cost(up) - cost(down)) / 2e-6
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)
