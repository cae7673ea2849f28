"""Target density on the workpiece: image or procedure -> grid -> masked by the tool region -> normalized.

Image pipeline: grayscale -> relative density (dark = dense unless invert) -> gamma -> placed on the
workpiece (image top edge at the larger y) -> Gaussian blur in mm -> floor -> masked by the effective
tool region -> normalized to integrate to 1 over the workpiece. Gradient and uniform targets the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from shapely.geometry.base import BaseGeometry

from .errors import InputError
from .job_model import MAX_IMAGE_SIDE, Job
from .region import rasterize

GRID_CELLS = 400


@dataclass(frozen=True)
class Density:
    """A density (1/mm^2, integrates to 1) on the cell-centred workpiece grid; row 0 at y = 0."""

    values: np.ndarray
    relative: np.ndarray          # 0..1 before masking and normalization, for pictures
    mask: np.ndarray              # cell centres inside the effective tool region
    cell_mm: float
    width_mm: float
    height_mm: float
    region: BaseGeometry
    warnings: tuple[str, ...] = ()

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape


def grid_cell_mm(width_mm: float, height_mm: float) -> float:
    """Cell size giving about GRID_CELLS cells along the longer side."""
    return max(width_mm, height_mm) / GRID_CELLS


def compile_density(job: Job) -> Density:
    """The job's target as a normalized density grid."""
    wp = job.workpiece
    cell = grid_cell_mm(wp.width_mm, wp.height_mm)
    nx, ny = max(1, round(wp.width_mm / cell)), max(1, round(wp.height_mm / cell))
    region = job.effective_region
    mask = rasterize(region, 0.0, 0.0, wp.width_mm / nx, nx, ny)
    warnings: list[str] = []
    t = job.target
    if t.kind == "image":
        image, note = read_image(t.image_path)
        if note:
            warnings.append(note)
        relative = image_relative_density(image, t.invert, t.gamma)
        relative = place_on_grid(relative, t.place_mm or (0, 0, wp.width_mm, wp.height_mm),
                                 wp.width_mm, wp.height_mm, nx, ny)
    elif t.kind == "gradient":
        relative = gradient_density(t.direction_deg, t.low, t.high, t.place_mm or region.bounds,
                                    wp.width_mm, wp.height_mm, nx, ny)
    else:
        relative = np.ones((ny, nx))
    if t.blur_mm > 0 and t.kind == "image":
        relative = blur(relative, t.blur_mm / (wp.width_mm / nx))
    relative = np.maximum(relative, t.floor)
    if not mask.any():
        raise InputError(f"{job.source.name}: safe_region: the tool region holds no grid cell "
                         f"({cell:.2f} mm cells)")
    values = np.where(mask, relative, 0.0)
    if values.sum() <= 0:
        raise InputError(f"{job.source.name}: target: the density is zero everywhere in the safe region "
                         "(raise target.floor)")
    values = values / (values.sum() * (wp.width_mm / nx) * (wp.height_mm / ny))
    return Density(values, relative, mask, wp.width_mm / nx, wp.width_mm, wp.height_mm, region,
                   tuple(warnings))


def read_image(path) -> tuple[np.ndarray, str | None]:
    """Grayscale image as float 0..1 (0 black); very large images are downsampled with a warning."""
    data = np.fromfile(str(path), dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise InputError(f"{path}: OpenCV cannot read it as an image")
    note = None
    side = max(image.shape)
    if side > MAX_IMAGE_SIDE:
        scale = MAX_IMAGE_SIDE / side
        size = (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        note = f"{path.name}: downsampled from {side} px to {MAX_IMAGE_SIDE} px on its longer side"
    return image.astype(np.float64) / 255.0, note


def image_relative_density(gray: np.ndarray, invert: bool, gamma: float) -> np.ndarray:
    """Dark = dense (1 - gray) unless inverted, then raised to gamma."""
    relative = gray if invert else 1.0 - gray
    return np.clip(relative, 0.0, 1.0) ** gamma


def place_on_grid(relative: np.ndarray, place_mm, width_mm: float, height_mm: float, nx: int, ny: int
                  ) -> np.ndarray:
    """Resample an image (row 0 = top) into its rectangle on the workpiece grid (row 0 = bottom)."""
    x0, y0, x1, y1 = place_mm
    cell_x, cell_y = width_mm / nx, height_mm / ny
    xs = (np.arange(nx) + 0.5) * cell_x
    ys = (np.arange(ny) + 0.5) * cell_y
    h, w = relative.shape
    if w > 2 * nx or h > 2 * ny:
        pw = max(1, round((x1 - x0) / cell_x))
        ph = max(1, round((y1 - y0) / cell_y))
        relative = cv2.resize(relative, (pw, ph), interpolation=cv2.INTER_AREA)
        h, w = relative.shape
    u = (xs - x0) / (x1 - x0) * w - 0.5
    v = (y1 - ys) / (y1 - y0) * h - 0.5
    map_x = np.broadcast_to(u[None, :], (ny, nx)).astype(np.float32)
    map_y = np.broadcast_to(v[:, None], (ny, nx)).astype(np.float32)
    placed = cv2.remap(relative.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    return placed.astype(np.float64)


def gradient_density(direction_deg: float, low: float, high: float, extent, width_mm: float,
                     height_mm: float, nx: int, ny: int) -> np.ndarray:
    """Linear ramp from low to high, increasing towards direction_deg across the extent (x0, y0, x1, y1)."""
    theta = math.radians(direction_deg)
    d = np.array([math.cos(theta), math.sin(theta)])
    x0, y0, x1, y1 = extent
    corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]]) @ d
    lo, hi = corners.min(), corners.max()
    xs = (np.arange(nx) + 0.5) * (width_mm / nx)
    ys = (np.arange(ny) + 0.5) * (height_mm / ny)
    s = (xs[None, :] * d[0] + ys[:, None] * d[1] - lo) / max(hi - lo, 1e-12)
    return low + (high - low) * np.clip(s, 0.0, 1.0)


def blur(values: np.ndarray, sigma_cells: float) -> np.ndarray:
    """Gaussian blur with a sigma in cells, edges replicated."""
    if sigma_cells < 0.05:
        return values
    return cv2.GaussianBlur(values.astype(np.float64), (0, 0), sigma_cells, borderType=cv2.BORDER_REPLICATE)
