"""The receding-horizon NLP of one robot, built once with CasADi and solved many times with IPOPT.

Transcription: multiple shooting over n = horizon/timestep steps; per stage t the wheel speeds
u_t = (vL, vR), held for the step, and the state x_{t+1} = (x, y, heading) after it, integrated by the
exact arc of a differential drive (sin(a)/a by its Taylor series, error < 1e-7 relative). The decision
vector is interleaved by stage, [u_0, x_1, u_1, x_2, ..., u_{n-1}, x_n, s], so the KKT matrix is banded
and a warm start is a shift by whole stages.

Solving: IPOPT, warm-started from the previous solution shifted by the executed stages (the new tail
repeats the last control) with its multipliers; capped at `max_iter` (7) iterations. A receding
horizon needs a good step, not an exact optimum, and the planner verifies every executed step itself
(measured on the reference job: 8 iterations gave the same metric as 15 at half the time, 5 were worse;
over three start variants 7 gave 6.3-6.8e-6 against 6.6-7.4e-6 with 8, 13 % faster; 6 gave 1.2e-5).
Solvers over the same functions with `retry_iter` iterations (when the first one's step is rejected
by the planner's safety check) and `repair_iter` (a separation repair's re-solve) are built on first use.
With `jit` the NLP's functions and derivative oracles (cost, constraints, gradient, constraint
Jacobian, structured Hessian) are compiled to C once and cached on disk by a hash of what the code
depends on; the other problem data are parameters. Measured (callgrind, 30 reference solves): the
compiled cost and constraints and the reordered dense products cut a solve's instructions by 18 %
with bit-identical solutions. A solve is now about half MUMPS (85 % of iterations need an inertia
correction, a second factorization; a convex Hessian without the constraints' curvature avoided most
of them but doubled the reference job's metric) and a fifth the Hessian.

Parameters (set per solve, never rebuilt): x0, the previous applied control u_prev (for the
acceleration limit across solves), the residual offset P (K x K) of the known coefficient sums, the
peers' predicted centres and the separation weight's scale. Constraint bounds that change between
solves (the entry phase's relaxed barrier, and the small relaxation where the spline is more
conservative than the exact distance) are IPOPT's lbg, also per solve. Multipliers of the parameters
are not computed (`calc_lam_p` off: an extra derivative per solve that nobody reads).

Cost (all terms dimensionless):

    J = sum_k Lambda_k r_k^2 + w_du sum_t |u_t - u_{t-1}|^2 / (a dt)^2 + separation penalty
    r_k = P_k + (1/n) sum_{t=1..n} F_k(p_t),   P_k = alpha (S_k - phi_k M) / T_h - phi_k

where S are the known time-weighted coefficient sums (own history, plus in `full` mode the peers'
histories and predicted horizons), M their total time, T_h the horizon and p_t the tool point.
With alpha = 1, r_k is (c_k - phi_k)(M + T_h)/T_h: the error of the coefficients at the horizon's
end scaled by elapsed/horizon time, so the horizon's pull on the metric does not fade as the history
grows (the plain metric's sensitivity to the next 2 s falls like 1/t^2). The planner sets P (and
alpha, its `history_gain`, see planners/ergodic.py); the NLP only sees P.

Hard constraints: dynamics; wheel speed bounds; wheel acceleration |u_t - u_{t-1}| <= a dt; the
robot centre in the workpiece shrunk by the body radius and the largest one-step arc bulge; and on the
tool point with h = spline distance - m0 (m0 covers the distance table's measured error):

    h(p_{t+1}) >= (1 - gamma) h(p_t)                          (discrete CBF)
    h(p_t) >= l_t / 2,  h(p_{t+1}) >= l_t / 2                  (path between waypoints)

with l_t the tool's arc length over the step: every point of the arc is within l_t / 2 of an end, and
the distance is 1-Lipschitz, so the continuous path keeps distance >= 0 to the region's boundary.
Separation from each peer j's predicted centre q_jt is soft: w_sep s sum_jt max(0, 1 - |c_t - q_jt|^2/d^2)^2,
a separation constraint whose slack is eliminated into a quadratic penalty (no extra variables); the
parameter s (`sep_scale`) lets the planner keep it in proportion to the ergodic term.
An optional soft minimum speed (`w_speed`, off by default: measured to hurt) penalizes
max(0, 1 - (v_t / v_min)^2)^2 per stage.

The Hessian of the Lagrangian is assembled from its known structure: the ergodic cost is a weighted
sum of squares of residuals that are sums of per-point terms, so its Hessian in the tool points is
(2/n^2) J^T Lambda J (dense, computed from separable cosine tables in O(n^2 K^2)) plus 2x2 per-point
blocks (2/n) sum_k Lambda_k r_k grad^2 F_k(p_t) (and, with a tool offset, the tool point's own
curvature); the constraints' Hessians are stage-local and come from CasADi's AD. By default
(`hessian="gauss-newton"`) the ergodic part keeps only the positive semi-definite J^T Lambda J: with
IPOPT capped at a few iterations its steps are then less greedy, and measured on the reference job over
three start variants the dimple metric is 4.7/7.5/7.9e-6 against 13.6/9.1/6.4e-6 with the exact
curvature (`hessian="structured"`, equal to CasADi's AD Hessian to rounding, tests/test_planner_hessian.py).
For the finishing window's long horizon (planners/ergodic.py) `numpy_gauss_newton` computes that block
with numpy's matrix products through a callback (not compiled, so only there).
"""

from __future__ import annotations

from dataclasses import dataclass

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from .base import PlanningProblem, exact_signed_distance
from .kinematics import (SINC_SERIES_MAX_RAD, arc_displacement, max_sagitta_mm, sinc_series, tool_xy,
                         unicycle_speeds)

NX, NU = 3, 2


@dataclass(frozen=True)
class NlpSettings:
    """Tuning of the horizon NLP; the defaults are the measured ones for the reference job."""

    gamma: float = 0.3               # CBF decay per step
    w_du: float = 1e-3               # wheel-speed change penalty (per (a dt)^2)
    w_sep: float = 30.0              # separation penalty (squared hinge)
    separation_buffer_mm: float = 8.0  # the penalty starts this far outside the repair's hard limit
    max_iter: int = 7
    retry_iter: int = 40             # a second solve when the first one's step is rejected
    repair_iter: int = 7             # a separation repair's re-solve, warm-started from the first answer
    max_peers: int = 6               # the nearest peers a robot's NLP keeps clear of (the repair checks all)
    tol: float = 1e-4
    hessian: str = "gauss-newton"    # 'gauss-newton' | 'structured' (exact) | 'ad' (CasADi's, slow)
    acceptable_tol: float = 1e-3
    jit: bool | None = None          # compile the derivative oracles (cached); None: when it pays
    spline_safety_mm: float = 0.25   # added to the measured table error
    w_speed: float = 0.0             # soft minimum forward speed (squared hinge, per stage)
    min_speed_frac: float = 0.0      # ... below this fraction of the wheel-speed limit
    ipopt_options: tuple = ()        # extra (name, value) IPOPT options, for experiments
    lambda_exponent: float = 1.0     # the NLP weighs the metric's terms by Lambda_k ** this (1.4, 1.8: worse)
    numpy_gauss_newton: bool = False  # the Gauss-Newton block by numpy (long horizons, not compiled)


def _speeds(u, wheel_base_mm: float):
    """`unicycle_speeds` of a wheel-speed symbol u (2,), each from its own reads of u: reads shared by
    v and w would change the order in which CasADi's derivatives sum, and so the solutions' last bits."""
    return unicycle_speeds(u[0], u[1], wheel_base_mm)[0], unicycle_speeds(u[0], u[1], wheel_base_mm)[1]


def _sinc_symbolic(a):
    """sin(a)/a of a CasADi symbol for robots that turn more than SINC_SERIES_MAX_RAD in half a step:
    the series near 0 (where sin(a)/a is 0/0), sin(a)/a beyond, as `kinematics.sinc` computes it."""
    return ca.if_else(ca.fabs(a) <= SINC_SERIES_MAX_RAD, sinc_series(a), ca.sin(a) / a)


def _resampled_table(problem: PlanningProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell-centre coordinates and values of the planner's distance table (possibly coarser)."""
    sdf = problem.sdf
    cell = problem.sdf_cell_mm or sdf.cell_mm
    if abs(cell - sdf.cell_mm) < 1e-12:
        return sdf.grid_x(), sdf.grid_y(), sdf.values
    x_lo, x_hi = sdf.grid_x()[0], sdf.grid_x()[-1]
    y_lo, y_hi = sdf.grid_y()[0], sdf.grid_y()[-1]
    gx = np.arange(x_lo, x_hi + 1e-9, cell)
    gy = np.arange(y_lo, y_hi + 1e-9, cell)
    X, Y = np.meshgrid(gx, gy)
    values = sdf.sample(np.column_stack([X.ravel(), Y.ravel()])).reshape(X.shape)
    return gx, gy, values


def distance_spline(problem: PlanningProblem):
    """Cubic B-spline of the distance table (control points = samples at cell centres, which
    reproduces linear functions exactly) as a CasADi Function p (2,) -> distance (mm)."""
    gx, gy, values = _resampled_table(problem)
    hx, hy = gx[1] - gx[0], gy[1] - gy[0]
    kx = list(gx[0] + (np.arange(len(gx) + 4) - 2) * hx)
    ky = list(gy[0] + (np.arange(len(gy) + 4) - 2) * hy)
    p = ca.MX.sym("p", 2)
    expr = ca.bspline(p, ca.DM(np.ascontiguousarray(values).ravel()), [kx, ky], [3, 3], 1, {})
    return ca.Function("distance", [p], [expr]), min(hx, hy)


def calibrate_margin(problem: PlanningProblem, spline: ca.Function, safety_mm: float) -> float:
    """m0: the largest overestimate of the true distance by the spline near the boundary, plus a
    safety. True distance: the exact region when the problem carries it, else the raster field less
    0.75 cell (its rasterization error)."""
    sdf = problem.sdf
    step = 0.5 * min(sdf.cell_mm, problem.sdf_cell_mm or sdf.cell_mm)
    r = problem.robot.radius_mm
    xs = np.arange(r, problem.width_mm - r + 1e-9, step)
    ys = np.arange(r, problem.height_mm - r + 1e-9, step)
    X, Y = np.meshgrid(xs, ys)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    coarse = sdf.sample(pts)
    band = pts[(coarse > -3.0) & (coarse < 12.0)]
    if len(band) == 0:
        return safety_mm + sdf.cell_mm
    approx = np.asarray(spline.map(len(band))(band.T)).ravel()
    if problem.region is not None:
        truth = exact_signed_distance(problem.region, band)
    else:
        truth = sdf.sample(band) - 0.75 * sdf.cell_mm
    return float(max(0.0, np.max(approx - truth)) + safety_mm)


# CasADi's dense product accumulates each z[j, i] over k in the innermost loop, striding through x. The
# same sums in the same order, eight rows at a time in registers (contiguous loads that vectorize),
# are bit-identical and several times faster for the structured Hessian's Gram products.
_DENSE_PRODUCT = """    for (i=0; i<ncol_y; ++i) {
      for (j=0; j<nrow_x; ++j) {
        for (k=0; k<ncol_x; ++k) {
          z[j + i*nrow_x] += x[j + k*nrow_x] * y[k + i*ncol_x];
        }
      }
    }"""
_DENSE_PRODUCT_CONTIGUOUS = """    for (i=0; i<ncol_y; ++i) {
      casadi_real* zi = z + i*nrow_x;
      const casadi_real* yi = y + i*ncol_x;
      for (j=0; j+8<=nrow_x; j+=8) {
        casadi_real acc[8];
        casadi_int r;
        for (r=0; r<8; ++r) acc[r] = zi[j + r];
        for (k=0; k<ncol_x; ++k) {
          const casadi_real* xk = x + j + k*nrow_x;
          for (r=0; r<8; ++r) acc[r] += xk[r] * yi[k];
        }
        for (r=0; r<8; ++r) zi[j + r] = acc[r];
      }
      for (; j<nrow_x; ++j) {
        casadi_real zj = zi[j];
        for (k=0; k<ncol_x; ++k) zj += x[j + k*nrow_x] * yi[k];
        zi[j] = zj;
      }
    }"""


def compile_library(functions, name: str, key: str) -> str | None:
    """C code for `functions()` in one file, compiled with -O3 into a shared library kept in a cache
    folder (ERGOPLAN_CACHE, else ~/.cache/ergoplan) under `key`, a hash of everything the code
    depends on; None without a C compiler. Generation is skipped on a cache hit. The dense matrix
    product's loops are reordered for contiguous access (same sums, same order: same bits)."""
    compiler = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if compiler is None:
        return None
    cache = Path(os.environ.get("ERGOPLAN_CACHE", Path.home() / ".cache" / "ergoplan"))
    library = cache / f"{name}_{key}.so"
    if library.exists():
        return str(library)
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for fn in functions():
            gen.add(fn)
        gen.generate(tmp + os.sep)
        source = Path(tmp, f"{name}.c")
        source.write_text(source.read_text().replace(_DENSE_PRODUCT, _DENSE_PRODUCT_CONTIGUOUS))
        built = Path(tmp, library.name)
        subprocess.run([compiler, "-O3", "-shared", "-fPIC", "-o", str(built), str(source), "-lm"],
                       check=True, capture_output=True)
        os.replace(built, library)     # atomic: concurrent builders never see half a file
    return str(library)


class GaussNewtonBlock(ca.Callback):
    """The Gauss-Newton block (2 / n^2) J^T Lambda J of the ergodic cost in the tool points (n, 2) ->
    (2n, 2n), with J_x[s, (a, b)] = dcos_a(x_s) cos_b(y_s) / h (and J_y alike), by numpy's matrix
    products. For the finishing window's 100 steps CasADi's interpreted products took 30 ms of a
    45 ms iteration; these take about 3 ms. A callback is not compiled: for the long horizon only."""

    def __init__(self, problem: PlanningProblem, weights: np.ndarray, n: int):
        ca.Callback.__init__(self)
        K = problem.basis.K
        self.n, self.weights = n, weights.ravel()
        self.ax, self.ay = np.arange(K) * np.pi / problem.width_mm, np.arange(K) * np.pi / problem.height_mm
        self.construct("gauss_newton_block", {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n, 2)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(2 * self.n, 2 * self.n)

    def eval(self, arg):
        tools = np.asarray(arg[0])
        n = self.n
        cx, cy = np.cos(np.outer(tools[:, 0], self.ax)), np.cos(np.outer(tools[:, 1], self.ay))
        sx, sy = -np.sin(np.outer(tools[:, 0], self.ax)) * self.ax, -np.sin(np.outer(tools[:, 1], self.ay)) * self.ay
        Jx = (sx[:, :, None] * cy[:, None, :]).reshape(n, -1)
        Jy = (cx[:, :, None] * sy[:, None, :]).reshape(n, -1)
        J = np.vstack([Jx, Jy])
        return [(2.0 / n ** 2) * ((J * self.weights) @ J.T)]


class HorizonNlp:
    """One robot model's horizon problem; `solve` is called every replanning instant."""

    def __init__(self, problem: PlanningProblem, settings: NlpSettings = NlpSettings()):
        self.problem, self.settings = problem, settings
        robot = problem.robot
        n, dt = problem.horizon_steps, problem.timestep_s
        self.n, self.dt = n, dt
        self.n_peers = min(problem.n_robots - 1, settings.max_peers)
        K = problem.basis.K
        self.K = K
        self.spline, self.table_cell_mm = distance_spline(problem)
        self.m0 = calibrate_margin(problem, self.spline, settings.spline_safety_mm)
        self.sagitta_mm = max_sagitta_mm(robot, dt)
        a_dt = robot.max_accel_mm_s2 * dt
        self.a_dt = a_dt
        ox, oy = robot.tool_offset_mm
        b = robot.wheel_base_mm
        sinc = sinc_series if robot.max_half_turn_rad(dt) <= SINC_SERIES_MAX_RAD else _sinc_symbolic

        # ---- symbols
        stage = NU + NX
        nw = n * stage
        w = ca.MX.sym("w", nw)
        x0 = ca.MX.sym("x0", NX)
        u_prev = ca.MX.sym("u_prev", NU)
        P = ca.MX.sym("P", K, K)
        peers = ca.MX.sym("peers", 2 * n * max(self.n_peers, 1))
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
        h_prev = self.spline(p_prev) - self.m0
        tools, du_cost, sep_cost, speed_cost = [], 0, 0, 0
        v_min = max(settings.min_speed_frac, 1e-6) * robot.max_wheel_speed_mm_s
        for t in range(n):
            u, x = us[t], xs[t]
            p = tool(x)
            h = self.spline(p) - self.m0
            ell = arc_length(u)
            g.append(x - step(x_prev, u))                    # dynamics (3)
            g.append(u - u_last)                             # acceleration (2)
            g.append(ca.vertcat(h - (1 - gamma) * h_prev,    # CBF
                                h - 0.5 * ell,               # path, end point
                                h_prev - 0.5 * ell))         # path, start point
            for j in range(self.n_peers):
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
        self._gauss_newton_weights = lam_np / problem.basis.h_k ** 2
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
        hess_parts = (w, params, f_rest, g, tools_m, cx, cy, R, ax, ay, hinv, lam)
        self._problem_opts = self._definition(w, params, f, g, hess_parts)
        self._solvers: dict[int, ca.Function] = {}
        self.solver = self.solver_with(settings.max_iter)
        self.traj_fun = ca.Function("traj", [w], [ca.horzcat(*us).T, ca.horzcat(*xs).T])
        self.ergodic_cost = ca.Function("ergodic_cost", [w, params], [f_erg])   # for tests

        # ---- bounds
        vmax = robot.max_wheel_speed_mm_s
        r = robot.radius_mm + self.sagitta_mm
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

    def _definition(self, w, params, f, g, hess_parts):
        """The NLP and IPOPT options every solver shares (with jit, the compiled oracles in them)."""
        st = self.settings
        opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                "ipopt.max_iter": st.max_iter, "ipopt.tol": st.tol,
                "ipopt.acceptable_tol": st.acceptable_tol, "ipopt.acceptable_iter": 2,
                "ipopt.warm_start_init_point": "yes", "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6, "ipopt.warm_start_slack_bound_push": 1e-6,
                "ipopt.mu_init": 1e-3, "calc_lam_p": False}
        opts.update(dict(st.ipopt_options))
        if st.hessian in ("structured", "gauss-newton"):
            opts["hess_lag"] = self._structured_hessian(*hess_parts)
        jit = st.jit
        if jit is None:   # compiling costs seconds; it pays only for long runs
            rounds = self.problem.duration_s / self.problem.execute_s
            jit = rounds * self.problem.n_robots >= 400
        problem = {"x": w, "p": params, "f": f, "g": g}
        if not jit:
            return problem, opts
        # Compile the NLP's functions and derivative oracles into one shared library, cached by
        # content; solvers then run over compiled f and g (interpreted, their line-search evaluations
        # cost a tenth of a solve) with the compiled oracles handed in, so CasADi never differentiates them.
        names = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")
        solver = ca.nlpsol("horizon", "ipopt", problem, opts)

        def functions():
            own = [solver.get_function(name) for name in names]
            return own + [fn.jacobian() for fn in own[:2]]   # jac_nlp_f, jac_nlp_g: what CasADi asks of f, g
        library = compile_library(functions, "ergoplan_horizon", self._code_key())
        if library is None:
            return problem, opts
        ext = {name: ca.external(name, library) for name in names}
        compiled = {"x": w, "p": params, "f": ext["nlp_f"](w, params), "g": ext["nlp_g"](w, params)}
        return compiled, dict(opts, grad_f=ext["nlp_grad_f"], jac_g=ext["nlp_jac_g"], hess_lag=ext["nlp_hess_l"])

    def solver_with(self, max_iter: int) -> ca.Function:
        """The IPOPT solver capped at max_iter iterations (built once per cap, all over the same NLP
        and compiled oracles)."""
        if max_iter not in self._solvers:
            problem, opts = self._problem_opts
            self._solvers[max_iter] = ca.nlpsol(f"horizon_{max_iter}", "ipopt", problem,
                                                dict(opts, **{"ipopt.max_iter": max_iter}))
        return self._solvers[max_iter]

    def _code_key(self) -> str:
        """Hash of everything the generated code depends on (not the per-solve parameters)."""
        p, st = self.problem, self.settings
        gx, gy, values = _resampled_table(p)
        parts = (ca.__version__, Path(__file__).read_bytes(), p.basis.K, p.width_mm, p.height_mm, self.n, self.dt,
                 p.robot, p.separation_mm, self.n_peers, self.m0, st.gamma, st.w_du, st.w_sep, st.separation_buffer_mm, st.hessian,
                 st.w_speed, st.min_speed_frac, st.lambda_exponent,
                 gx.tobytes(), gy.tobytes(), np.ascontiguousarray(values).tobytes())
        return hashlib.sha256(repr(parts).encode()).hexdigest()[:24]

    # ------------------------------------------------------------------------------- hessian

    def _structured_hessian(self, w, params, f_rest, g, tools_m, cx, cy, R, ax, ay, hinv, lam):
        """hess_lag(x, p, lam_f, lam_g) from the cost's known structure plus AD for the rest."""
        n = self.n
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", g.numel())
        curvature = 0.0 if self.settings.hessian == "gauss-newton" else 1.0
        sx = -ca.sin(ca.mtimes(tools_m[:, 0], ax)) * ca.repmat(ax, n, 1)     # d cx / d px
        sy = -ca.sin(ca.mtimes(tools_m[:, 1], ay)) * ca.repmat(ay, n, 1)
        M = lam * R * hinv
        if self.settings.numpy_gauss_newton and not curvature:
            # kept on the NLP: CasADi holds a callback by reference only
            self._gn_block = GaussNewtonBlock(self.problem, self._gauss_newton_weights, n)
            Hpp = self._gn_block(tools_m)
        else:
            Hpp = self._casadi_block(cx, cy, sx, sy, M, ax, ay, lam, hinv, curvature)
        # tool points (x_1..x_n, y_1..y_n) as functions of w: with zero offset a selection of w
        p_flat = ca.vertcat(tools_m[:, 0], tools_m[:, 1])
        Tj = ca.jacobian(p_flat, w)
        H = ca.mtimes([Tj.T, Hpp, Tj])
        ox, oy = self.problem.robot.tool_offset_mm
        if (ox != 0.0 or oy != 0.0) and curvature:
            gp = ca.MX.sym("gp", 2 * n)
            grad_p = (2.0 / n) * ca.vertcat(ca.sum2(ca.mtimes(sx, M) * cy), ca.sum2(ca.mtimes(cx, M) * sy))
            curv = ca.Function("curv", [w, gp], [ca.hessian(ca.dot(gp, p_flat), w)[0]])
            H = H + curv(w, grad_p)
        H_rest, _ = ca.hessian(lam_f * f_rest + ca.dot(lam_g, g), w)
        return ca.Function("nlp_hess_l", [w, params, lam_f, lam_g], [ca.triu(lam_f * H + H_rest)],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])

    def _casadi_block(self, cx, cy, sx, sy, M, ax, ay, lam, hinv, curvature):
        """The ergodic cost's Hessian in the tool points (2n, 2n), as CasADi expressions, from the
        cosine tables, their derivatives and M = Lambda R / h (curvature 0: its Gauss-Newton part)."""
        n = self.n
        cxx = -cx * ca.repmat(ax * ax, n, 1)                                  # d2 cx / d px2
        cyy = -cy * ca.repmat(ay * ay, n, 1)
        Wt = lam * hinv * hinv
        # Gauss-Newton block: G_ab[s, t] = sum_k W (A[s] A[t]) (B[s] B[t]), via Khatri-Rao rows; the
        # diagonal blocks are symmetric, so only the pairs s <= t are computed and then mirrored
        ii = [s for s in range(n) for _ in range(n)]
        jj = [t for _ in range(n) for t in range(n)]
        upper = [(s, t) for s in range(n) for t in range(s, n)]
        us, ut = [s for s, _ in upper], [t for _, t in upper]
        rows = [s * n + t for s, t in upper] + [t * n + s for s, t in upper if s != t]
        cols = list(range(len(upper))) + [p for p, (s, t) in enumerate(upper) if s != t]
        mirror = ca.DM(ca.Sparsity.triplet(n * n, len(upper), rows, cols), 1.0)

        def gram(A, B):
            AA = A[us, :] * A[ut, :]
            BB = B[us, :] * B[ut, :]
            return ca.reshape(ca.mtimes(mirror, ca.sum2(ca.mtimes(AA, Wt) * BB)), n, n)

        Gxx = gram(sx, cy)
        Gyy = gram(cx, sy)
        AX = sx[ii, :] * cx[jj, :]
        BY = cy[ii, :] * sy[jj, :]
        # [s, t] = <j_x,s , j_y,t>; pair s * n + t, and CasADi reshapes column-major, hence the transpose
        Gxy = ca.reshape(ca.sum2(ca.mtimes(AX, Wt) * BY), n, n).T
        scale = 2.0 / n ** 2
        dxx = (2.0 / n) * ca.sum2(ca.mtimes(cxx, M) * cy)
        dyy = (2.0 / n) * ca.sum2(ca.mtimes(cx, M) * cyy)
        dxy = (2.0 / n) * ca.sum2(ca.mtimes(sx, M) * sy)
        return ca.blockcat([[scale * Gxx + curvature * ca.diag(dxx), scale * Gxy + curvature * ca.diag(dxy)],
                            [scale * Gxy.T + curvature * ca.diag(dxy), scale * Gyy + curvature * ca.diag(dyy)]])

    # ------------------------------------------------------------------------------- solving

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
        stage = NU + NX
        for t, lim in enumerate(speed_limit):
            lbx[t * stage:t * stage + NU] = np.maximum(lbx[t * stage:t * stage + NU], -lim)
            ubx[t * stage:t * stage + NU] = np.minimum(ubx[t * stage:t * stage + NU], lim)
        return lbx, ubx

    def solve(self, params: np.ndarray, w0: np.ndarray, lam_x0: np.ndarray, lam_g0: np.ndarray,
              lbg: np.ndarray, lbx: np.ndarray | None = None, ubx: np.ndarray | None = None,
              max_iter: int | None = None):
        """One solve, capped at max_iter iterations (default: the settings' max_iter)."""
        lbx = self.lbx if lbx is None else lbx
        ubx = self.ubx if ubx is None else ubx
        solver = self.solver if max_iter is None else self.solver_with(max_iter)
        sol = solver(x0=np.clip(w0, lbx, ubx), p=params, lbx=lbx, ubx=ubx, lbg=lbg, ubg=self.ubg,
                     lam_x0=lam_x0, lam_g0=lam_g0)
        stats = solver.stats()
        return (np.asarray(sol["x"]).ravel(), np.asarray(sol["lam_x"]).ravel(),
                np.asarray(sol["lam_g"]).ravel(), stats["return_status"], stats["iter_count"])

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Controls (n, 2) and states (n, 3) of a decision vector."""
        stage = NU + NX
        body = np.asarray(w[: self.n * stage]).reshape(self.n, stage)
        return body[:, :NU].copy(), body[:, NU:].copy()

    def pack(self, controls: np.ndarray, states: np.ndarray) -> np.ndarray:
        return np.hstack([controls, states]).ravel()

    def shift_multipliers(self, lam_x: np.ndarray, lam_g: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Shift stage blocks by k, repeating the last block (the shifted warm start)."""
        stage = NU + NX
        n = self.n
        lx = lam_x[: n * stage].reshape(n, stage)
        lx = np.vstack([lx[k:], np.repeat(lx[-1:], k, axis=0)]).ravel()
        lg = lam_g.reshape(n, self.g_block)
        lg = np.vstack([lg[k:], np.repeat(lg[-1:], k, axis=0)]).ravel()
        return lx, lg
