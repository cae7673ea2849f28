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

`RestDriver` plans a hop at a time, when its last one ends, so the fleet (fleet.py) can decide the
robots' hops in time order against each other's planned paths (traffic.py); `drive_robot` drives one
robot as if alone. `step_costs` gives the tour (tour.two_opt_turns) the steps `move` takes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from ..arc_inside import arcs_inside
from ..base import PlanningProblem, RobotTrajectory, exact_signed_distance, make_trajectory
from ..free_space import Space
from ..kinematics import step_pose
from .traffic import Traffic, stray_mm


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


def ramp_steps(amount, per_step: float, cap: float):
    """`len(profile(amount, per_step, cap))` made continuous (a triangle, past the cap a trapezoid): the
    steps a rest-to-rest ramp takes, for costs that must change smoothly with the amount."""
    amount = np.asarray(amount, float)
    return np.where(amount <= cap * cap / per_step, 2.0 * np.sqrt(amount / per_step), amount / cap + cap / per_step)


def step_costs(problem: PlanningProblem, accel_share: float = 0.95):
    """(turn_cost(angle_rad), length_cost(mm)): the steps `move` takes to turn in place and to drive,
    continuous; a turn costs at least the step that fires the dimple it is made on."""
    b, dt = problem.robot.wheel_base_mm, problem.timestep_s
    a_dt = accel_share * problem.robot.max_accel_mm_s2 * dt
    cap = 0.95 * problem.robot.max_wheel_speed_mm_s

    def turn_cost(angle_rad):
        return np.maximum(ramp_steps(np.abs(angle_rad) * b / (2.0 * dt), a_dt, cap), 1.0)

    def length_cost(length_mm):
        return ramp_steps(length_mm / dt, a_dt, cap)
    return turn_cost, length_cost


def move(pose: np.ndarray, target_xy: np.ndarray, problem: PlanningProblem, accel_share: float = 0.95
         ) -> tuple[np.ndarray, float]:
    """Wheel speeds (n, 2) turning in place then driving straight from `pose` to `target_xy`, and
    the heading at the end."""
    dt = problem.timestep_s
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
    drive = profile(length / dt, a_dt, cap)
    wheels = np.vstack([spin(turn, problem, accel_share), np.column_stack([direction * drive, direction * drive])])
    return wheels, float(pose[2] + turn)


def spin(turn_rad: float, problem: PlanningProblem, accel_share: float = 0.95) -> np.ndarray:
    """Wheel speeds (n, 2) turning in place by `turn_rad` (counter-clockwise positive), rest to rest."""
    b, dt = problem.robot.wheel_base_mm, problem.timestep_s
    speeds = profile(abs(turn_rad) * b / (2.0 * dt), accel_share * problem.robot.max_accel_mm_s2 * dt,
                     0.95 * problem.robot.max_wheel_speed_mm_s)       # wheel speed sum for the angle
    s = math.copysign(1.0, turn_rad)
    return np.column_stack([-s * speeds, s * speeds])


def route_legs(pose: np.ndarray, route: list[np.ndarray], problem: PlanningProblem
               ) -> tuple[list[np.ndarray], np.ndarray]:
    """Wheel speeds along a route's waypoints from `pose` (route[0]): a turn in place and a straight per
    leg (`move`), and the pose at the end."""
    legs = []
    for waypoint in route[1:]:
        c, _ = move(pose, waypoint, problem)
        pose = centre_path(pose, c, problem)[0][-1]
        legs.append(c)
    return legs, pose


def driven(problem: PlanningProblem, robot_index: int, wheels: np.ndarray, tool_on: np.ndarray) -> RobotTrajectory:
    """The records of robot `robot_index` driven from its start under `wheels` (steps, 2), with the tool
    flag of each record (steps + 1,)."""
    poses, _ = centre_path(np.array(problem.start_poses[robot_index], float), wheels, problem)
    return make_trajectory(problem.timestep_s, poses, wheels, tool_on, problem.rate_hz, problem.robot)


def centre_path(pose: np.ndarray, cmd: np.ndarray, problem: PlanningProblem) -> tuple[np.ndarray, np.ndarray]:
    """Poses (m + 1, 3) from `pose` under wheel speeds (m, 2) held a step each, and how far each step's
    arc strays from its chord (m,; traffic.stray_mm)."""
    dt, b = problem.timestep_s, problem.robot.wheel_base_mm
    poses = np.empty((len(cmd) + 1, 3))
    poses[0] = pose
    for k, c in enumerate(cmd):
        poses[k + 1] = step_pose(poses[k], c, dt, b)
    return poses, stray_mm(np.asarray(cmd, float).reshape(-1, 2), dt, b)


def candidates(points_mm: np.ndarray, remaining: list[int], xy: np.ndarray, look_ahead: int, every: bool = False
               ) -> list[int]:
    """Positions in `remaining` (indices into points_mm) to try, in order: the tour's next `look_ahead`,
    then the `look_ahead` others nearest to xy (`every`: all the others, nearest first)."""
    first = list(range(min(look_ahead, len(remaining))))
    if len(remaining) <= look_ahead:
        return first
    rest = np.array(remaining[look_ahead:])
    near = np.argsort(np.hypot(*(points_mm[rest] - xy).T), kind="stable")
    return first + [look_ahead + int(i) for i in (near if every else near[:look_ahead])]


class Detours:
    """Tool-off routes around keep-outs for hops whose straight chord leaves the region
    (free_space.Space.route, the Space built on first use and shared by the robots)."""

    def __init__(self, problem: PlanningProblem, check_spacing_mm: float = 0.5):
        self.problem, self.check_spacing_mm, self._space = problem, check_spacing_mm, None

    def route(self, start_mm: np.ndarray, end_mm: np.ndarray) -> list[np.ndarray] | None:
        if self._space is None:
            self._space = Space(self.problem, self.check_spacing_mm)
        return self._space.route(start_mm, end_mm)


class RestDriver:
    """One robot through its ordered dimples (n, 2), rest to rest, a hop at a time (tool offset 0).

    At each decision (record `j`, where the robot rests) it takes the first of the next `look_ahead`
    dimples of its tour whose hop is clear (traffic.py: of the region by the straight chord, of every
    other robot's planned path, then resting there), else of the `look_ahead` nearest remaining ones;
    with none clear it stays (`decide` says so and the fleet tells it when to try again), and when none
    is clear a second time while the robots in its way stand still (a standoff: robots blocking each
    other's last dimples) it drives back to its start, out of the way, and comes back later. A hop that would end
    after the duration is not planned, nor a dimple no chord reaches; with none left that can be, the
    robot parks at its start (`park`). With `detours`, a dimple no chord reaches (a keep-out in the way
    of every candidate) is reached along a route around it, turning in place at each waypoint."""

    def __init__(self, problem: PlanningProblem, robot_index: int, points_mm: np.ndarray, look_ahead: int = 30,
                 detours: Detours | None = None):
        p = self.problem = problem
        self.index, self.points_mm, self.look_ahead = robot_index, np.asarray(points_mm, float), look_ahead
        self.detours = detours
        self.pose = np.array(p.start_poses[robot_index], float)
        self.wheels = np.zeros((p.steps, 2))
        self.tool_on = np.zeros(p.steps + 1, bool)
        self.j, self.done = 0, False                 # j: the record the robot leaves its position at
        self.remaining = list(range(len(self.points_mm)))
        self.fired_at = None                         # the step that fires the dimple the robot is on
        self.visited = []
        self.waiting = False                         # the last decision found every hop blocked
        shapely.prepare(p.region)
        self.boundary = p.region.boundary
        self.room = exact_signed_distance(p.region, self.points_mm, self.boundary)
        self.here = self.home_room = float(exact_signed_distance(p.region, self.pose[None, :2], self.boundary)[0])

    def hop(self, target: np.ndarray, room_mm: float) -> np.ndarray | None:
        """Wheel speeds to `target` (room_mm inside the region), through the firing step of the dimple
        the robot is on; None when the chord leaves the region."""
        if not arcs_inside(self.boundary, self.pose[None, :2], target[None], [self.here], [room_mm],
                           [np.hypot(*(target - self.pose[:2]))], 0.0)[0]:
            return None
        c, _ = move(self.pose, target, self.problem)
        return self.after_firing(c)

    def detour(self, target: np.ndarray) -> np.ndarray | None:
        """Wheel speeds to `target` along the detours' route (a turn in place and a straight per leg),
        through the firing step of the dimple the robot is on; None without a route."""
        route = None if self.detours is None else self.detours.route(self.pose[:2], target)
        if route is None:
            return None
        legs, _ = route_legs(self.pose, route, self.problem)
        return self.after_firing(np.vstack(legs))

    def after_firing(self, c: np.ndarray) -> np.ndarray:
        """A move's wheel speeds with its first drive held until the firing step of the dimple the robot
        is on has passed: turning in place the tool stays on the dimple, so the turn runs while it fires."""
        if self.fired_at is None:
            return c
        turning = int(np.argmax(c[:, 0] == c[:, 1])) if np.any(c[:, 0] == c[:, 1]) else len(c)
        return np.vstack([c[:turning], np.zeros((max(0, self.fired_at + 1 - (self.j + turning)), 2)), c[turning:]])

    def firing_step(self, arrive: int) -> int | None:
        """The step holding the first firing instant at or after record `arrive`, None past the run."""
        p = self.problem
        n = int(math.ceil(arrive * p.timestep_s * p.rate_hz - 1e-9))
        fire = int(math.floor(n / p.rate_hz / p.timestep_s + 1e-9))
        return None if fire >= p.steps or n / p.rate_hz >= p.duration_s - 1e-9 else fire

    def decide(self, traffic: Traffic) -> bool:
        """Plan the next hop from record j if one is clear (True), else leave the robot at rest (False;
        `done` when no hop can ever be planned: none left, out of time, or none reachable)."""
        if self.j >= self.problem.steps:
            self.done = True
            return False
        if not self.remaining:
            return self.park(traffic)
        blockers, chordless = set(), []
        # every other dimple once the first choices were blocked (two robots waiting on each other)
        for pick in candidates(self.points_mm, self.remaining, self.pose[:2], self.look_ahead, self.waiting):
            cmd = self.hop(self.points_mm[self.remaining[pick]], self.room[self.remaining[pick]])
            if cmd is None:
                chordless.append(pick)
            elif self.try_hop(pick, cmd, traffic, blockers):
                return True
        if not blockers and chordless and self.detours is not None:
            for pick in chordless[:3]:              # the tour's next ones first
                cmd = self.detour(self.points_mm[self.remaining[pick]])
                if cmd is not None and self.try_hop(pick, cmd, traffic, blockers):
                    return True
        if not blockers:                    # nothing left that fits or is reachable
            self.remaining.clear()
            return self.park(traffic)
        if self.waiting and not traffic.moving_after(sorted(blockers), self.j) and self.go_home(traffic):
            return True                     # a standoff: the robots in the way stand still, so it makes way
        self.waiting = True
        return False

    def try_hop(self, pick: int, cmd: np.ndarray, traffic: Traffic, blockers: set) -> bool:
        """Plan the move `cmd` to the remaining dimple at `pick` if it fires within the run and is
        clear of the other robots (True); else False, with the robots in its way added to blockers."""
        arrive = self.j + len(cmd)
        fire = self.firing_step(arrive)
        if fire is None:
            return False
        poses, stray = centre_path(self.pose, cmd, self.problem)
        in_way = traffic.blockers(self.index, self.j, poses[:, :2], stray)
        if len(in_way):
            blockers.update(in_way.tolist())
            return False
        traffic.commit(self.index, self.j, poses[:, :2], stray)
        point = self.remaining.pop(pick)
        self.wheels[self.j:arrive] = cmd
        self.pose = poses[-1]
        self.tool_on[fire] = True
        self.here = float(self.room[point])
        self.visited.append(point)
        # the next turn starts at once; the robot rests after it only for what is left of the wait
        self.fired_at, self.j = fire, arrive
        self.waiting = False
        return True

    def go_home(self, traffic: Traffic) -> bool | None:
        """Drive back to the start, out of the others' way: True when it did (the robot rests there
        and is on no dimple), False when the way is not clear now, None when there is no way home
        to drive (already there, or it does not fit in the run)."""
        p = self.problem
        home = np.asarray(p.start_poses[self.index][:2], float)
        cmd = None if np.hypot(*(home - self.pose[:2])) < 1e-6 else self.hop(home, self.home_room)
        if cmd is None or self.j + len(cmd) > p.steps:
            return None
        poses, stray = centre_path(self.pose, cmd, p)
        if not traffic.clear(self.index, self.j, poses[:, :2], stray):
            return False
        traffic.commit(self.index, self.j, poses[:, :2], stray)
        self.wheels[self.j:self.j + len(cmd)] = cmd
        self.pose, self.j = poses[-1], self.j + len(cmd)
        self.here, self.fired_at, self.waiting = self.home_room, None, False
        return True

    def park(self, traffic: Traffic) -> bool:
        """Done with its dimples, the robot drives back to its start (`go_home`), else it tries again
        later (False); it is `done` once home, or when there is no way home to drive."""
        went = self.go_home(traffic)
        self.done = went is not False
        return bool(went)

    def result(self) -> Drive:
        placed = len(self.visited)
        return Drive(driven(self.problem, self.index, self.wheels, self.tool_on), placed, len(self.points_mm) - placed,
                     np.array(self.visited, int))


def drive_robot(problem: PlanningProblem, robot_index: int, points_mm: np.ndarray, detours: Detours | None = None
                ) -> Drive:
    """The robot's records through its ordered dimples (n, 2) as if it were alone (rest to rest)."""
    driver = RestDriver(problem, robot_index, points_mm, detours=detours)
    traffic = Traffic(problem, members=[robot_index])
    while not driver.done:
        driver.decide(traffic)                # alone, no hop is ever blocked: it plans one or is done
    return driver.result()
