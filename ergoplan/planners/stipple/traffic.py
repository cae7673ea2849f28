"""The fleet's planned centre paths, each held at rest from where its plan ends, and the test a new move
must pass against them: the robots keep `separation_mm` between centres at every step and between.

Every robot's path is its committed moves, then a rest at the last pose until the end of the run (a
robot that is not told to move stays where it is). A move is accepted only if, with the rest after it,
it keeps the separation from every other robot's path so extended over the whole remaining run. So
every pair is apart over the whole run after every accepted move (by induction from apart starts): a
robot that finds no clear move stays put, which was checked already, whoever moves later and whatever
the order in which robots are planned.

Between two records the centres move along arcs at their step's speed |v| (constant in a step), so the
distance changes by at most (|v_a| + |v_b|) dt over the step; from d_0 and d_1 at its ends it is
at least min(d_0, d_1, (d_0 + d_1 - (|v_a| + |v_b|) dt) / 2) inside it: the bound the test uses.
"""

from __future__ import annotations

import numpy as np

from ..base import PlanningProblem


def least_gap_mm(a: np.ndarray, b: np.ndarray, speed_a: np.ndarray, speed_b: np.ndarray, dt_s: float
                 ) -> np.ndarray:
    """Least centre distance (...,) over records a, b (..., L + 1, 2) and the steps between them at
    centre speeds (..., L), by the bound in the module docstring."""
    d = np.sqrt(np.sum((a - b) ** 2, axis=-1))
    if d.shape[-1] < 2:
        return d.min(axis=-1)
    between = 0.5 * (d[..., :-1] + d[..., 1:] - (speed_a + speed_b) * dt_s)
    return np.minimum(d.min(axis=-1), between.min(axis=-1))


class Traffic:
    """Centre paths (N, steps + 1, 2) and centre speeds (N, steps) of the fleet as planned so far."""

    def __init__(self, problem: PlanningProblem, buffer_mm: float = 0.0, members=None):
        """`members`: the robots that share the workpiece (default all; a robot planned as if alone)."""
        p = problem
        self.members = list(range(p.n_robots)) if members is None else list(members)
        self.dt = p.timestep_s
        self.steps = p.steps
        starts = np.asarray(p.start_poses, float)[:, :2]
        self.centres = np.repeat(starts[:, None, :], p.steps + 1, axis=1)
        self.speeds = np.zeros((p.n_robots, p.steps))
        self.moving_until = np.zeros(p.n_robots, int)   # from this record on, the robot rests
        start_gap = np.hypot(*(starts[:, None] - starts[None]).transpose(2, 0, 1))
        # a pair that starts closer than the separation may not close in further (verify reports it)
        self.need_mm = np.minimum(p.separation_mm + buffer_mm, start_gap)

    def extended(self, j: int, path: np.ndarray, speeds: np.ndarray, until: int) -> tuple[np.ndarray, np.ndarray]:
        """A path (m + 1, 2) from record j at speeds (m,), cut at the run's end, held to record `until`."""
        end = min(j + len(speeds), self.steps)
        centres = np.empty((until - j + 1, 2))
        n = min(end, until) - j + 1
        centres[:n] = path[:n]
        centres[n:] = path[end - j]
        v = np.zeros(until - j)
        v[:n - 1] = speeds[:n - 1]
        return centres, v

    def clear(self, robot: int, j: int, path: np.ndarray, speeds: np.ndarray) -> bool:
        """Whether robot `robot`, at path[0] at record j, may move along path (m + 1, 2) at centre speeds
        (m,) and then rest: apart from every other robot from record j to the end."""
        others = np.array([k for k in self.members if k != robot], int)
        if not len(others):
            return True
        end = min(j + len(speeds), self.steps)
        until = max(end, int(self.moving_until[others].max()), j)
        own, own_v = self.extended(j, path, speeds, until)
        gap = least_gap_mm(own[None], self.centres[others, j:until + 1], own_v[None],
                           self.speeds[others, j:until], self.dt)
        return bool(np.all(gap >= self.need_mm[robot, others]))

    def commit(self, robot: int, j: int, path: np.ndarray, speeds: np.ndarray) -> None:
        """Make the move the robot's plan from record j on (then a rest to the end)."""
        end = min(j + len(speeds), self.steps)
        own, own_v = self.extended(j, path, speeds, self.steps)
        self.centres[robot, j:] = own
        self.speeds[robot, j:] = own_v
        self.moving_until[robot] = end if np.any(own_v[:end - j] != 0) else min(self.moving_until[robot], j)
