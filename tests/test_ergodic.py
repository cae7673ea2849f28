"""The pinned metric against independent computations: analytic cases, brute force, a second method."""

import numpy as np
import pytest

from ergoplan import ergodic as eg


def brute_force_F(k1, k2, x, y, W, H):
    """F_k written out term by term, the h_k computed by quadrature rather than from the formula."""
    grid_x = (np.arange(4000) + 0.5) / 4000 * W
    hx = np.sqrt(np.mean(np.cos(k1 * np.pi * grid_x / W) ** 2))
    grid_y = (np.arange(4000) + 0.5) / 4000 * H
    hy = np.sqrt(np.mean(np.cos(k2 * np.pi * grid_y / H) ** 2))
    return np.cos(k1 * np.pi * x / W) * np.cos(k2 * np.pi * y / H) / (hx * hy)


def test_h_k_is_the_analytic_normalizer():
    basis = eg.FourierBasis(5, 300.0, 120.0)
    assert basis.h_k[0, 0] == 1.0
    assert basis.h_k[0, 3] == pytest.approx(1 / np.sqrt(2))
    assert basis.h_k[2, 0] == pytest.approx(1 / np.sqrt(2))
    assert basis.h_k[4, 1] == pytest.approx(0.5)
    # mean of F_k^2 over the domain is 1 for every k (fine midpoint quadrature)
    n = 600
    xs = (np.arange(n) + 0.5) / n * 300.0
    ys = (np.arange(n) + 0.5) / n * 120.0
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel()], 1)
    cx = eg.axis_cosines(pts[:, 0], 5, 300.0)
    cy = eg.axis_cosines(pts[:, 1], 5, 120.0)
    mean_sq = np.einsum("ni,nj->ij", cx ** 2, cy ** 2) / len(pts) / basis.h_k ** 2
    np.testing.assert_allclose(mean_sq, 1.0, rtol=1e-9)


def test_lambda_k_is_the_sobolev_weight():
    basis = eg.FourierBasis(4, 1.0, 1.0)
    assert basis.lambda_k[0, 0] == 1.0
    assert basis.lambda_k[1, 2] == pytest.approx((1 + 1 + 4) ** -1.5)


def test_uniform_density_has_only_the_constant_term():
    basis = eg.FourierBasis(12, 500.0, 400.0)
    phi_k = eg.density_coefficients(np.full((200, 250), 7.0), basis)
    expected = np.zeros((12, 12))
    expected[0, 0] = 1.0
    np.testing.assert_allclose(phi_k, expected, atol=1e-12)


def test_grid_coefficients_match_brute_force_quadrature_of_a_smooth_density():
    W, H = 500.0, 300.0
    basis = eg.FourierBasis(8, W, H)

    def density(x, y):
        return np.exp(-((x - 180) ** 2) / (2 * 60 ** 2) - ((y - 200) ** 2) / (2 * 40 ** 2)) + 0.1

    nx, ny = 400, 240
    xs = (np.arange(nx) + 0.5) * W / nx
    ys = (np.arange(ny) + 0.5) * H / ny
    grid = density(xs[None, :], ys[:, None])
    phi_k = eg.density_coefficients(grid, basis)
    # independent: a much finer quadrature, F_k built term by term with numerically computed h_k
    nf = 2000
    fx = (np.arange(nf) + 0.5) * W / nf
    fy = (np.arange(nf) + 0.5) * H / nf
    gx, gy = np.meshgrid(fx, fy)
    fine = density(gx, gy)
    fine /= fine.sum()
    for k1, k2 in [(0, 0), (1, 0), (0, 3), (2, 5), (7, 7)]:
        brute = np.sum(fine * brute_force_F(k1, k2, gx, gy, W, H))
        assert phi_k[k1, k2] == pytest.approx(brute, abs=2e-4)


def test_coefficients_of_points_match_a_loop():
    basis = eg.FourierBasis(6, 200.0, 100.0)
    rng = np.random.default_rng(3)
    pts = rng.uniform([0, 0], [200, 100], size=(50, 2))
    c = eg.point_coefficients(pts, basis)
    for k1, k2 in [(0, 0), (1, 2), (5, 5)]:
        loop = np.mean([brute_force_F(k1, k2, x, y, 200.0, 100.0) for x, y in pts])
        assert c[k1, k2] == pytest.approx(loop, rel=1e-6, abs=1e-9)


def test_trajectory_coefficients_weight_by_time_step():
    basis = eg.FourierBasis(5, 100.0, 100.0)
    path = np.array([[10.0, 10.0], [50.0, 80.0], [90.0, 30.0]])
    dt = np.array([0.1, 0.3, 0.6])
    c = eg.trajectory_coefficients(path, dt, basis)
    repeated = np.repeat(path, [1, 3, 6], axis=0)
    np.testing.assert_allclose(c, eg.point_coefficients(repeated, basis), atol=1e-12)


def test_metric_of_iid_samples_falls_like_one_over_n():
    W = H = 100.0
    basis = eg.FourierBasis(10, W, H)
    nx = ny = 200
    xs = (np.arange(nx) + 0.5) * W / nx
    grid = np.exp(-((xs[None, :] - 30) ** 2 + (xs[:, None] - 60) ** 2) / (2 * 20 ** 2)) + 0.05
    phi_k = eg.density_coefficients(grid, basis)
    rng = np.random.default_rng(0)
    p = (grid / grid.sum()).ravel()
    sizes = np.array([100, 400, 1600, 6400])
    means = []
    for n in sizes:
        values = []
        for _ in range(40):
            cells = rng.choice(p.size, size=n, p=p)
            pts = np.stack([(cells % nx + rng.uniform(size=n)) * W / nx,
                            (cells // nx + rng.uniform(size=n)) * H / ny], 1)
            values.append(eg.ergodic_metric(eg.point_coefficients(pts, basis), phi_k, basis))
        means.append(np.mean(values))
    slope = np.polyfit(np.log(sizes), np.log(means), 1)[0]
    assert slope == pytest.approx(-1.0, abs=0.12)
    # and the constant: E[E] = sum_k Lambda_k Var(F_k(X)) / N, computed independently on the grid
    cx = eg.axis_cosines(xs, 10, W)
    F = np.einsum("ik,jl->jikl", cx, cx) / basis.h_k
    var = np.einsum("ji,jikl->kl", grid / grid.sum(), F ** 2) - phi_k ** 2
    expected = np.sum(basis.lambda_k * var) / sizes
    np.testing.assert_allclose(means, expected, rtol=0.25)


def test_heterogeneity_zero_for_identical_and_matches_pairwise_definition():
    basis = eg.FourierBasis(6, 100.0, 100.0)
    rng = np.random.default_rng(1)
    c = rng.normal(size=(6, 6))
    assert eg.heterogeneity(np.stack([c, c, c]), basis) == pytest.approx(0.0, abs=1e-12)
    cs = rng.normal(size=(4, 6, 6))
    pairs = [np.sum(basis.lambda_k * (cs[i] - cs[j]) ** 2) for i in range(4) for j in range(i + 1, 4)]
    assert eg.heterogeneity(cs, basis) == pytest.approx(np.mean(pairs), rel=1e-10)
    assert eg.heterogeneity(cs[:1], basis) == 0.0


def test_reconstruction_inverts_the_coefficients_of_a_band_limited_density():
    W, H = 200.0, 100.0
    basis = eg.FourierBasis(6, W, H)
    coeffs = np.zeros((6, 6))
    coeffs[0, 0], coeffs[2, 1], coeffs[4, 3] = 1.0, 0.3, -0.2
    grid = eg.reconstruct(coeffs, basis, (100, 200))
    assert grid.sum() * (W / 200) * (H / 100) == pytest.approx(1.0, rel=1e-9)
    np.testing.assert_allclose(eg.density_coefficients(grid, basis), coeffs, atol=1e-3)
