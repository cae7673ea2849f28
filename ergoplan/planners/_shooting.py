"""The transcription of one robot's horizon problem: multiple shooting over n = horizon / timestep
steps, the constraints, the cost and the bounds, as CasADi expressions over the decision vector and
the per-solve parameters.

Per stage t the wheel speeds u_t = (vL, vR), held for the step, and the state x_{t+1} = (x, y, heading)
after it, integrated by the exact arc (planners/kinematics.py, sinc by its series). The decision
vector is interleaved by stage, [u_0, x_1, u_1, x_2, ..., u_{n-1}, x_n], so the KKT matrix is banded
and a warm start is a shift by whole stages. The parameters: x0, the previous applied control u_prev
(for the acceleration limit across solves), the residual offset P (K x K) of the known coefficient
sums, the peers' predicted centres and the separation weight's scale (planners/_nlp.py says what the
cost and the constraints are).
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from .base import PlanningProblem
from .kinematics import SINC_SERIES_MAX_RAD, arc_displacement, sinc_series, tool_xy, unicycle_speeds

NX, NU = 3, 2
STAGE = NU + NX


class ErgodicTerms(NamedTuple):
    """What the structured Hessian (planners/_hessian.py) needs of the transcription: the decision and
    parameter symbols, the cost but the ergodic term, the constraints, the tool points (n, 2), their
    cosine tables (n, K), the residuals R (K, K), the wave numbers (1, K), 1 / h_k and the weights."""

    w: ca.MX
    params: ca.MX
    f_rest: ca.MX
    g: ca.MX
    tools_m: ca.MX
    cx: ca.MX
    cy: ca.MX
    R: ca.MX
    ax: ca.DM
    ay: ca.DM
    hinv: ca.DM
    lam: ca.DM


def _speeds(u, wheel_base_mm: float):
    """`unicycle_speeds` of a wheel-speed symbol u (2,), each from its own reads of u: reads shared by
    v and w would change the order in which CasADi's derivatives sum, and so the solutions' last bits."""
    return unicycle_speeds(u[0], u[1], wheel_base_mm)[0], unicycle_speeds(u[0], u[1], wheel_base_mm)[1]


def _sinc_symbolic(a):
    """sin(a)/a of a CasADi symbol for robots that turn more than SINC_SERIES_MAX_RAD in half a step:
    the series near 0 (where sin(a)/a is 0/0), sin(a)/a beyond, as `kinematics.sinc` computes it."""
    return ca.if_else(ca.fabs(a) <= SINC_SERIES_MAX_RAD, sinc_series(a), ca.sin(a) / a)


class MultipleShooting:
    """The horizon problem's symbols, constraints g (blocks of `g_block` per stage), cost f and bounds
    (`lbx`, `ubx`, `lbg_normal`, `ubg`), with the vector layout's helpers; built once per NLP."""

    def __init__(self, problem: PlanningProblem, settings, spline: ca.Function, m0: float, n_peers: int,
                 sagitta_mm: float):
        robot = problem.robot
        n, dt = problem.horizon_steps, problem.timestep_s
        self.n, self.n_peers, self.m0 = n, n_peers, m0
        K = problem.basis.K
        a_dt = robot.max_accel_mm_s2 * dt
        ox, oy = robot.tool_offset_mm
        b = robot.wheel_base_mm
        sinc = sinc_series if robot.max_half_turn_rad(dt) <= SINC_SERIES_MAX_RAD else _sinc_symbolic

        # ---- symbols
        stage = STAGE
        nw = n * stage
        w = ca.MX.sym("w", nw)
        x0 = ca.MX.sym("x0", NX)
        u_prev = ca.MX.sym("u_prev", NU)
        P = ca.MX.sym("P", K, K)
        peers = ca.MX.sym("peers", 2 * n * max(n_peers, 1))
        sep_scale = ca.MX.sym("sep_scale")
        params = ca.vertcat(x0, u_prev, ca.vec(P), peers, sep_scale)
        self.n_params = params.numel()

        us = [w[t * stage: t * stage + NU] for t in range(n)]
        xs = [w[t * stage + NU: (t + 1) * stage] for t in range(n)]

        def tool(x):
            if ox == 0.0 and oy == 0.0:
                return x[0:2]
            return ca.vertcat(*tool_xy(x[0], x[1], x[2], robot.tool_offset_mm, ca.cos, ca.sin))

        def step(x, u):
            dx, dy, dth = arc_displacement(x[2], *_speeds(u, b), dt, ca.cos, ca.sin, sinc)
            return ca.vertcat(x[0] + dx, x[1] + dy, x[2] + dth)

        def arc_length(u):
            v = 0.5 * (u[0] + u[1])
            om = (u[1] - u[0]) / b
            return dt * ca.sqrt((v - om * oy) ** 2 + (om * ox) ** 2 + 1e-6)

        d2 = (problem.separation_mm + settings.separation_buffer_mm) ** 2
        gamma = settings.gamma
        g, x_prev, u_last = [], x0, u_prev
        p_prev = tool(x0)
        h_prev = spline(p_prev) - self.m0
        tools, du_cost, sep_cost, speed_cost = [], 0, 0, 0
        v_min = max(settings.min_speed_frac, 1e-6) * robot.max_wheel_speed_mm_s
        for t in range(n):
            u, x = us[t], xs[t]
            p = tool(x)
            h = spline(p) - self.m0
            ell = arc_length(u)
            g.append(x - step(x_prev, u))                    # dynamics (3)
            g.append(u - u_last)                             # acceleration (2)
            g.append(ca.vertcat(h - (1 - gamma) * h_prev,    # CBF
                                h - 0.5 * ell,               # path, end point
                                h_prev - 0.5 * ell))         # path, start point
            for j in range(n_peers):
                q = peers[2 * (j * n + t): 2 * (j * n + t) + 2]
                sep_cost += ca.fmax(0, 1 - ca.sumsqr(x[0:2] - q) / d2) ** 2
            du_cost += ca.sumsqr(u - u_last) / a_dt ** 2
            speed_cost += ca.fmax(0, 1 - (0.5 * (u[0] + u[1]) / v_min) ** 2) ** 2
            tools.append(p)
            x_prev, u_last, p_prev, h_prev = x, u, p, h
        self.g_block = NX + NU + 3
        g = ca.vertcat(*g)

        tools_m = ca.horzcat(*tools).T                       # (n, 2)
        ax = ca.DM(np.arange(K) * np.pi / problem.width_mm).T
        ay = ca.DM(np.arange(K) * np.pi / problem.height_mm).T
        hinv = ca.DM(1.0 / problem.basis.h_k)
        lam_k = problem.basis.lambda_k ** settings.lambda_exponent
        lam_np = lam_k * problem.basis.lambda_k.sum() / lam_k.sum()
        self.gauss_newton_weights = lam_np / problem.basis.h_k ** 2
        lam = ca.DM(lam_np)
        cx = ca.cos(ca.mtimes(tools_m[:, 0], ax))            # (n, K)
        cy = ca.cos(ca.mtimes(tools_m[:, 1], ay))
        R = P + ca.mtimes(cx.T, cy) * hinv / n
        f_erg = ca.sum1(ca.sum2(lam * R * R))
        f_rest = settings.w_du * du_cost + settings.w_sep * sep_scale * sep_cost
        if settings.w_speed > 0:
            f_rest = f_rest + settings.w_speed * speed_cost / n
        f = f_erg + f_rest

        self.nw, self.ng = nw, g.numel()
        self.w, self.params_sym, self.f, self.g = w, params, f, g
        self.terms = ErgodicTerms(w, params, f_rest, g, tools_m, cx, cy, R, ax, ay, hinv, lam)
        self.ergodic_cost = ca.Function("ergodic_cost", [w, params], [f_erg])   # for tests

        # ---- bounds
        vmax = robot.max_wheel_speed_mm_s
        r = robot.radius_mm + sagitta_mm
        lbx, ubx = np.empty(nw), np.empty(nw)
        for t in range(n):
            o = t * stage
            lbx[o:o + NU], ubx[o:o + NU] = -vmax, vmax
            lbx[o + NU:o + stage] = [r, r, -np.inf]
            ubx[o + NU:o + stage] = [problem.width_mm - r, problem.height_mm - r, np.inf]
        self.lbx, self.ubx = lbx, ubx
        block_lb = np.r_[np.zeros(NX), -a_dt * np.ones(NU), 0.0, 0.0, 0.0]
        block_ub = np.r_[np.zeros(NX), a_dt * np.ones(NU), np.inf, np.inf, np.inf]
        self.lbg_normal = np.tile(block_lb, n)
        self.ubg = np.tile(block_ub, n)

    def params(self, x0, u_prev, P, peers, sep_scale: float = 1.0) -> np.ndarray:
        """The parameter vector; `sep_scale` multiplies w_sep (the planner keeps separation in
        proportion to the ergodic term, which grows with the known history)."""
        peers = np.asarray(peers, float).reshape(-1)
        if self.n_peers == 0:
            peers = np.zeros(2 * self.n)
        return np.concatenate([np.asarray(x0, float), np.asarray(u_prev, float),
                               np.asarray(P, float).ravel(order="F"), peers, [float(sep_scale)]])

    def lbg(self, cbf_lb: float, path_lb: float) -> np.ndarray:
        lbg = self.lbg_normal.copy()
        o = NX + NU
        lbg[o::self.g_block] = cbf_lb
        lbg[o + 1::self.g_block] = path_lb
        lbg[o + 2::self.g_block] = path_lb
        return lbg

    def bounds(self, speed_limit: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds; `speed_limit` (n,) tightens the wheel-speed bound per stage (braking to a
        stop at the end of the run)."""
        if speed_limit is None:
            return self.lbx, self.ubx
        lbx, ubx = self.lbx.copy(), self.ubx.copy()
        stage = STAGE
        for t, lim in enumerate(speed_limit):
            lbx[t * stage:t * stage + NU] = np.maximum(lbx[t * stage:t * stage + NU], -lim)
            ubx[t * stage:t * stage + NU] = np.minimum(ubx[t * stage:t * stage + NU], lim)
        return lbx, ubx

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Controls (n, 2) and states (n, 3) of a decision vector."""
        stage = STAGE
        body = np.asarray(w[: self.n * stage]).reshape(self.n, stage)
        return body[:, :NU].copy(), body[:, NU:].copy()

    def pack(self, controls: np.ndarray, states: np.ndarray) -> np.ndarray:
        return np.hstack([controls, states]).ravel()

    def stage_slice(self, t: int) -> slice:
        return slice(t * STAGE, (t + 1) * STAGE)

    def shift_multipliers(self, lam_x: np.ndarray, lam_g: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Shift stage blocks by k, repeating the last block (the shifted warm start)."""
        stage = STAGE
        n = self.n
        lx = lam_x[: n * stage].reshape(n, stage)
        lx = np.vstack([lx[k:], np.repeat(lx[-1:], k, axis=0)]).ravel()
        lg = lam_g.reshape(n, self.g_block)
        lg = np.vstack([lg[k:], np.repeat(lg[-1:], k, axis=0)]).ravel()
        return lx, lg
