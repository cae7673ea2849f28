"""Stipple on lanes: the raster's path, re-timed so the robots keep apart, fired where herding says.

The rest-to-rest drive stops at every dimple, and the turns between dimples cost 4-5 firing periods
each, so it places a fifth of the budget. The raster (planners/raster/) drives smooth lanes whose speed
follows the target and can fire at every instant, but it gates the tool along each row on its own
(error diffusion in 1-D) and does not keep the robots apart. Here:

1. the raster plans the lanes (its rows, links and transits, every move rest to rest, fitted to the
   duration);
2. each robot's commands are cut where it is at rest or may stop at once (between the raster's moves)
   into segments, and the fleet (fleet.py, traffic.py) replays them in time order, a segment kept
   only if it, and resting after it, keeps the separation from every other robot's planned path,
   else the robot waits there (a wait only adds rest steps between two steps within one
   acceleration step of rest, so the wheel limits hold). Where neighbouring bands meet the raster's
   paths cross, and waiting alone deadlocks (suite-7-02-photo: two robots each standing on the
   other's last lanes), so a robot kept waiting leaves the order for the nearest lane still to do,
   and in a standoff, or when done, drives aside (LaneDriver);
3. every firing instant of the re-timed paths whose step lies in the region (the planners' one
   arc-inside test) is a candidate, and kernel herding (placement.herd) picks as many as the raster
   would have fired, no two closer than the job's least dimple spacing. The blue-noise guard of the
   free placement is off: where the raster slows for a dense stroke it can fire at every instant,
   about a millimetre apart, and a guard of 0.55 / sqrt(local density) there left the strokes short
   (suite-7-06-text: 69 % of the dimples in the dense strokes against the target's 91 %, metric
   3.8e-3 against the raster's 6.4e-6).

Measured (the jobs' full durations; metric at the job's K, at K = 64, TV):
- suite-7-09-photo, 1 robot, 300 s, 783 dimples: raster 2.9e-5, 3.9e-5, 0.024; on lanes 1.5e-5, 2.4e-5, 0.020;
- suite-7-06-text, 1 robot, 1800 s, 4,364 dimples: raster 6.4e-6, 1.1e-5, 0.022; on lanes 3.7e-6, 4.8e-6, 0.017;
- suite-7-02-photo, 4 robots, 300 s: raster (bodies 45.6 mm apart) 1.3e-5, 1.5e-5, 0.021; on lanes
  (fitted to 90 % of the run, 2,517 dimples) 3.3e-6, 5.7e-6, 0.015.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from scipy.spatial import cKDTree

from ..base import PlanningProblem, RobotTrajectory, dimple_steps, segment_dimples, wheel_speeds, with_tool
from .drive import Detours, Drive, centre_path, driven, route_legs, spin
from .traffic import Traffic

REST_STEP = np.zeros((1, 2))
LANE_SAMPLE_STEPS = 5           # where a robot's lanes run, sampled every this many records


def lane_fleet(problem: PlanningProblem, rasters: list[RobotTrajectory], detours: Detours | None = None,
               patience_s: float = 5.0) -> list[LaneDriver]:
    """A LaneDriver per robot's raster trajectory, each knowing the others' lanes."""
    drivers = [LaneDriver(problem, i, tr, detours, patience_s) for i, tr in enumerate(rasters)]
    for d in drivers:
        d.fleet = drivers
    return drivers


def rest_cuts(wheels: np.ndarray, a_dt: float) -> np.ndarray:
    """Where commands (m, 2) may be cut for a wait: 0, m and every record between two steps whose wheel
    speeds are both within the acceleration limit's change `a_dt` of rest (the raster's moves end and
    start so), so rest steps put between them keep every change within a_dt."""
    slow = np.max(np.abs(wheels), axis=1) <= a_dt
    return np.unique(np.concatenate([[0], np.flatnonzero(slow[1:] & slow[:-1]) + 1, [len(wheels)]]))


def rest_segments(wheels: np.ndarray, a_dt: float) -> list[np.ndarray]:
    """Commands (m, 2) cut at `rest_cuts`."""
    cuts = rest_cuts(wheels, a_dt)
    return [wheels[a:b] for a, b in zip(cuts[:-1], cuts[1:])]


def turn_to(pose: np.ndarray, heading_rad: float, problem: PlanningProblem) -> np.ndarray:
    """Wheel speeds (n, 2) turning in place from `pose` to `heading_rad` (the shorter way)."""
    return spin((heading_rad - pose[2] + math.pi) % (2 * math.pi) - math.pi, problem)


class LaneDriver:
    """One robot replaying its raster lanes: the segments between rests in order, each when it keeps
    clear of the others. A robot kept waiting `patience_s` (the others stand in its way, or it
    would pass where one rests) leaves the order: it drives, tool off along a route in the region
    (`detours`), to the start of the nearest segment still to do that fires and replays from there;
    the skipped ones wait for later. In a standoff (those in its way stand still) it drives aside, and
    done with every firing segment it parks aside: at the nearest point of its own lanes at least two
    separations from every other robot's lanes still to do (`lane_fleet` tells the robots of each
    other)."""

    def __init__(self, problem: PlanningProblem, robot_index: int, raster: RobotTrajectory,
                 detours: Detours | None = None, patience_s: float = 5.0):
        p = self.problem = problem
        self.index = robot_index
        wheels = wheel_speeds(raster, p.robot)[:-1]
        cuts = rest_cuts(wheels, p.robot.max_accel_mm_s2 * p.timestep_s)
        self.segments = [wheels[a:b] for a, b in zip(cuts[:-1], cuts[1:])]
        self.starts = raster.pose[cuts[:-1]]
        fires = np.zeros(len(wheels) + 1, int)
        np.add.at(fires, dimple_steps(raster, p.timestep_s) + 1, 1)
        fires = np.cumsum(fires)
        moves = np.array([np.any(w != 0.0) for w in self.segments], bool)
        self.work = moves & (fires[cuts[1:]] > fires[cuts[:-1]])       # it moves and fires in the raster
        self.visited = np.zeros(len(self.segments), bool)
        self.detours = detours
        self.patience = max(1, int(round(patience_s / p.timestep_s)))         # records
        self.next = 0
        self.pose = np.array(p.start_poses[robot_index], float)
        self.wheels = np.zeros((p.steps, 2))
        self.j, self.done = 0, False
        self.waiting_since: int | None = None
        self.retry_at = 0                        # after a jump found nothing clear, the next try
        self.in_way: set[int] = set()            # the robots that blocked the last jump
        self.off_lane = False                    # driven aside: the next segment starts elsewhere
        self.jumps = 0
        self.fleet: list[LaneDriver] = [self]
        every = np.arange(0, len(wheels), LANE_SAMPLE_STEPS)
        self.lane_xy = raster.pose[every, :2]                                # where its lanes run
        self.lane_segment = np.searchsorted(cuts, every, side="right") - 1

    def lanes_to_do(self) -> np.ndarray:
        """Points (m, 2) along the firing segments not yet replayed."""
        todo = self.work & ~self.visited
        return self.lane_xy[todo[self.lane_segment]]

    @property
    def finished(self) -> bool:
        """Every segment that fires in the raster was replayed within the run."""
        return bool(np.all(self.visited[self.work]))

    def leads_to_work(self, k: int) -> bool:
        """Whether replaying from segment k reaches a firing segment not yet replayed."""
        later = np.flatnonzero(self.work[k:])
        return len(later) > 0 and not self.visited[k + later[0]]

    def decide(self, traffic: Traffic) -> bool:
        if self.j >= self.problem.steps:
            self.done = True
            return False
        if not self.off_lane and self.next < len(self.segments) and self.leads_to_work(self.next):
            segment = self.segments[self.next]
            if self.j + len(segment) > self.problem.steps:
                self.done = True                    # its move would end after the run
                return False
            if self.try_move(segment, traffic, self.next):
                return True
            self.waiting_since = self.j if self.waiting_since is None else self.waiting_since
            if self.j - self.waiting_since < self.patience:
                return False
        if self.finished:
            return self.park(traffic)
        if self.j < self.retry_at:
            return False
        self.in_way = set()
        if self.jump(traffic):
            return True
        self.retry_at = self.j + self.patience // 5 + 1
        if self.in_way and not traffic.moving_after(sorted(self.in_way), self.j):
            return self.go_aside(traffic)       # a standoff: those in the way stand still, so it makes way
        return False

    def try_move(self, cmd: np.ndarray, traffic: Traffic, segment: int | None) -> bool:
        """Plan `cmd` from record j (ending with `segment`, if any) if it fits the run and is clear."""
        if not len(cmd) or self.j + len(cmd) > self.problem.steps:
            return False
        poses, stray = centre_path(self.pose, cmd, self.problem)
        in_way = traffic.blockers(self.index, self.j, poses[:, :2], stray)
        if len(in_way):
            self.in_way.update(in_way.tolist())
            return False
        traffic.commit(self.index, self.j, poses[:, :2], stray)
        self.wheels[self.j:self.j + len(cmd)] = cmd
        self.pose, self.j, self.waiting_since = poses[-1], self.j + len(cmd), None
        self.off_lane = segment is None
        if segment is not None:
            self.visited[segment], self.next = True, segment + 1
        return True

    def route_to(self, xy: np.ndarray) -> tuple[list[np.ndarray], np.ndarray] | None:
        """The legs along the detours' route to `xy` and the pose there (`route_legs`), None without one."""
        route = None if self.detours is None else self.detours.route(self.pose[:2], xy)
        return None if route is None else route_legs(self.pose, route, self.problem)

    def jump(self, traffic: Traffic, tries: int = 6) -> bool:
        """Drive to the nearest firing segment still to do (of the `tries` nearest by straight line) and
        replay it, the first whose way and segment are clear."""
        todo = np.flatnonzero(self.work & ~self.visited)
        near = todo[np.argsort(np.hypot(*(self.starts[todo, :2] - self.pose[:2]).T), kind="stable")[:tries]]
        for k in near:
            way = self.route_to(self.starts[k, :2])
            if way is None:
                continue
            legs, end = way
            cmd = np.vstack([self.rest_first()] + legs + [turn_to(end, float(self.starts[k, 2]), self.problem),
                             REST_STEP, self.segments[k]])
            if self.try_move(cmd, traffic, int(k)):
                self.jumps += 1
                return True
        return False

    def aside(self) -> np.ndarray:
        """Where to stand out of the others' way: of its start and its own lanes, the nearest point at
        least two separations from every other robot's lanes still to do, else the farthest."""
        theirs = [d.lanes_to_do() for d in self.fleet if d is not self]
        theirs = np.concatenate(theirs) if theirs else np.zeros((0, 2))
        spots = np.vstack([np.asarray(self.problem.start_poses[self.index][:2], float)[None], self.lane_xy])
        if not len(theirs):
            return self.pose[:2]
        room = cKDTree(theirs).query(spots)[0]
        clear = room >= 2.0 * self.problem.separation_mm
        if not clear.any():
            return spots[int(np.argmax(room))]
        near = np.hypot(*(spots - self.pose[:2]).T)
        return spots[int(np.argmin(np.where(clear, near, np.inf)))]

    def go_aside(self, traffic: Traffic) -> bool | None:
        """Drive to `aside`: True when it did, False when the way is not clear now, None when there is
        no way to drive (already there, no route, past the run)."""
        spot = self.aside()
        way = None if np.hypot(*(spot - self.pose[:2])) < 1.0 else self.route_to(spot)
        legs = [] if way is None else way[0]
        if not legs or self.j + sum(len(c) for c in legs) > self.problem.steps:
            return None
        return self.try_move(np.vstack([self.rest_first()] + legs), traffic, None)

    def rest_first(self) -> np.ndarray:
        """A rest step when the last step moved: a lane's ends are only within one acceleration step of
        rest, and a new move's first step may go the other way."""
        return REST_STEP if self.j and np.any(self.wheels[self.j - 1] != 0.0) else REST_STEP[:0]

    def park(self, traffic: Traffic) -> bool:
        """Done with its lanes, the robot drives aside (`go_aside`), else tries again later; it is `done`
        once there, or when there is no way there (or no one else to make way for)."""
        if self.problem.n_robots == 1:
            self.done = True
            return False
        went = self.go_aside(traffic)
        self.done = went is not False
        return bool(went)

    def result(self) -> Drive:
        tool_off = np.zeros(self.problem.steps + 1, bool)
        return Drive(driven(self.problem, self.index, self.wheels, tool_off), 0, 0, np.zeros(0, int))


def firing_candidates(problem: PlanningProblem, drives: list[Drive], inside_steps) -> tuple[np.ndarray, np.ndarray]:
    """Every firing instant of the drives whose step is inside the region (`inside_steps(poses, wheels)`:
    per step): the tool points (C, 2) and their (robot, step) (C, 2)."""
    p = problem
    points, where = [], []
    for i, d in enumerate(drives):
        tr = d.trajectory
        wheels = wheel_speeds(tr, p.robot)[:-1]
        times, xy, _ = segment_dimples(tr.t_s, tr.pose[None], wheels[None], np.ones((1, len(wheels)), bool),
                                       p.rate_hz, p.robot)
        steps = np.clip(np.searchsorted(tr.t_s, times, side="right") - 1, 0, len(wheels) - 1)
        ok = inside_steps(tr.pose, wheels)[steps]
        ok &= shapely.contains_xy(p.region, xy[0][:, 0], xy[0][:, 1])
        points.append(xy[0][ok])
        where.append(np.column_stack([np.full(int(ok.sum()), i), steps[ok]]))
    return np.concatenate(points), np.concatenate(where)


def fired(problem: PlanningProblem, drives: list[Drive], where: np.ndarray) -> list[Drive]:
    """The drives with their tools on at the chosen (robot, step) pairs: Drives whose trajectories'
    dimples are the chosen firing instants."""
    out = []
    for i, d in enumerate(drives):
        tool = np.zeros(len(d.trajectory.t_s), bool)
        tool[where[where[:, 0] == i, 1]] = True
        trajectory = with_tool(problem, d.trajectory, tool)
        out.append(Drive(trajectory, len(trajectory.dimples), 0, np.arange(len(trajectory.dimples))))
    return out
