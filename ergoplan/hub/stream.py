"""FIX messages to each robot's link, through the host transports (`socket://host:port`, serial ports).

One sender thread per robot holds its link and the newest fix only: the hub's loop never waits on a
robot. A fix older than the newest is never sent (it would be worse than none). The age is counted at
send time, from the frame's timestamp: `age_ms = send time - frame time` (the robot adds its own
configured radio latency). A link that fails is reopened at most once per `reconnect_s`; FIX has no
reply, and whatever the robot sends back is read and dropped so its buffers never fill.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

from ergofw import protocol as P

from ..link.transport import TransportError, make_transport
from .pose import Pose

MAX_AGE_MS = 0xFFFF


@dataclass
class LinkStats:
    sent: int = 0
    dropped: int = 0         # replaced by a newer fix before it could be sent
    failures: int = 0        # opens or writes that failed
    connected: bool = False
    last_error: str = ""
    ages_ms: deque = field(default_factory=lambda: deque(maxlen=4096))   # the newest sent fixes' ages


class RobotFeed(threading.Thread):
    def __init__(self, robot_id: int, address: str, open_timeout_s: float = 1.0, reconnect_s: float = 1.0,
                 baudrate: int = 115200):
        super().__init__(name=f"hub-feed-{robot_id}", daemon=True)
        self.robot_id = robot_id
        self.address = address
        self.open_timeout_s = open_timeout_s
        self.reconnect_s = reconnect_s
        self.baudrate = baudrate
        self.stats = LinkStats()
        self._cond = threading.Condition()
        self._pending: tuple[Pose, float] | None = None
        self._stopping = False
        self._transport = None
        self._next_open_s = 0.0

    def offer(self, pose: Pose, frame_t_s: float) -> None:
        with self._cond:
            if self._pending is not None:
                self.stats.dropped += 1
            self._pending = (pose, frame_t_s)
            self._cond.notify()

    def stop(self) -> None:
        with self._cond:
            self._stopping = True
            self._cond.notify()

    def _ensure_open(self) -> bool:
        if self._transport is not None:
            return True
        now = time.monotonic()
        if now < self._next_open_s:
            return False
        self._next_open_s = now + self.reconnect_s
        transport = make_transport(self.address, self.baudrate)
        try:
            transport.open(self.open_timeout_s)
        except TransportError as exc:
            self.stats.failures += 1
            self.stats.last_error = str(exc)
            return False
        self._transport = transport
        self.stats.connected = True
        return True

    def _close(self) -> None:
        transport, self._transport = self._transport, None
        self.stats.connected = False
        if transport is not None:
            transport.close()

    def run(self) -> None:
        try:
            while True:
                with self._cond:
                    while self._pending is None and not self._stopping:
                        self._cond.wait(0.5)
                    if self._stopping:
                        return
                    pose, frame_t_s = self._pending
                    self._pending = None
                if not self._ensure_open():
                    self.stats.dropped += 1
                    continue
                age_ms = int(round((time.monotonic() - frame_t_s) * 1000.0))
                frame = P.encode_frame(P.FIX, P.encode_fix(pose.x_mm, pose.y_mm, pose.heading_rad,
                                                           min(max(age_ms, 0), MAX_AGE_MS)))
                try:
                    self._transport.write(frame)
                    self._transport.read(4096, 0.0)
                except TransportError as exc:
                    self.stats.failures += 1
                    self.stats.last_error = str(exc)
                    self._close()
                    continue
                self.stats.sent += 1
                self.stats.ages_ms.append(age_ms)
        finally:
            self._close()


class FixStreamer:
    """A RobotFeed per robot: `send(robot id, pose, frame time)`; `close()` stops them (bounded)."""

    def __init__(self, addresses: dict[int, str], **options):
        self.feeds = {rid: RobotFeed(rid, address, **options) for rid, address in addresses.items()}
        for feed in self.feeds.values():
            feed.start()

    def send(self, robot_id: int, pose: Pose, frame_t_s: float) -> None:
        self.feeds[robot_id].offer(pose, frame_t_s)

    def close(self, timeout_s: float = 3.0) -> None:
        for feed in self.feeds.values():
            feed.stop()
        deadline = time.monotonic() + timeout_s
        for feed in self.feeds.values():
            feed.join(max(0.0, deadline - time.monotonic()))
