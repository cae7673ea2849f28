"""Stipple on lanes: the raster's path, re-timed so the robots keep apart, fired where herding says.

The rest-to-rest drive stops at every dimple, and the turns between dimples cost 4-5 firing periods
each, so it places a fifth of the budget. The raster (planners/raster/) drives smooth lanes whose speed
follows the target and can fire at every instant, but it gates the tool along each row on its own
(error diffusion in 1-D) and does not keep the robots apart. Here:

1. the raster plans the lanes (its rows, links and transits, every move rest to rest, fitted to the
   duration);
2. each robot's commands are cut where it is at rest or may stop at once (between the raster's moves)
   into segments, and the fleet (fleet.py, traffic.py)
   replays them in time order, a segment kept only if it, and resting after it, keeps the separation
   from every other robot's planned path, else the robot waits there (a wait only adds rest steps
   between two steps within one acceleration step of rest, so the wheel limits hold);
3. every firing instant of the re-timed paths whose step lies in the region (the planners' one
   arc-inside test) is a candidate, and kernel herding (placement.herd) picks as many as the raster
   would have fired, no two closer than the job's least dimple spacing. The blue-noise guard of the
   free placement is off: where the raster slows for a dense stroke it can fire at every instant,
   about a millimetre apart, and a guard of 0.55 / sqrt(local density) there left the strokes short
   (suite-7-06-text: 69 % of the dimples in the dense strokes against the target's 91 %, metric
   3.8e-3 against the raster's 6.4e-6).

Measured (one robot, the jobs' full durations; metric at the job's K, at K = 64, TV):
- suite-7-09-photo, 300 s, 783 dimples: raster 2.9e-5, 3.9e-5, 0.024; on lanes 1.5e-5, 2.4e-5, 0.020;
- suite-7-06-text, 1800 s, 4,364 dimples: raster 6.4e-6, 1.1e-5, 0.022; on lanes 3.7e-6, 4.8e-6, 0.017.
"""

from __future__ import annotations

import numpy as np
import shapely

from ..base import PlanningProblem, make_trajectory, segment_dimples, wheel_speeds
from .drive import Drive, centre_path
from .traffic import Traffic


def rest_segments(wheels: np.ndarray, a_dt: float) -> list[np.ndarray]:
    """Commands (m, 2) cut where the robot may wait: between two steps whose wheel speeds are both
    within the acceleration limit's change `a_dt` of rest (the raster's moves end and start so), so
    rest steps put between them keep every change within a_dt."""
    slow = np.max(np.abs(wheels), axis=1) <= a_dt
    cuts = [0] + [int(k) for k in np.flatnonzero(slow[1:] & slow[:-1]) + 1] + [len(wheels)]
    return [wheels[a:b] for a, b in zip(cuts[:-1], cuts[1:]) if b > a]


class LaneDriver:
    """One robot replaying its raster segments in order, each when it keeps clear of the others."""

    def __init__(self, problem: PlanningProblem, robot_index: int, wheels: np.ndarray):
        p = self.problem = problem
        self.index = robot_index
        self.segments = rest_segments(np.asarray(wheels, float), p.robot.max_accel_mm_s2 * p.timestep_s)
        self.next = 0
        self.pose = np.array(p.start_poses[robot_index], float)
        self.wheels = np.zeros((p.steps, 2))
        self.j, self.done = 0, False

    @property
    def finished(self) -> bool:
        """Every segment's move was replayed within the run."""
        return all(not np.any(s != 0.0) for s in self.segments[self.next:])

    def decide(self, traffic: Traffic) -> bool:
        if self.next >= len(self.segments):
            self.done = True
            return False
        segment = self.segments[self.next][:self.problem.steps - self.j]
        if np.any(self.segments[self.next][len(segment):] != 0.0):
            self.done = True                    # its move would end after the run
            return False
        poses, stray = centre_path(self.pose, segment, self.problem)
        if len(traffic.blockers(self.index, self.j, poses[:, :2], stray)):
            return False
        traffic.commit(self.index, self.j, poses[:, :2], stray)
        self.wheels[self.j:self.j + len(segment)] = segment
        self.pose, self.j, self.next = poses[-1], self.j + len(segment), self.next + 1
        return True

    def result(self) -> Drive:
        p = self.problem
        poses, _ = centre_path(np.array(p.start_poses[self.index], float), self.wheels, p)
        trajectory = make_trajectory(p.timestep_s, poses, self.wheels, np.zeros(p.steps + 1, bool), p.rate_hz,
                                     p.robot)
        return Drive(trajectory, 0, 0, np.zeros(0, int))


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
    p = problem
    out = []
    for i, d in enumerate(drives):
        tr = d.trajectory
        tool = np.zeros(len(tr.t_s), bool)
        tool[where[where[:, 0] == i, 1]] = True
        trajectory = make_trajectory(p.timestep_s, tr.pose, wheel_speeds(tr, p.robot)[:-1], tool, p.rate_hz, p.robot)
        out.append(Drive(trajectory, len(trajectory.dimples), 0, np.arange(len(trajectory.dimples))))
    return out
