"""Stipple, then route: a dimple-level planner (`--method stipple`).

1. placement: an equal-mass blue-noise dimple set for the budget (robots x rate x duration), kernel
   herding with a spacing guard, every dimple at least `clearance_mm` inside the tool region (exact);
2. split: compact box cells (recursive bisection), parts to the nearest robot, equal counts in the first
   round, then sized by how fast each robot got through its part in the last one (`paced_shares`,
   damped by the geometric mean with the shares before), so they would finish together;
   each tour runs from its robot's start or towards it, whichever brings the robots' lone drives near
   each other (within the separation + `apart_margin_mm`) at the fewest records;
3. tour: each robot's dimples in an open path from its start (nearest neighbour, 2-opt, then 2-opt on
   the steps the drive takes: turns between lines, at least a firing step each, and hops; tour.py);
4. drive: rest to rest, whole firing periods per hop under the wheel limits (drive.py), the robots'
   moves decided in time order (fleet.py), each only if it and the rest after it keep the separation
   from every other robot's planned path, at the records and between (traffic.py); a robot blocked
   twice while the robots in its way stand still (a standoff) drives back to its start to make way.

On lanes (`StippleSettings.lanes`, on; lanes.py): the raster's lanes, re-timed to keep the robots
apart (a robot kept waiting leaves the raster's order for the nearest lane still to do; in a standoff,
and when done, it drives aside) and fired where herding on their firing instants says, are planned
first; where they finish in the run, the plan is whichever of the two (lanes, rest to rest) has the
lower dimple metric at K = 64 (`sharp_metrics`). Measured at the suite jobs' full durations: the
lanes win on 5 of 7 (one robot: suite-7-09-photo 2.3e-5 against 2.9e-4, suite-7-06-text 6.2e-6
against 2.7e-5; three or four: suite-7-02-photo 5.7e-6 against 2.5e-4, -07 1.2e-5 against 1.0e-4,
-08 1.2e-5 against 2.8e-4) and lose where herding must fire most instants of lanes that slowed for
strokes (suite-7-05-text 2.0e-4 against 1.7e-5; suite-7-04 8.7e-5 against 4.1e-5).

With `StippleSettings(drive="smooth")` (opt-in) steps 3-4 are serpentine bands (bands.py) driven
without stopping by a receding window NLP that passes each dimple exactly at a firing instant
(smooth.py). Measured on club (120 s, 4 robots, first_fraction 0.3, 2 fit rounds), before the fleet
kept robots apart: 516 of 1,872 dimples (3.6 periods per dimple; rest to rest 283, 6.6), metric 2.3e-5
at K = 24 and 5.0e-5 at K = 64, TV 0.037, but 17 contacts. Kept apart (a window is refused when it or
braking after it comes near another robot's path, and the robot falls back to rest to rest), with the
defaults: 241 placed of a set of 260 that did not all fit, no contact, metric 2.6e-3 at K = 24, 1,095 s
of wall time; so rest to rest stays the default. The band's zigzag still limits it: at one dimple per
period a robot's cell asks ~38 mm/s, where the wheel speed limit leaves ~24 degrees of turn per period.

The wheel limits, not the path length, set how many periods a hop takes: the heading must follow the
tour's turns, and a zigzag through blue noise asks for several periods per dimple whatever the spacing.
So the set is placed again with the count that fits (scaled by what fitted, then bisected between the
most that all fitted and the least that did not, `fit_rounds` placements at most); the largest set that
fitted is planned (if none did, the one that dropped the least share), and dimples that do not fit are
reported (the result's `unreached`, and its notes), not dropped silently.

Where the time goes (bench/stipple_pace.py, club, 120 s, 4 robots, rest to rest): 349 of 1,872 dimples;
of the robots' firing periods 61 % drive hops, 33 % turn in place, 1 % hold for a firing instant, 5 % idle
at the end. Each robot driven alone through the same parts takes 88-96 % of the fleet's time (dog 84-100 %): the wheel
limits, not the traffic, bound the count (about 4.5 periods per dimple). Before the standoff, the
tours' directions by close records and the paced parts: 275 (63 % drive, 29 % turn, 7 % idle).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

from ...ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients
from ..base import (PlanningError, PlanningProblem, PlanResult, SolverStats, Unreached, check_start, target_grid,
                    tool_point)
from ..output import PlanOutput, trajectory_result
from ..raster import plan as raster_plan
from .drive import Detours, RestDriver, drive_robot, step_costs
from .fleet import drive_fleet
from .bands import serpentine
from .lanes import fired, firing_candidates, lane_fleet
from .placement import herd, place
from .smooth import SmoothDriver, SmoothSettings, WindowSolver, steps_inside
from .split import assign
from .tour import nearest_neighbour, two_opt, two_opt_turns

METHOD = "stipple"
SHARP_K = 64                       # the lanes and the rest-to-rest plan are compared at this K
NOT_PLANNED = "placed, but no hop reaches it within the plan's duration"


@dataclass(frozen=True)
class StippleSettings:
    """Tuning of the stipple planner (defaults are the measured ones)."""

    clearance_mm: float = 1.5      # dimples at least this far inside the region (the path bends between)
    fit_rounds: int = 7            # placements with the count scaled to what fitted, then bisected
    fit_margin: float = 0.95       # the scaled count, times this
    fit_tolerance: float = 0.03    # bisection ends when what fits and what does not are this close
    first_fraction: float = 1.0    # of the budget: the first placement's count
    drive: str = "rest"            # "rest": 2-opt tour, rest to rest; "smooth": serpentine bands, no stops
    lanes: bool = True             # first the raster's lanes, fired by herding (lanes.py), where they fit
    lanes_margin_mm: float = 1.5   # ... planned this far inside the region (the twin's worst tracking error)
    band_width_fraction: float = 0.6   # smooth: band width over the part's mean dimple spacing
    pace_parts: bool = True        # after a round, parts sized so the robots would finish together
    apart_margin_mm: float = 30.0  # tours' directions: fewest records of two lone drives within separation + this


def least_separation(centres) -> float:
    """Least distance between two robots' centres at the records."""
    best = math.inf
    for a in range(len(centres)):
        for b in range(a + 1, len(centres)):
            best = min(best, float(np.min(np.hypot(*(centres[a] - centres[b]).T))))
    return best


def close_records(a: np.ndarray, b: np.ndarray, near_mm: float) -> int:
    """Records (of centres a, b (M, 2)) at which two robots are closer than near_mm."""
    return int(np.count_nonzero(np.hypot(*(a - b).T) < near_mm))


def keep_apart(options, near_mm: float) -> tuple[tuple[int, ...], int]:
    """Which direction of each robot's tour (from its start, or ending there) has the fewest records at
    which two robots' drives, each driven alone, come within near_mm (ties: the bodies' centres farthest
    apart at the records): every combination (2^N; greedy, robot by robot, past 8). Few such records,
    not the single closest one, is what leaves the fleet little to wait for."""
    poses = [[d.trajectory.pose[:, :2] for _, d in robot] for robot in options]
    n = len(options)
    pairs = {(a, b, ca, cb): close_records(poses[a][ca], poses[b][cb], near_mm)
             for a, b in itertools.combinations(range(n), 2)
             for ca in range(len(options[a])) for cb in range(len(options[b]))}

    def cost(choice):
        close = sum(pairs[a, b, choice[a], choice[b]] for a, b in itertools.combinations(range(len(choice)), 2))
        return close, -least_separation([poses[i][c] for i, c in enumerate(choice)])
    if n < 2:
        return (0,) * n, 0
    if n <= 8:
        choice = min(itertools.product(*[range(len(o)) for o in options]), key=cost)
    else:
        choice = []
        for i in range(n):
            choice.append(min(range(len(options[i])), key=lambda c: cost(choice + [c])))
        choice = tuple(choice)
    return choice, cost(choice)[0]


def route_rest_to_rest(p: PlanningProblem, points_mm: np.ndarray, parts, starts, near_mm: float,
                       detours: Detours | None = None):
    """Each robot's part in a 2-opt tour, from its start or towards it (whichever brings the lone drives
    within near_mm at the fewest records: `keep_apart`), driven rest to rest: (the parts in visiting
    order, the drives)."""
    options = []
    turn_cost, length_cost = step_costs(p)
    for i, part in enumerate(parts):
        pts = points_mm[part]
        tour = two_opt(pts, nearest_neighbour(pts, starts[i]))
        order = part[two_opt_turns(pts, tour, starts[i], turn_cost, length_cost)]
        options.append([(order, drive_robot(p, i, points_mm[order], detours))])
        if p.n_robots > 1:
            back = order[::-1]
            options[-1].append((back, drive_robot(p, i, points_mm[back], detours)))
    choice, _ = keep_apart(options, near_mm)
    parts = [options[i][c][0] for i, c in enumerate(choice)]
    return parts, drive_fleet(p, [RestDriver(p, i, points_mm[order], detours=detours)
                                  for i, order in enumerate(parts)])


def paced_shares(parts, drives, duration_s: float) -> np.ndarray:
    """Per robot, the dimples a second it got through its part at (its count over the time its last
    dimple fired, stretched by the share it did not place; its count over the whole run if it placed
    none), over the fleet's mean: the shares that would have all robots finish together."""
    rates = []
    for part, d in zip(parts, drives):
        finish_s = d.trajectory.dimples[-1, 0] * len(part) / d.placed if d.placed else duration_s * max(len(part), 1)
        rates.append(len(part) / max(finish_s, 1e-9))
    rates = np.array(rates, float)
    return rates / rates.mean() if rates.mean() > 0 else np.ones(len(rates))


def next_count(count: int, dropped: int, fitted: int | None, failed: int | None, n_robots: int,
               settings: StippleSettings) -> int | None:
    """The count to place next: until a set fits all, what fitted times `fit_margin`; then halfway
    between the most that fitted and the least that did not, until they are `fit_tolerance` apart
    (None: stop)."""
    if fitted is None:
        nxt = max(n_robots, int((count - dropped) * settings.fit_margin))
        return None if nxt >= count else nxt
    if failed is None or failed - fitted <= max(n_robots, settings.fit_tolerance * fitted):
        return None
    return (fitted + failed) // 2


def sharp_metrics(p: PlanningProblem, *plans) -> list[float]:
    """Per plan (its drives), the dimple metric against the target grid at K = SHARP_K (inf: none)."""
    basis = FourierBasis(SHARP_K, p.width_mm, p.height_mm)
    phi = density_coefficients(target_grid(p), basis)
    out = []
    for drives in plans:
        points = np.concatenate([d.trajectory.dimples[:, 1:3] for d in drives])
        out.append(float(ergodic_metric(point_coefficients(points, basis), phi, basis)) if len(points) else math.inf)
    return out


def eroded(p: PlanningProblem, margin_mm: float) -> PlanningProblem:
    """The problem with its region (and distance field) margin_mm further inside."""
    if margin_mm <= 0:
        return p
    region = p.region.buffer(-margin_mm, join_style="mitre")
    return dataclasses.replace(p, region=region, sdf=dataclasses.replace(p.sdf, values=p.sdf.values - margin_mm))


def plan_on_lanes(p: PlanningProblem, margin_mm: float, detours: Detours, fractions=(1.0, 0.9, 0.8, 0.7)):
    """The raster's lanes re-timed to keep the robots apart and fired by herding (lanes.py): (drives,
    the raster's unreached, notes), or None with why when the raster does not fit the duration or the
    re-timed lanes do not all finish in it. The raster is fitted to `fractions` of the duration in
    turn, leaving the rest for the waits, until its lanes, kept apart, finish; it plans margin_mm
    inside the region, so the tool stays in it as built (the twin tracks within 1.4 mm)."""
    why = "no lanes"
    inner = eroded(p, margin_mm)
    for fraction in fractions:
        steps = int(round(fraction * p.steps))
        try:
            raster = raster_plan(dataclasses.replace(inner, duration_s=steps * p.timestep_s))
        except PlanningError as exc:
            return None, f"no lanes ({exc})"
        drivers = lane_fleet(p, raster.trajectories, detours)
        drives = drive_fleet(p, drivers)
        if all(d.finished for d in drivers):
            break
        why = f"no lanes (kept apart, the raster's lanes fitted to {fraction:.0%} of the run do not finish in it)"
    else:
        return None, why
    boundary = inner.region.boundary    # as the lanes: the routes aside and to other lanes may run nearer the edge
    points, where = firing_candidates(inner, drives, lambda poses, wheels: steps_inside(
        inner.region, boundary, poses, wheels, p.timestep_s, p.robot.wheel_base_mm))
    count = sum(len(tr.dimples) for tr in raster.trajectories)
    chosen = herd(points, target_grid(p), p.width_mm, p.height_mm, count, p.min_dimple_spacing_mm,
                  float(p.region.area), guard_fraction=0.0)
    note = (f"stipple: on the raster's lanes (fitted to {fraction:.0%} of the run), {len(chosen)} of "
            f"{len(points)} firing instants chosen by herding (the raster fires {count})")
    return (fired(p, drives, where[chosen]), raster.unreached, note), None


def fit_placement(p: PlanningProblem, settings: StippleSettings, budget: int, detours: Detours, progress=None):
    """The placement of the count that fits, routed and driven (see the module docstring):
    (count, placement, parts in visiting order, drives, dimples that did not fit)."""
    target = target_grid(p)
    starts = tool_point(p.start_poses, p.robot.tool_offset_mm)
    count = max(p.n_robots, int(budget * settings.first_fraction))
    window = WindowSolver(p, SmoothSettings()) if settings.drive == "smooth" else None
    best, failed, closest = None, None, None       # the most that all fitted; the least that did not
    shares = None                                  # per robot: equal parts, then paced by the last round
    for round_ in range(settings.fit_rounds):
        placement = place(target, p.region, p.width_mm, p.height_mm, count, p.min_dimple_spacing_mm,
                          settings.clearance_mm)
        parts = assign(placement.points_mm, starts, shares)
        if window is not None:
            parts = [part[serpentine(placement.points_mm[part], starts[i], settings.band_width_fraction)]
                     for i, part in enumerate(parts)]
            drives = drive_fleet(p, [SmoothDriver(p, i, placement.points_mm[part], window)
                                     for i, part in enumerate(parts)])
        else:
            parts, drives = route_rest_to_rest(p, placement.points_mm, parts, starts,
                                               p.separation_mm + settings.apart_margin_mm, detours)
        dropped = sum(d.dropped for d in drives)
        if settings.pace_parts:
            paced = paced_shares(parts, drives, p.duration_s)
            shares = paced if shares is None else np.sqrt(shares * paced)
        this = (count, placement, parts, drives, dropped)
        if closest is None or dropped / count < closest[4] / closest[0]:
            closest = this
        if dropped == 0 and (best is None or count > best[0]):
            best = this
        elif dropped:
            failed = count if failed is None else min(failed, count)
        if progress is not None:
            progress(p.duration_s * (round_ + 1) / settings.fit_rounds, p.duration_s, float("nan"))
        count = next_count(count, dropped, best and best[0], failed, p.n_robots, settings)
        if count is None:
            break
    return best or closest


def plan(problem: PlanningProblem, progress=None, output: PlanOutput | None = None,
         settings: StippleSettings = StippleSettings()) -> PlanResult:
    p = problem
    started = time.perf_counter()
    if p.timestep_s > 1.0 / p.rate_hz + 1e-9:
        raise PlanningError(f"stipple: the plan step ({p.timestep_s:g} s) must not exceed the firing period "
                            f"({1.0 / p.rate_hz:.4f} s): each step holds at most one dimple")
    if p.region is None:
        raise PlanningError("stipple: the problem carries no exact tool region")
    if any(abs(v) > 1e-9 for v in p.robot.tool_offset_mm):
        raise PlanningError("stipple: plans robots whose tool is at the axle centre (tool_offset_mm [0, 0]): "
                            "it fires while turning in place on a dimple")
    check_start(p)
    if settings.drive not in ("rest", "smooth"):
        raise PlanningError(f"stipple: drive must be 'rest' or 'smooth', got {settings.drive!r}")
    detours = Detours(p)                # one free-space grid for the lanes and the rest-to-rest drive
    lanes, why_not = (plan_on_lanes(p, settings.lanes_margin_mm, detours)
                      if settings.lanes and settings.drive == "rest" else (None, None))
    budget = int(math.floor(p.duration_s * p.rate_hz + 1e-9)) * p.n_robots
    count, placement, parts, drives, dropped = fit_placement(p, settings, budget, detours, progress)
    separation_mm = least_separation([d.trajectory.pose[:, :2] for d in drives])
    notes = [f"stipple: {count} dimples placed of a budget of {budget} ({count / budget:.0%}: the wheel "
             f"limits set the periods per hop)"] + ([f"stipple: {why_not}"] if why_not else [])
    if dropped:
        notes.append(f"stipple: {dropped} placed dimples do not fit in {p.duration_s:g} s and are not planned")
    if separation_mm < p.separation_mm:
        notes.append(f"stipple: robot centres come within {separation_mm:.1f} mm at the records (the problem "
                     f"asks {p.separation_mm:g} mm): they start that close")
    if lanes is not None:
        lane_drives, lane_unreached, lane_note = lanes
        on_lanes, rest = sharp_metrics(p, lane_drives, drives)
        if on_lanes < rest:
            choice = (f"stipple: the lanes kept: dimple metric at K = {SHARP_K} {on_lanes:.2e} against "
                      f"{rest:.2e} rest to rest")
            stats = SolverStats(wall_s=time.perf_counter() - started, notes=(lane_note, choice))
            return trajectory_result(p, [d.trajectory for d in lane_drives], METHOD, stats, output, lane_unreached)
        notes.append(f"stipple: rest to rest kept: dimple metric at K = {SHARP_K} {rest:.2e} against {on_lanes:.2e} "
                     f"on the raster's lanes")
    fired = [d.trajectory.dimples[:, 1:3] for d in drives]
    planned = [placement.points_mm[part][d.order] for part, d in zip(parts, drives)]
    errors = np.concatenate([np.hypot(*(f - q).T) for f, q in zip(fired, planned)] + [np.zeros(0)])
    if len(errors):
        notes.append(f"stipple: fired dimples lie at most {errors.max():.2g} mm from their stipple points")
    stats = SolverStats(wall_s=time.perf_counter() - started, notes=tuple(notes))
    unreached = tuple(Unreached.dimple(xy, NOT_PLANNED) for part, d in zip(parts, drives)
                      for xy in np.delete(placement.points_mm[part], d.order, axis=0))
    return trajectory_result(p, [d.trajectory for d in drives], METHOD, stats, output, unreached)
