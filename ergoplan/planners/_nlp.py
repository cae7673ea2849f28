"""One robot's receding-horizon NLP, built once with CasADi and solved many times with IPOPT.

As rockit keeps them, the problem, its transcription and its solver are apart:
- the problem: the robot model and its exact arcs (planners/kinematics.py), the region as a distance
  spline with its measured margin (planners/_distance_table.py), and the target through P below;
- the transcription: multiple shooting over the horizon's steps, constraints, cost and bounds
  (planners/_shooting.py), with the Lagrangian's Hessian from its structure (planners/_hessian.py);
- the solver: IPOPT with its options, compiled oracles and iteration caps (planners/_ipopt.py).
`HorizonNlp` puts them together; a solve takes an `NlpJob` and returns an `NlpSolution`.

Parameters (set per solve, never rebuilt): x0, the previous applied control u_prev, the residual offset
P (K x K) of the known coefficient sums, the peers' predicted centres and the separation weight's
scale. Constraint bounds that change between solves (the entry phase's relaxed barrier, and the small
relaxation where the spline is more conservative than the exact distance) are IPOPT's lbg, also per solve.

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
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import casadi as ca
import numpy as np

from . import _hessian, _shooting, kinematics
from ._distance_table import calibrate_margin, distance_spline, resampled_table
from ._hessian import structured_hessian
from ._ipopt import IpoptSolver, NlpSolution, ipopt_options, source_bytes
from ._shooting import MultipleShooting
from .base import PlanningProblem
from .kinematics import max_sagitta_mm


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


@dataclass(frozen=True)
class NlpJob:
    """What one solve takes: the parameter vector, the warm start (decision vector and multipliers) and
    the bounds of the constraints (lbg) and of the variables (lbx, ubx)."""

    params: np.ndarray
    w0: np.ndarray
    lam_x0: np.ndarray
    lam_g0: np.ndarray
    lbg: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray


class HorizonNlp:
    """One robot model's horizon problem; `solve` is called every replanning instant."""

    def __init__(self, problem: PlanningProblem, settings: NlpSettings = NlpSettings()):
        self.problem, self.settings = problem, settings
        self.n, self.dt = problem.horizon_steps, problem.timestep_s
        self.n_peers = min(problem.n_robots - 1, settings.max_peers)
        self.spline, _ = distance_spline(problem)
        self.m0 = calibrate_margin(problem, self.spline, settings.spline_safety_mm)
        self.sagitta_mm = max_sagitta_mm(problem.robot, self.dt)
        self.shooting = shooting = MultipleShooting(problem, settings, self.spline, self.m0, self.n_peers,
                                                    self.sagitta_mm)
        self.nw, self.ng = shooting.nw, shooting.ng
        self.lbx, self.ubx, self.ubg = shooting.lbx, shooting.ubx, shooting.ubg
        self.ergodic_cost = shooting.ergodic_cost
        opts = ipopt_options(settings)
        self._gn_block = None     # kept here: CasADi holds the Hessian's callback by reference only
        if settings.hessian in ("structured", "gauss-newton"):
            opts["hess_lag"], self._gn_block = structured_hessian(problem, settings, shooting.terms, self.n,
                                                                  shooting.gauss_newton_weights)
        nlp = {"x": shooting.w, "p": shooting.params_sym, "f": shooting.f, "g": shooting.g}
        self.ipopt = IpoptSolver(nlp, opts, settings.max_iter, self._code_key() if self._jit() else None)
        self.solver = self.ipopt.default

    def _jit(self) -> bool:
        """Whether to compile: as the settings say, else only for long runs (compiling costs seconds)."""
        if self.settings.jit is not None:
            return self.settings.jit
        return self.problem.duration_s / self.problem.execute_s * self.problem.n_robots >= 400

    def _code_key(self) -> str:
        """Hash of everything the generated code depends on (not the per-solve parameters)."""
        p, st = self.problem, self.settings
        gx, gy, values = resampled_table(p)
        parts = (ca.__version__, source_bytes(kinematics, _shooting, _hessian), p.basis.K, p.width_mm,
                 p.height_mm, self.n, self.dt, p.robot, p.separation_mm, self.n_peers, self.m0, st.gamma, st.w_du,
                 st.w_sep, st.separation_buffer_mm, st.hessian, st.w_speed, st.min_speed_frac, st.lambda_exponent,
                 gx.tobytes(), gy.tobytes(), np.ascontiguousarray(values).tobytes())
        return hashlib.sha256(repr(parts).encode()).hexdigest()[:24]

    def solver_with(self, max_iter: int) -> ca.Function:
        return self.ipopt.with_cap(max_iter)

    def job(self, params: np.ndarray, w0: np.ndarray, lbg: np.ndarray, lam_x0: np.ndarray | None = None,
            lam_g0: np.ndarray | None = None, speed_limit: np.ndarray | None = None) -> NlpJob:
        """A solve's inputs; multipliers zero unless given, variable bounds per `bounds(speed_limit)`."""
        lbx, ubx = self.bounds(speed_limit)
        return NlpJob(params, w0, np.zeros(self.nw) if lam_x0 is None else lam_x0,
                      np.zeros(self.ng) if lam_g0 is None else lam_g0, lbg, lbx, ubx)

    def solve(self, job: NlpJob, max_iter: int | None = None) -> NlpSolution:
        """One solve, capped at max_iter iterations (default: the settings' max_iter)."""
        solver = self.solver if max_iter is None else self.solver_with(max_iter)
        return self.ipopt.solve(solver, x0=np.clip(job.w0, job.lbx, job.ubx), p=job.params, lbx=job.lbx,
                                ubx=job.ubx, lbg=job.lbg, ubg=self.ubg, lam_x0=job.lam_x0, lam_g0=job.lam_g0)

    # the decision vector's layout and the parameters: the transcription's
    def params(self, x0, u_prev, P, peers, sep_scale: float = 1.0) -> np.ndarray:
        return self.shooting.params(x0, u_prev, P, peers, sep_scale)

    def lbg(self, cbf_lb: float, path_lb: float) -> np.ndarray:
        return self.shooting.lbg(cbf_lb, path_lb)

    def bounds(self, speed_limit: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        return self.shooting.bounds(speed_limit)

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.shooting.split(w)

    def pack(self, controls: np.ndarray, states: np.ndarray) -> np.ndarray:
        return self.shooting.pack(controls, states)

    def stage_slice(self, t: int) -> slice:
        """Stage t's place in the decision vector: its command (2) then the state after it (3)."""
        return self.shooting.stage_slice(t)

    def shift_multipliers(self, lam_x: np.ndarray, lam_g: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.shooting.shift_multipliers(lam_x, lam_g, k)
