"""Stipple, then route: a dimple-level planner (`--method stipple`).

1. placement: an equal-mass blue-noise dimple set for the budget (robots x rate x duration), kernel
   herding with a spacing guard, every dimple at least `clearance_mm` inside the tool region (exact);
2. split: equal counts per robot in compact box cells (recursive bisection), parts to the nearest robot;
3. tour: each robot's dimples in an open path from its start (nearest neighbour, then 2-opt);
4. drive: whole firing periods per hop under the wheel limits, tracked on the plan's step grid.

The wheel limits, not the path length, set how many periods a hop takes: the heading must follow the
tour's turns, and a zigzag through blue noise asks for ~2-3 periods per dimple whatever the spacing.
So the set is placed again with the count that fits (`fit_rounds` times, scaled by what fitted);
dimples that still do not fit are reported in the result's notes, not dropped silently.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ...ergodic import reconstruct
from ..base import PlanningError, PlanningProblem, PlanResult, SolverStats, check_start, tool_point
from ..output import PlanOutput, trajectory_result
from .drive import drive_robot
from .placement import place
from .split import assign
from .tour import nearest_neighbour, two_opt

METHOD = "stipple"


@dataclass(frozen=True)
class StippleSettings:
    """Tuning of the stipple planner (defaults are the measured ones)."""

    clearance_mm: float = 1.5      # dimples at least this far inside the region (the path bends between)
    fit_rounds: int = 3            # placements with the count scaled to what fitted
    fit_margin: float = 0.985      # the scaled count, times this


def target_grid(problem: PlanningProblem) -> np.ndarray:
    """The target density grid: the problem's own, else its series clipped at zero."""
    if problem.target_density is not None:
        return np.asarray(problem.target_density, float)
    grid = reconstruct(problem.phi_k, problem.basis, (200, 200))
    return np.maximum(grid, 0.0)


def plan(problem: PlanningProblem, progress=None, output: PlanOutput | None = None,
         settings: StippleSettings = StippleSettings()) -> PlanResult:
    p = problem
    started = time.perf_counter()
    if p.timestep_s > 1.0 / p.rate_hz + 1e-9:
        raise PlanningError(f"stipple: the plan step ({p.timestep_s:g} s) must not exceed the firing period "
                            f"({1.0 / p.rate_hz:.4f} s): each step holds at most one dimple")
    if p.region is None:
        raise PlanningError("stipple: the problem carries no exact tool region")
    check_start(p)
    budget = int(math.floor(p.duration_s * p.rate_hz + 1e-9)) * p.n_robots
    target = target_grid(p)
    starts = tool_point(p.start_poses, p.robot.tool_offset_mm)
    count = budget
    for round_ in range(settings.fit_rounds):
        placement = place(target, p.region, p.width_mm, p.height_mm, count, p.min_dimple_spacing_mm,
                          settings.clearance_mm)
        parts = assign(placement.points_mm, starts)
        drives = []
        for i, part in enumerate(parts):
            pts = placement.points_mm[part]
            order = two_opt(pts, nearest_neighbour(pts, starts[i]))
            drives.append(drive_robot(p, i, pts[order]))
        dropped = sum(d.dropped for d in drives)
        if progress is not None:
            progress(p.duration_s * (round_ + 1) / settings.fit_rounds, p.duration_s, float("nan"))
        if dropped == 0 or round_ == settings.fit_rounds - 1:
            break
        placed = count - dropped
        count = max(p.n_robots, int(placed * settings.fit_margin))
    notes = [f"stipple: {count} dimples placed of a budget of {budget} ({count / budget:.0%}: the wheel "
             f"limits set the periods per hop)"]
    if dropped:
        notes.append(f"stipple: {dropped} placed dimples do not fit in {p.duration_s:g} s and are not planned")
    errors = np.concatenate([d.error_mm for d in drives] + [np.zeros(0)])
    if len(errors):
        notes.append(f"stipple: fired dimples lie {np.nanmedian(errors):.3f} mm (median), "
                     f"{np.nanmax(errors):.3f} mm (max) from their stipple points")
    stats = SolverStats(solves=0, failures=0, wall_s=time.perf_counter() - started, notes=tuple(notes))
    return trajectory_result(p, [d.trajectory for d in drives], METHOD, stats, output)
