"""The hub's loop: each frame -> detect -> locate -> one FIX per robot seen, with running statistics.

`Hub.process(frame)` does one frame and returns the poses it found; `run` drives it from a source
until the source ends, `duration_s` passes or `stop()` is called, reporting every `report_every_s`.
Latency is measured from the frame's timestamp to the moment its fixes were handed to the senders
(`locate_ms`), and to the moment they left (`age_ms`, from the senders). A camera's frame reaches the
host some time after its exposure; `capture_latency_ms` (measured once, e.g. by filming a running
millisecond clock) moves the timestamp back by that much.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import InputError
from .calibration import Calibration
from .pose import MarkerMount, Pose, robot_pose
from .sources import Frame
from .stream import FixStreamer
from .track import Tracker


@dataclass(frozen=True)
class Summary:
    frames: int
    seconds: float
    rate_hz: float
    detection_rate: dict[int, float]      # robot id -> share of frames it was found in
    detect_ms_median: float
    detect_ms_p95: float
    locate_ms_median: float               # frame time -> fixes handed to the senders
    age_ms_median: float | None           # frame time -> fix sent (the age the robot receives)
    age_ms_p95: float | None
    sent: dict[int, int]
    link_failures: dict[int, int]
    full_frames: int
    links_up: int = 0
    truth_error_mm: tuple[float, float] | None = None    # synthetic frames: (median, max) against the drawn poses

    def to_json(self) -> dict:
        def r(v):
            return None if v is None else round(float(v), 2)

        return {"frames": self.frames, "seconds": r(self.seconds), "rate_hz": r(self.rate_hz),
                "detection_rate": {str(k): round(v, 4) for k, v in self.detection_rate.items()},
                "detect_ms": {"median": r(self.detect_ms_median), "p95": r(self.detect_ms_p95)},
                "locate_ms_median": r(self.locate_ms_median),
                "age_ms": {"median": r(self.age_ms_median), "p95": r(self.age_ms_p95)},
                "fixes_sent": {str(k): v for k, v in self.sent.items()},
                "link_failures": {str(k): v for k, v in self.link_failures.items()},
                "full_frame_detections": self.full_frames, "links_up": self.links_up,
                "truth_error_mm": None if self.truth_error_mm is None else
                {"median": round(self.truth_error_mm[0], 4), "max": round(self.truth_error_mm[1], 4)}}


class Hub:
    def __init__(self, calibration: Calibration, tracker: Tracker, marker_of: dict[int, int],
                 mount: MarkerMount = MarkerMount(), streamer: FixStreamer | None = None,
                 capture_latency_ms: float = 0.0):
        self.calibration = calibration
        self.capture_latency_s = capture_latency_ms / 1000.0
        self.tracker = tracker
        self.marker_of = dict(marker_of)
        self.robot_of = {m: rid for rid, m in self.marker_of.items()}
        self.mount = mount
        self.streamer = streamer
        self.frames = 0
        self.found = {rid: 0 for rid in self.marker_of}
        self.detect_ms: deque = deque(maxlen=4096)
        self.locate_ms: deque = deque(maxlen=4096)
        self.truth_error_mm: deque = deque(maxlen=4096)
        self._t_first = None
        self._t_last = None
        self._stop = threading.Event()

    def process(self, frame: Frame) -> dict[int, Pose]:
        t0 = time.monotonic()
        if self.frames == 0:
            h, w = frame.image.shape[:2]
            if (w, h) != tuple(self.calibration.image_size):
                raise InputError(f"the camera gives {w} x {h} frames, the calibration is for "
                                 f"{self.calibration.image_size[0]} x {self.calibration.image_size[1]}: "
                                 "calibrate at this size")
        corners = self.tracker.detect(frame.image)
        poses = {}
        for marker_id, c in corners.items():
            rid = self.robot_of.get(marker_id)
            if rid is not None:
                poses[rid] = robot_pose(c, self.calibration, self.mount)
        taken_s = frame.t_s - self.capture_latency_s   # the exposure, before the frame reached us
        if self.streamer is not None:
            for rid, pose in poses.items():
                self.streamer.send(rid, pose, taken_s)
        t1 = time.monotonic()
        self.frames += 1
        for rid, pose in poses.items():
            self.found[rid] += 1
            true = frame.truth.get(rid)
            if true is not None:
                self.truth_error_mm.append(float(np.hypot(pose.x_mm - true.x_mm, pose.y_mm - true.y_mm)))
        self.detect_ms.append((t1 - t0) * 1000.0)
        self.locate_ms.append((t1 - taken_s) * 1000.0)
        self._t_first = self._t_first if self._t_first is not None else t0
        self._t_last = t1
        return poses

    def stop(self) -> None:
        self._stop.set()

    def run(self, source, duration_s: float | None = None, report: Callable[["Summary"], None] | None = None,
            report_every_s: float = 1.0) -> "Summary":
        t_end = None if duration_s is None else time.monotonic() + duration_s
        next_report = time.monotonic() + report_every_s
        for frame in source.frames():
            self.process(frame)
            now = time.monotonic()
            if report is not None and now >= next_report:
                report(self.summary())
                next_report = now + report_every_s
            if self._stop.is_set() or (t_end is not None and now >= t_end):
                break
        return self.summary()

    def summary(self) -> Summary:
        seconds = 0.0 if self._t_first is None else self._t_last - self._t_first
        n = max(1, self.frames)
        feeds = self.streamer.feeds if self.streamer is not None else {}
        ages = [a for f in feeds.values() for a in f.stats.ages_ms]

        def pct(values, q):
            return float(np.percentile(values, q)) if len(values) else float("nan")

        return Summary(self.frames, seconds, (self.frames - 1) / seconds if seconds > 0 else 0.0,
                       {rid: c / n for rid, c in self.found.items()},
                       pct(self.detect_ms, 50), pct(self.detect_ms, 95), pct(self.locate_ms, 50),
                       pct(ages, 50) if ages else None, pct(ages, 95) if ages else None,
                       {rid: f.stats.sent for rid, f in feeds.items()},
                       {rid: f.stats.failures for rid, f in feeds.items()}, self.tracker.full_frames,
                       sum(f.stats.connected for f in feeds.values()),
                       (pct(self.truth_error_mm, 50), float(max(self.truth_error_mm))) if self.truth_error_mm else None)
