"""Drive one robot through its ordered dimples, each at a firing instant n / rate_hz, at rest there.

Every move is rest to rest on the plan's step grid, so the robot is exactly at each dimple when it
fires: at the dimple it turns in place to face the next one (or away from it, driving backwards, when
that turns less), resting after the turn only if no firing instant fell during it (with the tool at the
axle centre a turn in place leaves the tool on the dimple; the tool is on for the step that holds the
instant only), then drives the straight chord and stops. A turn and a drive are speed profiles rising
and falling by at most `accel_share` of the acceleration limit per step, starting and ending at half a
step's change (so a turn's last step and a drive's first step together stay within the limit), scaled to
the exact angle and length: a pure turn and a straight drive are exact arcs, so the dimple lands on its
point to float precision. Hops therefore take whole firing periods, and a hop that would end after the
duration is not planned (reported by the caller).

Why rest to rest: the heading must follow the tour's turns (56 degrees median on a 2-opt tour through
blue noise), and the wheel acceleration limit (200 mm/s^2 on a 29.6 mm base: 13.5 rad/s^2) makes a turn,
not the distance, the cost. A C^2 spline through the dimples in whole periods, tracked on the step grid,
was measured first: 8.6 periods per dimple on club (120 s); rest to rest with a rest step after each
turn 6.0; firing during the turn 4.8 (388 of 1,872 dimples fit in 120 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from ..arc_inside import arcs_inside
from ..base import PlanningProblem, RobotTrajectory, exact_signed_distance, make_trajectory
from ..kinematics import step_pose


@dataclass(frozen=True)
class Drive:
    trajectory: RobotTrajectory
    placed: int                # dimples that fit in the duration
    dropped: int               # dimples that did not fit
    order: np.ndarray          # (placed,) indices into the given points, in the order they were fired


def profile(amount: float, per_step: float, cap: float) -> np.ndarray:
    """Speeds (n,) rising and falling by `per_step` (half of it at both ends), capped at `cap`, whose
    sum is `amount` exactly (n the least that reaches it)."""
    if amount <= 1e-12:
        return np.zeros(0)
    n = 1
    while True:
        ramp = np.minimum(np.arange(n) + 0.5, n - np.arange(n) - 0.5) * per_step
        shape = np.minimum(ramp, cap)
        if shape.sum() >= amount:
            return shape * (amount / shape.sum())
        n += 1


def move(pose: np.ndarray, target_xy: np.ndarray, problem: PlanningProblem, accel_share: float = 0.95
         ) -> tuple[np.ndarray, float]:
    """Wheel speeds (n, 2) turning in place then driving straight from `pose` to `target_xy`, and
    the heading at the end."""
    b, dt = problem.robot.wheel_base_mm, problem.timestep_s
    a_dt = accel_share * problem.robot.max_accel_mm_s2 * dt
    cap = 0.95 * problem.robot.max_wheel_speed_mm_s
    d = np.asarray(target_xy, float) - pose[:2]
    length = float(np.hypot(*d))
    if length < 1e-9:
        return np.zeros((0, 2)), float(pose[2])
    heading = math.atan2(d[1], d[0])
    turn = (heading - pose[2] + math.pi) % (2 * math.pi) - math.pi
    direction = 1.0
    if abs(turn) > math.pi / 2:                      # backwards turns less
        turn -= math.copysign(math.pi, turn)
        direction = -1.0
    spin = profile(abs(turn) * b / (2.0 * dt), a_dt, cap)        # wheel speed sum for the angle
    drive = profile(length / dt, a_dt, cap)
    s = math.copysign(1.0, turn)
    wheels = np.vstack([np.column_stack([-s * spin, s * spin]),
                        np.column_stack([direction * drive, direction * drive])])
    return wheels, float(pose[2] + turn)


def margin_mm(pose: np.ndarray, cmd: np.ndarray, j: int, others, problem: PlanningProblem, stay_steps: int = 6
              ) -> float:
    """Least distance from the others, less what the separation needs (the problem's separation plus two
    steps' travel of both bodies at full speed, for the motion between records), of the centre driven
    by `cmd` from step j and then staying `stay_steps` (a quarter turn and the wait for the next instant)."""
    p = problem
    dt, b = p.timestep_s, p.robot.wheel_base_mm
    path = [pose[:2]]
    x = pose
    for c in cmd:
        x = step_pose(x, c, dt, b)
        path.append(x[:2])
    path += [x[:2]] * stay_steps
    path = np.array(path)
    rows = np.arange(j, min(j + len(path), p.steps + 1))
    need = p.separation_mm + 2 * p.robot.max_wheel_speed_mm_s * dt
    if not len(rows) or not len(others):
        return np.inf
    gap = np.asarray(others)[:, rows] - path[None, :len(rows)]
    return float(np.sqrt(np.min(np.einsum("nlk,nlk->nl", gap, gap)))) - need




def drive_robot(problem: PlanningProblem, robot_index: int, points_mm: np.ndarray, others=(),
                max_wait_steps: int = 150, look_ahead: int = 30) -> Drive:
    """The robot's records through its ordered dimples (n, 2) within the job's duration (tool offset 0).

    `others`: centre positions (steps + 1, 2) of robots planned before this one. A hop whose motion,
    or the first steps at its dimple, comes closer to one of them than the problem's separation plus
    the distance two bodies can close in two steps is put off: the robot takes the first of the next
    `look_ahead` dimples of its tour that is clear, else of the `look_ahead` nearest remaining ones, or
    waits a step where it is (up to `max_wait_steps`, then it goes anyway and verify reports the
    contact). A hop whose straight chord leaves the region (a keep-out between) is put off the same way;
    a dimple no chord reaches stays unplanned and is reported."""
    p = problem
    dt, rate, b = p.timestep_s, p.rate_hz, p.robot.wheel_base_mm
    steps, T = p.steps, 1.0 / p.rate_hz
    pose = np.array(p.start_poses[robot_index], float)
    wheels = np.zeros((steps, 2))
    tool_on = np.zeros(steps + 1, bool)
    j, placed = 0, 0                                  # j: the step the robot leaves its position at
    remaining = list(range(len(points_mm)))
    others = np.asarray(others, float).reshape(-1, steps + 1, 2)
    fired_at = None                                   # the step that fires the dimple the robot is on
    visited = []
    waited = 0
    region = p.region
    boundary = region.boundary
    shapely.prepare(region)
    room = exact_signed_distance(region, points_mm, boundary)
    here = float(exact_signed_distance(region, pose[None, :2], boundary)[0])
    while remaining:
        cmd = None
        candidates = range(min(look_ahead, len(remaining)))
        if len(remaining) > look_ahead:
            rest = np.array(remaining[look_ahead:])
            near = np.argsort(np.hypot(*(points_mm[rest] - pose[:2]).T), kind="stable")[:look_ahead]
            candidates = list(candidates) + [look_ahead + int(i) for i in near]
        best = (-np.inf, None, None)
        for pick in candidates:
            target = points_mm[remaining[pick]]
            if not arcs_inside(boundary, pose[None, :2], target[None], [here], [room[remaining[pick]]],
                               [np.hypot(*(target - pose[:2]))], 0.0)[0]:
                continue                              # the straight hop would leave the region
            c, _ = move(pose, points_mm[remaining[pick]], p)
            if fired_at is not None:
                spin = int(np.count_nonzero(c[:, 0] != c[:, 1]))
                c = np.vstack([c[:spin], np.zeros((max(0, fired_at + 1 - (j + spin)), 2)), c[spin:]])
            m = margin_mm(pose, c, j, others, p) if len(others) else np.inf
            if m >= 0 or waited >= max_wait_steps:
                cmd = c
                break
            if m > best[0]:
                best = (m, pick, c)
        if cmd is None and margin_mm(pose, np.zeros((0, 2)), j, others, p) < 0 and best[1] is not None:
            pick, cmd = best[1], best[2]              # staying is not safe either: the best way out
        if cmd is None:                               # nothing near is clear: wait a step where it is
            j += 1
            waited += 1
            if j >= steps:
                break
            continue
        waited = 0
        point = remaining.pop(pick)
        arrive = j + len(cmd)
        n = int(math.ceil(arrive * dt * rate - 1e-9))  # first instant at or after the arrival
        fire = int(math.floor(n * T / dt + 1e-9))       # the step that holds it
        if fire >= steps or n * T >= p.duration_s - 1e-9:
            remaining.insert(0, point)
            break
        wheels[j:arrive] = cmd
        for c in cmd:
            pose = step_pose(pose, c, dt, b)
        tool_on[fire] = True
        here = float(room[point])
        placed += 1
        visited.append(point)
        # the next turn starts at once: turning in place, the tool stays on this dimple, so it fires
        # during the turn; the robot rests after the turn only for what is left of the wait
        fired_at, j = fire, arrive
    poses = np.empty((steps + 1, 3))
    poses[0] = p.start_poses[robot_index]
    for k in range(steps):
        poses[k + 1] = step_pose(poses[k], wheels[k], dt, b)
    traj = make_trajectory(dt, poses, wheels, tool_on, rate, p.robot)
    return Drive(traj, placed, len(points_mm) - placed, np.array(visited, int))
