"""The region as the horizon NLP sees it: a cubic B-spline of the distance table (smooth, so IPOPT can
differentiate it) and the margin m0 by which the spline may overestimate the true distance, measured
once near the boundary and subtracted in every distance constraint."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .base import PlanningProblem, exact_signed_distance


def resampled_table(problem: PlanningProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell-centre coordinates and values of the planner's distance table (possibly coarser)."""
    sdf = problem.sdf
    cell = problem.sdf_cell_mm or sdf.cell_mm
    if abs(cell - sdf.cell_mm) < 1e-12:
        return sdf.grid_x(), sdf.grid_y(), sdf.values
    x_lo, x_hi = sdf.grid_x()[0], sdf.grid_x()[-1]
    y_lo, y_hi = sdf.grid_y()[0], sdf.grid_y()[-1]
    gx = np.arange(x_lo, x_hi + 1e-9, cell)
    gy = np.arange(y_lo, y_hi + 1e-9, cell)
    X, Y = np.meshgrid(gx, gy)
    values = sdf.sample(np.column_stack([X.ravel(), Y.ravel()])).reshape(X.shape)
    return gx, gy, values


def distance_spline(problem: PlanningProblem):
    """Cubic B-spline of the distance table (control points = samples at cell centres, which
    reproduces linear functions exactly) as a CasADi Function p (2,) -> distance (mm)."""
    gx, gy, values = resampled_table(problem)
    hx, hy = gx[1] - gx[0], gy[1] - gy[0]
    kx = list(gx[0] + (np.arange(len(gx) + 4) - 2) * hx)
    ky = list(gy[0] + (np.arange(len(gy) + 4) - 2) * hy)
    p = ca.MX.sym("p", 2)
    expr = ca.bspline(p, ca.DM(np.ascontiguousarray(values).ravel()), [kx, ky], [3, 3], 1, {})
    return ca.Function("distance", [p], [expr]), min(hx, hy)


def calibrate_margin(problem: PlanningProblem, spline: ca.Function, safety_mm: float) -> float:
    """m0: the largest overestimate of the true distance by the spline near the boundary, plus a
    safety. True distance: the exact region when the problem carries it, else the raster field less
    0.75 cell (its rasterization error)."""
    sdf = problem.sdf
    step = 0.5 * min(sdf.cell_mm, problem.sdf_cell_mm or sdf.cell_mm)
    r = problem.robot.radius_mm
    xs = np.arange(r, problem.width_mm - r + 1e-9, step)
    ys = np.arange(r, problem.height_mm - r + 1e-9, step)
    X, Y = np.meshgrid(xs, ys)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    coarse = sdf.sample(pts)
    band = pts[(coarse > -3.0) & (coarse < 12.0)]
    if len(band) == 0:
        return safety_mm + sdf.cell_mm
    approx = np.asarray(spline.map(len(band))(band.T)).ravel()
    if problem.region is not None:
        truth = exact_signed_distance(problem.region, band)
    else:
        truth = sdf.sample(band) - 0.75 * sdf.cell_mm
    return float(max(0.0, np.max(approx - truth)) + safety_mm)
