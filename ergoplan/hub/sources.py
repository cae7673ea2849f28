"""Frames with the time they were taken: a camera, a video file, a folder of images, or the renderer.

`open_source(spec)` reads the `--camera` argument:
    0, 1, ...                  a camera index (cv2.VideoCapture)
    PATH/TO/FOLDER             the images in it (png, jpg, bmp, tif), in name order
    PATH/TO/FILE               a video file
    synthetic[:KEY=VALUE,...]  the renderer (keys below)
Frames from files and the renderer are paced at rate_hz; a camera delivers at its own rate. Each frame's
`t_s` is `time.monotonic()` when it was taken (for files: when it was read), from which the age of
every fix is counted.

The synthetic source draws each robot's marker at a pose from a pose provider: by default each robot
circles its own spot; with `poses=DIR` the poses are read from DIR/robot-<id>.json, files a virtual
robot writes with its plant's true pose (`ergoplan robot --pose-out`, a test hook), so a hub test
closes the loop through the camera model. Keys: width=MM, height=MM (workpiece, default 500),
blur=PX (Gaussian sigma, 0.8), noise=LEVEL (grey levels sigma, 4), seed=N, poses=DIR, size=WxH (1280x720).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator

import cv2
import numpy as np

from ..errors import InputError
from .pose import Pose
from .render import RobotLook, demo_renderer

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


@dataclass
class Frame:
    image: np.ndarray                 # grey, uint8
    t_s: float                        # time.monotonic() when taken
    index: int
    truth: dict[int, Pose] = field(default_factory=dict)   # synthetic frames: the poses drawn


def _grey(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


class _Pacer:
    def __init__(self, rate_hz: float):
        self.period_s = 1.0 / rate_hz
        self.next_s = None

    def wait(self) -> None:
        now = time.monotonic()
        if self.next_s is None:
            self.next_s = now
        elif now < self.next_s:
            time.sleep(self.next_s - now)
        elif now - self.next_s > self.period_s:
            self.next_s = now  # running late: do not try to catch up with a burst
        self.next_s += self.period_s


class CaptureSource:
    """A camera index or a video file, through cv2.VideoCapture."""

    def __init__(self, target, name: str, rate_hz: float | None):
        self.name = name
        previous = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # its backend warnings: our one line says it
        try:
            self._cap = cv2.VideoCapture(target)
        finally:
            cv2.utils.logging.setLogLevel(previous)
        if not self._cap.isOpened():
            raise InputError(f"--camera {name}: cannot open it as a camera or video")
        if isinstance(target, int):
            # a camera's driver queues frames; the newest only, or each fix would be a queue older
            self._cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self._pacer = _Pacer(rate_hz) if rate_hz else None

    def frames(self) -> Iterator[Frame]:
        index = 0
        try:
            while True:
                if self._pacer:
                    self._pacer.wait()
                ok, image = self._cap.read()
                t = time.monotonic()
                if not ok:
                    return
                yield Frame(_grey(image), t, index)
                index += 1
        finally:
            self._cap.release()


class FolderSource:
    def __init__(self, folder: Path, rate_hz: float):
        self.name = str(folder)
        self.paths = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise InputError(f"--camera {folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in the folder")
        self._pacer = _Pacer(rate_hz)

    def frames(self) -> Iterator[Frame]:
        for index, path in enumerate(self.paths):
            self._pacer.wait()
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            t = time.monotonic()
            if image is None:
                raise InputError(f"--camera {self.name}: {path.name} is not a readable image")
            yield Frame(image, t, index)


PoseProvider = Callable[[float], tuple[float, dict[int, Pose]]]   # now -> (when they held, id -> pose)


def circling(robot_ids, width_mm: float, height_mm: float, speed_mm_s: float = 40.0) -> PoseProvider:
    """Demo motion: robot k circles a spot of its own on a grid over the workpiece (radius up to 40 mm,
    less where 75 mm robots on neighbouring spots would touch)."""
    ids = sorted(robot_ids)
    cols = max(1, math.ceil(math.sqrt(len(ids))))
    rows = max(1, math.ceil(len(ids) / cols))
    radius = max(2.0, min(40.0, (min(width_mm / cols, height_mm / rows) - 80.0) / 2))
    t0 = time.monotonic()

    def poses(t_s: float) -> tuple[float, dict[int, Pose]]:
        out = {}
        for k, rid in enumerate(ids):
            cx = width_mm * (k % cols + 0.5) / cols
            cy = height_mm * (k // cols + 0.5) / rows
            a = (t_s - t0) * speed_mm_s / radius + k
            out[rid] = Pose(cx + radius * math.cos(a), cy + radius * math.sin(a), a + math.pi / 2)
        return t_s, out

    return poses


def pose_files(folder: Path) -> PoseProvider:
    """Poses written by virtual robots: DIR/robot-<id>.json = {"t_s", "x_mm", "y_mm", "heading_rad"}, t_s
    on time.monotonic() (one clock for every process of the machine). The frame is stamped with the
    oldest of them: the picture is as old as its oldest robot."""
    folder = Path(folder)

    def poses(t_s: float) -> tuple[float, dict[int, Pose]]:
        out, taken = {}, t_s
        for path in folder.glob("robot-*.json"):
            try:
                doc = json.loads(path.read_text())
                out[int(path.stem.split("-", 1)[1])] = Pose(float(doc["x_mm"]), float(doc["y_mm"]),
                                                            float(doc["heading_rad"]))
                taken = min(taken, float(doc["t_s"]))
            except (OSError, ValueError, KeyError):
                continue  # being replaced right now: the next frame has it
        return taken, out

    return poses


class SyntheticSource:
    def __init__(self, renderer, looks: dict[int, RobotLook], poses: PoseProvider, rate_hz: float,
                 max_frames: int | None = None, name: str = "synthetic"):
        self.name = name
        self.renderer = renderer
        self.looks = looks
        self.poses = poses
        self.max_frames = max_frames
        self._pacer = _Pacer(rate_hz)

    def frames(self) -> Iterator[Frame]:
        index = 0
        while self.max_frames is None or index < self.max_frames:
            self._pacer.wait()
            t, poses = self.poses(time.monotonic())
            truth = {rid: p for rid, p in poses.items() if rid in self.looks}
            image = self.renderer.render({rid: (self.looks[rid], p) for rid, p in truth.items()})
            yield Frame(image, t, index, truth)
            index += 1


def parse_synthetic(spec: str) -> dict:
    """synthetic[:k=v,...] -> options (checked)."""
    options = {"width": 500.0, "height": 500.0, "blur": 0.8, "noise": 4.0, "seed": 0, "poses": None,
               "size": (1280, 720)}
    _, _, rest = spec.partition(":")
    for item in filter(None, rest.split(",")):
        key, sep, value = item.partition("=")
        if not sep or key not in options:
            raise InputError(f"--camera {spec}: bad option {item!r} (keys: {', '.join(options)})")
        try:
            if key == "poses":
                options[key] = Path(value)
            elif key == "seed":
                options[key] = int(value)
            elif key == "size":
                w, h = value.lower().split("x")
                options[key] = (int(w), int(h))
            else:
                options[key] = float(value)
        except ValueError:
            raise InputError(f"--camera {spec}: {key}={value!r} is not a valid value") from None
    if options["width"] <= 0 or options["height"] <= 0 or min(options["size"]) < 64:
        raise InputError(f"--camera {spec}: workpiece and image sizes must be positive (image at least 64 px)")
    if options["poses"] is not None and not options["poses"].is_dir():
        raise InputError(f"--camera {spec}: poses folder {options['poses']} does not exist")
    return options


def open_source(spec: str, rate_hz: float, robot_ids, marker_of: dict[int, int], marker_size_mm: float,
                mount) -> tuple[object, object | None]:
    """The source named by --camera, and for a synthetic one its renderer (whose board the hub can
    calibrate from when no calibration file is given)."""
    text = spec.strip()
    if text == "synthetic" or text.startswith("synthetic:"):
        o = parse_synthetic(text)
        renderer = demo_renderer(o["width"], o["height"], o["size"], o["blur"], o["noise"], o["seed"])
        looks = {rid: RobotLook(marker_of[rid], marker_size_mm, mount=mount) for rid in robot_ids}
        poses = pose_files(o["poses"]) if o["poses"] else circling(robot_ids, o["width"], o["height"])
        return SyntheticSource(renderer, looks, poses, rate_hz, name=text), renderer
    if text.isdigit():
        return CaptureSource(int(text), text, None), None
    path = Path(text)
    if path.is_dir():
        return FolderSource(path, rate_hz), None
    if path.is_file():
        return CaptureSource(str(path), text, rate_hz), None
    raise InputError(f"--camera {spec}: unknown source (expected a camera index, a video file, a folder of "
                     "images, or synthetic[:key=value,...])")
