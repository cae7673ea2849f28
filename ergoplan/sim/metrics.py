"""Figures of a simulated run, in the pinned convention of `ergoplan.ergodic`.

- performance: the paper's "average ergodic metric over the trial against the dimples actually
  placed": E(all dimples placed by time t) sampled every `every_s` seconds from the first dimple to
  the end of the run, averaged (lower is better);
- final metric: E of every dimple placed;
- heterogeneity (paper eq. 4): mean over robot pairs of sum Lambda_k (c_k^i - c_k^j)^2, c_k^i the time
  average of F_k along robot i's true tool path over its run;
- tracking error: true centre to the plan's reference at the plan clock, while tracking;
- aim error: where each dimple landed to the planned tool point at the plan clock when it fired;
- skipped: plan time the robots skipped when rejoining after bumps (those parts were not dimpled).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..ergodic import (FourierBasis, coefficient_sums, density_coefficients, ergodic_metric, heterogeneity,
                       point_coefficients, trajectory_coefficients)
from ..plan import Plan
from ..planners.base import tool_point
from .runner import SimRun

MODE_TRACK = 1


@dataclass(frozen=True)
class RunMetrics:
    seed: int
    contact: str
    robots: int
    finished: int
    duration_s: float
    dimples_planned: int
    dimples_placed: int
    performance: float               # mean E over the run (placed dimples so far)
    ergodic_metric_placed: float     # E of every dimple placed
    ergodic_metric_planned: float    # E of the plan's own dimples
    heterogeneity: float             # of the true tool paths
    heterogeneity_planned: float     # of the plan's tool paths
    tracking_error_p95_mm: float
    tracking_error_max_mm: float
    estimate_error_rms_mm: float
    aim_error_median_mm: float
    aim_error_p95_mm: float
    bumps: int
    contacts: int
    faults: int
    skipped_s: float = 0.0           # plan time skipped after bumps, all robots (s)

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in asdict(self).items()}


def plan_basis(plan: Plan) -> tuple[FourierBasis, np.ndarray]:
    basis = FourierBasis(plan.fourier_terms, plan.width_mm, plan.height_mm)
    return basis, density_coefficients(plan.target, basis)


def performance(placed: np.ndarray, end_s: float, basis: FourierBasis, phi_k: np.ndarray, every_s: float = 1.0
                ) -> float:
    """Mean over t = t_first, t_first + every_s, ... <= end_s of E(dimples placed by t). placed (D, 3) [t_s, x, y]."""
    if len(placed) == 0:
        return float("nan")
    order = np.argsort(placed[:, 0], kind="stable")
    placed = placed[order]
    times = np.arange(placed[0, 0], max(end_s, placed[-1, 0]) + 1e-9, every_s)
    cuts = np.searchsorted(placed[:, 0], times, side="right")
    total = np.zeros_like(phi_k)
    done = 0
    values = []
    for cut in cuts:
        if cut > done:
            total = total + coefficient_sums(placed[done:cut, 1:], basis)
            done = cut
        values.append(ergodic_metric(total / done, phi_k, basis))
    return float(np.mean(values))


def run_metrics(plan: Plan, run: SimRun, every_s: float = 1.0) -> RunMetrics:
    basis, phi_k = plan_basis(plan)
    offset = plan.manifest.robot_model.offset_mm
    placed = [r.placed for r in run.robots if len(r.placed)]
    placed = np.concatenate(placed) if placed else np.zeros((0, 3))
    planned = np.concatenate([r.dimples[:, 1:] for r in plan.robots if len(r.dimples)] or [np.zeros((0, 2))])
    c_true, c_plan = [], []
    for r, rp in zip(run.robots, plan.robots):
        if len(r.pose) > 1:
            c_true.append(trajectory_coefficients(tool_point(r.pose, offset), 1.0, basis))
        pose = np.stack([rp.records["x_mm"], rp.records["y_mm"], rp.records["heading_rad"]], 1).astype(float)
        c_plan.append(trajectory_coefficients(tool_point(pose, offset), 1.0, basis))
    track = []
    est = []
    for r in run.robots:
        on = r.mode == MODE_TRACK
        if on.any():
            track.append(np.hypot(*(r.pose[on, :2] - r.reference[on, :2]).T))
        if len(r.pose):
            est.append(np.hypot(*(r.pose[:, :2] - r.estimate[:, :2]).T))
    track = np.concatenate(track) if track else np.zeros(0)
    est = np.concatenate(est) if est else np.zeros(0)
    aim = np.concatenate([np.hypot(*(r.placed[:, 1:] - r.aimed).T) for r in run.robots if len(r.placed)] or [np.zeros(0)])
    nan = float("nan")
    return RunMetrics(
        seed=run.seed, contact=run.conditions.contact, robots=len(run.robots),
        finished=sum(r.finished for r in run.robots), duration_s=run.duration_s,
        dimples_planned=int(len(planned)), dimples_placed=int(len(placed)),
        performance=performance(placed, run.duration_s, basis, phi_k, every_s),
        ergodic_metric_placed=ergodic_metric(point_coefficients(placed[:, 1:], basis), phi_k, basis) if len(placed) else nan,
        ergodic_metric_planned=ergodic_metric(point_coefficients(planned, basis), phi_k, basis) if len(planned) else nan,
        heterogeneity=heterogeneity(np.stack(c_true), basis) if len(c_true) == len(run.robots) else nan,
        heterogeneity_planned=heterogeneity(np.stack(c_plan), basis),
        tracking_error_p95_mm=float(np.percentile(track, 95)) if len(track) else nan,
        tracking_error_max_mm=float(track.max()) if len(track) else nan,
        estimate_error_rms_mm=float(np.sqrt(np.mean(est ** 2))) if len(est) else nan,
        aim_error_median_mm=float(np.median(aim)) if len(aim) else nan,
        aim_error_p95_mm=float(np.percentile(aim, 95)) if len(aim) else nan,
        bumps=sum(r.bumps for r in run.robots), contacts=run.contacts, faults=sum(r.faults for r in run.robots),
        skipped_s=float(sum(r.skipped_s for r in run.robots)))
