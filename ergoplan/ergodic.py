"""The ergodic metric, pinned to one convention.

Domain [0, W] x [0, H] (mm). Basis functions, for integer k = (k1, k2) in [0, K)^2:

    F_k(x, y) = cos(k1 pi x / W) cos(k2 pi y / H) / h_k,   h_k = (1/sqrt 2)^(number of nonzero k_i)

so that the mean of F_k^2 over the domain is 1 (the unit-square convention of the CIRP 2025
patterning code and ErgodicControl.jl: metric values do not depend on the workpiece's size).
The target density phi integrates to 1 over the domain, so phi_k = integral phi F_k dA and phi_0 = 1.
Coefficients of a trajectory are its time average of F_k (eq. 2 of the paper), of a point set (the
dimples) the plain average. With Lambda_k = (1 + |k|^2)^(-3/2):

    E = sum_k Lambda_k (c_k - phi_k)^2                      (ergodic metric, eq. 3)
    E_ij = sum_k Lambda_k (c_k^i - c_k^j)^2                  (trajectory heterogeneity, eq. 4)

Everything is separable: per-axis cosine tables, then one matrix product.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_CHUNK = 16384


@dataclass(frozen=True)
class FourierBasis:
    """K cosine terms per axis on a W x H mm domain, with their normalizers and weights."""

    K: int
    width_mm: float
    height_mm: float
    k: np.ndarray = field(init=False, repr=False, compare=False)
    h_k: np.ndarray = field(init=False, repr=False, compare=False)
    lambda_k: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.K < 1:
            raise ValueError(f"K must be at least 1, got {self.K}")
        k = np.arange(self.K)
        nonzero = (k[:, None] > 0).astype(int) + (k[None, :] > 0).astype(int)
        h_k = np.sqrt(0.5) ** nonzero
        lambda_k = (1.0 + k[:, None] ** 2 + k[None, :] ** 2) ** -1.5
        for name, value in (("k", k), ("h_k", h_k), ("lambda_k", lambda_k)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)


def axis_cosines(values_mm: np.ndarray, K: int, length_mm: float) -> np.ndarray:
    """cos(k pi v / L) for k = 0..K-1: shape (n, K).

    One cosine per value, the rest by the Chebyshev recurrence cos(k t) = 2 cos t cos((k-1) t) - cos((k-2) t),
    several times faster than K cosines and accurate to a few ulp times k.
    """
    values = np.asarray(values_mm, dtype=float).reshape(-1)
    table = np.empty((K, len(values)))
    table[0] = 1.0
    if K > 1:
        table[1] = np.cos(values * (np.pi / length_mm))
        twice = 2.0 * table[1]
        for k in range(2, K):
            np.multiply(twice, table[k - 1], out=table[k])
            table[k] -= table[k - 2]
    return table.T


def coefficient_sums(points_mm: np.ndarray, basis: FourierBasis, weights: np.ndarray | None = None
                     ) -> np.ndarray:
    """sum_t w_t F_k(x_t): the running sum that streaming accumulators add to. Shape (K, K).

    Points go through in chunks that keep the cosine tables in cache (about twice as fast for 10^6 points).
    """
    points = np.asarray(points_mm, dtype=float).reshape(-1, 2)
    w = None if weights is None else np.broadcast_to(np.asarray(weights, dtype=float), (len(points),))
    total = np.zeros((basis.K, basis.K))
    for start in range(0, len(points), _CHUNK):
        chunk = points[start:start + _CHUNK]
        cx = axis_cosines(chunk[:, 0], basis.K, basis.width_mm)
        cy = axis_cosines(chunk[:, 1], basis.K, basis.height_mm)
        if w is not None:
            cx = cx * w[start:start + _CHUNK, None]
        total += cx.T @ cy
    return total / basis.h_k


def sums_per_robot(points_mm: np.ndarray, basis: FourierBasis, weights: np.ndarray | None = None) -> np.ndarray:
    """sum_t w_t F_k(p_t) for each robot's points (N, m, 2) with weights (N, m): (N, K, K) in one batched
    product (for a round's few points per robot; `coefficient_sums` is faster for long point sets)."""
    K = basis.K
    cx = np.cos(points_mm[..., 0, None] * (np.arange(K) * np.pi / basis.width_mm))
    cy = np.cos(points_mm[..., 1, None] * (np.arange(K) * np.pi / basis.height_mm))
    if weights is not None:
        cx = cx * np.asarray(weights, dtype=float)[..., None]
    return np.einsum("nmk,nml->nkl", cx, cy) / basis.h_k


def point_coefficients(points_mm: np.ndarray, basis: FourierBasis) -> np.ndarray:
    """Coefficients of a point set (plain average of F_k)."""
    points = np.asarray(points_mm, dtype=float).reshape(-1, 2)
    if len(points) == 0:
        raise ValueError("a point set needs at least one point")
    return coefficient_sums(points, basis) / len(points)


def trajectory_coefficients(path_mm: np.ndarray, dt_s: float | np.ndarray, basis: FourierBasis
                            ) -> np.ndarray:
    """Coefficients of a sampled trajectory: time average of F_k with the true time step(s)."""
    path = np.asarray(path_mm, dtype=float).reshape(-1, 2)
    dt = np.broadcast_to(np.asarray(dt_s, dtype=float), (len(path),))
    total_s = float(dt.sum())
    if total_s <= 0:
        raise ValueError("a trajectory needs a positive duration")
    return coefficient_sums(path, basis, dt) / total_s


def density_coefficients(values: np.ndarray, basis: FourierBasis) -> np.ndarray:
    """phi_k of a non-negative density on the cell-centred grid covering the whole domain.

    The grid is normalized to integrate to 1 first, so phi_k[0, 0] == 1 whatever its scale.
    Midpoint quadrature: exact for the grid as a piecewise-constant density up to O(cell^2).
    """
    grid = np.asarray(values, dtype=float)
    ny, nx = grid.shape
    total = grid.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError("a density needs a positive, finite total")
    xs = (np.arange(nx) + 0.5) * (basis.width_mm / nx)
    ys = (np.arange(ny) + 0.5) * (basis.height_mm / ny)
    cx = axis_cosines(xs, basis.K, basis.width_mm)
    cy = axis_cosines(ys, basis.K, basis.height_mm)
    return (cx.T @ (grid / total).T @ cy) / basis.h_k


def ergodic_metric(c_k: np.ndarray, phi_k: np.ndarray, basis: FourierBasis) -> float:
    """E = sum Lambda_k (c_k - phi_k)^2."""
    return float(np.sum(basis.lambda_k * (np.asarray(c_k) - np.asarray(phi_k)) ** 2))


def pairwise_heterogeneity(c_ks: np.ndarray, basis: FourierBasis) -> np.ndarray:
    """E_ij = sum Lambda_k (c_k^i - c_k^j)^2 for every pair of robots: shape (N, N)."""
    c = np.asarray(c_ks, dtype=float).reshape(len(c_ks), -1)
    w = basis.lambda_k.reshape(-1)
    weighted = c * np.sqrt(w)
    sq = np.sum(weighted ** 2, axis=1)
    out = sq[:, None] + sq[None, :] - 2.0 * weighted @ weighted.T
    np.fill_diagonal(out, 0.0)
    return np.maximum(out, 0.0)


def heterogeneity(c_ks: np.ndarray, basis: FourierBasis) -> float:
    """Mean of E_ij over unordered robot pairs i < j; 0 for a single robot."""
    n = len(c_ks)
    if n < 2:
        return 0.0
    pairs = pairwise_heterogeneity(c_ks, basis)
    return float(pairs[np.triu_indices(n, 1)].mean())


def reconstruct(coeffs: np.ndarray, basis: FourierBasis, shape: tuple[int, int]) -> np.ndarray:
    """Density sum_k c_k F_k on the cell-centred (ny, nx) grid, normalized to integrate to 1 over the domain.

    With the unit-mean basis, the inverse of phi_k = integral phi F_k dA is phi = sum_k phi_k F_k / (W H).
    """
    ny, nx = shape
    xs = (np.arange(nx) + 0.5) * (basis.width_mm / nx)
    ys = (np.arange(ny) + 0.5) * (basis.height_mm / ny)
    cx = axis_cosines(xs, basis.K, basis.width_mm)
    cy = axis_cosines(ys, basis.K, basis.height_mm)
    scaled = np.asarray(coeffs, dtype=float) / basis.h_k
    return (cy @ scaled.T @ cx.T) / (basis.width_mm * basis.height_mm)
