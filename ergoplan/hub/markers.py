"""Fiducials: the dictionary, a detector (full frame or windows around known markers) and the board.

Robots carry one marker each (marker id = robot id unless mapped); the workpiece carries four corner
markers at known positions, which fix the image -> workpiece homography. AprilTag 36h11 by default
(587 ids); the ArUco dictionaries of OpenCV work the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError

DICTIONARIES = {
    "apriltag_36h11": cv2.aruco.DICT_APRILTAG_36h11,
    "aruco_4x4_250": cv2.aruco.DICT_4X4_250,
    "aruco_5x5_250": cv2.aruco.DICT_5X5_250,
    "aruco_6x6_250": cv2.aruco.DICT_6X6_250,
}
DEFAULT_DICTIONARY = "apriltag_36h11"


def dictionary(name: str):
    if name not in DICTIONARIES:
        raise InputError(f"marker dictionary {name!r}: expected one of {', '.join(DICTIONARIES)}")
    return cv2.aruco.getPredefinedDictionary(DICTIONARIES[name])


def dictionary_size(name: str) -> int:
    return int(dictionary(name).bytesList.shape[0])


def marker_cells(name: str) -> int:
    """Cells along a side, black border included (36h11: 6 data + 2 border = 8)."""
    return int(dictionary(name).markerSize) + 2


def marker_bitmap(name: str, marker_id: int, cell_px: int) -> np.ndarray:
    """The marker as a uint8 image, black border included, cell_px pixels per cell."""
    side = marker_cells(name) * cell_px
    return cv2.aruco.generateImageMarker(dictionary(name), int(marker_id), side, borderBits=1)


class Detector:
    """cv2.aruco.ArucoDetector with sub-pixel corners; `detect` returns {marker id: 4x2 corners (px)}.

    Corners are refined by `refine_quads` and are in OpenCV's order: the marker's top-left, top-right,
    bottom-right, bottom-left.
    `detect_windows` looks only in rectangles (x0, y0, x1, y1) around markers seen before, which on a
    large frame with few markers is several times faster than the full frame.
    """

    def __init__(self, dictionary_name: str = DEFAULT_DICTIONARY):
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE  # refine_quads does better, see there
        self.dictionary_name = dictionary_name
        self._params = params
        self._default_perimeter_rate = params.minMarkerPerimeterRate
        self._perimeter_rate = params.minMarkerPerimeterRate
        self._detector = cv2.aruco.ArucoDetector(dictionary(dictionary_name), params)

    def _least_side(self, gray: np.ndarray, min_side_px: float | None) -> None:
        # in a small window the default least perimeter (3 % of the image side) lets through thousands
        # of noise contours: 30 ms instead of 2 ms for a 90 px window with one marker
        rate = self._default_perimeter_rate if min_side_px is None else \
            float(np.clip(4.0 * min_side_px / max(gray.shape[:2]), 0.01, 3.9))
        if rate != self._perimeter_rate:
            self._params.minMarkerPerimeterRate = rate
            self._detector.setDetectorParameters(self._params)
            self._perimeter_rate = rate

    def detect(self, gray: np.ndarray, offset_px=(0, 0), min_side_px: float | None = None) -> dict[int, np.ndarray]:
        """Markers in gray (their corners + offset_px); candidates smaller than min_side_px are skipped."""
        self._least_side(gray, min_side_px)
        corners, ids, _ = self._detector.detectMarkers(gray)
        out: dict[int, np.ndarray] = {}
        if ids is None:
            return out
        off = np.asarray(offset_px, float)
        raw = np.array([c.reshape(4, 2) for c in corners], float)
        refined, ok = refine_quads(gray, raw)
        twice = set()
        for marker_id, c, good in zip(ids.ravel().tolist(), refined, ok):
            if marker_id in out:  # the same id twice: neither can be trusted
                twice.add(marker_id)
            out[marker_id] = c if good else None
        return {k: v + off for k, v in out.items() if v is not None and k not in twice}

    def detect_windows(self, gray: np.ndarray, windows) -> dict[int, np.ndarray]:
        """Markers in each window ((x0, y0, x1, y1), least marker side px)."""
        out: dict[int, np.ndarray] = {}
        h, w = gray.shape[:2]
        for (x0, y0, x1, y1), min_side_px in windows:
            x0, y0 = max(0, int(x0)), max(0, int(y0))
            x1, y1 = min(w, int(np.ceil(x1))), min(h, int(np.ceil(y1)))
            if x1 - x0 < 16 or y1 - y0 < 16:
                continue
            out.update(self.detect(gray[y0:y1, x0:x1], (x0, y0), min_side_px))
        return out


def side_px(corners_px: np.ndarray) -> float:
    """A marker's mean side length in pixels."""
    return float(np.mean(np.linalg.norm(corners_px - np.roll(corners_px, -1, axis=0), axis=1)))


def refine_quads(gray: np.ndarray, quads_px: np.ndarray, iterations: int = 5, samples: int = 16,
                 tolerance_px: float = 0.01, first_reach_cells: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """Markers' corners (n x 4 x 2) to a few hundredths of a pixel; returns (corners, ok per marker).

    Each side's edge is located along its normal at `samples` points, a line is fitted through them,
    and adjacent lines are intersected. The edge position along a profile p(s) from dark to bright is
    s0 + integral of (bright - p) / (bright - dark): exact for any symmetric blur, and without the bias of
    a 50 % crossing of interpolated samples, which on a sharp edge is up to 0.1 px. OpenCV's corner
    refinements (cornerSubPix on the corner, contour fitting) were measured on the renderer's frames at
    0.4 and 0.55 px median error; this one at 0.1 px with blur and noise, 0.004 px without. Profiles reach
    40 % of a cell either way (`first_reach_cells` on the first round, wider when starting from a
    prediction), so they never cross into the data cells or past the white margin; a profile cut short of
    the plateaus pulls the edge towards where it was looked for, so the search repeats from the new
    corners until none moves more than tolerance_px (at blur 1.3 px the median pose error falls from 0.17
    to 0.08 mm). All markers are refined together: one remap per round for the whole frame.
    """
    quads = np.asarray(quads_px, float).reshape(-1, 4, 2)
    ok = np.ones(len(quads), bool)
    if not len(quads):
        return quads, ok
    img = gray if gray.dtype == np.float32 else gray.astype(np.float32)
    reach = first_reach_cells
    active = np.arange(len(quads))       # the markers still moving
    for _ in range(iterations):
        moved, good = _refine_once(img, quads[active], samples, reach)
        ok[active] &= good
        shift = np.abs(moved - quads[active]).max(axis=(1, 2))
        quads[active] = np.where(good[:, None, None], moved, quads[active])
        active = active[good & (shift >= tolerance_px)]
        reach = 0.4
        if not len(active):
            break
    return quads, ok


def _refine_once(img: np.ndarray, quads: np.ndarray, samples: int, reach_cells: float):
    # every side of every marker at once: side k of a marker runs from its corner k to corner k + 1
    n = len(quads)
    ends = np.roll(quads, -1, axis=1)
    d = ends - quads                                                               # n x 4 x 2
    length = np.maximum(np.linalg.norm(d, axis=2), 1e-9)
    t = d / length[..., None]
    normal = np.stack([t[..., 1], -t[..., 0]], axis=-1)
    outward = np.sign(np.einsum("nkj,nkj->nk", (quads + ends) / 2 - quads.mean(axis=1, keepdims=True), normal))
    normal *= np.where(outward == 0, 1.0, outward)[..., None]
    reach_px = np.clip(reach_cells * length.mean(axis=1) / 8, 1.5, 8.0)           # per marker
    steps = np.linspace(-1.0, 1.0, 21)
    offsets = reach_px[:, None] * steps[None, :]                                   # n x 21
    along = np.linspace(0.12, 0.88, samples)
    base = quads[:, :, None, :] + along[None, None, :, None] * d[:, :, None, :]    # n x 4 x s x 2
    pts = base[:, :, :, None, :] + offsets[:, None, None, :, None] * normal[:, :, None, None, :]
    flat = pts.reshape(-1, len(steps), 2).astype(np.float32)
    profile = cv2.remap(img, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    profile = profile.reshape(n, 4, samples, len(steps))
    dark = np.median(profile[..., :3].reshape(n, 4, -1), axis=2)[..., None, None]
    bright = np.median(profile[..., -3:].reshape(n, 4, -1), axis=2)[..., None, None]
    contrast = (bright - dark)[..., 0, 0]
    good = np.all(contrast > 20, axis=1)
    frac = np.clip((bright - profile) / np.maximum(bright - dark, 1e-3), -0.5, 1.5)
    step_px = (offsets[:, 1] - offsets[:, 0])[:, None, None]
    edge = offsets[:, None, None, 0] + (frac[..., :-1] + frac[..., 1:]).sum(axis=3) * step_px / 2   # n x 4 x s
    p = base + edge[..., None] * normal[:, :, None, :]
    c = p.mean(axis=2)                                                             # a point on each line
    q = p - c[:, :, None, :]
    sxx, syy, sxy = (q[..., 0] ** 2).sum(2), (q[..., 1] ** 2).sum(2), (q[..., 0] * q[..., 1]).sum(2)
    angle = 0.5 * np.arctan2(2 * sxy, sxx - syy)                                   # total least squares
    u = np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    # corner k is where side k - 1 meets side k: c1 + a u1 = c2 + b u2
    c1, u1 = np.roll(c, 1, axis=1), np.roll(u, 1, axis=1)
    det = u1[..., 1] * u[..., 0] - u1[..., 0] * u[..., 1]
    good &= np.all(np.abs(det) > 1e-6, axis=1)
    r = c - c1
    a = (r[..., 1] * u[..., 0] - r[..., 0] * u[..., 1]) / np.where(np.abs(det) > 1e-6, det, 1.0)
    return c1 + a[..., None] * u1, good


def markers_match(gray: np.ndarray, corners_px: np.ndarray, expected: np.ndarray, max_wrong: int = 3) -> np.ndarray:
    """Whether the cells inside each marker's corners (n x 4 x 2) read as its expected cells
    (n x cells x cells of 0/1), upright: cell centres are sampled through each marker's homography
    from the unit square and split at the mid grey of its cells."""
    corners = np.asarray(corners_px, float).reshape(-1, 4, 2)
    n, cells = len(corners), expected.shape[1]
    if not n:
        return np.zeros(0, bool)
    # the homography unit square -> quad for every marker at once (8 x 8 systems)
    unit = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    a = np.zeros((n, 8, 8))
    b = corners.reshape(n, 8)
    for k, (u, v) in enumerate(unit):
        a[:, 2 * k, :] = [u, v, 1, 0, 0, 0, 0, 0]
        a[:, 2 * k + 1, :] = [0, 0, 0, u, v, 1, 0, 0]
        a[:, 2 * k, 6:] = -np.outer(corners[:, k, 0], [u, v])
        a[:, 2 * k + 1, 6:] = -np.outer(corners[:, k, 1], [u, v])
    try:
        hvec = np.linalg.solve(a, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return np.zeros(n, bool)
    h = np.concatenate([hvec, np.ones((n, 1))], axis=1).reshape(n, 3, 3)
    g = (np.arange(cells) + 0.5) / cells
    uv1 = np.stack([*np.meshgrid(g, g), np.ones((cells, cells))], -1).reshape(-1, 3)   # row-major cells
    q = np.einsum("nij,kj->nki", h, uv1)
    px = (q[..., :2] / q[..., 2:3]).astype(np.float32)                                  # n x cells^2 x 2
    gh, gw = gray.shape[:2]
    inside = (px.min(axis=(1, 2)) >= 0) & (px[..., 0].max(axis=1) <= gw - 1) & (px[..., 1].max(axis=1) <= gh - 1)
    values = cv2.remap(gray, px[..., 0], px[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(float)
    lo, hi = values.min(axis=1), values.max(axis=1)
    wrong = np.count_nonzero((values > ((lo + hi) / 2)[:, None]) != expected.reshape(n, -1).astype(bool), axis=1)
    return inside & (hi - lo >= 20) & (wrong <= max_wrong)


def expected_bits(name: str, marker_id: int) -> np.ndarray:
    """The marker's cells, black border included: 1 = white."""
    return (marker_bitmap(name, marker_id, 1) > 127).astype(np.uint8)


def window_around(corners_px: np.ndarray, grow: float, margin_px: float):
    """A rectangle around a marker's corners, its size times `grow` plus margin_px on each side."""
    lo, hi = corners_px.min(axis=0), corners_px.max(axis=0)
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * grow + margin_px
    return (centre[0] - half[0], centre[1] - half[1], centre[0] + half[0], centre[1] + half[1])


# ------------------------------------------------------------------ the board

@dataclass(frozen=True)
class Board:
    """The workpiece and its corner markers: marker id -> centre (x_mm, y_mm), y up; markers are
    printed upright (their top edge towards +y)."""

    width_mm: float
    height_mm: float
    marker_size_mm: float
    markers: dict[int, tuple[float, float]]
    dictionary: str = DEFAULT_DICTIONARY

    def corners_mm(self, marker_id: int) -> np.ndarray:
        """The marker's corners in workpiece mm, OpenCV's order (TL, TR, BR, BL as printed)."""
        cx, cy = self.markers[marker_id]
        h = self.marker_size_mm / 2
        return np.array([[cx - h, cy + h], [cx + h, cy + h], [cx + h, cy - h], [cx - h, cy - h]])

    def to_json(self) -> dict:
        return {"width_mm": self.width_mm, "height_mm": self.height_mm, "marker_size_mm": self.marker_size_mm,
                "dictionary": self.dictionary, "markers": {str(k): list(v) for k, v in self.markers.items()}}

    @classmethod
    def from_json(cls, doc: dict) -> "Board":
        return cls(float(doc["width_mm"]), float(doc["height_mm"]), float(doc["marker_size_mm"]),
                   {int(k): (float(v[0]), float(v[1])) for k, v in doc["markers"].items()},
                   str(doc.get("dictionary", DEFAULT_DICTIONARY)))


def corner_board(width_mm: float, height_mm: float, marker_size_mm: float = 30.0, inset_mm: float | None = None,
                 dictionary_name: str = DEFAULT_DICTIONARY) -> Board:
    """Four markers, one in each corner of the workpiece, inset by `inset_mm` (default: 0.75 of a marker)
    from both edges; the highest four ids of the dictionary, so robots keep the low ones."""
    if not (width_mm > 0 and height_mm > 0 and marker_size_mm > 0):
        raise InputError(f"board: width, height and marker size must be positive, got "
                         f"{width_mm:g} x {height_mm:g} mm, marker {marker_size_mm:g} mm")
    inset = 0.75 * marker_size_mm if inset_mm is None else inset_mm
    c = inset + marker_size_mm / 2
    if 2 * c + marker_size_mm > min(width_mm, height_mm):
        raise InputError(f"board: {marker_size_mm:g} mm corner markers do not fit a "
                         f"{width_mm:g} x {height_mm:g} mm workpiece")
    top = dictionary_size(dictionary_name) - 1
    ids = [top - 3, top - 2, top - 1, top]
    centres = [(c, c), (width_mm - c, c), (width_mm - c, height_mm - c), (c, height_mm - c)]
    return Board(float(width_mm), float(height_mm), float(marker_size_mm), dict(zip(ids, centres)), dictionary_name)
