"""Drive one robot through its ordered dimples without stopping, each passed exactly at a firing instant.

Each dimple i gets a whole number of firing periods k_i after the one before (first estimate: its
distance at `speed_fraction` of the wheel speed limit), so it is fired at instant n_i = n_{i-1} + k_i,
at lag tau_i into the plan step that holds n_i / rate_hz. A receding window NLP (CasADi, IPOPT, built
once, solved with parameters) finds the wheel speeds of `window_steps` steps from the robot's state:
the exact arc of the held command (sin(a)/a by the Taylor series `step_pose` uses), the tool at every
targeted instant on its dimple (the arc from the step's start over tau_i: an equality), the wheel speed
and acceleration limits (`limit_share` of them), the centre in the workpiece less the body and the
region's bounding box; cost, the wheels' changes. The first `commit_steps` steps are kept. A window is
accepted only if every kept step's exact arc stays in the region (`steps_inside`, over the planners'
one arc-inside test, `arc_inside.arcs_inside`: room at both ends for half the arc, else the chord
clearing the boundary by the arc's sagitta). A window that fails gives its hops one more period each (`attempts` times);
then the robot brakes, turns in place and drives the chord to the next dimple (drive.py's rest-to-rest
move) and fires it at rest.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import shapely

from ..base import (PlanningProblem, brake, exact_signed_distance, make_trajectory, max_sagitta_mm,
                    step_pose)
from ..arc_inside import arcs_inside
from .drive import Drive, move


@dataclass(frozen=True)
class SmoothSettings:
    window_steps: int = 24         # steps in one NLP window
    commit_steps: int = 10         # steps kept from each window
    speed_fraction: float = 0.7    # of the wheel speed limit: the first estimate of each hop's periods
    limit_share: float = 0.97      # of the wheel speed and acceleration limits (IPOPT's tolerance)
    attempts: int = 4              # windows tried, one period more per hop each time, before the fallback


def arc_points(pose: np.ndarray, wheels: np.ndarray, t_s: np.ndarray, wheel_base_mm: float) -> np.ndarray:
    """Poses (..., 3) after holding `wheels` from `pose` for t_s (the exact arc, as `step_pose`)."""
    return step_pose(pose, wheels * np.asarray(t_s)[..., None], 1.0, wheel_base_mm)


def steps_inside(region, boundary, poses: np.ndarray, wheels: np.ndarray, dt_s: float, wheel_base_mm: float
                 ) -> np.ndarray:
    """Per step (m,) whether the exact arc of the centre from poses[k] under wheels[k] lies in `region`
    (the planners' one arc-inside test, `arc_inside.arcs_inside`); poses may hold one more (the end)."""
    poses = poses[:len(wheels)]
    ends = arc_points(poses, wheels, np.full(len(wheels), dt_s), wheel_base_mm)
    d = exact_signed_distance(region, np.vstack([poses[:, :2], ends[:, :2]]), boundary)
    length = np.abs(0.5 * wheels.sum(1)) * dt_s
    turn = (wheels[:, 1] - wheels[:, 0]) / wheel_base_mm * dt_s
    return arcs_inside(boundary, poses[:, :2], ends[:, :2], d[:len(wheels)], d[len(wheels):], length, turn) \
        & (d[len(wheels):] > 0)


class WindowSolver:
    """The window NLP of one problem, built once. Decision vector [u_0, x_1, ..., u_{S-1}, x_S]."""

    def __init__(self, problem: PlanningProblem, settings: SmoothSettings):
        p, st = problem, settings
        S = self.steps = st.window_steps
        dt, b = p.timestep_s, p.robot.wheel_base_mm
        self.cap = st.limit_share * p.robot.max_wheel_speed_mm_s
        self.a_dt = st.limit_share * p.robot.max_accel_mm_s2 * dt
        x0, u_prev = ca.SX.sym("x0", 3), ca.SX.sym("u_prev", 2)
        target, lag = ca.SX.sym("target", 2, S), ca.SX.sym("lag", S)
        us = [ca.SX.sym(f"u{k}", 2) for k in range(S)]
        xs = [ca.SX.sym(f"x{k + 1}", 3) for k in range(S)]

        def arc(x, u, t):
            v, w = 0.5 * (u[0] + u[1]), (u[1] - u[0]) / b
            half = 0.5 * w * t
            a2 = half * half
            chord = v * t * (1.0 - a2 / 6.0 + a2 * a2 / 120.0 - a2 * a2 * a2 / 5040.0)
            return ca.vertcat(x[0] + chord * ca.cos(x[2] + half), x[1] + chord * ca.sin(x[2] + half), x[2] + w * t)

        g, f = [], 0
        prev_x, prev_u = x0, u_prev
        for k in range(S):
            g += [xs[k] - arc(prev_x, us[k], dt), arc(prev_x, us[k], lag[k])[:2] - target[:, k], us[k] - prev_u]
            f += ca.sumsqr(us[k] - prev_u) / self.a_dt ** 2 + 1e-3 * ca.sumsqr(us[k]) / self.cap ** 2
            prev_x, prev_u = xs[k], us[k]
        w = ca.vertcat(*[ca.vertcat(u, x) for u, x in zip(us, xs)])
        params = ca.vertcat(x0, u_prev, ca.vec(target), lag)
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 200,
                "ipopt.tol": 1e-9, "ipopt.constr_viol_tol": 1e-9, "calc_lam_p": False}
        self.solver = ca.nlpsol("stipple_window", "ipopt", {"x": w, "p": params, "f": f, "g": ca.vertcat(*g)}, opts)
        r = p.robot.radius_mm + max_sagitta_mm(p.robot, dt)
        minx, miny, maxx, maxy = p.region.bounds
        lo = [max(r, minx), max(r, miny), -ca.inf]
        hi = [min(p.width_mm - r, maxx), min(p.height_mm - r, maxy), ca.inf]
        self.lbw = np.tile([-self.cap, -self.cap] + lo, S)
        self.ubw = np.tile([self.cap, self.cap] + hi, S)
        self.wheel_base_mm, self.dt = b, dt

    def solve(self, x0, u_prev, targets, lags, targeted, guess, stop_row: int):
        """Wheel speeds (S, 2) and the decision vector (S, 5), or None when IPOPT finds no solution.
        targets (S, 2), lags (S,), targeted (S,) bool: which steps must hit their target; the wheels
        are at rest from row `stop_row` on (the end of the run)."""
        S = self.steps
        lbw, ubw = self.lbw.reshape(S, 5).copy(), self.ubw.reshape(S, 5).copy()
        lbw[stop_row:, :2] = 0.0
        ubw[stop_row:, :2] = 0.0
        free = np.where(targeted, 0.0, np.inf)
        block = np.empty((S, 7))
        block[:, :3] = 0.0
        block[:, 3:5] = -free[:, None]
        block[:, 5:7] = -self.a_dt
        lbg = block.ravel().copy()
        block[:, 3:5] = free[:, None]
        block[:, 5:7] = self.a_dt
        ubg = block.ravel()
        params = np.concatenate([x0, u_prev, np.asarray(targets, float).ravel(), lags])
        sol = self.solver(x0=np.clip(guess, lbw.ravel(), ubw.ravel()), p=params, lbx=lbw.ravel(), ubx=ubw.ravel(),
                          lbg=lbg, ubg=ubg)
        if not self.solver.stats()["success"]:
            return None
        w = np.asarray(sol["x"]).ravel().reshape(S, 5)
        return w[:, :2], w


def hop_periods(a_mm: np.ndarray, b_mm: np.ndarray, speed_mm_s: float, period_s: float) -> int:
    return max(1, int(math.ceil(float(np.hypot(*(b_mm - a_mm))) / (speed_mm_s * period_s) - 1e-9)))


def drive_smooth(problem: PlanningProblem, robot_index: int, points_mm: np.ndarray, solver: WindowSolver,
                 settings: SmoothSettings = SmoothSettings()) -> Drive:
    """The robot's records through its ordered dimples (n, 2) within the job's duration (tool offset 0)."""
    p, st = problem, settings
    dt, rate, b = p.timestep_s, p.rate_hz, p.robot.wheel_base_mm
    steps, T, S = p.steps, 1.0 / p.rate_hz, st.window_steps
    region, boundary = p.region, p.region.boundary
    shapely.prepare(region)
    room = exact_signed_distance(region, points_mm, boundary)
    pose = np.array(p.start_poses[robot_index], float)
    u_prev = np.zeros(2)
    wheels = np.zeros((steps, 2))
    tool_on = np.zeros(steps + 1, bool)
    speed = st.speed_fraction * p.robot.max_wheel_speed_mm_s
    todo = list(range(len(points_mm)))
    ks = [hop_periods(points_mm[a], points_mm[c], speed, T) for a, c in zip(todo[:-1], todo[1:])]
    first_steps = len(move(pose, points_mm[0], p)[0]) if len(todo) else 0
    ks = [int(math.ceil(first_steps * dt / T)) + 1] + ks
    visited, j, n_ref = [], 0, -1
    seen = 0                                          # dimples the last accepted window already hit
    guess = None
    while todo and j < steps:
        commit = min(st.commit_steps, steps - j)
        result = None
        for attempt in range(st.attempts):
            first = max(n_ref + ks[0], int(math.floor(j * dt * rate + 1e-9)) + 1)
            instants = first + np.concatenate([[0], np.cumsum(ks[1:])]).astype(int)
            times = instants * T
            step_of = np.floor(times / dt + 1e-9).astype(int)
            use = (step_of < j + S) & (times < p.duration_s - 1e-9) & (step_of < steps)
            use &= np.cumprod(use).astype(bool)
            targets, lags, targeted = np.zeros((S, 2)), np.zeros(S), np.zeros(S, bool)
            rows = step_of[use] - j
            targets[rows] = points_mm[np.array(todo)[use]]
            lags[rows] = times[use] - step_of[use] * dt
            targeted[rows] = True
            if guess is None:
                g = np.zeros((S, 5))
                g[:, 2:] = pose
                g = g.ravel()
            else:
                g = guess
            out = solver.solve(pose, u_prev, targets, lags, targeted, g, steps - j)
            if out is not None:
                u, w = out
                poses = [pose]
                for c in u[:commit]:
                    poses.append(step_pose(poses[-1], c, dt, b))
                poses = np.array(poses)
                if steps_inside(region, boundary, poses, u[:commit], dt, b).all():
                    result = (u, w, poses, use, step_of, instants)
                    break
            new = np.flatnonzero(use)
            new = new[new >= seen] if np.any(new >= seen) else new
            for t in new:
                ks[t] += 1
            guess = None
        if result is None:
            j, pose, u_prev, done = fallback(p, j, pose, u_prev, points_mm, todo, room, wheels, tool_on)
            if done is None and j >= steps:
                break
            del ks[0]
            seen = 0
            if done is not None:
                visited.append(done[0])
                n_ref = done[1]
            guess = None
            continue
        u, w, poses, use, step_of, instants = result
        seen = int(np.count_nonzero(use))
        wheels[j:j + commit] = u[:commit]
        fired = np.flatnonzero(use & (step_of < j + commit))
        for t in fired:
            tool_on[step_of[t]] = True
            visited.append(todo[t])
        if len(fired):
            n_ref = int(instants[fired[-1]])
            del todo[:len(fired)]
            del ks[:len(fired)]
            seen -= len(fired)
        pose, u_prev = poses[-1], u[commit - 1]
        shifted = np.vstack([w[commit:], np.tile(w[-1], (commit, 1))])
        guess = shifted.ravel()
        j += commit
    if j < steps:                                     # all placed: brake where the last window left off
        a_dt = st.limit_share * p.robot.max_accel_mm_s2 * dt
        stop = brake(u_prev, steps - j, a_dt)
        wheels[j:] = stop
    all_poses = np.empty((steps + 1, 3))
    all_poses[0] = p.start_poses[robot_index]
    for k in range(steps):
        all_poses[k + 1] = step_pose(all_poses[k], wheels[k], dt, b)
    traj = make_trajectory(dt, all_poses, wheels, tool_on, rate, p.robot)
    return Drive(traj, len(visited), len(points_mm) - len(visited), np.array(visited, int))


def fallback(p: PlanningProblem, j: int, pose, u_prev, points_mm, todo, room, wheels, tool_on):
    """Brake, then drive rest to rest to todo[0] and fire it at rest: (next step, pose, wheel speeds,
    (the dimple fired, its instant) or None: no chord reaches it (dropped) or it does not fit)."""
    dt, rate, b, T = p.timestep_s, p.rate_hz, p.robot.wheel_base_mm, 1.0 / p.rate_hz
    a_dt = p.robot.max_accel_mm_s2 * dt * 0.95
    stop = brake(u_prev, int(math.ceil(np.abs(u_prev).max() / a_dt - 1e-9)) if np.abs(u_prev).max() > 0 else 0, a_dt)
    x = pose
    for c in stop:
        x = step_pose(x, c, dt, b)
    here = float(exact_signed_distance(p.region, x[None, :2])[0])
    point = todo[0]
    if not arcs_inside(p.region.boundary, x[None, :2], points_mm[point][None], [here], [room[point]],
                       [np.hypot(*(points_mm[point] - x[:2]))], 0.0)[0]:
        todo.pop(0)
        return j, pose, u_prev, None
    cmd, _ = move(x, points_mm[point], p)
    cmd = np.vstack([stop, cmd])
    arrive = j + len(cmd)
    n = int(math.ceil(arrive * dt * rate - 1e-9))
    fire = int(math.floor(n * T / dt + 1e-9))
    if fire >= p.steps or n * T >= p.duration_s - 1e-9:
        return p.steps, pose, u_prev, None
    wheels[j:arrive] = cmd
    for c in cmd:
        pose = step_pose(pose, c, dt, b)
    tool_on[fire] = True
    todo.pop(0)
    return fire + 1, pose, np.zeros(2), (point, n)
