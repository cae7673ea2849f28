"""The time model of the rows and the choice of their spacing.

lam (dimples per unit of the relative target q) is one value for all robots, so the density is
continuous across bands. The spacing starts at the isotropic pitch sqrt(area / dimples) and widens (up
to what the basis at 2K still resolves) while more than 10% of row time would be gated off. One pass:
P passes over rows P s apart are the same rows in another order, since the speed scales continuously."""

from __future__ import annotations

import math

import numpy as np

from ..base import PlanningError, PlanningProblem
from ..base import Unreached
from .rows import Frame, Segment, build_rows
from .run import Run
from .settings import RasterSettings
from ..free_space import Space


class TimeModel:
    """Continuous estimates of the time rows and turns take."""

    def __init__(self, problem: PlanningProblem):
        self.problem = problem
        self.vmax = problem.robot.max_wheel_speed_mm_s
        self.rate = problem.rate_hz

    def row_time(self, q: np.ndarray, h: float, lam: float, s: float) -> float:
        """Time along samples h apart of target q at the speed that lays lam q s dimples per mm."""
        return float(h * np.sum(np.maximum(1.0 / self.vmax, lam * s * q / self.rate)))

    def scale_for(self, q: np.ndarray, h: float, s: float, time_s: float) -> tuple[float | None, float]:
        """lam with the rows' continuous time equal to time_s, and the share of row time depositing."""
        t_min = self.row_time(q, h, 0.0, s)
        if time_s <= t_min:
            return None, 0.0
        lo, hi = 0.0, 1.0
        while self.row_time(q, h, hi, s) < time_s:
            hi *= 2
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if self.row_time(q, h, mid, s) < time_s:
                lo = mid
            else:
                hi = mid
        deposit_s = lo * s * float(h * q.sum()) / self.rate
        return lo, deposit_s / time_s

    def turn_s(self, s: float) -> float:
        """A row end's turn as executed: turn, cross s to the next row, turn, and a step either side."""
        run = Run(np.array([0.0, 0.0, 0.0]), self.problem)
        run.rotate_to(math.pi / 2)
        run.straight(s)
        run.rotate_to(math.pi)
        return run.time_s + 2 * self.problem.timestep_s


def choose_spacing(problem: PlanningProblem, space: Space, frame: Frame, settings: RasterSettings,
                   coeffs: np.ndarray, times: TimeModel, at_least_mm: float = 0.0
                   ) -> tuple[list[list[Segment]], float, float, list[Unreached]]:
    """Rows at the isotropic pitch (or `at_least_mm`), widened while gating would waste more than
    allowed: the rows' segments, their spacing, the estimated lam and the stretches of row too short
    to run."""
    p = problem
    area = space.region.area if space.region is not None else float((p.sdf.values > 0).sum()) * p.sdf.cell_mm ** 2
    if area <= 0:
        raise PlanningError("raster: the effective tool region is empty")
    budget_s = p.n_robots * p.duration_s
    pitch = max(math.sqrt(area / max(budget_s * p.rate_hz * 0.85, 1.0)), at_least_mm)
    cross = p.height_mm if frame.axis == 0 else p.width_mm
    widest = max(pitch, 0.175 * cross / p.basis.K)
    best = None
    s = pitch
    while True:
        rows, s_used, short = build_rows(p, space, frame, s, settings, coeffs)
        segs = [g for row in rows for g in row]
        if not segs:
            raise PlanningError("raster: no row of the lawnmower fits in the effective tool region")
        q = np.concatenate([g.q for g in segs])
        h = np.concatenate([np.diff(g.u) for g in segs]).mean()
        overhead = len(segs) * times.turn_s(s_used) + p.n_robots * 5.0
        lam, eff = times.scale_for(q, h, s_used, budget_s - overhead)
        if lam is not None and (best is None or eff > best[3] + 1e-3):
            best = (rows, s_used, lam, eff, short)
        if lam is not None and (eff >= settings.min_efficiency or s >= widest):
            break
        if lam is None and len(rows) <= 1:
            break
        # wider rows: to waste less time gated off, or (past `widest`) to fit in the duration at all
        s = min(widest, s * 1.25) if lam is not None or s < widest else s * 1.25
    if best is None:
        raise PlanningError(f"raster: the rows cannot be covered in {p.duration_s:g} s even at full speed")
    return best[0], best[1], best[2], best[4]
