"""A synthetic overhead camera: robots' markers drawn at known poses on the workpiece, seen in perspective.

The camera is a pinhole above the workpiece, tilted, whose image of the workpiece plane is the
homography `mm_to_px` (= K [r1 r2 t]); an optional lens distorts the picture (OpenCV's model, the
same the hub undoes). Markers are drawn by warping their bitmap at 4x supersampling and area-averaging
down, so edges land where the geometry puts them; then Gaussian blur and noise. The tests and the
bench compare the hub against the poses drawn. The same drawing, seen straight on at a print scale,
gives the printable board (`board_image`) and robot markers (`marker_image`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import InputError
from .calibration import Intrinsics, apply_homography
from .markers import Board, corner_board, marker_bitmap, marker_cells
from .pose import MarkerMount, Pose

SUPERSAMPLE = 4
CELL_PX = 16


def _rot(axis: str, a_rad: float) -> np.ndarray:
    c, s = np.cos(a_rad), np.sin(a_rad)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@dataclass(frozen=True)
class SceneCamera:
    """A pinhole camera over the workpiece; `mm_to_px` maps the plane z = 0 to ideal pixels."""

    image_size: tuple[int, int]
    camera_matrix: np.ndarray
    mm_to_px: np.ndarray
    distortion: np.ndarray | None = None

    @property
    def intrinsics(self) -> Intrinsics:
        d = self.distortion if self.distortion is not None else np.zeros(5)
        return Intrinsics(self.camera_matrix, d, self.image_size)

    def project_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """Workpiece mm -> pixels of the recorded (distorted) image."""
        ideal = apply_homography(self.mm_to_px, points_mm)
        if self.distortion is None or not np.any(self.distortion):
            return ideal
        k = self.camera_matrix
        norm = np.column_stack([(ideal[:, 0] - k[0, 2]) / k[0, 0], (ideal[:, 1] - k[1, 2]) / k[1, 1],
                                np.ones(len(ideal))])
        out, _ = cv2.projectPoints(norm, np.zeros(3), np.zeros(3), k, self.distortion)
        return out.reshape(-1, 2)


def overhead_camera(width_mm: float, height_mm: float, image_size=(1280, 720), tilt_deg=(6.0, -4.0),
                    margin_px: float = 12.0, distortion=None) -> SceneCamera:
    """A camera centred over the workpiece, tilted by tilt_deg (about x, then y), its focal length chosen
    so the whole workpiece fills the frame less margin_px."""
    w, h = image_size
    r = _rot("y", np.radians(tilt_deg[1])) @ _rot("x", np.radians(tilt_deg[0])) @ np.diag([1.0, -1.0, -1.0])
    height = 1.5 * max(width_mm, height_mm)
    centre = np.array([width_mm / 2, height_mm / 2, height])
    t = -r @ centre
    plane = np.column_stack([r[:, 0], r[:, 1], t])        # (x_mm, y_mm, 1) -> camera coordinates
    corners = np.array([[0, 0, 1], [width_mm, 0, 1], [width_mm, height_mm, 1], [0, height_mm, 1]], float)
    cam = corners @ plane.T
    xn, yn = cam[:, 0] / cam[:, 2], cam[:, 1] / cam[:, 2]
    f = min((w / 2 - margin_px) / np.abs(xn).max(), (h / 2 - margin_px) / np.abs(yn).max())
    k = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]])
    hmat = k @ plane
    return SceneCamera((int(w), int(h)), k, hmat / hmat[2, 2],
                       None if distortion is None else np.asarray(distortion, float))


@dataclass(frozen=True)
class RobotLook:
    """How a robot looks from above: a white top of diameter_mm with its marker on it."""

    marker_id: int
    marker_size_mm: float = 40.0
    diameter_mm: float = 75.0
    mount: MarkerMount = MarkerMount()


class Renderer:
    """Frames of the workpiece with its corner markers (drawn once) and robots at given poses."""

    def __init__(self, camera: SceneCamera, board: Board, blur_sigma_px: float = 0.8, noise_level: float = 4.0,
                 background: int = 120, seed: int = 0):
        self.camera = camera
        self.board = board
        self.blur_sigma_px = blur_sigma_px
        self.noise_level = noise_level
        self.rng = np.random.default_rng(seed)
        self._bitmaps: dict[int, np.ndarray] = {}
        w, h = camera.image_size
        base = np.full((h, w), float(background), np.float32)
        for marker_id in board.markers:
            pad = 0.5 * board.marker_size_mm
            cx, cy = board.markers[marker_id]
            s = board.marker_size_mm / 2 + pad
            self._fill(base, np.array([[cx - s, cy + s], [cx + s, cy + s], [cx + s, cy - s], [cx - s, cy - s]]), 255)
            self._draw_marker(base, marker_id, board.corners_mm(marker_id))
        self._base = base
        self._base_blurred = self._blur(base)
        # noise from a bank drawn once, read at a random offset: drawing 1280 x 720 normals per frame
        # would cost more than the rest of the frame
        self._noise = self.rng.normal(0.0, 1.0, (2, h + 64, w + 64)).astype(np.float32) if noise_level > 0 else None
        self._maps = self._distortion_maps() if camera.distortion is not None and np.any(camera.distortion) else None

    # ---------------------------------------------------------- drawing in ideal pixels
    def _ideal(self, points_mm: np.ndarray) -> np.ndarray:
        return apply_homography(self.camera.mm_to_px, points_mm)

    def _blur(self, img: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(img, (0, 0), self.blur_sigma_px) if self.blur_sigma_px > 0 else img.copy()

    def _fill(self, img: np.ndarray, polygon_mm: np.ndarray, value: float) -> None:
        shift = 4
        pts = np.round(self._ideal(polygon_mm) * (1 << shift)).astype(np.int32)
        cv2.fillPoly(img, [pts], float(value), cv2.LINE_AA, shift)

    def _bitmap(self, marker_id: int) -> np.ndarray:
        if marker_id not in self._bitmaps:
            self._bitmaps[marker_id] = marker_bitmap(self.board.dictionary, marker_id, CELL_PX).astype(np.float32)
        return self._bitmaps[marker_id]

    def _draw_marker(self, img: np.ndarray, marker_id: int, corners_mm: np.ndarray) -> None:
        """Warp the bitmap into the marker's quadrilateral, supersampled, and darken the image there."""
        bitmap = self._bitmap(marker_id)
        side = bitmap.shape[0]
        dst = self._ideal(corners_mm)
        h, w = img.shape
        x0, y0 = max(0, int(np.floor(dst[:, 0].min())) - 2), max(0, int(np.floor(dst[:, 1].min())) - 2)
        x1, y1 = min(w, int(np.ceil(dst[:, 0].max())) + 3), min(h, int(np.ceil(dst[:, 1].max())) + 3)
        if x1 <= x0 or y1 <= y0:
            return
        s = SUPERSAMPLE
        # patch pixel centres: super (u, v) <-> ideal ((u + 0.5) / s - 0.5 + x0, ...)
        dst_super = s * (dst - [x0, y0] + 0.5) - 0.5
        src = np.array([[-0.5, -0.5], [side - 0.5, -0.5], [side - 0.5, side - 0.5], [-0.5, side - 0.5]], np.float32)
        m = cv2.getPerspectiveTransform(src, dst_super.astype(np.float32))
        patch = cv2.warpPerspective(bitmap, m, ((x1 - x0) * s, (y1 - y0) * s), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=255.0)
        patch = cv2.resize(patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        region = img[y0:y1, x0:x1]
        np.minimum(region, patch, out=region)

    def _distortion_maps(self):
        w, h = self.camera.image_size
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        ideal = self.camera.intrinsics.undistort_px(np.column_stack([u.ravel(), v.ravel()]))
        return cv2.convertMaps(ideal[:, 0].reshape(h, w).astype(np.float32),
                               ideal[:, 1].reshape(h, w).astype(np.float32), cv2.CV_16SC2)

    # ---------------------------------------------------------- frames
    def marker_corners_mm(self, look: RobotLook, pose: Pose) -> np.ndarray:
        """Where the robot's marker corners are on the workpiece (TL, TR, BR, BL of the marker)."""
        c, s = np.cos(pose.heading_rad), np.sin(pose.heading_rad)
        ox, oy = look.mount.offset_mm
        centre = np.array([pose.x_mm + c * ox - s * oy, pose.y_mm + s * ox + c * oy])
        a = pose.heading_rad + look.mount.turn_rad
        ca, sa = np.cos(a), np.sin(a)
        half = look.marker_size_mm / 2
        local = np.array([[-half, half], [half, half], [half, -half], [-half, -half]])
        return centre + local @ np.array([[ca, sa], [-sa, ca]])

    def render(self, robots: dict[int, tuple[RobotLook, Pose]]) -> np.ndarray:
        """One grey frame (uint8) with each robot id -> (look, pose) drawn.

        Robots are drawn sharp on a copy of the board, then blurred in a box around each (the board is
        blurred once): the same picture as blurring the whole frame, at a fraction of the cost."""
        sharp = self._base.copy()
        img = self._base_blurred.copy()
        angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        boxes = []
        for look, pose in robots.values():
            r = look.diameter_mm / 2
            disc = np.column_stack([pose.x_mm + r * np.cos(angles), pose.y_mm + r * np.sin(angles)])
            self._fill(sharp, disc, 245)
            self._draw_marker(sharp, look.marker_id, self.marker_corners_mm(look, pose))
            boxes.append(self._ideal(disc))
        h, w = sharp.shape
        pad = int(np.ceil(4 * self.blur_sigma_px)) + 2
        for px in boxes:
            x0, y0 = np.floor(px.min(axis=0)).astype(int) - pad
            x1, y1 = np.ceil(px.max(axis=0)).astype(int) + pad + 1
            x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
            if x1 <= x0 or y1 <= y0:
                continue
            bx0, by0, bx1, by1 = max(0, x0 - pad), max(0, y0 - pad), min(w, x1 + pad), min(h, y1 + pad)
            blurred = self._blur(sharp[by0:by1, bx0:bx1])
            img[y0:y1, x0:x1] = blurred[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0]
        if self._maps is not None:
            img = cv2.remap(img, self._maps[0], self._maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if self._noise is not None:
            k, dy, dx = self.rng.integers(0, 2), self.rng.integers(0, 64), self.rng.integers(0, 64)
            img += self.noise_level * self._noise[k, dy:dy + h, dx:dx + w]
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def demo_renderer(width_mm: float, height_mm: float, image_size=(1280, 720), blur_sigma_px: float = 0.8,
                  noise_level: float = 4.0, seed: int = 0, distortion=None) -> Renderer:
    """The renderer the hub's `synthetic` source, the tests and the bench use."""
    camera = overhead_camera(width_mm, height_mm, image_size, distortion=distortion)
    return Renderer(camera, corner_board(width_mm, height_mm), blur_sigma_px, noise_level, seed=seed)


def board_image(board: Board, px_per_mm: float) -> np.ndarray:
    """The printable board: white, the corner markers drawn exactly where the board puts them (edges that
    fall inside a pixel are grey by area). Pixel (i, j) covers workpiece x in [j, j + 1) / px_per_mm and
    y in (H - (i + 1) / px_per_mm, H - i / px_per_mm] (row 0 at the top, y up)."""
    if not px_per_mm > 0:
        raise InputError(f"--px-per-mm must be positive, got {px_per_mm:g}")
    w, h = int(round(board.width_mm * px_per_mm)), int(round(board.height_mm * px_per_mm))
    if w * h > 20000 * 20000:
        raise InputError(f"board of {w} x {h} px is too large: lower --px-per-mm")
    mm_to_px = np.array([[px_per_mm, 0, -0.5], [0, -px_per_mm, board.height_mm * px_per_mm - 0.5], [0, 0, 1]])
    paper = SceneCamera((w, h), np.eye(3), mm_to_px)
    return Renderer(paper, board, blur_sigma_px=0.0, noise_level=0.0, background=255).render({})


def marker_image(dictionary_name: str, marker_id: int, side_mm: float, px_per_mm: float) -> np.ndarray:
    """One robot's marker to print: side_mm at px_per_mm, inside a white margin of one cell; its x axis
    (left to right as printed) goes along the robot's forward direction."""
    if not (side_mm > 0 and px_per_mm > 0):
        raise InputError(f"marker side and scale must be positive, got {side_mm:g} mm at {px_per_mm:g} px/mm")
    cell_mm = side_mm / marker_cells(dictionary_name)
    look = Board(side_mm + 2 * cell_mm, side_mm + 2 * cell_mm, side_mm,
                 {int(marker_id): (side_mm / 2 + cell_mm, side_mm / 2 + cell_mm)}, dictionary_name)
    return board_image(look, px_per_mm)
