"""The fleet's planned centre paths, each held at rest from where its plan ends, and the test a new move
must pass against them: the robots keep `separation_mm` between centres at every step and between.

Every robot's path is its committed moves, then a rest at the last pose until the end of the run (a
robot that is not told to move stays where it is). A move is accepted only if, with the rest after it,
it keeps the separation from every other robot's path so extended over the whole remaining run. So
every pair is apart over the whole run after every accepted move (by induction from apart starts): a
robot that finds no clear move stays put, which was checked already, whoever moves later and whatever
the order in which robots are planned.

Inside a step a centre moves along an arc at constant speed; it strays from the uniform motion along
the chord by at most |v| |w| dt^2 / 8 (the linear interpolation error, |P''| = |v| |w|: 0 for the
straight drives and turns in place of a rest-to-rest move). So the least distance in a step is at
least the exact least distance of the two uniform chord motions less both strays.
"""

from __future__ import annotations

import numpy as np

from .._separation import segment_pair_distance
from ..base import PlanningProblem


def least_gap_mm(a: np.ndarray, b: np.ndarray, stray_a: np.ndarray, stray_b: np.ndarray) -> np.ndarray:
    """Least centre distance (...,) over records a, b (..., L + 1, 2) and the steps between them, whose
    arcs stray from the chords by at most stray_a, stray_b (..., L)."""
    d = np.sqrt(np.sum((a - b) ** 2, axis=-1)).min(axis=-1)
    if a.shape[-2] < 2:
        return d
    between = segment_pair_distance(a[..., :-1, :], a[..., 1:, :], b[..., :-1, :], b[..., 1:, :])
    return np.minimum(d, (between - stray_a - stray_b).min(axis=-1))


def stray_mm(wheels: np.ndarray, dt_s: float, wheel_base_mm: float) -> np.ndarray:
    """How far (m,) each step's arc strays from uniform motion along its chord: |v| |w| dt^2 / 8."""
    v = 0.5 * (wheels[:, 0] + wheels[:, 1])
    w = (wheels[:, 1] - wheels[:, 0]) / wheel_base_mm
    return np.abs(v * w) * dt_s * dt_s / 8.0


class Traffic:
    """Centre paths (N, steps + 1, 2) and their strays (N, steps) of the fleet as planned so far."""

    def __init__(self, problem: PlanningProblem, buffer_mm: float = 0.0, members=None):
        """`members`: the robots that share the workpiece (default all; a robot planned as if alone)."""
        p = problem
        self.members = list(range(p.n_robots)) if members is None else list(members)
        self.steps = p.steps
        starts = np.asarray(p.start_poses, float)[:, :2]
        self.centres = np.repeat(starts[:, None, :], p.steps + 1, axis=1)
        self.stray = np.zeros((p.n_robots, p.steps))
        self.moving_until = np.zeros(p.n_robots, int)   # from this record on, the robot rests
        start_gap = np.hypot(*(starts[:, None] - starts[None]).transpose(2, 0, 1))
        # a pair that starts closer than the separation may not close in further (verify reports it)
        self.need_mm = np.minimum(p.separation_mm + buffer_mm, start_gap)

    def extended(self, j: int, path: np.ndarray, stray: np.ndarray, until: int) -> tuple[np.ndarray, np.ndarray]:
        """A path (m + 1, 2) from record j with strays (m,), cut at the run's end, held to record `until`
        (>= where it ends)."""
        n = min(j + len(stray), self.steps) - j
        centres = np.empty((until - j + 1, 2))
        centres[:n + 1] = path[:n + 1]
        centres[n + 1:] = path[n]
        s = np.zeros(until - j)
        s[:n] = stray[:n]
        return centres, s

    def clear(self, robot: int, j: int, path: np.ndarray, stray: np.ndarray) -> bool:
        """Whether robot `robot`, at path[0] at record j, may move along path (m + 1, 2) with strays
        (m,) and then rest: apart from every other robot from record j to the end."""
        return not len(self.blockers(robot, j, path, stray))

    def blockers(self, robot: int, j: int, path: np.ndarray, stray: np.ndarray) -> np.ndarray:
        """The other robots (indices, ascending) that the move (as in `clear`) would come too close to."""
        others = np.array([k for k in self.members if k != robot], int)
        if not len(others):
            return others
        end = min(j + len(stray), self.steps)
        until = max(end, int(self.moving_until[others].max()), j)
        own, own_stray = self.extended(j, path, stray, until)
        gap = least_gap_mm(own[None], self.centres[others, j:until + 1], own_stray[None],
                           self.stray[others, j:until])
        return others[gap < self.need_mm[robot, others]]

    def moving_after(self, robots, j: int) -> bool:
        """Whether any of `robots` still moves after record j by its planned path (else they rest there
        until they plan a new move)."""
        return any(self.moving_until[k] > j for k in robots)

    def commit(self, robot: int, j: int, path: np.ndarray, stray: np.ndarray) -> None:
        """Make the move the robot's plan from record j on (then a rest to the end)."""
        end = min(j + len(stray), self.steps)
        own, own_stray = self.extended(j, path, stray, self.steps)
        self.centres[robot, j:] = own
        self.stray[robot, j:] = own_stray
        moved = np.flatnonzero(np.any(own[1:end - j + 1] != own[:end - j], axis=1))
        self.moving_until[robot] = j + int(moved[-1]) + 1 if len(moved) else min(self.moving_until[robot], j)
