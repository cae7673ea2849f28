"""The raster planner's solve: rows and their spacing, the work divided among the robots, each band
ordered, then the density scale lam fitted so the busiest robot finishes within the duration, the
runs padded to the duration and checked against the region.

lam is the largest value for which every robot finishes in time (one value for all robots, so the
density is continuous across bands): a secant in log lam on the steps the busiest run takes, bracketed,
after one re-split of the bands on the measured row and approach times."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..base import PlanningError, PlanningProblem, SolverStats, check_start, make_trajectory, tool_point
from ..output import PlanOutput, trajectory_result
from .bands import bands, components, split
from .check import check_inside
from .order import Router
from .result import RasterResult, unreached_note
from .rows import NO_PATH, NO_ROBOT, Segment, choose_frame, region_target, row_mask, unreached_segment
from .run import Move, Run, execute
from .settings import RasterSettings
from ..free_space import Space
from .spacing import TimeModel, choose_spacing

METHOD = "raster"


@dataclass
class Group:
    """The robots working one connected part of the row region (in band order), the part's rows, their
    bands (row indices in sweep order, one band per robot) and the sweep direction."""

    robots: np.ndarray
    rows: list[list[Segment]]
    bands: list[list[int]]
    direction: int


@dataclass
class BandPlan:
    """One robot's moves through its band, and the band's segments no clear path reaches."""

    robot: int
    group: int
    moves: list[Move]
    unreached: list[Segment]


WIDER_ROWS_ATTEMPTS = 4            # a path that does not fit at full speed is tried with rows 1.25x apart


class DoesNotFit(PlanningError):
    """The lawnmower path at this spacing takes longer than the duration even at full speed."""


class Planner:
    """One raster problem: its free space, row frame, time model and fitted target."""

    def __init__(self, problem: PlanningProblem, settings: RasterSettings):
        self.problem = problem
        self.settings = settings
        self.space = Space(problem, settings.check_spacing_mm)
        self.frame = choose_frame(problem, self.space)
        self.times = TimeModel(problem)
        self.coeffs = region_target(problem, *row_mask(problem, self.space)) if settings.fit_target \
            else problem.phi_k

    def solve(self, progress=None, output: PlanOutput | None = None) -> RasterResult:
        """The plan: every robot's run padded to the duration, checked inside the region, through
        `output`; with the spacing, the density scale and what no robot covers."""
        started = time.perf_counter()
        p = self.problem
        check_start(p, 0.0)
        router = Router(self.space, self.frame, p.robot.tool_offset_mm)
        starts_tool = tool_point(p.start_poses, p.robot.tool_offset_mm)
        at_least_mm = 0.0
        for attempt in range(WIDER_ROWS_ATTEMPTS + 1):
            rows, s, lam0, too_short = choose_spacing(p, self.space, self.frame, self.settings, self.coeffs,
                                                      self.times, at_least_mm)
            parts, orphans = components(rows, starts_tool, self.space, self.frame)
            groups, plans = self.divide(parts, lam0, s, starts_tool, router)
            try:
                lam, runs, evaluations = self.fit_scale(groups, plans, lam0, s, router)
                break
            except DoesNotFit:
                if attempt == WIDER_ROWS_ATTEMPTS:
                    raise
                at_least_mm = 1.25 * s          # the time model was short: fewer, wider rows
        by_robot = [None] * p.n_robots
        for plan_k, run in zip(plans, runs):
            by_robot[plan_k.robot] = run
        trajectories = []
        for i in range(p.n_robots):
            run = by_robot[i] if by_robot[i] is not None else Run(p.start_poses[i], p)
            trajectories.append(self.finish(run))
            if progress is not None:
                progress(p.duration_s * (i + 1) / p.n_robots, p.duration_s, float("nan"))
        check_inside(trajectories, p, self.space, self.settings.check_spacing_mm)
        unreached = too_short + [unreached_segment(g, self.frame, NO_ROBOT) for g in orphans]
        unreached += [unreached_segment(g, self.frame, NO_PATH) for plan_k in plans for g in plan_k.unreached]
        unreached = tuple(sorted(unreached, key=lambda u: (u.row, u.start_mm)))
        stats = SolverStats(solves=evaluations, failures=0, wall_s=time.perf_counter() - started,
                            notes=unreached_note(unreached))
        return RasterResult.extend(trajectory_result(p, trajectories, METHOD, stats, output, unreached),
                                   spacing_mm=s, row_axis=self.frame.axis, density_scale=lam)

    def divide(self, parts, lam: float, s: float, starts_tool: np.ndarray, router: Router
               ) -> tuple[list[Group], list[BandPlan]]:
        """Per connected part of the region: its robots, their bands and sweep direction; and each
        robot's moves through its band."""
        p = self.problem
        groups, plans = [], []
        for gi, (ids, rows_c) in enumerate(parts):
            band_rows, direction, order = bands(rows_c, lam, s, starts_tool[ids], self.frame, self.times)
            groups.append(Group(ids[order], rows_c, band_rows, direction))
            for k, band in enumerate(band_rows):
                robot = int(ids[order][k])
                moves, lost = router.sweep(band, direction, rows_c, p.start_poses[robot][:2], s)
                plans.append(BandPlan(robot, gi, moves, lost))
        return groups, plans

    def rebalance(self, groups: list[Group], plans: list[BandPlan], runs: list[Run], s: float,
                  router: Router) -> bool:
        """Re-split the bands on the measured times of rows and approaches; whether any band changed."""
        changed = False
        for gi, group in enumerate(groups):
            mine = [k for k in range(len(plans)) if plans[k].group == gi]
            work = np.zeros(len(group.rows))
            for k in mine:
                for j, t in runs[k].row_s.items():
                    work[j] = t
            fixed = [runs[k].approach_s for k in mine]
            new_bands = [band[::group.direction] for band in split(work, fixed)]
            if new_bands != group.bands:
                changed = True
                group.bands = new_bands
                for k, band in zip(mine, new_bands):
                    plans[k].moves, plans[k].unreached = router.sweep(
                        band, group.direction, group.rows, self.problem.start_poses[plans[k].robot][:2], s)
        return changed

    def fit_scale(self, groups: list[Group], plans: list[BandPlan], lam: float, s: float, router: Router
                  ) -> tuple[float, list[Run], int]:
        """The largest lam with every robot done within the duration (secant in log lam, then
        bisection), its runs and how many times the bands were executed."""
        p = self.problem
        steps = p.steps
        evaluations = 0

        def runs_for(lam):
            nonlocal evaluations
            evaluations += 1
            out = [execute(plan_k.moves, p.start_poses[plan_k.robot], p, self.frame, lam, s,
                           self.settings.brake_fraction) for plan_k in plans]
            return out, max(len(r.wheels) for r in out)

        good, bad = None, None
        history = []
        rebalanced = p.n_robots == 1
        for _ in range(self.settings.time_iterations):
            runs, used = runs_for(lam)
            if not rebalanced:
                rebalanced = True       # once
                if self.rebalance(groups, plans, runs, s, router):
                    runs, used = runs_for(lam)
            history.append((lam, used))
            if used <= steps:
                if good is None or lam > good[0]:
                    good = (lam, runs)
                if used >= steps - max(2, 0.002 * steps):
                    break
            else:
                bad = lam if bad is None else min(bad, lam)
            # next guess: secant on (log lam, steps used) through the two latest points, bracketed
            if len(history) >= 2 and history[-1][1] != history[-2][1]:
                (l1, t1), (l2, t2) = history[-2], history[-1]
                x = math.log(l2) + (steps - 0.5 * max(2, 0.002 * steps) - t2) * \
                    (math.log(l2) - math.log(l1)) / (t2 - t1)
                nxt = math.exp(x)
            else:
                nxt = lam * (steps / max(used, 1)) ** 1.5
            lo_b = good[0] if good else 0.0
            if bad is not None and not (lo_b < nxt < bad):
                nxt = 0.5 * (lo_b + bad) if good else bad * 0.7
            elif nxt <= lo_b:
                nxt = lo_b * 1.05
            lam = nxt
        while good is None:
            lam *= 0.6
            runs, used = runs_for(lam)
            if used <= steps:
                good = (lam, runs)
            if lam < 1e-12:
                raise DoesNotFit(f"raster: the lawnmower path does not fit in the duration (rows {s:.3g} mm "
                                 "apart, at full speed)")
        return good[0], good[1], evaluations

    def finish(self, run: Run):
        """Pad with rest to the duration and build the records."""
        p = self.problem
        steps = p.steps
        wheels = list(run.wheels[:steps]) + [(0.0, 0.0)] * max(0, steps - len(run.wheels))
        tool = list(run.tool[:steps]) + [False] * max(0, steps - len(run.tool))
        poses = run.poses[:steps + 1]
        poses = [tuple(q) for q in poses] + [tuple(poses[-1])] * (steps + 1 - len(poses))
        return make_trajectory(p.timestep_s, np.array(poses), np.array(wheels), np.array(tool + [False]),
                               p.rate_hz, p.robot)


def plan(problem: PlanningProblem, progress=None, settings: RasterSettings = RasterSettings(),
         output: PlanOutput | None = None) -> RasterResult:
    """The raster (lawnmower) plan of the problem: method name 'raster'; records go to `output`."""
    return Planner(problem, settings).solve(progress, output)
