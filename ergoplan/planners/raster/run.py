"""One robot's executed run: the moves of its band (tool-off paths and rows) turned into steps, each
holding one wheel command, every move starting and ending at rest.

Along a row the robot deposits dimples at the constant rate, so to lay a target areal density
rho = lam q on a strip of width s it needs lam q s dimples per mm, i.e. the speed

    v(u) = min(v_max, rate / (lam q(u) s))        (exact speed modulation)

and wherever the robot must go slower than v (accelerating, braking before a dense patch, at v_max
over a sparse one) the tool is gated by error diffusion so the dimples per mm still equal lam q s."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..base import PlanningProblem
from .profile import drive, first_step_bounds
from .rows import Frame, Segment


@dataclass(frozen=True)
class Move:
    """A step of a band's plan: 'path' (tool off, a polyline of centres) or 'row' (a segment, swept
    forward along u or back)."""

    kind: str
    points: list | None = None
    segment: Segment | None = None
    forward: bool = True


class Run:
    """Accumulates one robot's steps: centre poses, wheel commands, tool flags; and, for rebalancing the
    bands, the time per row (its segments and the moves leading to them) and the time to reach the
    first segment."""

    def __init__(self, pose: np.ndarray, problem: PlanningProblem):
        self.poses = [tuple(float(v) for v in pose)]
        self.wheels: list[tuple[float, float]] = []
        self.tool: list[bool] = []
        self.row_s: dict[int, float] = {}
        self.approach_s = 0.0
        self.robot = problem.robot
        self.dt = problem.timestep_s
        self.rate = problem.rate_hz
        self.A = problem.robot.max_accel_mm_s2 * problem.timestep_s * (1 - 1e-9)   # float headroom
        self.vmax = problem.robot.max_wheel_speed_mm_s
        self.half_b = problem.robot.wheel_base_mm / 2

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.poses[-1]

    @property
    def last_wheels(self) -> tuple[float, float]:
        return self.wheels[-1] if self.wheels else (0.0, 0.0)

    @property
    def time_s(self) -> float:
        return len(self.wheels) * self.dt

    def rotate_to(self, heading: float) -> None:
        """Turn in place to `heading`, tool off."""
        delta = math.remainder(heading - self.pose[2], 2 * math.pi)
        if abs(delta) < 1e-9:
            return
        sign = 1.0 if delta > 0 else -1.0
        d = (-sign * self.half_b, sign * self.half_b)
        lo, hi = first_step_bounds(self.last_wheels, d, self.A)
        speeds = drive(abs(delta), self.vmax / self.half_b, self.A / self.half_b, self.dt, lo, hi)
        x, y, th0 = self.pose
        turned = 0.0
        for w in speeds:
            turned += w * self.dt
            self.wheels.append((-sign * w * self.half_b, sign * w * self.half_b))
            self.tool.append(False)
            self.poses.append((x, y, th0 + sign * turned))
        self.poses[-1] = (x, y, th0 + delta)

    def straight(self, length: float, env: list | None = None, h: float = 1.0) -> list[float]:
        """Drive `length` ahead, tool off, under the speed cap `env` (sampled every h); the step speeds."""
        lo, hi = first_step_bounds(self.last_wheels, (1.0, 1.0), self.A)
        speeds = drive(length, self.vmax, self.A, self.dt, lo, hi, env, h)
        x0, y0, th = self.pose
        c, s = math.cos(th), math.sin(th)
        travelled = 0.0
        for v in speeds:
            travelled += v * self.dt
            self.wheels.append((v, v))
            self.tool.append(False)
            self.poses.append((x0 + c * travelled, y0 + s * travelled, th))
        return speeds

    def go_to(self, centre: np.ndarray) -> None:
        """Turn towards `centre` and drive there."""
        dx, dy = float(centre[0]) - self.pose[0], float(centre[1]) - self.pose[1]
        length = math.hypot(dx, dy)
        if length < 1e-9:
            return
        self.rotate_to(math.atan2(dy, dx))
        self.straight(length)
        self.poses[-1] = (float(centre[0]), float(centre[1]), self.pose[2])

    def dimple_counts(self, k0: int, n: int) -> np.ndarray:
        """Dimples the fixed-phase clock fires on steps k0 .. k0 + n - 1."""
        k = np.arange(k0, k0 + n + 1)
        edges = np.ceil(k * self.dt * self.rate - 1e-9)
        return np.diff(edges)


def execute(moves: list[Move], start_pose: np.ndarray, problem: PlanningProblem, frame: Frame, lam: float,
            s: float, brake_fraction: float) -> Run:
    """Run the moves from `start_pose` at density scale lam on rows s apart."""
    run = Run(start_pose, problem)
    mark = 0
    for move in moves:
        if move.kind == "path":
            for point in move.points[1:]:
                run.go_to(point)
        else:
            if not run.row_s and run.approach_s == 0.0:
                run.approach_s, mark = run.time_s, len(run.wheels)
            drive_row(run, move.segment, move.forward, frame, lam, s, brake_fraction)
            row = move.segment.row
            run.row_s[row] = run.row_s.get(row, 0.0) + (len(run.wheels) - mark) * run.dt
            mark = len(run.wheels)
    return run


def drive_row(run: Run, g: Segment, forward: bool, frame: Frame, lam: float, s: float,
              brake_fraction: float) -> None:
    """Sweep a segment at the modulated speed (braking ahead of dense patches with `brake_fraction` of
    the acceleration), the tool gated by error diffusion to lay lam q s dimples per mm."""
    run.rotate_to(frame.heading(forward))
    q = g.q if forward else g.q[::-1]
    h = g.length / (len(g.u) - 1)
    wanted_per_mm = lam * s * q                     # dimples per mm of row
    with np.errstate(divide="ignore"):
        v_des = np.where(wanted_per_mm > 0, run.rate / np.maximum(wanted_per_mm, 1e-300), np.inf)
    v_des = np.minimum(v_des, run.vmax)
    # backward envelope: w(m)^2 = min_{m' >= m} v_des(m')^2 + 2 a_eff h (m' - m)
    a_eff = brake_fraction * run.robot.max_accel_mm_s2
    m = np.arange(len(v_des))
    z = v_des ** 2 + 2 * a_eff * h * m
    env = np.sqrt(np.maximum(np.minimum.accumulate(z[::-1])[::-1] - 2 * a_eff * h * m, 0.0))
    k0 = len(run.wheels)
    speeds = run.straight(g.length, env.tolist(), h)
    if not speeds:
        return
    # dimples wanted per step: integral of wanted_per_mm over the step's travel (trapezoid cumulative)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (wanted_per_mm[1:] + wanted_per_mm[:-1]) * h)])
    xi = np.concatenate([[0.0], np.cumsum(np.array(speeds) * run.dt)])
    wanted = np.diff(np.interp(xi, m * h, cum))
    counts = run.dimple_counts(k0, len(speeds))
    acc = 0.0
    for i, (want, n) in enumerate(zip(wanted.tolist(), counts.tolist())):
        acc += want
        on = True
        if n > 0:
            on = acc >= 0.5 * n
            if on:
                acc -= n
        run.tool[k0 + i] = on
