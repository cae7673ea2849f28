"""The continuous path of a robot, and a certified minimum of a distance along it.

A plan's path between two records is the arc of the command held from the first record: from pose
(x, y, theta) with speed v and turn rate w for tau seconds,

    theta(tau) = theta + w tau,   (x, y)(tau) = (x, y) + v tau sinc(w tau / 2) (cos, sin)(theta + w tau / 2)

(exact for any w, sinc(a) = sin(a)/a). The tool point sits at its fixed offset in the robot frame and
moves at the constant speed sqrt((v - w oy)^2 + (w ox)^2). A logged (as-built) path has no commands, so
it is taken straight from pose to pose with the heading interpolated linearly.

`path_minimum` finds the minimum of a 1-Lipschitz function (a signed distance) along many pieces of
motion without sampling blindly: on an interval of length L travelled at speed s with end values fa, fb,
the function cannot dip below (fa + fb - s L) / 2, so only intervals whose bound could still matter are
bisected. The answer is a real sample within `tol_mm` of the true minimum, and every piece whose
sampled minimum stays above the threshold is certified to stay above threshold - tol_mm everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

DEFAULT_TOL_MM = 1e-3


@dataclass(frozen=True)
class Motion:
    """One robot's path as pieces: piece i starts at t_s[i] from pose[i] and lasts duration_s[i]."""

    robot_id: int
    t_s: np.ndarray           # (M,)
    duration_s: np.ndarray    # (M,)
    pose: np.ndarray          # (M, 3) robot centre x_mm, y_mm, heading_rad
    speed_mm_s: np.ndarray    # (M,) held command (arc mode) or chord speed (line mode)
    turn_rad_s: np.ndarray    # (M,)
    tool_on: np.ndarray       # (M,) bool
    tool_offset_mm: tuple[float, float] = (0.0, 0.0)
    mode: str = "arc"         # "arc": held command; "line": straight to the next pose

    @classmethod
    def from_records(cls, robot_id: int, records: np.ndarray, step_ms: int, tool_offset_mm) -> "Motion":
        """A plan's records: each command held until the next record, the last one for one step."""
        t_ms = records["t_ms"].astype(np.int64)
        dur_ms = np.append(np.diff(t_ms), step_ms).astype(float) if len(t_ms) else np.zeros(0)
        pose = np.stack([records["x_mm"], records["y_mm"], records["heading_rad"]], 1).astype(np.float64)
        return cls(robot_id, t_ms / 1000.0, dur_ms / 1000.0, pose, records["speed_mm_s"].astype(np.float64),
                   records["turn_rad_s"].astype(np.float64), (records["flags"] & 1) != 0,
                   tuple(map(float, tool_offset_mm)))

    @classmethod
    def from_log(cls, robot_id: int, t_s: np.ndarray, pose: np.ndarray, tool_offset_mm) -> "Motion":
        """Logged poses joined by straight pieces (the last pose holds for no time)."""
        t_s = np.asarray(t_s, float)
        pose = np.asarray(pose, float).copy()
        if len(pose):
            pose[:, 2] = np.unwrap(pose[:, 2])
        dur = np.append(np.diff(t_s), 0.0) if len(t_s) else np.zeros(0)
        chord = np.zeros(len(t_s))
        turn = np.zeros(len(t_s))
        if len(t_s) > 1:
            step = np.hypot(*(pose[1:, :2] - pose[:-1, :2]).T)
            safe_dt = np.where(dur[:-1] > 0, dur[:-1], np.inf)
            chord[:-1] = step / safe_dt
            turn[:-1] = np.diff(pose[:, 2]) / safe_dt
        return cls(robot_id, t_s, dur, pose, chord, turn, np.ones(len(t_s), bool),
                   tuple(map(float, tool_offset_mm)), "line")

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def end_s(self) -> float:
        return float(self.t_s[-1] + self.duration_s[-1]) if len(self.t_s) else 0.0

    def pose_at(self, idx: np.ndarray, tau_s: np.ndarray) -> np.ndarray:
        """Centre pose (n, 3) tau_s into piece idx (tau clamped to the piece)."""
        idx = np.asarray(idx, dtype=np.int64)
        tau = np.clip(np.asarray(tau_s, float), 0.0, self.duration_s[idx])
        p = self.pose[idx]
        if self.mode == "line":
            nxt = self.pose[np.minimum(idx + 1, len(self.pose) - 1)]
            frac = np.where(self.duration_s[idx] > 0, tau / np.where(self.duration_s[idx] > 0,
                                                                     self.duration_s[idx], 1.0), 0.0)
            return p + (nxt - p) * frac[:, None]
        v, w = self.speed_mm_s[idx], self.turn_rad_s[idx]
        half = 0.5 * w * tau
        chord = v * tau * np.sinc(half / np.pi)
        mid = p[:, 2] + half
        return np.stack([p[:, 0] + chord * np.cos(mid), p[:, 1] + chord * np.sin(mid), p[:, 2] + 2 * half], 1)

    def centre_at(self, idx, tau_s) -> np.ndarray:
        return self.pose_at(idx, tau_s)[:, :2]

    def tool_at(self, idx, tau_s) -> np.ndarray:
        pose = self.pose_at(idx, tau_s)
        ox, oy = self.tool_offset_mm
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        return np.stack([pose[:, 0] + c * ox - s * oy, pose[:, 1] + s * ox + c * oy], 1)

    def centre_speed(self) -> np.ndarray:
        """Upper bound of the centre's speed on each piece (mm/s)."""
        return np.abs(self.speed_mm_s)

    def tool_speed(self) -> np.ndarray:
        """Upper bound of the tool point's speed on each piece (mm/s)."""
        ox, oy = self.tool_offset_mm
        v, w = self.speed_mm_s, self.turn_rad_s
        if self.mode == "line":
            return np.abs(v) + np.abs(w) * float(np.hypot(ox, oy))
        return np.hypot(v - w * oy, w * ox)

    def index_at(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Piece in force at absolute times t_s and the time into it (before the start: piece 0 at 0;
        after the end: the last piece at its end, i.e. the robot has stopped)."""
        t = np.asarray(t_s, float)
        idx = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, len(self.t_s) - 1)
        tau = np.clip(t - self.t_s[idx], 0.0, self.duration_s[idx])
        return idx, tau

    def sample(self, spacing_s: float, point: str = "tool") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points along the whole path at about `spacing_s` (each piece split evenly, both ends kept):
        (t_s, xy, tool_on) for pictures and sampled figures."""
        if len(self) == 0:
            return np.zeros(0), np.zeros((0, 2)), np.zeros(0, bool)
        n = np.maximum(1, np.ceil(self.duration_s / spacing_s).astype(int))
        idx = np.repeat(np.arange(len(self)), n)
        start = np.cumsum(n) - n
        frac = (np.arange(len(idx)) - np.repeat(start, n)) / np.repeat(n, n)
        tau = frac * self.duration_s[idx]
        idx = np.append(idx, len(self) - 1)
        tau = np.append(tau, self.duration_s[-1])
        xy = self.tool_at(idx, tau) if point == "tool" else self.centre_at(idx, tau)
        return self.t_s[idx] + tau, xy, self.tool_on[idx]

    def midpoints(self, per_piece: int, only_tool_on: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Tool points at the midpoints of `per_piece` equal sub-intervals of every piece, with their time
        weights (s): the midpoint rule for time averages along the exact path."""
        keep = np.flatnonzero(self.tool_on if only_tool_on else np.ones(len(self), bool))
        keep = keep[self.duration_s[keep] > 0]
        idx = np.repeat(keep, per_piece)
        frac = (np.tile(np.arange(per_piece), len(keep)) + 0.5) / per_piece
        tau = frac * self.duration_s[idx]
        return self.tool_at(idx, tau), self.duration_s[idx] / per_piece


@dataclass(frozen=True)
class PathMinimum:
    """Result of `path_minimum`: the worst sample and, per piece, its sampled minimum and where."""

    value: float
    piece: int
    tau_s: float
    piece_min: np.ndarray
    piece_tau_s: np.ndarray
    rounds: int


def path_minimum(value: Callable[[np.ndarray, np.ndarray], np.ndarray], rate: np.ndarray,
                 duration_s: np.ndarray, threshold: float, tol: float = DEFAULT_TOL_MM,
                 max_rounds: int = 60) -> PathMinimum:
    """Minimum of value(piece, tau) over tau in [0, duration_s[piece]] for every piece, where value changes
    at most `rate[piece]` per second (a 1-Lipschitz distance of a point moving at that speed).

    Bisects only intervals whose lower bound could lower the global minimum by more than `tol`, or could
    put a piece that looks safe below `threshold`."""
    n = len(duration_s)
    if n == 0:
        return PathMinimum(np.inf, -1, 0.0, np.zeros(0), np.zeros(0), 0)
    duration_s = np.asarray(duration_s, float)
    rate = np.asarray(rate, float)
    pieces = np.arange(n)
    fa = value(pieces, np.zeros(n))
    fb = value(pieces, duration_s)
    piece_min = np.minimum(fa, fb)
    piece_tau = np.where(fa <= fb, 0.0, duration_s)
    idx, a, b = pieces, np.zeros(n), duration_s.copy()
    rounds = 0
    while len(idx) and rounds < max_rounds:
        best = float(piece_min.min())
        lower = 0.5 * (fa + fb - rate[idx] * (b - a))
        keep = (lower < best - tol) | ((lower < threshold - tol) & (piece_min[idx] >= threshold))
        if not keep.any():
            break
        idx, a, b, fa, fb = idx[keep], a[keep], b[keep], fa[keep], fb[keep]
        m = 0.5 * (a + b)
        fm = value(idx, m)
        order = np.lexsort((fm, idx))
        first = order[np.r_[True, idx[order][1:] != idx[order][:-1]]]
        better = fm[first] < piece_min[idx[first]]
        piece_min[idx[first][better]] = fm[first][better]
        piece_tau[idx[first][better]] = m[first][better]
        idx = np.concatenate([idx, idx])
        a, b = np.concatenate([a, m]), np.concatenate([m, b])
        fa, fb = np.concatenate([fa, fm]), np.concatenate([fm, fb])
        rounds += 1
    worst = int(np.argmin(piece_min))
    return PathMinimum(float(piece_min[worst]), worst, float(piece_tau[worst]), piece_min, piece_tau, rounds)
