"""Markers from frame to frame: follow each from where it was, search only for the ones lost.

A full-frame detection on 1280 x 720 costs about a 30 Hz camera's whole frame budget, and detection in
windows around each marker still costs a detector call per robot. Markers move a few pixels per frame,
so each is first followed: its corners predicted at constant velocity from the last two frames, the
edges refined from there (`refine_quads`, all markers in one pass, a wide first search), and the result
accepted only if its cells still read as its marker and its size is unchanged. A marker that fails is
looked for in a window around its prediction; one still missing, in the whole frame (at most every
`retry_every` frames, so a robot taken off the table does not cost a full search per frame). The whole
frame is also searched every `full_every` frames regardless, to pick up robots put down.
"""

from __future__ import annotations

import numpy as np

from .markers import Detector, expected_bits, markers_match, refine_quads, side_px, window_around


class Tracker:
    def __init__(self, detector: Detector, expected_ids, full_every: int = 30, retry_every: int = 3,
                 window_grow: float = 1.6, window_margin_px: float = 12.0, follow: bool = True):
        self.detector = detector
        self.expected = sorted(set(int(i) for i in expected_ids))
        self.full_every = max(1, int(full_every))
        self.retry_every = max(1, int(retry_every))
        self.window_grow = window_grow
        self.window_margin_px = window_margin_px
        self.follow = follow
        self._bits = {i: expected_bits(detector.dictionary_name, i) for i in self.expected}
        self.last: dict[int, np.ndarray] = {}
        self._prev: dict[int, np.ndarray] = {}
        self.frames = 0
        self.full_frames = 0
        self.window_searches = 0
        self.followed = 0
        self._last_full = -10 ** 9

    def _predict(self, i: int) -> np.ndarray:
        last = self.last[i]
        return 2 * last - self._prev[i] if i in self._prev else last

    def detect(self, gray: np.ndarray) -> dict[int, np.ndarray]:
        """{marker id: corners (px)} of the expected markers found in this frame."""
        self.frames += 1
        found: dict[int, np.ndarray] = {}
        known = [i for i in self.expected if i in self.last]
        periodic = self.frames % self.full_every == 0
        if known and not periodic:
            predicted = {i: self._predict(i) for i in known}
            if self.follow:
                image = gray.astype(np.float32)
                quads, ok = refine_quads(image, np.array([predicted[i] for i in known]), first_reach_cells=0.9)
                ok &= markers_match(gray, quads, np.array([self._bits[i] for i in known]))
                for i, quad, good in zip(known, quads, ok):
                    if good and abs(side_px(quad) / side_px(self.last[i]) - 1) < 0.1:
                        found[i] = quad
                self.followed += len(found)
            lost = [i for i in known if i not in found]
            if lost:
                self.window_searches += len(lost)
                windows = [(window_around(predicted[i], self.window_grow, self.window_margin_px),
                            0.6 * side_px(self.last[i])) for i in lost]
                hits = self.detector.detect_windows(gray, windows)
                found.update({k: v for k, v in hits.items() if k in lost})
        missing = len(found) < len(self.expected)
        if periodic or not known or (missing and self.frames - self._last_full >= self.retry_every):
            self.full_frames += 1
            self._last_full = self.frames
            full = {k: v for k, v in self.detector.detect(gray).items() if k in self._bits}
            full.update(found)   # followed corners are as good, and already in hand
            found = full
        self._prev = {i: self.last[i] for i in found if i in self.last}
        self.last = dict(found)
        return found
