"""The rows of the lawnmower: their frame (along x or y), where each row is inside the region (split at
holes and concave edges, trimmed by the clearance), and the target sampled along each stretch.

The target q is not the raw series: restricted to the region, sum phi_k F_k misses phi_k (it rings
outside), so `region_target` first fits series coefficients psi_k whose clipped, region-restricted
density has coefficients phi_k (the gradient job: E from 4e-4 to 2e-7 for the target itself)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry import LineString

from ...ergodic import axis_cosines
from ...region import rasterize
from ..base import UNREACHED_ROW, PlanningError, PlanningProblem, Unreached
from .settings import RasterSettings
from ..free_space import Space

TARGET_CELLS = 240   # the region_target grid along the region's longer side
NO_ROBOT = "no robot starts in its part of the region"
NO_PATH = "no clear path reaches it from the robot's other rows"
TOO_SHORT = "shorter than half the row spacing"


@dataclass(frozen=True)
class Frame:
    """Row coordinates: u along the rows, r across them; rows along x (axis 0) or along y (axis 1), over
    the extent r_lo..r_hi across (the region's bounds less the tool circle) and u_lo..u_hi along."""

    axis: int
    r_lo: float
    r_hi: float
    u_lo: float
    u_hi: float

    def xy(self, u, r) -> np.ndarray:
        return np.array([u, r], float) if self.axis == 0 else np.array([r, u], float)

    def heading(self, forward: bool) -> float:
        return (0.0 if forward else math.pi) if self.axis == 0 else (math.pi / 2 if forward else -math.pi / 2)

    def row_r(self, row: int, spacing_mm: float) -> float:
        """Where row `row` lies across the rows: at the centre of its strip."""
        return self.r_lo + (row + 0.5) * spacing_mm


@dataclass(frozen=True, eq=False)
class Segment:
    """One stretch of a row inside the region; u along the row, r across it."""

    index: int
    row: int
    r: float
    u_a: float
    u_b: float
    u: np.ndarray        # profile samples, u_a..u_b
    q: np.ndarray        # target (relative) at the samples, >= 0

    @property
    def length(self) -> float:
        return self.u_b - self.u_a


def unreached_along(frame: Frame, row: int, r: float, u_a: float, u_b: float, reason: str) -> Unreached:
    """The stretch u_a -> u_b of row `row` (at cross position r) that no robot covers."""
    start, end = frame.xy(u_a, r), frame.xy(u_b, r)
    return Unreached(UNREACHED_ROW, (float(start[0]), float(start[1])), (float(end[0]), float(end[1])),
                     float(u_b - u_a), reason, row)


def unreached_segment(segment: Segment, frame: Frame, reason: str) -> Unreached:
    return unreached_along(frame, segment.row, segment.r, segment.u_a, segment.u_b, reason)


def region_bounds(problem: PlanningProblem, space: Space) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) of the effective tool region (of the field's inside cells without the exact
    region); an empty region is a planning error."""
    if space.region is not None:
        return space.region.bounds
    inside = problem.sdf.values > 0
    if not inside.any():
        raise PlanningError("raster: the effective tool region is empty")
    gx, gy = problem.sdf.grid_x(), problem.sdf.grid_y()
    cols, rows = np.flatnonzero(inside.any(axis=0)), np.flatnonzero(inside.any(axis=1))
    c = problem.sdf.cell_mm / 2
    return gx[cols[0]] - c, gy[rows[0]] - c, gx[cols[-1]] + c, gy[rows[-1]] + c


def choose_frame(problem: PlanningProblem, space: Space) -> Frame:
    """Rows along the longer side (fewer turns), unless that makes bands thinner than robots keep apart."""
    x0, y0, x1, y1 = region_bounds(problem, space)
    thick = ((y1 - y0) / problem.n_robots, (x1 - x0) / problem.n_robots)   # band thickness per axis
    wide = 1.3 * problem.separation_mm
    if min(thick) >= wide or thick[0] == thick[1]:
        axis = 0 if (x1 - x0) >= (y1 - y0) else 1
    else:
        axis = int(np.argmax(thick))
    shrink = 2 * space.reach
    if axis == 0:
        return Frame(0, y0 + shrink, y1 - shrink, x0, x1)
    return Frame(1, x0 + shrink, x1 - shrink, y0, y1)


def row_mask(problem: PlanningProblem, space: Space) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Where rows run, on a cell-centred grid of square cells, TARGET_CELLS along the longer side of
    the region's bounding box (small matrices: the fit stays fast on a busy machine)."""
    x0, y0, x1, y1 = region_bounds(problem, space)
    cell = max(x1 - x0, y1 - y0) / TARGET_CELLS
    nx, ny = max(1, int(math.ceil((x1 - x0) / cell))), max(1, int(math.ceil((y1 - y0) / cell)))
    box = (x0, y0, x0 + nx * cell, y0 + ny * cell)
    if space.rows_region is not None:
        return rasterize(space.rows_region, x0, y0, cell, nx, ny).astype(float), box
    gx, gy = np.meshgrid(x0 + (np.arange(nx) + 0.5) * cell, y0 + (np.arange(ny) + 0.5) * cell)
    d = problem.sdf.sample(np.column_stack([gx.ravel(), gy.ravel()])).reshape(ny, nx)
    return (d >= 2 * space.reach).astype(float), box


def region_target(problem: PlanningProblem, region_mask: np.ndarray, box: tuple[float, float, float, float],
                  iterations: int = 40, tol: float = 1e-3) -> np.ndarray:
    """Coefficients psi_k of a target that lives on the region and matches phi_k.

    The truncated series sum phi_k F_k rings outside the region, and restricted to it (and clipped at 0)
    its coefficients miss phi_k (E ~ 4e-4 on the gradient job). Fixed-point iteration on the series
    coefficients, q = max(sum psi_k F_k, 0) on the region, psi <- psi + (phi_k - c(q)), brings the
    restricted target's metric down by three orders of magnitude in a few dozen steps.
    `region_mask` is (ny, nx) on a cell-centred grid over `box` (x0, y0, x1, y1), which holds the region."""
    basis = problem.basis
    ny, nx = region_mask.shape
    x0, y0, x1, y1 = box
    cx = axis_cosines(x0 + (np.arange(nx) + 0.5) * ((x1 - x0) / nx), basis.K, basis.width_mm)
    cy = axis_cosines(y0 + (np.arange(ny) + 0.5) * ((y1 - y0) / ny), basis.K, basis.height_mm)
    phi = np.asarray(problem.phi_k, float)
    psi = phi.copy()
    best = (math.inf, psi)
    for _ in range(iterations):
        q = np.maximum(cy @ (psi / basis.h_k).T @ cx.T, 0.0) * region_mask
        total = q.sum()
        if total <= 0:
            break
        c = (cx.T @ (q / total).T @ cy) / basis.h_k
        error = float(np.sum(basis.lambda_k * (c - phi) ** 2))
        if error < best[0]:
            best = (error, psi)
        if error < tol * best[0] and error < 1e-9:
            break
        psi = psi + (phi - c)
    return best[1]


def row_target(problem: PlanningProblem, frame: Frame, u: np.ndarray, r: float, coeffs: np.ndarray
               ) -> np.ndarray:
    """The series sum psi_k F_k along a row (times W H, so its mean over the domain is 1), clipped at 0."""
    basis = problem.basis
    K = basis.K
    scaled = np.asarray(coeffs, float) / basis.h_k
    if frame.axis == 0:
        cu = axis_cosines(u, K, basis.width_mm)
        cr = axis_cosines(np.array([r]), K, basis.height_mm)[0]
        values = cu @ (scaled @ cr)
    else:
        cu = axis_cosines(u, K, basis.height_mm)
        cr = axis_cosines(np.array([r]), K, basis.width_mm)[0]
        values = cu @ (scaled.T @ cr)
    return np.maximum(values, 0.0)


def row_intervals(space: Space, problem: PlanningProblem, frame: Frame, r: float, shrink: float,
                  clearance: float) -> list[tuple[float, float]]:
    """Where the row at r is in the region (eroded by `shrink`), trimmed by the clearance."""
    out = []
    u_lo, u_hi = frame.u_lo, frame.u_hi
    if space.rows_region is not None:
        a, b = frame.xy(u_lo - 1.0, r), frame.xy(u_hi + 1.0, r)
        hit = space.rows_region.intersection(LineString([a, b]))
        parts = [g for g in getattr(hit, "geoms", [hit]) if isinstance(g, LineString) and not g.is_empty]
        for part in parts:
            c = np.asarray(part.coords)[:, frame.axis]
            out.append((float(c.min()) + clearance, float(c.max()) - clearance))
    else:
        n = int(math.ceil((u_hi - u_lo) / (problem.sdf.cell_mm / 4))) + 1
        us = np.linspace(u_lo, u_hi, n)
        pts = np.column_stack([us, np.full(n, r)]) if frame.axis == 0 else np.column_stack([np.full(n, r), us])
        ok = np.concatenate([[False], problem.sdf.sample(pts) >= shrink + clearance, [False]])
        edges = np.flatnonzero(np.diff(ok.astype(int)))
        for s, e in zip(edges[::2], edges[1::2]):
            out.append((float(us[s]), float(us[e - 1])))
    return sorted((a, b) for a, b in out if b > a)


def build_rows(problem: PlanningProblem, space: Space, frame: Frame, spacing: float, settings: RasterSettings,
               coeffs: np.ndarray) -> tuple[list[list[Segment]], float, list[Unreached]]:
    """Rows at the strip centres of the frame's cross extent; returns the segments per row, the
    spacing used (the asked one, rounded to a whole number of rows) and the stretches too short to row."""
    n_rows = max(1, int(round((frame.r_hi - frame.r_lo) / spacing)))
    s = (frame.r_hi - frame.r_lo) / n_rows
    h = float(np.clip(s / 2, 0.05, settings.profile_cell_mm))
    rows, short, index = [], [], 0
    min_len = max(0.5 * s, 2 * settings.clearance_mm)
    for j in range(n_rows):
        r = frame.row_r(j, s)
        segs = []
        for a, b in row_intervals(space, problem, frame, r, 2 * space.reach, settings.clearance_mm):
            if b - a < min_len:
                short.append(unreached_along(frame, j, r, a, b, TOO_SHORT))
                continue
            n = max(2, int(math.ceil((b - a) / h)) + 1)
            u = np.linspace(a, b, n)
            segs.append(Segment(index, j, r, a, b, u, row_target(problem, frame, u, r, coeffs)))
            index += 1
        rows.append(segs)
    return rows, s, short
