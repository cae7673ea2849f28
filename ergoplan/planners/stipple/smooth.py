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
move) and fires it at rest. A window is kept only if it and braking after it keep the other robots'
planned paths at the separation (traffic.py); the chord likewise, else the robot brakes and waits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import shapely

from ..base import PlanningProblem, brake, exact_signed_distance, max_sagitta_mm, step_pose
from ..arc_inside import arcs_inside
from .drive import Drive, candidates, centre_path, driven, move
from .traffic import Traffic


@dataclass(frozen=True)
class SmoothSettings:
    window_steps: int = 24         # steps in one NLP window
    commit_steps: int = 10         # steps kept from each window
    speed_fraction: float = 0.7    # of the wheel speed limit: the first estimate of each hop's periods
    limit_share: float = 0.97      # of the wheel speed and acceleration limits (IPOPT's tolerance)
    attempts: int = 4              # windows tried, one period more per hop each time, before the fallback
    look_ahead: int = 30           # the fallback's chord: dimples tried when the next one is not clear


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


def brake_to_rest(u: np.ndarray, a_dt: float) -> np.ndarray:
    """Wheel speeds (k, 2) braking from u to rest by a_dt per step (k the least that reaches it)."""
    top = float(np.abs(u).max())
    return brake(u, int(math.ceil(top / a_dt - 1e-9)) if top > 0 else 0, a_dt)


def hop_periods(a_mm: np.ndarray, b_mm: np.ndarray, speed_mm_s: float, period_s: float) -> int:
    return max(1, int(math.ceil(float(np.hypot(*(b_mm - a_mm))) / (speed_mm_s * period_s) - 1e-9)))


class SmoothDriver:
    """One robot through its ordered dimples (n, 2) without stopping, a window at a time (tool offset 0).

    Each decision keeps `commit_steps` of a window if they, and braking to rest after them, are clear
    of the other robots' planned paths (traffic.py); else (or when no window is found) the robot brakes
    (the braking already cleared), turns in place and drives the chord to the next dimple (drive.py's
    rest-to-rest move) and fires it at rest, if that is clear; else it rests there and tries again
    from rest (`decide` says False)."""

    def __init__(self, problem: PlanningProblem, robot_index: int, points_mm: np.ndarray, solver: WindowSolver,
                 settings: SmoothSettings = SmoothSettings()):
        p, st = self.problem, self.settings = problem, settings
        self.index, self.points_mm, self.solver = robot_index, np.asarray(points_mm, float), solver
        shapely.prepare(p.region)
        self.room = exact_signed_distance(p.region, self.points_mm, p.region.boundary)
        self.pose = np.array(p.start_poses[robot_index], float)
        self.u_prev = np.zeros(2)
        self.wheels = np.zeros((p.steps, 2))
        self.tool_on = np.zeros(p.steps + 1, bool)
        self.a_dt = st.limit_share * p.robot.max_accel_mm_s2 * p.timestep_s
        self.speed_mm_s = speed = st.speed_fraction * p.robot.max_wheel_speed_mm_s
        T = 1.0 / p.rate_hz
        self.todo = list(range(len(self.points_mm)))
        pts = self.points_mm
        self.ks = [hop_periods(pts[a], pts[c], speed, T) for a, c in zip(self.todo[:-1], self.todo[1:])]
        first_steps = len(move(self.pose, pts[0], p)[0]) if len(self.todo) else 0
        self.ks = [int(math.ceil(first_steps * p.timestep_s / T)) + 1] + self.ks
        self.visited, self.j, self.n_ref = [], 0, -1
        self.seen = 0                                 # dimples the last accepted window already hit
        self.guess = None
        self.done = False
        self.from_rest = False                        # the last move was refused: try the chord again

    def tail(self) -> np.ndarray:
        """Braking from the current wheel speeds to rest (k, 2)."""
        return brake_to_rest(self.u_prev, self.a_dt)

    def window(self):
        """A window from the robot's state whose kept steps stay in the region, or None (`attempts`
        windows, one period more per hop each time)."""
        p, st, solver = self.problem, self.settings, self.solver
        dt, rate, b = p.timestep_s, p.rate_hz, p.robot.wheel_base_mm
        steps, T, S, j, ks = p.steps, 1.0 / p.rate_hz, st.window_steps, self.j, self.ks
        commit = min(st.commit_steps, steps - j)
        for attempt in range(st.attempts):
            first = max(self.n_ref + ks[0], int(math.floor(j * dt * rate + 1e-9)) + 1)
            instants = first + np.concatenate([[0], np.cumsum(ks[1:])]).astype(int)
            times = instants * T
            step_of = np.floor(times / dt + 1e-9).astype(int)
            use = (step_of < j + S) & (times < p.duration_s - 1e-9) & (step_of < steps)
            use &= np.cumprod(use).astype(bool)
            targets, lags, targeted = np.zeros((S, 2)), np.zeros(S), np.zeros(S, bool)
            rows = step_of[use] - j
            targets[rows] = self.points_mm[np.array(self.todo)[use]]
            lags[rows] = times[use] - step_of[use] * dt
            targeted[rows] = True
            if self.guess is None:
                g = np.zeros((S, 5))
                g[:, 2:] = self.pose
                g = g.ravel()
            else:
                g = self.guess
            out = solver.solve(self.pose, self.u_prev, targets, lags, targeted, g, steps - j)
            if out is not None:
                u, w = out
                poses = [self.pose]
                for c in u[:commit]:
                    poses.append(step_pose(poses[-1], c, dt, b))
                poses = np.array(poses)
                if steps_inside(p.region, p.region.boundary, poses, u[:commit], dt, b).all():
                    return u, w, use, step_of, instants
            new = np.flatnonzero(use)
            new = new[new >= self.seen] if np.any(new >= self.seen) else new
            for t in new:
                ks[t] += 1
            self.guess = None
        return None

    def decide(self, traffic: Traffic) -> bool:
        """Plan the next move from record j (True), or stay at rest (False; `done` when no move can
        ever be planned)."""
        p = self.problem
        if not self.todo or self.j >= p.steps:
            stop = self.tail()[:p.steps - self.j]
            self.wheels[self.j:self.j + len(stop)] = stop
            self.done = True
            return False
        found = None if self.from_rest else self.window()
        if found is not None:
            u, w, use, step_of, instants = found
            commit = min(self.settings.commit_steps, p.steps - self.j)
            cmd = np.vstack([u[:commit], brake_to_rest(u[commit - 1], self.a_dt)])
            poses, stray = centre_path(self.pose, cmd, p)
            if traffic.clear(self.index, self.j, poses[:, :2], stray):
                traffic.commit(self.index, self.j, poses[:, :2], stray)
                self.keep(u, w, use, step_of, instants, poses[commit], commit)
                return True
        return self.chord(traffic)

    def keep(self, u, w, use, step_of, instants, pose, commit: int) -> None:
        """Keep a window's first `commit` steps and the dimples they fire."""
        j = self.j
        self.seen = int(np.count_nonzero(use))
        self.wheels[j:j + commit] = u[:commit]
        fired = np.flatnonzero(use & (step_of < j + commit))
        for t in fired:
            self.tool_on[step_of[t]] = True
            self.visited.append(self.todo[t])
        if len(fired):
            self.n_ref = int(instants[fired[-1]])
            del self.todo[:len(fired)]
            del self.ks[:len(fired)]
            self.seen -= len(fired)
        self.pose, self.u_prev = pose, u[commit - 1]
        self.guess = np.vstack([w[commit:], np.tile(w[-1], (commit, 1))]).ravel()
        self.j += commit

    def chord(self, traffic: Traffic) -> bool:
        """Brake, then drive rest to rest to todo[0] and fire it at rest, if clear, else to the first
        clear of the others `candidates` names (it moves to the front); todo[0] is dropped when no
        chord reaches it; with none clear the robot only brakes (False if it was at rest)."""
        p = self.problem
        dt, rate = p.timestep_s, p.rate_hz
        stop = self.tail()
        x, _ = centre_path(self.pose, stop, p)
        x = x[-1]
        here = float(exact_signed_distance(p.region, x[None, :2])[0])
        self.guess = None
        blocked = False
        for pick in candidates(self.points_mm, self.todo, x[:2], self.settings.look_ahead, self.from_rest):
            point = self.todo[pick]
            target = self.points_mm[point]
            if not arcs_inside(p.region.boundary, x[None, :2], target[None], [here], [self.room[point]],
                               [np.hypot(*(target - x[:2]))], 0.0)[0]:
                if pick == 0:
                    self.drop()
                    return True
                continue
            cmd = np.vstack([stop, move(x, target, p)[0]])
            arrive = self.j + len(cmd)
            n = int(math.ceil(arrive * dt * rate - 1e-9))
            fire = int(math.floor(n / rate / dt + 1e-9))
            if fire >= p.steps or n / rate >= p.duration_s - 1e-9:
                continue
            poses, stray = centre_path(self.pose, cmd, p)
            if not traffic.clear(self.index, self.j, poses[:, :2], stray):
                blocked = True
                continue
            traffic.commit(self.index, self.j, poses[:, :2], stray)
            self.wheels[self.j:arrive] = cmd
            self.pose, self.u_prev = poses[-1], np.zeros(2)
            self.tool_on[fire] = True
            self.visited.append(point)
            self.n_ref = n
            self.todo.insert(0, self.todo.pop(pick))
            self.drop()
            if pick and self.todo:                      # out of order: the next hop from here
                self.ks[0] = hop_periods(target, self.points_mm[self.todo[0]], self.speed_mm_s, 1.0 / rate)
            self.from_rest = False
            self.j = fire + 1
            return True
        if not blocked:                                 # no chord in reach fits the run: brake and rest
            self.todo.clear()
            return True
        self.from_rest = True
        if not len(stop):
            return False
        self.wheels[self.j:self.j + len(stop)] = stop
        self.pose, self.u_prev = x, np.zeros(2)
        self.j += len(stop)
        return True

    def drop(self) -> None:
        """todo[0] is done with (fired or unreachable): the next hop's periods count from here."""
        self.todo.pop(0)
        del self.ks[0]
        self.seen = 0

    def result(self) -> Drive:
        return Drive(driven(self.problem, self.index, self.wheels, self.tool_on), len(self.visited),
                     len(self.points_mm) - len(self.visited), np.array(self.visited, int))


def drive_smooth(problem: PlanningProblem, robot_index: int, points_mm: np.ndarray, solver: WindowSolver,
                 settings: SmoothSettings = SmoothSettings()) -> Drive:
    """The robot's records through its ordered dimples (n, 2) as if it were alone (no stops)."""
    driver = SmoothDriver(problem, robot_index, points_mm, solver, settings)
    traffic = Traffic(problem, members=[robot_index])
    while not driver.done:
        driver.decide(traffic)
    return driver.result()
