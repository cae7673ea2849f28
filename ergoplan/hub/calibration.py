"""Where the camera looks: lens intrinsics, the image -> workpiece homography, and the file that holds both.

Intrinsics come from a standard OpenCV calibration file (`cv2.FileStorage` YAML or XML with
`camera_matrix` and `distortion_coefficients`, as written by OpenCV's calibration sample). Detected
corners are undistorted to ideal pixels (`cv2.undistortPoints` with P = K), and the homography maps
ideal pixels to workpiece millimetres. It is fitted to the corners of the board's markers by least
squares (`cv2.findHomography`, method 0) and holds for the plane the markers lie in: calibrate with
the board at the height of the robots' markers.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ..files import atomic_write_bytes
from .markers import Board

FORMAT = "ergoplan-hub-calibration"
VERSION = 1


@dataclass(frozen=True)
class Intrinsics:
    camera_matrix: np.ndarray        # 3 x 3, pixels
    distortion: np.ndarray           # OpenCV's (k1, k2, p1, p2[, k3, ...])
    image_size: tuple[int, int] | None = None   # (width, height) it was calibrated at

    def undistort_px(self, points_px: np.ndarray) -> np.ndarray:
        pts = np.asarray(points_px, np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, self.camera_matrix, self.distortion, P=self.camera_matrix).reshape(-1, 2)

    def to_json(self) -> dict:
        return {"camera_matrix": self.camera_matrix.tolist(), "distortion": self.distortion.ravel().tolist(),
                "image_size": list(self.image_size) if self.image_size else None}

    @classmethod
    def from_json(cls, doc: dict) -> "Intrinsics":
        size = doc.get("image_size")
        return cls(np.asarray(doc["camera_matrix"], float).reshape(3, 3), np.asarray(doc["distortion"], float).ravel(),
                   tuple(size) if size else None)


def load_intrinsics(path: Path) -> Intrinsics:
    """An OpenCV calibration file: camera_matrix (3 x 3) and distortion_coefficients."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: camera calibration file not found")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise InputError(f"{path}: not an OpenCV calibration file: {str(exc).strip().splitlines()[-1]}") from None
    try:
        if not fs.isOpened():
            raise InputError(f"{path}: not an OpenCV calibration file (cv2.FileStorage cannot open it)")
        k = fs.getNode("camera_matrix").mat()
        d = fs.getNode("distortion_coefficients").mat()
        w, h = fs.getNode("image_width").real(), fs.getNode("image_height").real()
    finally:
        fs.release()
    if k is None or k.shape != (3, 3):
        raise InputError(f"{path}: not an OpenCV calibration file: expected a 3 x 3 camera_matrix, "
                         f"found {None if k is None else k.shape}")
    if d is None or d.size not in (4, 5, 8, 12, 14):
        raise InputError(f"{path}: expected distortion_coefficients of 4, 5, 8, 12 or 14 values, "
                         f"found {None if d is None else d.size}")
    return Intrinsics(k.astype(float), d.astype(float).ravel(), (int(w), int(h)) if w > 0 and h > 0 else None)


def write_intrinsics(path: Path, intrinsics: Intrinsics) -> None:
    """The same format OpenCV's calibration sample writes (for tests and for the renderer's lens)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    if intrinsics.image_size:
        fs.write("image_width", intrinsics.image_size[0])
        fs.write("image_height", intrinsics.image_size[1])
    fs.write("camera_matrix", intrinsics.camera_matrix)
    fs.write("distortion_coefficients", intrinsics.distortion.reshape(-1, 1))
    fs.release()


@dataclass(frozen=True)
class Calibration:
    """Ideal pixels -> workpiece mm (`homography`), the board it was fitted to, and the lens."""

    homography: np.ndarray           # 3 x 3, maps (u, v, 1) in ideal pixels to (x_mm, y_mm, 1)
    board: Board
    image_size: tuple[int, int]
    intrinsics: Intrinsics | None = None
    rms_mm: float = 0.0              # fit residual over the board's marker corners
    markers_used: int = 0

    def to_mm(self, points_px: np.ndarray) -> np.ndarray:
        """Detected (distorted) pixels -> workpiece mm."""
        pts = np.asarray(points_px, np.float64).reshape(-1, 2)
        if self.intrinsics is not None:
            pts = self.intrinsics.undistort_px(pts)
        return apply_homography(self.homography, pts)

    def to_json(self) -> dict:
        return {"format": FORMAT, "version": VERSION, "image_size": list(self.image_size),
                "homography_px_to_mm": self.homography.tolist(), "rms_mm": self.rms_mm,
                "markers_used": self.markers_used, "board": self.board.to_json(),
                "intrinsics": self.intrinsics.to_json() if self.intrinsics else None}


def apply_homography(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    q = pts @ h[:, :2].T + h[:, 2]
    return q[:, :2] / q[:, 2:3]


def fit(detections: dict[int, np.ndarray], board: Board, image_size: tuple[int, int],
        intrinsics: Intrinsics | None = None) -> Calibration:
    """The homography from the board's markers found in one frame (at least 2 of them: 8 corners)."""
    seen = sorted(set(detections) & set(board.markers))
    if len(seen) < 2:
        found = ", ".join(map(str, sorted(detections))) or "none"
        raise InputError(f"calibration: found {len(seen)} of the board's corner markers "
                         f"{sorted(board.markers)} (markers seen: {found}); need at least 2")
    px = np.vstack([detections[i] for i in seen])
    if intrinsics is not None:
        px = intrinsics.undistort_px(px)
    mm = np.vstack([board.corners_mm(i) for i in seen])
    h, _ = cv2.findHomography(px, mm, 0)
    if h is None:
        raise InputError("calibration: the marker corners do not determine a homography (degenerate layout)")
    h = h / h[2, 2]
    rms = float(np.sqrt(np.mean(np.sum((apply_homography(h, px) - mm) ** 2, axis=1))))
    return Calibration(h, board, (int(image_size[0]), int(image_size[1])), intrinsics, rms, len(seen))


def save(path: Path, calibration: Calibration) -> None:
    atomic_write_bytes(Path(path), (json.dumps(calibration.to_json(), indent=2) + "\n").encode())


def load(path: Path) -> Calibration:
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read the hub calibration: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise InputError(f"{path}: not a hub calibration (not JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"{path}: not a hub calibration (expected format {FORMAT!r}; "
                         "write one with `ergoplan hub-calibrate`)")
    if doc.get("version") != VERSION:
        raise InputError(f"{path}: hub calibration version {doc.get('version')!r}, this hub reads {VERSION}")
    try:
        h = np.asarray(doc["homography_px_to_mm"], float)
        if h.shape != (3, 3) or not np.all(np.isfinite(h)):
            raise ValueError("homography_px_to_mm is not a finite 3 x 3 matrix")
        intr = Intrinsics.from_json(doc["intrinsics"]) if doc.get("intrinsics") else None
        return Calibration(h, Board.from_json(doc["board"]), tuple(int(v) for v in doc["image_size"]), intr,
                           float(doc.get("rms_mm", 0.0)), int(doc.get("markers_used", 0)))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: bad hub calibration: {exc}") from None
