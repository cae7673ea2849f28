"""Density fidelity: figures a shop understands, beside the ergodic metric.

- Total-variation distance between the dimple density and the target, both smoothed at the feature
  scale: TV = 1/2 sum_cells |p - q| with p, q each summing to 1 (0 = identical, 1 = disjoint).
  The smoothing is a Gaussian with sigma_x = W / (2K), sigma_y = H / (2K) by default: the half-period
  of the finest cosine the metric sees is W / K, so detail finer than that is not asked for. Both
  grids are filtered with reflecting edges (no mass leaves the workpiece, like the cosine basis).
- Area coverage in the high-, medium- and low-density thirds of the target: the target's cells inside
  the region split at the terciles of their density; in each part, achieved coverage = dimples there x
  dimple area / the part's area, against what the same number of dimples laid out exactly as the
  target would give: total dimples x dimple area x the part's share of the target mass / its area.
- The ergodic metric of the dimples placed so far, over time, for all robots and each one.
- The fraction of the region each robot's tool-on path visits on a grid of feature-scale cells.
- The dimple metric at a high K (HIGH_K = 64, separable cosine tables): with Lambda_k ~ |k|^-3 a
  plan's K barely sees sharp edges, so the benches and verify report it beside the job's K.
- The least spacing between two dimples (a k-d tree) and the pairs closer than a threshold: stacked
  dimples are a defect, and a point-set metric can be lowered by stacking.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.ndimage import gaussian_filter
from scipy.spatial import cKDTree

from ..ergodic import FourierBasis, coefficient_sums, density_coefficients, ergodic_metric

TERCILE_NAMES = ("high", "medium", "low")
HIGH_K = 64


def high_k_metric(points_mm: np.ndarray, target: np.ndarray, width_mm: float, height_mm: float,
                  K: int = HIGH_K) -> float:
    """Ergodic metric (pinned convention) of a point set against the target grid at K terms per axis."""
    pts = np.asarray(points_mm, float).reshape(-1, 2)
    if len(pts) == 0:
        return float("nan")
    basis = FourierBasis(K, width_mm, height_mm)
    return ergodic_metric(coefficient_sums(pts, basis) / len(pts), density_coefficients(target, basis), basis)


@dataclass(frozen=True)
class Spacing:
    """The least distance between two points, which pair, and how many pairs are closer than a threshold."""

    least_mm: float
    pair: tuple[int, int]
    close_pairs: int


def dimple_spacing(points_mm: np.ndarray, threshold_mm: float) -> Spacing:
    """Least pairwise distance of a point set (inf below two points) and the pairs closer than threshold_mm."""
    pts = np.asarray(points_mm, float).reshape(-1, 2)
    if len(pts) < 2:
        return Spacing(float("inf"), (-1, -1), 0)
    tree = cKDTree(pts)
    d, j = tree.query(pts, k=2)
    i = int(np.argmin(d[:, 1]))
    close = len(tree.query_pairs(threshold_mm * (1 - 1e-9))) if threshold_mm > 0 else 0
    return Spacing(float(d[i, 1]), (i, int(j[i, 1])), close)


def feature_sigma_mm(width_mm: float, height_mm: float, K: int, feature_mm: float | None = None
                     ) -> tuple[float, float]:
    """Smoothing sigma (x, y) in mm: `feature_mm` if given, else the Fourier resolution W/(2K), H/(2K)."""
    if feature_mm is not None:
        return float(feature_mm), float(feature_mm)
    return width_mm / (2.0 * K), height_mm / (2.0 * K)


def point_histogram(points_mm: np.ndarray, shape: tuple[int, int], width_mm: float, height_mm: float
                    ) -> np.ndarray:
    """Counts of points per cell of the cell-centred (ny, nx) workpiece grid (row 0 at y = 0)."""
    ny, nx = shape
    pts = np.asarray(points_mm, float).reshape(-1, 2)
    counts, _, _ = np.histogram2d(pts[:, 1], pts[:, 0], bins=(ny, nx), range=((0, height_mm), (0, width_mm)))
    return counts


def smooth(grid: np.ndarray, sigma_mm: tuple[float, float], width_mm: float, height_mm: float) -> np.ndarray:
    """Gaussian-smoothed grid, reflecting edges, normalized to sum to 1 (zeros if the grid is empty)."""
    ny, nx = grid.shape
    sigma_cells = (sigma_mm[1] * ny / height_mm, sigma_mm[0] * nx / width_mm)
    out = gaussian_filter(np.asarray(grid, float), sigma_cells, mode="reflect", truncate=4.0)
    total = out.sum()
    return out / total if total > 0 else out


def tv_distance(p: np.ndarray, q: np.ndarray) -> float:
    """Total-variation distance 1/2 sum |p - q| between two non-negative grids, each normalized first."""
    p = np.asarray(p, float)
    q = np.asarray(q, float)
    if p.sum() <= 0 or q.sum() <= 0:
        return 1.0
    return float(0.5 * np.abs(p / p.sum() - q / q.sum()).sum())


def smoothed_densities(target: np.ndarray, points_mm: np.ndarray, width_mm: float, height_mm: float,
                       sigma_mm: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(target, dimple density) on the target's grid, both smoothed at sigma and summing to 1."""
    counts = point_histogram(points_mm, target.shape, width_mm, height_mm)
    return smooth(target, sigma_mm, width_mm, height_mm), smooth(counts, sigma_mm, width_mm, height_mm)


@dataclass(frozen=True)
class Tercile:
    """Area coverage in one density class of the target."""

    name: str
    area_mm2: float
    achieved: float          # fraction of the class's area covered by dimples
    expected: float          # what the target asks for, with the same number of dimples
    dimples: int

    @property
    def ratio(self) -> float:
        return self.achieved / self.expected if self.expected > 0 else float("nan")


def tercile_coverage(target: np.ndarray, points_mm: np.ndarray, width_mm: float, height_mm: float,
                     dimple_diameter_mm: float) -> tuple[Tercile, ...]:
    """Achieved vs asked area coverage in the high, medium and low thirds of the target (by cell count
    of the cells with positive density). A target without spread gives one class, 'uniform'."""
    ny, nx = target.shape
    cell_area = (width_mm / nx) * (height_mm / ny)
    inside = target > 0
    values = target[inside]
    dimple_area = math.pi * dimple_diameter_mm ** 2 / 4.0
    pts = np.asarray(points_mm, float).reshape(-1, 2)
    ix = np.clip((pts[:, 0] / width_mm * nx).astype(int), 0, nx - 1)
    iy = np.clip((pts[:, 1] / height_mm * ny).astype(int), 0, ny - 1)
    n_total = len(pts)
    if len(values) == 0:
        return ()
    lo, hi = np.quantile(values, [1 / 3, 2 / 3])
    if values.max() - values.min() <= 1e-9 * values.max():
        classes = (("uniform", inside),)
    else:
        classes = (("high", inside & (target > hi)), ("medium", inside & (target > lo) & (target <= hi)),
                   ("low", inside & (target <= lo)))
    total_mass = values.sum()
    out = []
    for name, mask in classes:
        cells = int(mask.sum())
        if cells == 0:
            continue
        area = cells * cell_area
        here = int(mask[iy, ix].sum()) if n_total else 0
        share = target[mask].sum() / total_mass
        out.append(Tercile(name, area, here * dimple_area / area, n_total * dimple_area * share / area, here))
    return tuple(out)


def metric_over_time(dimples_per_robot: list[np.ndarray], basis: FourierBasis, phi_k: np.ndarray,
                     times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ergodic metric of the dimples placed up to each time: collective (T,) and per robot (N, T).
    Each robot's dimples are (D, 3) [t_s, x_mm, y_mm]; NaN before the first dimple."""
    n, T = len(dimples_per_robot), len(times_s)
    per_robot = np.full((n, T), np.nan)
    sums = np.zeros((n, T, basis.K, basis.K))
    counts = np.zeros((n, T))
    for r, d in enumerate(dimples_per_robot):
        d = np.asarray(d, float).reshape(-1, 3)
        d = d[np.argsort(d[:, 0], kind="stable")]
        cuts = np.searchsorted(d[:, 0], times_s, side="right")
        running = np.zeros((basis.K, basis.K))
        start = 0
        for j, stop in enumerate(cuts):
            if stop > start:
                running = running + coefficient_sums(d[start:stop, 1:3], basis)
                start = stop
            sums[r, j], counts[r, j] = running, stop
            if stop:
                per_robot[r, j] = ergodic_metric(running / stop, phi_k, basis)
    total_sums, total_counts = sums.sum(0), counts.sum(0)
    collective = np.array([ergodic_metric(s / c, phi_k, basis) if c else np.nan
                           for s, c in zip(total_sums, total_counts)])
    return collective, per_robot


def feature_grid(width_mm: float, height_mm: float, K: int, region) -> tuple[np.ndarray, int, int]:
    """Mask of the 2K x 2K feature-scale cells whose centre is in the region, and the grid size."""
    nx = ny = 2 * K
    xs = (np.arange(nx) + 0.5) * width_mm / nx
    ys = (np.arange(ny) + 0.5) * height_mm / ny
    gx, gy = np.meshgrid(xs, ys)
    return shapely.contains_xy(region, gx, gy), nx, ny


def visited_fraction(points_mm: np.ndarray, mask: np.ndarray, width_mm: float, height_mm: float) -> float:
    """Fraction of the mask's cells that hold at least one of the points."""
    ny, nx = mask.shape
    if mask.sum() == 0:
        return 0.0
    pts = np.asarray(points_mm, float).reshape(-1, 2)
    seen = np.zeros_like(mask)
    if len(pts):
        ix = np.clip((pts[:, 0] / width_mm * nx).astype(int), 0, nx - 1)
        iy = np.clip((pts[:, 1] / height_mm * ny).astype(int), 0, ny - 1)
        seen[iy, ix] = True
    return float((seen & mask).sum() / mask.sum())
