"""The Hessian of the horizon NLP's Lagrangian, assembled from its known structure.

The ergodic cost is a weighted sum of squares of residuals that are sums of per-point terms, so its
Hessian in the tool points is (2/n^2) J^T Lambda J (dense, computed from separable cosine tables in
O(n^2 K^2)) plus 2x2 per-point blocks (2/n) sum_k Lambda_k r_k grad^2 F_k(p_t) (and, with a tool offset,
the tool point's own curvature); the constraints' Hessians are stage-local and come from CasADi's AD.
By default (`hessian="gauss-newton"`) the ergodic part keeps only the positive semi-definite
J^T Lambda J: with IPOPT capped at a few iterations its steps are then less greedy, and measured on the
reference job over three start variants the dimple metric is 4.7/7.5/7.9e-6 against 13.6/9.1/6.4e-6
with the exact curvature (`hessian="structured"`, equal to CasADi's AD Hessian to rounding,
tests/test_planner_hessian.py). For the finishing window's long horizon (planners/ergodic.py)
`numpy_gauss_newton` computes that block with numpy's matrix products through a callback (not
compiled, so only there).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ._shooting import ErgodicTerms
from .base import PlanningProblem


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


def structured_hessian(problem: PlanningProblem, settings, terms: ErgodicTerms, n: int,
                       gauss_newton_weights: np.ndarray) -> tuple[ca.Function, GaussNewtonBlock | None]:
    """hess_lag(x, p, lam_f, lam_g) from the cost's known structure plus AD for the rest, and the numpy
    Gauss-Newton callback it calls, if any (whoever keeps the Function must keep it: CasADi holds a
    callback by reference only)."""
    w, params, f_rest, g, tools_m, cx, cy, R, ax, ay, hinv, lam = terms
    lam_f = ca.MX.sym("lam_f")
    lam_g = ca.MX.sym("lam_g", g.numel())
    curvature = 0.0 if settings.hessian == "gauss-newton" else 1.0
    sx = -ca.sin(ca.mtimes(tools_m[:, 0], ax)) * ca.repmat(ax, n, 1)     # d cx / d px
    sy = -ca.sin(ca.mtimes(tools_m[:, 1], ay)) * ca.repmat(ay, n, 1)
    M = lam * R * hinv
    block = None
    if settings.numpy_gauss_newton and not curvature:
        block = GaussNewtonBlock(problem, gauss_newton_weights, n)
        Hpp = block(tools_m)
    else:
        Hpp = _casadi_block(n, cx, cy, sx, sy, M, ax, ay, lam, hinv, curvature)
    # tool points (x_1..x_n, y_1..y_n) as functions of w: with zero offset a selection of w
    p_flat = ca.vertcat(tools_m[:, 0], tools_m[:, 1])
    Tj = ca.jacobian(p_flat, w)
    H = ca.mtimes([Tj.T, Hpp, Tj])
    ox, oy = problem.robot.tool_offset_mm
    if (ox != 0.0 or oy != 0.0) and curvature:
        gp = ca.MX.sym("gp", 2 * n)
        grad_p = (2.0 / n) * ca.vertcat(ca.sum2(ca.mtimes(sx, M) * cy), ca.sum2(ca.mtimes(cx, M) * sy))
        curv = ca.Function("curv", [w, gp], [ca.hessian(ca.dot(gp, p_flat), w)[0]])
        H = H + curv(w, grad_p)
    H_rest, _ = ca.hessian(lam_f * f_rest + ca.dot(lam_g, g), w)
    return ca.Function("nlp_hess_l", [w, params, lam_f, lam_g], [ca.triu(lam_f * H + H_rest)],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]), block


def _casadi_block(n, cx, cy, sx, sy, M, ax, ay, lam, hinv, curvature):
    """The ergodic cost's Hessian in the tool points (2n, 2n), as CasADi expressions, from the
    cosine tables, their derivatives and M = Lambda R / h (curvature 0: its Gauss-Newton part)."""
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
