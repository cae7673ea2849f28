"""Where the tool may touch the workpiece: the effective tool region and its signed distance field.

The robot body (a disc) must stay on the workpiece, so the robot centre lives in the workpiece
shrunk by the body radius; the tool point sits at a fixed offset from the centre, and since the robot
turns freely the tool can be anywhere within |offset| of a reachable centre. We take the conservative
set of tool points reachable at *every* heading: the centre box shrunk by |offset| more (exact when the
offset is zero, which is the usual build). The effective tool region is the user's safe region, minus
the holes, intersected with that set, and then eroded by the margin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.ndimage import distance_transform_edt
from shapely.geometry import MultiPolygon, Polygon, box
from shapely.geometry.base import BaseGeometry

SDF_PAD_CELLS = 4


def reachable_tool_box(width_mm: float, height_mm: float, diameter_mm: float,
                       tool_offset_mm: tuple[float, float]) -> Polygon:
    """Tool points reachable with the body on the workpiece, whatever the heading."""
    reach = diameter_mm / 2.0 + float(np.hypot(*tool_offset_mm))
    if 2 * reach >= min(width_mm, height_mm):
        return Polygon()
    return box(reach, reach, width_mm - reach, height_mm - reach)


def effective_tool_region(safe_polygon, holes, margin_mm: float, width_mm: float, height_mm: float,
                          diameter_mm: float, tool_offset_mm: tuple[float, float]) -> BaseGeometry:
    """User safe region minus holes, within the reachable set, eroded by the margin."""
    safe = Polygon(safe_polygon)
    for hole in holes:
        safe = safe.difference(Polygon(hole))
    safe = safe.intersection(reachable_tool_box(width_mm, height_mm, diameter_mm, tool_offset_mm))
    if margin_mm > 0:
        safe = safe.buffer(-margin_mm, join_style="mitre")
    return polygonal_part(safe)


def polygonal_part(geometry: BaseGeometry) -> BaseGeometry:
    """Drop lines and points that set operations may leave; keep (Multi)Polygons."""
    if isinstance(geometry, (Polygon, MultiPolygon)):
        return geometry
    parts = [g for g in getattr(geometry, "geoms", []) if isinstance(g, Polygon) and not g.is_empty]
    return MultiPolygon(parts) if parts else Polygon()


def region_rings(region: BaseGeometry) -> list[tuple[int, np.ndarray]]:
    """(kind, points) rings of a (Multi)Polygon: kind 0 an exterior, 1 a hole; points (n, 2), open."""
    polygons = [region] if isinstance(region, Polygon) else list(getattr(region, "geoms", []))
    rings = []
    for polygon in polygons:
        if polygon.is_empty:
            continue
        rings.append((0, np.asarray(polygon.exterior.coords)[:-1]))
        rings.extend((1, np.asarray(interior.coords)[:-1]) for interior in polygon.interiors)
    return rings


@dataclass(frozen=True)
class SignedDistanceField:
    """Signed distance (mm) to the region boundary on a cell-centred grid; positive inside."""

    x0_mm: float
    y0_mm: float
    cell_mm: float
    values: np.ndarray

    def grid_x(self) -> np.ndarray:
        return self.x0_mm + (np.arange(self.values.shape[1]) + 0.5) * self.cell_mm

    def grid_y(self) -> np.ndarray:
        return self.y0_mm + (np.arange(self.values.shape[0]) + 0.5) * self.cell_mm

    def sample(self, points_mm: np.ndarray) -> np.ndarray:
        """Bilinear interpolation at points (n, 2); clamped at the grid's border."""
        points = np.asarray(points_mm, dtype=float).reshape(-1, 2)
        ny, nx = self.values.shape
        fx = np.clip((points[:, 0] - self.x0_mm) / self.cell_mm - 0.5, 0, nx - 1)
        fy = np.clip((points[:, 1] - self.y0_mm) / self.cell_mm - 0.5, 0, ny - 1)
        ix = np.minimum(fx.astype(int), nx - 2)
        iy = np.minimum(fy.astype(int), ny - 2)
        tx, ty = fx - ix, fy - iy
        v = self.values
        return ((1 - ty) * ((1 - tx) * v[iy, ix] + tx * v[iy, ix + 1])
                + ty * ((1 - tx) * v[iy + 1, ix] + tx * v[iy + 1, ix + 1]))


def rasterize(region: BaseGeometry, x0_mm: float, y0_mm: float, cell_mm: float, nx: int, ny: int
              ) -> np.ndarray:
    """Boolean mask (ny, nx) of cell centres inside the region (row 0 at y0)."""
    xs = x0_mm + (np.arange(nx) + 0.5) * cell_mm
    ys = y0_mm + (np.arange(ny) + 0.5) * cell_mm
    gx, gy = np.meshgrid(xs, ys)
    if region.is_empty:
        return np.zeros((ny, nx), dtype=bool)
    return shapely.contains_xy(region, gx, gy)


def signed_distance_field(region: BaseGeometry, width_mm: float, height_mm: float, cell_mm: float
                          ) -> SignedDistanceField:
    """Distance field of the region over the workpiece (padded by a few cells), via SciPy's exact
    Euclidean distance transform on the rasterized mask, inside and outside, corrected by half a
    cell so the zero level sits on the boundary rather than on the cell centres next to it. (OpenCV's
    parallel transform gives other last bits with another thread count, and plans with them.)"""
    pad = SDF_PAD_CELLS * cell_mm
    nx = int(np.ceil((width_mm + 2 * pad) / cell_mm))
    ny = int(np.ceil((height_mm + 2 * pad) / cell_mm))
    inside = rasterize(region, -pad, -pad, cell_mm, nx, ny).astype(np.uint8)
    dist_in = distance_transform_edt(inside)  # exact, in float64, and the same bits on any machine
    dist_out = distance_transform_edt(1 - inside)
    values = np.where(inside > 0, dist_in - 0.5, -(dist_out - 0.5)) * cell_mm
    return SignedDistanceField(-pad, -pad, float(cell_mm), values.astype(np.float64))
