"""Yardsticks for the benchmark: point sets that no motion constraint limits.

- `iid_points`: n independent samples of the target density (cell chosen by its mass, position
  uniform in the cell). Its expected metric is the sampling noise of the coefficients,

      E[metric] = sum_k Lambda_k Var(F_k) / n        (the bias (E F_k - phi_k)^2 is O(cell^2))

  which is what a plan that places dimples "at random but with the right density" would score.
- `optimized_points`: the positions of n points moved directly on the metric at K,

      min_x  sum_k Lambda_k (1/n sum_i F_k(x_i) - phi_k)^2,

  by L-BFGS-B on the analytic gradient, inside the workpiece box, started from an iid set. With n
  much larger than K^2 it reaches (nearly) zero at K; its metric at 2K is the held-out figure that no
  motion-constrained plan with n dimples can be expected to beat.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.optimize import minimize

from ergoplan.ergodic import FourierBasis, axis_cosines, ergodic_metric


def iid_points(values: np.ndarray, width_mm: float, height_mm: float, n: int, rng: np.random.Generator,
               region=None) -> np.ndarray:
    """n samples (n, 2) of the piecewise-constant density `values` (ny, nx) on the cell-centred grid.
    With a shapely `region`, samples outside it are drawn again (cells on the region's edge are only
    partly inside it)."""
    grid = np.asarray(values, float)
    ny, nx = grid.shape
    p = grid.ravel() / grid.sum()
    cw, ch = width_mm / nx, height_mm / ny
    out = np.zeros((0, 2))
    while len(out) < n:
        need = n - len(out)
        cells = rng.choice(len(p), size=need, p=p)
        j, i = np.divmod(cells, nx)
        pts = np.column_stack([(i + rng.random(need)) * cw, (j + rng.random(need)) * ch])
        if region is not None:
            pts = pts[shapely.contains_xy(region, pts[:, 0], pts[:, 1])]
        out = np.vstack([out, pts])
    return out[:n]


def expected_iid_metric(values: np.ndarray, basis: FourierBasis, n: int) -> float:
    """sum_k Lambda_k Var(F_k) / n under the grid's distribution (midpoint rule, like phi_k)."""
    grid = np.asarray(values, float)
    ny, nx = grid.shape
    w = grid / grid.sum()
    xs = (np.arange(nx) + 0.5) * basis.width_mm / nx
    ys = (np.arange(ny) + 0.5) * basis.height_mm / ny
    cx = axis_cosines(xs, basis.K, basis.width_mm)
    cy = axis_cosines(ys, basis.K, basis.height_mm)
    mean = (cx.T @ w.T @ cy) / basis.h_k
    mean_sq = ((cx ** 2).T @ w.T @ cy ** 2) / basis.h_k ** 2
    return float(np.sum(basis.lambda_k * (mean_sq - mean ** 2)) / n)


def axis_sines(values_mm: np.ndarray, K: int, length_mm: float) -> np.ndarray:
    """sin(k pi v / L) for k = 0..K-1, shape (n, K), by the recurrence sin(kt) = 2 cos t sin((k-1)t) - sin((k-2)t)."""
    t = np.asarray(values_mm, float).reshape(-1) * (np.pi / length_mm)
    table = np.zeros((K, len(t)))
    if K > 1:
        table[1] = np.sin(t)
        twice = 2.0 * np.cos(t)
        for k in range(2, K):
            np.multiply(twice, table[k - 1], out=table[k])
            table[k] -= table[k - 2]
    return table.T


def metric_and_gradient(points: np.ndarray, phi_k: np.ndarray, basis: FourierBasis
                        ) -> tuple[float, np.ndarray]:
    """The metric of a point set and its gradient with respect to the positions (n, 2).

    dE/dx_i = 2/n sum_k Lambda_k (c_k - phi_k) grad F_k(x_i), separable per axis."""
    pts = np.asarray(points, float).reshape(-1, 2)
    n, K = len(pts), basis.K
    cx = axis_cosines(pts[:, 0], K, basis.width_mm)
    cy = axis_cosines(pts[:, 1], K, basis.height_mm)
    c = (cx.T @ cy) / basis.h_k / n
    weight = basis.lambda_k * (c - phi_k) / basis.h_k          # (K, K), F_k's 1/h_k folded in
    ax = np.arange(K) * np.pi / basis.width_mm
    ay = np.arange(K) * np.pi / basis.height_mm
    sx = -axis_sines(pts[:, 0], K, basis.width_mm) * ax
    sy = -axis_sines(pts[:, 1], K, basis.height_mm) * ay
    gx = np.sum((sx @ weight) * cy, axis=1)
    gy = np.sum((cx @ weight) * sy, axis=1)
    grad = (2.0 / n) * np.column_stack([gx, gy])
    return ergodic_metric(c, phi_k, basis), grad


@dataclass(frozen=True)
class OptimizedSet:
    points: np.ndarray
    metric: float
    start_metric: float
    iterations: int
    evaluations: int


def optimized_points(start: np.ndarray, phi_k: np.ndarray, basis: FourierBasis, max_iter: int = 3000,
                     tol: float = 1e-16) -> OptimizedSet:
    """Point positions optimized on the metric at `basis.K` (L-BFGS-B, bounds = the workpiece)."""
    x0 = np.asarray(start, float).reshape(-1, 2)
    W, H = basis.width_mm, basis.height_mm
    scale = np.array([W, H])

    def fun(z):
        e, g = metric_and_gradient(z.reshape(-1, 2) * scale, phi_k, basis)
        return e, (g * scale).ravel()

    bounds = [(0.0, 1.0)] * (2 * len(x0))
    res = minimize(fun, (x0 / scale).ravel(), jac=True, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": max_iter, "maxfun": 2 * max_iter, "ftol": tol, "gtol": 1e-14,
                            "maxcor": 20})
    pts = res.x.reshape(-1, 2) * scale
    e0 = metric_and_gradient(x0, phi_k, basis)[0]
    return OptimizedSet(pts, float(res.fun), e0, int(res.nit), int(res.nfev))
