"""Markers from frame to frame: look near where each was last seen, the whole frame only when needed.

A full-frame detection on 1280 x 720 costs about as much as the whole budget of a 30 Hz camera; the
markers move a few pixels per frame, so each is looked for in a window around its last corners
(`window_grow` times its size plus `window_margin_px`). The full frame is searched again when an
expected marker was not found, and every `full_every` frames regardless (to pick up robots put down).
"""

from __future__ import annotations

import numpy as np

from .markers import Detector, side_px, window_around


class Tracker:
    def __init__(self, detector: Detector, expected_ids, full_every: int = 30, window_grow: float = 1.6,
                 window_margin_px: float = 12.0):
        self.detector = detector
        self.expected = set(int(i) for i in expected_ids)
        self.full_every = max(1, int(full_every))
        self.window_grow = window_grow
        self.window_margin_px = window_margin_px
        self.last: dict[int, np.ndarray] = {}
        self.frames = 0
        self.full_frames = 0

    def detect(self, gray: np.ndarray) -> dict[int, np.ndarray]:
        """{marker id: corners (px)} of the expected markers found in this frame."""
        self.frames += 1
        known = [i for i in self.expected if i in self.last]
        found: dict[int, np.ndarray] = {}
        if known and len(known) == len(self.expected) and self.frames % self.full_every:
            windows = [(window_around(self.last[i], self.window_grow, self.window_margin_px),
                        0.6 * side_px(self.last[i])) for i in known]
            found = {k: v for k, v in self.detector.detect_windows(gray, windows).items() if k in self.expected}
        if len(found) < len(self.expected):
            self.full_frames += 1
            found = {k: v for k, v in self.detector.detect(gray).items() if k in self.expected}
        self.last = dict(found)
        return found
