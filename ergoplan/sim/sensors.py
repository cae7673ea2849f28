"""The overhead camera: frames at a fixed rate, each robot's centre pose with noise, delivered late.

One camera sees every robot in the same frame. A frame taken at t_c measures the true pose at t_c
plus Gaussian noise and reaches the robot as a FIX at t_c + latency (+- uniform jitter), with age 0:
the host does not know how old its picture is, the firmware compensates its configured
`loc_latency_ms` (set to the nominal latency) by predicting the fix forward through its command history.
"""

from __future__ import annotations

import heapq

import numpy as np


class Camera:
    def __init__(self, rate_hz: float, latency_ms: float, jitter_ms: float, noise_mm: float,
                 heading_noise_rad: float, rng: np.random.Generator):
        self.period_ms = 1000.0 / rate_hz
        self.latency_ms = latency_ms
        self.jitter_ms = jitter_ms
        self.noise_mm = noise_mm
        self.heading_noise_rad = heading_noise_rad
        self.rng = rng
        self.next_frame_ms = 0.0
        self.frames = 0
        self._queue: list[tuple[int, int, int, float, float, float]] = []   # (deliver_ms, seq, robot, x, y, th)
        self._seq = 0

    def capture(self, now_ms: int, bodies) -> None:
        """Take every frame due by now_ms (frame times fall on the physics grid they land in)."""
        while self.next_frame_ms <= now_ms:
            self.frames += 1
            self.next_frame_ms += self.period_ms
            for index, body in enumerate(bodies):
                x, y, th = body.x, body.y, body.th
                if self.noise_mm:
                    x += self.noise_mm * self.rng.standard_normal()
                    y += self.noise_mm * self.rng.standard_normal()
                if self.heading_noise_rad:
                    th += self.heading_noise_rad * self.rng.standard_normal()
                delay = self.latency_ms
                if self.jitter_ms:
                    delay += self.jitter_ms * (2.0 * self.rng.random() - 1.0)
                deliver = now_ms + max(0, int(round(delay)))
                heapq.heappush(self._queue, (deliver, self._seq, index, x, y, th))
                self._seq += 1

    def due(self, now_ms: int):
        """Fixes that have arrived by now_ms, in arrival order: (deliver_ms, robot index, x, y, th)."""
        out = []
        while self._queue and self._queue[0][0] <= now_ms:
            deliver, _, index, x, y, th = heapq.heappop(self._queue)
            out.append((deliver, index, x, y, th))
        return out
