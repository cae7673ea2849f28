"""Drive one robot through its ordered dimples, each at a firing instant n / rate_hz.

Timing: dimple k is given the instant index n_k (n_k - n_{k-1} >= 1 whole firing periods). The
reference is a C^2 cubic spline through the start tool point (at rest, after turning in place to face
the way the spline leaves) and the dimples at their instants, at rest at the end. A hop gets another
period wherever the spline asks for more than `speed_share` of the wheel speed limit or `accel_share`
of the acceleration limit (sampled at a quarter step, accelerations over a step); repeated until every
hop passes or `max_rounds` is reached.

Tracking: the wheel commands on the plan's step grid come from a unicycle tracking law on the exact
arcs (v = v_d cos e3 + k1 e1, w = w_d + k2 v_d e2 + k3 sin e3, Kanayama et al. 1990, with the
reference's chord speed and heading change over the step as v_d, w_d), clipped to the acceleration
and speed limits; after the last dimple the robot brakes to rest. The tool is on for the steps that
hold a dimple's instant, so dimples fall where the tool is at those instants (base.make_trajectory).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from ..base import PlanningProblem, RobotTrajectory, brake_step, make_trajectory, step_pose, tool_point

GAINS = (2.5, 0.004, 3.0)     # k1 1/s, k2 1/mm^2, k3 1/s


@dataclass(frozen=True)
class Drive:
    trajectory: RobotTrajectory
    instants: np.ndarray       # (n,) instant index of each dimple that fits
    placed: int                # dimples that fit in the duration
    dropped: int               # dimples that did not fit
    error_mm: np.ndarray       # (placed,) distance of each fired dimple from its target


def turn_steps(dtheta: float, problem: PlanningProblem) -> np.ndarray:
    """Wheel speeds (n, 2) turning in place by dtheta: a triangular speed profile at the accel limit."""
    dt, b = problem.timestep_s, problem.robot.wheel_base_mm
    a_dt = 0.9 * problem.robot.max_accel_mm_s2 * dt
    vmax = 0.9 * problem.robot.max_wheel_speed_mm_s
    if abs(dtheta) < 1e-9:
        return np.zeros((0, 2))
    n = 1
    while True:
        profile = np.minimum(np.minimum(np.arange(1, n + 1), np.arange(n, 0, -1)) * a_dt, vmax)
        if 2.0 * profile.sum() * dt / b >= abs(dtheta):
            break
        n += 1
    profile *= abs(dtheta) * b / (2.0 * profile.sum() * dt)
    s = math.copysign(1.0, dtheta)
    return np.column_stack([-s * profile, s * profile])


def hop_limits(spline: CubicSpline, times: np.ndarray, problem: PlanningProblem, per_step: int = 4
               ) -> tuple[np.ndarray, np.ndarray]:
    """Largest wheel speed and wheel acceleration (over a plan step) the spline asks for on each hop
    [times[k], times[k + 1]], sampled at `per_step` points per plan step."""
    dt, b = problem.timestep_s, problem.robot.wheel_base_mm
    h = dt / per_step
    t = np.arange(times[0] - dt, times[-1] + h, h)
    d1, d2 = spline(t, 1), spline(t, 2)
    v = np.hypot(d1[:, 0], d1[:, 1])
    w = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(v * v, 1e-9)
    wheels = np.column_stack([v - 0.5 * b * w, v + 0.5 * b * w])
    speed = np.abs(wheels).max(1)
    accel = np.zeros(len(t))
    accel[per_step:] = np.abs(wheels[per_step:] - wheels[:-per_step]).max(1) / dt
    cuts = np.searchsorted(t, times[:-1], side="left")
    return np.maximum.reduceat(speed, cuts), np.maximum.reduceat(accel, cuts)


def hop_times(start_xy: np.ndarray, points_mm: np.ndarray, t_ready_s: float, problem: PlanningProblem,
              speed_share: float = 0.9, accel_share: float = 0.85, max_rounds: int = 60
              ) -> tuple[np.ndarray, CubicSpline]:
    """Instant indices (n,) of the dimples and the reference spline through them."""
    T = 1.0 / problem.rate_hz
    knots = np.vstack([start_xy, points_mm])
    hop = np.hypot(*np.diff(knots, axis=0).T)
    gaps = np.maximum(1, np.ceil(hop / (0.5 * speed_share * problem.robot.max_wheel_speed_mm_s * T))).astype(int)
    first = int(math.ceil(t_ready_s / T - 1e-9))
    vmax, amax = problem.robot.max_wheel_speed_mm_s, problem.robot.max_accel_mm_s2
    for _ in range(max_rounds):
        times = np.concatenate([[t_ready_s], (first + np.cumsum(gaps)) * T])
        spline = CubicSpline(times, knots, bc_type=((1, np.zeros(2)), (1, np.zeros(2))))
        speed, accel = hop_limits(spline, times, problem)
        bad = (speed > speed_share * vmax) | (accel > accel_share * amax)
        if not bad.any():
            break
        gaps = gaps + bad
    return first + np.cumsum(gaps), spline


def drive_robot(problem: PlanningProblem, robot_index: int, points_mm: np.ndarray) -> Drive:
    """The robot's records through its ordered dimples (n, 2), within the job's duration."""
    p = problem
    dt, rate, b = p.timestep_s, p.rate_hz, p.robot.wheel_base_mm
    steps = p.steps
    T = 1.0 / rate
    pose0 = np.array(p.start_poses[robot_index], float)
    start_xy = tool_point(pose0, p.robot.tool_offset_mm)
    last_instant = int(math.ceil(p.duration_s * rate - 1e-9)) - 1
    if len(points_mm) == 0:
        poses = np.repeat(pose0[None], steps + 1, 0)
        traj = make_trajectory(dt, poses, np.zeros((steps, 2)), np.zeros(steps + 1, bool), rate, p.robot)
        return Drive(traj, np.zeros(0, int), 0, 0, np.zeros(0))
    # face the way the spline leaves the start, turning in place first
    lead = points_mm[0] - start_xy
    dtheta = (math.atan2(lead[1], lead[0]) - pose0[2] + math.pi) % (2 * math.pi) - math.pi
    turn = turn_steps(dtheta, p)
    t_ready = len(turn) * dt
    instants, spline = hop_times(start_xy, points_mm, t_ready, p)
    fits = instants <= last_instant
    placed = int(fits.sum())
    instants = instants[:placed]
    t_end_ref = instants[-1] * T if placed else t_ready
    k1, k2, k3 = GAINS
    amax_dt = p.robot.max_accel_mm_s2 * dt
    vmax = p.robot.max_wheel_speed_mm_s
    poses = np.empty((steps + 1, 3))
    wheels = np.zeros((steps, 2))
    poses[0] = pose0
    last = np.zeros(2)
    for j in range(steps):
        t0, t1 = j * dt, (j + 1) * dt
        x, y, th = poses[j]
        if j < len(turn):
            cmd = turn[j]
        elif t0 < t_end_ref and placed:
            r0, r1 = spline(t0), spline(min(t1, t_end_ref))
            d0, d1 = spline(t0, 1), spline(min(t1, t_end_ref), 1)
            h0 = math.atan2(d0[1], d0[0]) if np.hypot(*d0) > 1e-6 else th
            h1 = math.atan2(d1[1], d1[0]) if np.hypot(*d1) > 1e-6 else h0
            v_d = float(np.hypot(*(r1 - r0))) / dt
            w_d = ((h1 - h0 + math.pi) % (2 * math.pi) - math.pi) / dt
            ex, ey = r0[0] - x, r0[1] - y
            e1 = math.cos(th) * ex + math.sin(th) * ey
            e2 = -math.sin(th) * ex + math.cos(th) * ey
            e3 = (h0 - th + math.pi) % (2 * math.pi) - math.pi
            v = v_d * math.cos(e3) + k1 * e1
            w = w_d + k2 * v_d * e2 + k3 * math.sin(e3)
            cmd = np.array([v - 0.5 * b * w, v + 0.5 * b * w])
        else:
            cmd = brake_step(last, amax_dt)
        cmd = np.clip(np.clip(cmd, last - amax_dt, last + amax_dt), -vmax, vmax)
        wheels[j] = cmd
        last = cmd
        poses[j + 1] = step_pose(poses[j], cmd, dt, b)
    tool_on = np.zeros(steps + 1, bool)
    hold = np.floor(instants * T / dt + 1e-9).astype(int)
    tool_on[np.clip(hold, 0, steps - 1)] = True
    traj = make_trajectory(dt, poses, wheels, tool_on, rate, p.robot)
    fired = traj.dimples
    err = np.hypot(*(fired[:, 1:3] - points_mm[:len(fired)]).T) if len(fired) == placed else np.full(placed, np.nan)
    return Drive(traj, instants, placed, len(points_mm) - placed, err)
