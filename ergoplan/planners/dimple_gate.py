"""The dimple gate: which of a path's firing instants fire, chosen on the dimple metric at a higher K.

A path planner matches the target with its path (the ergodic planner at the job's K); a cam that fires
at a constant rate then leaves dimples wherever the path goes, transits included. The gate lifts the
tool on whole steps of the plan where that brings the dimples nearer the target: greedy removal on the
dimple metric at `K_gate` (twice the job's K by default, so it does not tune the figure the planner
already optimized), each removal taken only if the metric falls, until none does. A step is one unit
(its tool flag holds for the step), so a step that holds several firing instants is kept or dropped
whole. The path, and so every safety and separation figure, is unchanged; the dimple count falls.

Removing unit u (its coefficient sum F_u over its m_u instants) from n kept dimples with residual
r = s / n - phi leaves the residual (n r - (F_u - m_u phi)) / (n - m_u), whose weighted norm is
(n^2 E - 2 n <r, F_u - m_u phi> + |F_u - m_u phi|^2) / (n - m_u)^2: every unit's figure from one
product of the cosine tables per round. A round removes the best 0.5 % of the units that each lower the
metric and lie a wavelength (the larger side / K_gate) or more apart (not in neighbouring cells of
that size), so they barely interact; when together they do not lower it, the better half, down to the
best one alone. Deterministic (ties by index). On suite-7-04's ergodic plan (10,526 dimples, K_gate 32)
the gate takes 7 s; taking the best 0.5 % whatever their places, nearly every round fell back to one
unit (3,135 rounds, 27 s).

Measured on suite-7-04-line-art (3 robots, 900 s, K = 16), the ergodic plan: metric at K 8.1e-5 ->
8.3e-6, at 2K 2.0e-4 -> 2.5e-5, at K = 64 2.1e-4 -> 4.4e-5, TV 0.057 -> 0.016; 10,526 -> 6,115 dimples.
"""

from __future__ import annotations

import numpy as np

from ..ergodic import FourierBasis, axis_cosines, coefficient_sums, density_coefficients
from .base import PlanningProblem, RobotTrajectory, dimple_steps, target_grid, with_tool

BATCH_FRACTION = 0.005


def step_units(problem: PlanningProblem, trajectories) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every dimple's point (D, 2), its (robot, step) (D, 2) and its unit index (D,; units in
    (robot, step) order)."""
    points, where = [], []
    for i, tr in enumerate(trajectories):
        steps = dimple_steps(tr, problem.timestep_s)
        points.append(tr.dimples[:, 1:3])
        where.append(np.column_stack([np.full(len(steps), i), steps]))
    points, where = np.concatenate(points), np.concatenate(where)
    _, unit = np.unique(where, axis=0, return_inverse=True)
    return points, where, unit.reshape(-1)


def gate_units(points: np.ndarray, unit: np.ndarray, phi_k: np.ndarray, basis: FourierBasis,
               fixed: np.ndarray | None = None) -> np.ndarray:
    """Which units (U,) to keep: greedy removal while the metric of the kept points, with the `fixed`
    points (F, 2; placed before, never removed), falls."""
    n_units = int(unit.max()) + 1 if len(unit) else 0
    if n_units < 2:
        return np.ones(n_units, bool)
    lam, h = basis.lambda_k, basis.h_k
    cx = axis_cosines(points[:, 0], basis.K, basis.width_mm)
    cy = axis_cosines(points[:, 1], basis.K, basis.height_mm)
    m = np.bincount(unit, minlength=n_units).astype(float)
    phi_u = np.bincount(unit, np.einsum("ik,ik->i", cx @ (lam * phi_k / h), cy), minlength=n_units)  # <F_u, phi>
    a, b = pairs_within(unit)
    self_u = np.bincount(unit[a], np.where(a == b, 1.0, 2.0) * np.einsum(                        # |F_u|^2
        "ik,ik->i", (cx[a] * cx[b]) @ (lam / h ** 2), cy[a] * cy[b]), minlength=n_units)
    apart_mm = max(basis.width_mm, basis.height_mm) / basis.K      # removals this far apart barely interact
    centre = np.column_stack([np.bincount(unit, points[:, d], minlength=n_units) / m for d in (0, 1)])
    cell = np.floor(centre / apart_mm).astype(int)
    phi_norm = float(np.sum(lam * phi_k ** 2))
    keep = np.ones(n_units, bool)
    total = (cx.T @ cy) / h
    n = float(len(points))
    if fixed is not None and len(fixed):
        total = total + coefficient_sums(fixed, basis)
        n += float(len(fixed))
    batch = max(1, int(BATCH_FRACTION * n_units))
    while n > 1:
        r = total / n - phi_k
        metric = float(np.sum(lam * r * r))
        r_f = np.bincount(unit, np.einsum("ik,ik->i", cx @ (lam * r / h), cy), minlength=n_units)
        r_phi = float(np.sum(lam * r * phi_k))
        left = np.maximum(n - m, 1.0)
        after = (n * n * metric - 2.0 * n * (r_f - m * r_phi) + self_u - 2.0 * m * phi_u + m * m * phi_norm) / left ** 2
        better = np.flatnonzero(keep & (n - m >= 1.0) & (after < metric))
        if not len(better):
            break
        chosen = spread(better[np.argsort(after[better], kind="stable")], cell, batch)
        while True:             # the batch, or its better half, ... down to the best unit alone
            drop = np.isin(unit, chosen)
            trial = total - (cx[drop].T @ cy[drop]) / h
            n_trial = n - float(m[chosen].sum())
            if len(chosen) == 1 or float(np.sum(lam * (trial / n_trial - phi_k) ** 2)) < metric:
                break
            chosen = chosen[:len(chosen) // 2]
        keep[chosen] = False
        total, n = trial, n_trial
    return keep


def spread(ranked: np.ndarray, cell: np.ndarray, most: int) -> np.ndarray:
    """Up to `most` of the ranked units, best first, none in a grid cell next to (or in) the cell
    (`cell`: (U, 2) integer) of one taken before; of the best 20 x most only, so a round stays cheap."""
    taken, near = [], set()
    for u in ranked[:20 * most]:
        key = (int(cell[u, 0]), int(cell[u, 1]))
        if key in near:
            continue
        taken.append(int(u))
        if len(taken) >= most:
            break
        near.update((key[0] + dx, key[1] + dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1))
    return np.array(taken, int)


def pairs_within(unit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (a, b) of points in the same unit, each unordered pair once and every point with
    itself."""
    order = np.argsort(unit, kind="stable")
    sorted_units = unit[order]
    starts = np.flatnonzero(np.r_[True, sorted_units[1:] != sorted_units[:-1]])
    ends = np.r_[starts[1:], len(sorted_units)]
    a, b = [order], [order]
    for gap in range(1, int((ends - starts).max())):
        first = np.concatenate([np.arange(s, e - gap) for s, e in zip(starts, ends) if e - s > gap])
        a.append(order[first])
        b.append(order[first + gap])
    return np.concatenate(a), np.concatenate(b)


def gated(problem: PlanningProblem, trajectories, K_gate: int | None = None
          ) -> tuple[tuple[RobotTrajectory, ...], int]:
    """The trajectories with the tool lifted on the steps the gate drops (`gate_units` at K_gate, default
    twice the problem's K, against the problem's target density, with a continuation's placed dimples
    counted as fixed), and how many dimples it dropped."""
    p = problem
    K_gate = K_gate or 2 * p.basis.K
    points, where, unit = step_units(p, trajectories)
    if not len(points):
        return tuple(trajectories), 0
    basis = FourierBasis(K_gate, p.width_mm, p.height_mm)
    fixed = None if p.prior_points is None else np.asarray(p.prior_points, float).reshape(-1, 2)
    keep = gate_units(points, unit, density_coefficients(target_grid(p), basis), basis, fixed)
    dropped = where[~keep[unit]]
    out = []
    for i, tr in enumerate(trajectories):
        tool = tr.tool_on.copy()
        tool[dropped[dropped[:, 0] == i, 1]] = False
        out.append(with_tool(p, tr, tool))
    return tuple(out), int((~keep[unit]).sum())
