"""Markers from frame to frame: follow each from where it was, search only for the ones lost.

A full-frame detection on 1280 x 720 costs more than a 30 Hz camera's frame budget with 16 robots, and
detection in windows around each marker still costs a detector call per robot. Markers move a few pixels
per frame, so each is first followed: its corners predicted at constant velocity from the last two
frames, the edges refined from there (`refine_quads`, all markers in one pass, a wide first search), and
the result accepted only if its cells still read as its marker and its size is unchanged. A marker that
fails is looked for in a window around its prediction (when many fail at once, the whole frame is
searched instead: above `max_window_share` of the frame in windows, a window per marker costs more than
one detection of the frame). Markers still missing, and robots put down
later, are searched for in one tile of the frame per frame (a `tiles` grid of them, overlapping by
more than a marker, in turn), so a search costs a fraction of a full-frame detection per frame instead
of a spike: every frame while a marker has been missing for less than `recent_frames`, and over the
last frames of every `full_every` otherwise (one sweep of the tiles per period, to pick up robots put
down and those long gone). Only when no marker is known at all is the whole frame searched at once.
"""

from __future__ import annotations

import numpy as np

from .markers import Detector, expected_bits, markers_match, refine_quads, side_px, window_around


class Tracker:
    def __init__(self, detector: Detector, expected_ids, full_every: int = 30, tiles=(4, 3), recent_frames: int = 30,
                 window_grow: float = 1.6, window_margin_px: float = 12.0, max_window_share: float = 0.1,
                 follow: bool = True):
        self.detector = detector
        self.expected = sorted(set(int(i) for i in expected_ids))
        self.tiles = (max(1, int(tiles[0])), max(1, int(tiles[1])))
        self.full_every = max(int(full_every), self.tiles[0] * self.tiles[1])
        self.recent_frames = recent_frames
        self._seen: dict[int, int] = {}   # marker id -> the last frame it was found in
        self.window_grow = window_grow
        self.window_margin_px = window_margin_px
        self.max_window_share = max_window_share
        self.follow = follow
        self._bits = {i: expected_bits(detector.dictionary_name, i) for i in self.expected}
        self.last: dict[int, np.ndarray] = {}
        self._prev: dict[int, np.ndarray] = {}
        self._tile = 0
        self._side_px = 0.0          # the largest marker side seen, for the tiles' overlap
        self.frames = 0
        self.full_frames = 0
        self.tile_searches = 0
        self.window_searches = 0
        self.followed = 0

    def _predict(self, i: int) -> np.ndarray:
        last = self.last[i]
        return 2 * last - self._prev[i] if i in self._prev else last

    def _follow_and_window(self, gray: np.ndarray, known: list[int]) -> dict[int, np.ndarray]:
        found: dict[int, np.ndarray] = {}
        predicted = {i: self._predict(i) for i in known}
        if self.follow:
            quads, ok = refine_quads(gray.astype(np.float32), np.array([predicted[i] for i in known]),
                                     first_reach_cells=0.9)
            ok &= markers_match(gray, quads, np.array([self._bits[i] for i in known]))
            for i, quad, good in zip(known, quads, ok):
                if good and abs(side_px(quad) / side_px(self.last[i]) - 1) < 0.1:
                    found[i] = quad
            self.followed += len(found)
        lost = [i for i in known if i not in found]
        if lost:
            windows = [(window_around(predicted[i], self.window_grow, self.window_margin_px),
                        0.6 * side_px(self.last[i])) for i in lost]
            area = sum((x1 - x0) * (y1 - y0) for (x0, y0, x1, y1), _ in windows)
            if area > self.max_window_share * gray.shape[0] * gray.shape[1]:
                # many lost at once (a jolt, a slow frame): one full-frame search costs less than their
                # windows, each a detector call of its own
                self.full_frames += 1
                hits = self.detector.detect(gray)
            else:
                self.window_searches += len(lost)
                hits = self.detector.detect_windows(gray, windows)
            found.update({k: v for k, v in hits.items() if k in lost})
        return found

    def _search_tile(self, gray: np.ndarray) -> dict[int, np.ndarray]:
        h, w = gray.shape[:2]
        cols, rows = self.tiles
        col, row = self._tile % cols, self._tile // cols
        self._tile = (self._tile + 1) % (cols * rows)
        half = (int(np.ceil(1.5 * self._side_px)) + 8) // 2
        x0, x1 = max(0, int(col * w / cols) - half), min(w, int((col + 1) * w / cols) + half)
        y0, y1 = max(0, int(row * h / rows) - half), min(h, int((row + 1) * h / rows) + half)
        self.tile_searches += 1
        return self.detector.detect(np.ascontiguousarray(gray[y0:y1, x0:x1]), (x0, y0))

    def detect(self, gray: np.ndarray) -> dict[int, np.ndarray]:
        """{marker id: corners (px)} of the expected markers found in this frame."""
        self.frames += 1
        known = [i for i in self.expected if i in self.last]
        if not known:
            self.full_frames += 1
            found = {k: v for k, v in self.detector.detect(gray).items() if k in self._bits}
        else:
            found = self._follow_and_window(gray, known)
            n_tiles = self.tiles[0] * self.tiles[1]
            sweeping = self.frames % self.full_every >= self.full_every - n_tiles   # the end of each period
            recent = any(i not in found and self.frames - self._seen.get(i, -10 ** 9) <= self.recent_frames
                         for i in self.expected)
            if recent or sweeping:
                hits = self._search_tile(gray)
                found.update({k: v for k, v in hits.items() if k in self._bits and k not in found})
        for i in found:
            self._seen[i] = self.frames
        if found:
            self._side_px = max(self._side_px, max(side_px(c) for c in found.values()))
        self._prev = {i: self.last[i] for i in found if i in self.last}
        self.last = dict(found)
        return found
