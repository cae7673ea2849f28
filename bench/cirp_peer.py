"""A peer for the benchmark only: the onboard controller of the CIRP 2025 patterning robots,
re-implemented from its description (not part of the package, never a `plan.method`).

Each robot runs, at every 20 Hz tick, ONE projected-gradient step on its horizon of wheel speeds:

    forward:   s_{t+1} = s_t + f(s_t, u_t) dt   (Euler unicycle, H = 5 steps of dt = 1/20 s),
               c_t the running time average of F_k with the predicted tool points appended
    cost:      J = sum_{t=1..H} E_coef E(c_t) + B_coef B(p_t) + D_coef 1/2 |u_{t-1} / u_max|^2
    backward:  the adjoint of the Euler model gives dJ/du_t
    step:      u <- clip(u - step * dJ/du, -u_max, u_max)        (projection on the wheel box)

then applies u_0 for one tick and shifts the horizon (the last control repeated). Positions are in
units of the workpiece's longer side L (so the step size does not depend on the sheet's size). The
gradient of E with respect to a placement leaves out the weight dt / t of the new sample in the
running average (with it, one fixed step would fade as the history grows). The safe region enters
only as a penalty, B(p) = max(0, -d(p)) / L with d the signed distance to the effective tool region:
nothing keeps the tool inside, and the benchmark counts what lands outside.

Coefficients: `full` shares the robots' collective history (as the others' dimple logs would be
shared), `none` uses the robot's own. The robot dimples at the job's rate with the tool always on.
Execution: the applied command is limited to the robot's acceleration (a motor cannot do more), the
pose advances on the exact arc, and the body centre is held on the workpiece (as the original
simulation clamps positions to the domain); the number of ticks that needed that is reported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ergoplan.ergodic import axis_cosines
from ergoplan.planners.base import PlanningProblem, PlanResult, SolverStats, make_trajectory, step_pose, tool_point
from ergoplan.planners.output import trajectory_result

METHOD = "cirp-peer"


@dataclass(frozen=True)
class PeerSettings:
    rate_hz: float = 20.0        # controller tick
    horizon: int = 5             # steps of 1 / rate_hz
    step: float = 30.0           # gradient step (normalized units): tuned on club and dog, bench/README.md
    e_coef: float = 1.0
    b_coef: float = 10.0
    d_coef: float = 0.0          # control cost off: the step and the wheel box bound the speeds
    init_fraction: float = 0.1   # initial horizon: both wheels at this fraction of u_max, forward


def _basis_tables(points_n: np.ndarray, K: int, kpi: np.ndarray):
    """cos and d/dx cos tables (n, K) of normalized coordinates along one axis (x_n = x / L,
    argument k pi x / W = kpi * x_n)."""
    arg = np.outer(points_n, kpi)
    return np.cos(arg), -np.sin(arg) * kpi


def euler_rollout(x0: np.ndarray, u_hor: np.ndarray, dt: float, b_n: float) -> np.ndarray:
    """States (N, H+1, 3) of the Euler unicycle model from x0 (N, 3) under wheel speeds (N, H, 2)."""
    N, Hn = u_hor.shape[:2]
    states = np.empty((N, Hn + 1, 3))
    states[:, 0] = x0
    for t in range(Hn):
        th = states[:, t, 2]
        v = 0.5 * (u_hor[:, t, 0] + u_hor[:, t, 1])
        w = (u_hor[:, t, 1] - u_hor[:, t, 0]) / b_n
        states[:, t + 1] = states[:, t] + np.stack([v * np.cos(th), v * np.sin(th), w], -1) * dt
    return states


def horizon_gradient(states: np.ndarray, u_hor: np.ndarray, dldp: np.ndarray, dldth: np.ndarray,
                     dt: float, b_n: float) -> np.ndarray:
    """dJ/du (N, H, 2) by the adjoint of the Euler model, for a running cost whose gradients with
    respect to the state after each step are (dldp (N, H, 2), dldth (N, H)):
    lambda_t = dl/ds_t + (I + A_t dt)^T lambda_{t+1},  dJ/du_t = (B_t dt)^T lambda_{t+1}."""
    N, Hn = u_hor.shape[:2]
    lam_s = np.zeros((N, 3))
    grad_u = np.zeros((N, Hn, 2))
    for t in range(Hn - 1, -1, -1):
        lam_s = lam_s + np.stack([dldp[:, t, 0], dldp[:, t, 1], dldth[:, t]], -1)     # state t+1
        tht = states[:, t, 2]
        v = 0.5 * (u_hor[:, t, 0] + u_hor[:, t, 1])
        dv = (lam_s[:, 0] * np.cos(tht) + lam_s[:, 1] * np.sin(tht)) * dt
        dw = lam_s[:, 2] * dt
        grad_u[:, t, 0] = 0.5 * dv - dw / b_n
        grad_u[:, t, 1] = 0.5 * dv + dw / b_n
        lam_s = lam_s.copy()
        lam_s[:, 2] += (-lam_s[:, 0] * np.sin(tht) + lam_s[:, 1] * np.cos(tht)) * v * dt
    return grad_u


class _Barrier:
    """B(p) = max(0, -d(p)) / L and its gradient (normalized units), d from the distance field."""

    def __init__(self, problem: PlanningProblem, L: float):
        self.sdf, self.L = problem.sdf, L
        self.h = 0.5 * problem.sdf.cell_mm

    def grad(self, p_mm: np.ndarray) -> np.ndarray:
        d = self.sdf.sample(p_mm)
        out = np.zeros_like(p_mm)
        bad = d < 0
        if np.any(bad):
            q = p_mm[bad]
            h = self.h
            gx = (self.sdf.sample(q + [h, 0]) - self.sdf.sample(q - [h, 0])) / (2 * h)
            gy = (self.sdf.sample(q + [0, h]) - self.sdf.sample(q - [0, h])) / (2 * h)
            out[bad] = -np.column_stack([gx, gy])     # d/dp_n of (-d / L) = -grad_mm d
        return out


def plan(problem: PlanningProblem, settings: PeerSettings | None = None) -> PlanResult:
    """Trajectories of every robot under the peer controller for `problem.duration_s`."""
    s = settings or PeerSettings()
    wall0 = time.perf_counter()
    N, robot, basis = problem.n_robots, problem.robot, problem.basis
    K, W, H = basis.K, basis.width_mm, basis.height_mm
    L = max(W, H)
    dt = 1.0 / s.rate_hz
    Hn = s.horizon
    ticks = int(round(problem.duration_s * s.rate_hz))
    b_n = robot.wheel_base_mm / L
    u_lim = robot.max_wheel_speed_mm_s / L
    a_dt = robot.max_accel_mm_s2 * dt / L
    ox, oy = robot.tool_offset_mm
    kx = basis.k * np.pi * L / W          # F_k argument per normalized coordinate
    ky = basis.k * np.pi * L / H
    lam, phi, inv_h = basis.lambda_k, np.asarray(problem.phi_k, float), 1.0 / basis.h_k
    barrier = _Barrier(problem, L)
    r_n = robot.radius_mm / L
    lo, hi = np.array([r_n, r_n]), np.array([W / L - r_n, H / L - r_n])

    poses = np.zeros((N, ticks + 1, 3))
    poses[:, 0] = problem.start_poses
    poses[:, 0, :2] /= L
    wheels = np.zeros((N, ticks, 2))
    u_hor = np.full((N, Hn, 2), s.init_fraction * u_lim)
    u_prev = np.zeros((N, 2))
    hist = np.zeros((N, K, K))      # sum of F_k dt of the executed tool points, per robot
    hist_t = np.zeros(N)
    clamped = 0

    def F(points_n):                 # (m, 2) -> (m, K, K)
        cx = axis_cosines(points_n[:, 0] * L, K, W)
        cy = axis_cosines(points_n[:, 1] * L, K, H)
        return cx[:, :, None] * cy[:, None, :] * inv_h

    for k in range(ticks):
        x0 = poses[:, k]
        if problem.communication == "full":
            c0_sum = np.broadcast_to(hist.sum(0), (N, K, K))
            t0 = np.full(N, hist_t.sum())
        else:
            c0_sum, t0 = hist, hist_t.copy()
        states = euler_rollout(x0, u_hor, dt, b_n)
        th = states[:, 1:, 2]
        c, sn = np.cos(th), np.sin(th)
        tools = np.stack([states[:, 1:, 0] + (c * ox - sn * oy) / L,
                          states[:, 1:, 1] + (sn * ox + c * oy) / L], -1)          # (N, Hn, 2)
        Fk = F(tools.reshape(-1, 2)).reshape(N, Hn, K, K)
        c_run = (c0_sum[:, None] + np.cumsum(Fk, axis=1) * dt) / (t0[:, None, None, None]
                                                                   + dt * np.arange(1, Hn + 1)[None, :, None, None])
        # dl/dp at each predicted tool point: 2 sum Lambda (c_t - phi) grad F_k (no dt/t weight)
        wgt = lam * (c_run - phi) * inv_h                                            # (N, Hn, K, K)
        cxs, dcx = _basis_tables(tools[..., 0].ravel(), K, kx)
        cys, dcy = _basis_tables(tools[..., 1].ravel(), K, ky)
        wf = wgt.reshape(-1, K, K)
        dEx = 2 * np.einsum("ma,mab,mb->m", dcx, wf, cys)
        dEy = 2 * np.einsum("ma,mab,mb->m", cxs, wf, dcy)
        dldp = s.e_coef * np.column_stack([dEx, dEy])
        dldp += s.b_coef * barrier.grad(tools.reshape(-1, 2) * L)
        dldp = dldp.reshape(N, Hn, 2)
        # chain to the state: p = (x + R(th) o / L); dp/dth = (-s ox - c oy, c ox - s oy) / L
        dldth = dldp[..., 0] * (-sn * ox - c * oy) / L + dldp[..., 1] * (c * ox - sn * oy) / L
        grad_u = horizon_gradient(states, u_hor, dldp, dldth, dt, b_n)
        grad_u += s.d_coef * u_hor / u_lim ** 2
        u_hor = np.clip(u_hor - s.step * grad_u, -u_lim, u_lim)
        # execute the first control for one tick
        u = np.clip(u_hor[:, 0], u_prev - a_dt, u_prev + a_dt)
        nxt = step_pose(x0 * [L, L, 1], u * L, dt, robot.wheel_base_mm)
        nxt[:, :2] /= L
        held = np.clip(nxt[:, :2], lo, hi)
        clamped += int(np.sum(np.any(held != nxt[:, :2], axis=1)))
        nxt[:, :2] = held
        poses[:, k + 1] = nxt
        wheels[:, k] = u * L
        u_prev = u
        u_hor = np.concatenate([u_hor[:, 1:], u_hor[:, -1:]], axis=1)
        p_exec = tool_point(nxt * [L, L, 1], robot.tool_offset_mm) / L
        hist += F(p_exec) * dt
        hist_t += dt

    poses[:, :, :2] *= L
    trajectories = [make_trajectory(dt, poses[i], wheels[i], np.ones(ticks + 1, bool), problem.rate_hz, robot)
                    for i in range(N)]
    stats = SolverStats(solves=ticks * N, failures=clamped, wall_s=time.perf_counter() - wall0)
    return trajectory_result(problem, trajectories, METHOD, stats)
