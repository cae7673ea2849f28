"""Where a planner's executed steps go: records, dimples and coefficient sums, segment by segment.

A planner hands each executed segment (a round of the ergodic planner, or a whole trajectory) to a
`PlanOutput`. The output turns it into the robots' records (pose, the command held until the next
record, tool flag) and the dimples placed on it, adds both to running coefficient sums, and passes the
rows to a store: `MemoryStore` keeps them for a `PlanResult` in memory; the plan folder's streaming
writer (ergoplan.plan_writer.StreamingPlanWriter) appends them to the robots' files, so a run of hours holds
no more than one segment. The sums are all the figures need (time averages and dimple averages), and
segments are fixed by the run (not by where or how often it is solved or saved), so every store sees
the same numbers to the bit.
"""

from __future__ import annotations

import numpy as np

from ..ergodic import sums_per_robot
from .base import (PlanningProblem, PlanResult, RobotTrajectory, SolverStats, Unreached, body_speeds,
                   segment_dimples, tool_point)


class MemoryStore:
    """Keeps every row: the trajectories of a PlanResult."""

    def __init__(self, n_robots: int):
        self.parts: list[list[tuple]] = [[] for _ in range(n_robots)]

    def append(self, i: int, t_s, pose, speed_mm_s, turn_rad_s, tool_on, dimples) -> None:
        self.parts[i].append((t_s, pose, speed_mm_s, turn_rad_s, tool_on, dimples))

    def snapshot(self):
        return [list(p) for p in self.parts]

    def restore(self, snapshot) -> None:
        self.parts = [list(p) for p in snapshot]

    def trajectories(self, robot) -> tuple[RobotTrajectory, ...]:
        out = []
        for parts in self.parts:
            t_s, pose, speed, turn, tool, dimples = (np.concatenate(column) for column in zip(*parts))
            out.append(RobotTrajectory(t_s=t_s, pose=pose, tool_xy=tool_point(pose, robot.tool_offset_mm),
                                       speed_mm_s=speed, turn_rad_s=turn, tool_on=tool.astype(bool),
                                       dimples=dimples.reshape(-1, 3)))
        return tuple(out)


class PlanOutput:
    """Running per-robot coefficient sums over the rows handed to `store`.

    Trajectory sums: step j with the tool on contributes F_k at its end point (the planners' own
    convention); dimple sums: F_k at every dimple."""

    def __init__(self, problem: PlanningProblem, store=None):
        self.problem = problem
        self.store = MemoryStore(problem.n_robots) if store is None else store
        N, K = problem.n_robots, problem.basis.K
        self.path_sums = np.zeros((N, K, K))
        self.path_steps = np.zeros(N, dtype=np.int64)
        self.dimple_sums = np.zeros((N, K, K))
        self.dimple_counts = np.zeros(N, dtype=np.int64)

    def add_steps(self, k0: int, poses: np.ndarray, wheels: np.ndarray, tool_on: np.ndarray) -> None:
        """Steps k0 .. k0 + s - 1 of every robot: poses (N, s + 1, 3) from step k0's start to the
        segment's end, the wheel speeds held on each step (N, s, 2), the tool flag of each step (N, s).
        Dimples fall at the fixed-phase instants n / rate_hz (base.segment_dimples)."""
        p = self.problem
        t_s = (k0 + np.arange(wheels.shape[1] + 1)) * p.timestep_s
        times, dimple_xy, placed = segment_dimples(t_s, poses, wheels, tool_on, p.rate_hz, p.robot)
        ends = tool_point(poses[:, 1:], p.robot.tool_offset_mm)
        self._add(ends, tool_on, dimple_xy, placed)
        speed, turn = body_speeds(wheels, p.robot.wheel_base_mm)
        for i in range(p.n_robots):
            dimples = np.column_stack([times[placed[i]], dimple_xy[i][placed[i]]])
            self.store.append(i, t_s[:-1], poses[i, :-1], speed[i], turn[i], tool_on[i], dimples)

    def finish(self, poses: np.ndarray, tool_on: np.ndarray) -> None:
        """The last record of every robot (N, 3): standing still, the tool flag as for a next step."""
        t_s = np.array([self.problem.steps * self.problem.timestep_s])
        for i in range(self.problem.n_robots):
            self.store.append(i, t_s, poses[i][None], np.zeros(1), np.zeros(1), np.array([bool(tool_on[i])]),
                              np.zeros((0, 3)))

    def add_trajectory(self, i: int, trajectory: RobotTrajectory) -> None:
        """A whole trajectory of robot i at once (planners that build theirs in memory)."""
        tr = trajectory
        rows = slice(i, i + 1)
        self._add(tr.tool_xy[None, 1:], tr.tool_on[None, :-1], tr.dimples[None, :, 1:],
                  np.ones((1, len(tr.dimples)), dtype=bool), rows)
        self.store.append(i, tr.t_s, tr.pose, tr.speed_mm_s, tr.turn_rad_s, tr.tool_on, tr.dimples)

    def _add(self, path_points, path_on, dimple_points, dimple_on, rows=slice(None)) -> None:
        """Sums over the path points (n, m, 2) where path_on (n, m) and the dimples (n, d, 2) where
        dimple_on (n, d), for the robots `rows`."""
        basis = self.problem.basis
        self.path_sums[rows] += sums_per_robot(path_points, basis, path_on)
        self.path_steps[rows] += np.count_nonzero(path_on, axis=1)
        self.dimple_sums[rows] += sums_per_robot(dimple_points, basis, dimple_on)
        self.dimple_counts[rows] += np.count_nonzero(dimple_on, axis=1)

    def coefficients(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-robot (N, K, K) tool-on time-average and dimple-average coefficients (zero when empty)."""
        return (self.path_sums / np.maximum(self.path_steps, 1)[:, None, None],
                self.dimple_sums / np.maximum(self.dimple_counts, 1)[:, None, None])

    def result(self, method: str, stats: SolverStats, unreached: tuple[Unreached, ...] = ()) -> PlanResult:
        traj_c, dimple_c = self.coefficients()
        return PlanResult(trajectories=self.trajectories(), stats=stats, method=method,
                          trajectory_coefficients=traj_c, dimple_coefficients=dimple_c,
                          trajectory_steps=self.path_steps.copy(), dimple_counts=self.dimple_counts.copy(),
                          unreached=unreached)

    def trajectories(self) -> tuple[RobotTrajectory, ...]:
        """The trajectories, when the store keeps them; () when they went to files."""
        return self.store.trajectories(self.problem.robot) if isinstance(self.store, MemoryStore) else ()

    def snapshot(self) -> dict:
        """What a checkpoint needs to continue this output."""
        return {"path_sums": self.path_sums.copy(), "path_steps": self.path_steps.copy(),
                "dimple_sums": self.dimple_sums.copy(), "dimple_counts": self.dimple_counts.copy(),
                "store": self.store.snapshot()}

    def restore(self, snapshot: dict) -> None:
        self.path_sums, self.path_steps = snapshot["path_sums"].copy(), snapshot["path_steps"].copy()
        self.dimple_sums, self.dimple_counts = snapshot["dimple_sums"].copy(), snapshot["dimple_counts"].copy()
        self.store.restore(snapshot["store"])


def trajectory_result(problem: PlanningProblem, trajectories, method: str, stats: SolverStats,
                      output: PlanOutput | None = None, unreached: tuple[Unreached, ...] = ()) -> PlanResult:
    """The result of a planner that built its trajectories in memory, passed through `output`."""
    output = output or PlanOutput(problem)
    for i, trajectory in enumerate(trajectories):
        output.add_trajectory(i, trajectory)
    return output.result(method, stats, unreached)
