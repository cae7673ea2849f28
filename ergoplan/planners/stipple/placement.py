"""An equal-mass dimple set with a minimum spacing: kernel herding with an exclusion guard.

Greedy herding on a Gaussian kernel (the MMD between the dimples and the target, Chen, Welling and Smola
2010; the anchors' "herding with spacing"): the residual R = G * (n m - sum_j delta_{x_j}) of the target
mass m on a candidate grid is kept; each dimple goes to the candidate with the largest residual that no
earlier dimple excludes, and its kernel is subtracted. The kernel's sigma is a fraction of the mean
spacing, so the set matches the target at its own resolution (not at a band limit K). Each dimple
excludes the candidates closer than its guard: max(the required spacing, `guard_fraction` x the local
mean spacing 1 / sqrt(local dimples per mm^2), at most the mean spacing over the region), so no two
dimples are closer than the required spacing and the set is blue noise. Candidates are cell centres at
least `clearance_mm` inside the region by the exact signed distance. Deterministic: ties go to the
lowest flat index.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter, map_coordinates, zoom
from scipy.spatial import cKDTree

from ..base import PlanningError, exact_signed_distance

MAX_CANDIDATES = 2_500_000


@dataclass(frozen=True)
class Placement:
    points_mm: np.ndarray        # (n, 2) in placement order
    guard_mm: np.ndarray         # (n,) each point's exclusion radius
    sigma_mm: float
    cell_mm: float


def candidate_grid(target: np.ndarray, width_mm: float, height_mm: float, spacing_mm: float
                   ) -> tuple[np.ndarray, float, float]:
    """The target resampled (nearest) on cells no larger than a quarter of `spacing_mm`: (grid, cx, cy)."""
    ny, nx = target.shape
    cell = max(width_mm / nx, height_mm / ny)
    up = max(1, math.ceil(cell / (0.25 * spacing_mm)))
    while up > 1 and nx * ny * up * up > MAX_CANDIDATES:
        up -= 1
    grid = zoom(np.asarray(target, float), up, order=0, grid_mode=True, mode="nearest") if up > 1 else target
    return np.asarray(grid, float), width_mm / grid.shape[1], height_mm / grid.shape[0]


def kernel_scales(sigma_mm: float, scales: int, scale_power: float) -> tuple[np.ndarray, np.ndarray]:
    """The mixture's sigmas (sigma, 2 sigma, 4 sigma, ...) and weights (sigma_s / sigma)^scale_power."""
    sigmas = sigma_mm * 2.0 ** np.arange(scales)
    return sigmas, (sigmas / sigma_mm) ** scale_power


def herd(candidates_mm: np.ndarray, target: np.ndarray, width_mm: float, height_mm: float, count: int,
         min_spacing_mm: float, area_mm2: float, sigma_fraction: float = 0.6, guard_fraction: float = 0.55,
         scales: int = 4, scale_power: float = 2.0) -> np.ndarray:
    """Indices of up to `count` of the given candidate points (C, 2), chosen as `place` chooses grid
    cells (the same kernels, weights and guard, the target's mass over `area_mm2` set to `count`), for
    candidates that are where a path can fire rather than a grid; it stops early when none is still
    short of mass (the residual at most 0). PlanningError when the spacing leaves no candidate first."""
    ny, nx = target.shape
    cx, cy = width_mm / nx, height_mm / ny
    density = np.asarray(target, float) * (count / (float(np.sum(target)) * cx * cy))
    spacing = math.sqrt(area_mm2 / max(count, 1))
    sigmas, weights = kernel_scales(sigma_fraction * spacing, scales, scale_power)
    at = [candidates_mm[:, 1] / cy - 0.5, candidates_mm[:, 0] / cx - 0.5]
    residual = sum(w * map_coordinates(gaussian_filter(density, (s / cy, s / cx), mode="constant", truncate=3.0),
                                       at, order=1, mode="nearest") for s, w in zip(sigmas, weights))
    local = map_coordinates(density, at, order=0, mode="nearest")
    tree = cKDTree(candidates_mm)
    chosen = []
    for _ in range(count):
        pick = int(np.argmax(residual))
        if not np.isfinite(residual[pick]):
            raise PlanningError(f"cannot place {count} dimples {min_spacing_mm:g} mm apart on the lanes (room "
                                f"for {len(chosen)}); shorten the job or lower acceptance.min_dimple_spacing_mm")
        if not residual[pick] > 0:
            break
        chosen.append(pick)
        near = np.asarray(tree.query_ball_point(candidates_mm[pick], 3.0 * sigmas[-1]), int)
        d2 = np.sum((candidates_mm[near] - candidates_mm[pick]) ** 2, axis=1)
        residual[near] -= sum(w * np.exp(-0.5 * d2 / s ** 2) / (2.0 * math.pi * s ** 2) for s, w in zip(sigmas, weights))
        guard = max(min_spacing_mm, min(guard_fraction / math.sqrt(max(float(local[pick]), 1e-12)), spacing))
        residual[near[d2 < guard * guard]] = -np.inf
    return np.array(chosen, int)


def place(target: np.ndarray, region, width_mm: float, height_mm: float, count: int, min_spacing_mm: float,
          clearance_mm: float = 1.0, sigma_fraction: float = 0.6, guard_fraction: float = 0.55,
          scales: int = 4, scale_power: float = 2.0) -> Placement:
    """`count` dimples matching `target` (a non-negative (ny, nx) grid on the workpiece, row 0 at y = 0)
    inside `region`, none closer than `min_spacing_mm`. PlanningError if the guard leaves no room."""
    area = float(region.area)
    spacing = math.sqrt(area / max(count, 1))
    grid, cx, cy = candidate_grid(target, width_mm, height_mm, spacing)
    gy, gx = grid.shape
    xs = (np.arange(gx) + 0.5) * cx
    ys = (np.arange(gy) + 0.5) * cy
    X, Y = np.meshgrid(xs, ys)
    ok = grid > 0
    cand = np.flatnonzero(ok)
    d = exact_signed_distance(region, np.column_stack([X.ravel()[cand], Y.ravel()[cand]]))
    ok.ravel()[cand[d < clearance_mm]] = False
    mass = np.where(ok, grid, 0.0)
    if mass.sum() <= 0:
        raise PlanningError(f"no part of the target lies {clearance_mm:g} mm inside the tool region")
    mass *= count / mass.sum()
    density_per_mm2 = mass / (cx * cy)
    sigma = sigma_fraction * spacing
    sigmas, weights = kernel_scales(sigma, scales, scale_power)
    residual = sum(w * gaussian_filter(mass, (s / cy, s / cx), mode="constant", truncate=3.0)
                   for s, w in zip(sigmas, weights))
    residual = np.where(ok, residual, -np.inf)
    rx, ry = int(math.ceil(3 * sigmas[-1] / cx)), int(math.ceil(3 * sigmas[-1] / cy))
    kernel = np.zeros((2 * ry + 1, 2 * rx + 1))
    for s, w in zip(sigmas, weights):
        kx = np.exp(-0.5 * ((np.arange(-rx, rx + 1) * cx) / s) ** 2)
        ky = np.exp(-0.5 * ((np.arange(-ry, ry + 1) * cy) / s) ** 2)
        kernel += w * np.outer(ky, kx) / (kx.sum() * ky.sum())
    points = np.empty((count, 2))
    guards = np.empty(count)
    for n in range(count):
        flat = int(np.argmax(residual))
        if not np.isfinite(residual.flat[flat]):
            raise PlanningError(f"cannot place {count} dimples {min_spacing_mm:g} mm apart in the tool region "
                                f"(room for {n}); shorten the job or lower acceptance.min_dimple_spacing_mm")
        iy, ix = divmod(flat, gx)
        px, py = xs[ix], ys[iy]
        points[n] = px, py
        local = max(float(density_per_mm2[iy, ix]), 1e-12)
        guard = max(min_spacing_mm, min(guard_fraction / math.sqrt(local), spacing))
        guards[n] = guard
        y0, y1, x0, x1 = max(iy - ry, 0), min(iy + ry + 1, gy), max(ix - rx, 0), min(ix + rx + 1, gx)
        residual[y0:y1, x0:x1] -= kernel[y0 - iy + ry:y1 - iy + ry, x0 - ix + rx:x1 - ix + rx]
        ex, ey = int(guard / cx) + 1, int(guard / cy) + 1
        y0, y1, x0, x1 = max(iy - ey, 0), min(iy + ey + 1, gy), max(ix - ex, 0), min(ix + ex + 1, gx)
        near = np.hypot(X[y0:y1, x0:x1] - px, Y[y0:y1, x0:x1] - py) < guard
        residual[y0:y1, x0:x1][near] = -np.inf
    return Placement(points, guards, sigma, max(cx, cy))
