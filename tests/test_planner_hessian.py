"""The structured Hessian of the horizon NLP (Gauss-Newton part from separable cosine tables, mirrored
symmetric blocks, per-point curvature) equals CasADi's automatic one; the Gauss-Newton variant differs
from it by exactly the curvature terms, which vanish where the residuals do; the compiled NLP solves as the interpreted one."""

from __future__ import annotations

import numpy as np
import pytest

from ergoplan.planners._nlp import HorizonNlp, NlpSettings
from ergoplan.planners.base import RobotModel, SafetyChecker, problem_from_polygons

from planner_helpers import SQUARE


@pytest.mark.parametrize("offset", [(0.0, 0.0), (12.0, -5.0)])
def test_structured_hessian_equals_automatic_differentiation(offset):
    robot = RobotModel(29.6, 75.0, 200.0, 75.0, offset)
    problem = problem_from_polygons(500, 500, SQUARE, K=5, robot=robot, n_robots=3, duration_s=4.0,
                                    start_poses=[[150, 150, 0], [350, 150, 0], [250, 350, 0]])
    structured = HorizonNlp(problem, NlpSettings(hessian="structured", jit=False))
    automatic = HorizonNlp(problem, NlpSettings(hessian="ad", jit=False))
    rng = np.random.default_rng(4)
    n = structured.n
    controls = rng.uniform(-60, 60, (n, 2))
    states = np.column_stack([rng.uniform(100, 400, (n, 2)), rng.uniform(-3, 3, n)])
    w = structured.pack(controls, states)
    P = rng.normal(0, 0.3, (problem.basis.K, problem.basis.K))
    peers = rng.uniform(100, 400, (problem.n_robots - 1, n, 2))
    params = structured.params(np.array([250.0, 250.0, 0.3]), np.array([10.0, 20.0]), P, peers)
    lam_f, lam_g = 0.7, rng.normal(0, 1, structured.ng)
    h_s = np.array(structured.solver.get_function("nlp_hess_l")(w, params, lam_f, lam_g).full())
    h_a = np.array(automatic.solver.get_function("nlp_hess_l")(w, params, lam_f, lam_g).full())
    assert np.abs(h_s).max() > 1e-3
    np.testing.assert_allclose(h_s, h_a, rtol=1e-9, atol=1e-9 * np.abs(h_a).max())


def test_gauss_newton_hessian_drops_only_the_residual_curvature():
    """With zero residuals (P = -mean of the horizon's own coefficients) the curvature terms vanish,
    so the Gauss-Newton Hessian equals the exact one; with nonzero residuals it does not."""
    problem = problem_from_polygons(500, 500, SQUARE, K=4, n_robots=2, duration_s=4.0,
                                    start_poses=[[150, 150, 0], [350, 150, 0]])
    exact = HorizonNlp(problem, NlpSettings(hessian="ad", jit=False))
    gauss = HorizonNlp(problem, NlpSettings(hessian="gauss-newton", jit=False))
    rng = np.random.default_rng(2)
    n = exact.n
    states = np.column_stack([rng.uniform(100, 400, (n, 2)), rng.uniform(-3, 3, n)])
    w = exact.pack(rng.uniform(-60, 60, (n, 2)), states)
    K = problem.basis.K
    k = np.arange(K) * np.pi / 500.0
    mean_f = np.einsum("tk,tl->kl", np.cos(states[:, :1] * k), np.cos(states[:, 1:2] * k)) / n / problem.basis.h_k
    peers = np.full((1, n, 2), 1e4)                       # far away: no separation term
    lam_g = np.zeros(exact.ng)
    for P, equal in ((-mean_f, True), (-mean_f + 0.2, False)):
        params = exact.params(np.array([250.0, 250.0, 0.3]), np.zeros(2), P, peers)
        h_e = np.array(exact.solver.get_function("nlp_hess_l")(w, params, 1.0, lam_g).full())
        h_g = np.array(gauss.solver.get_function("nlp_hess_l")(w, params, 1.0, lam_g).full())
        close = np.allclose(h_g, h_e, rtol=1e-8, atol=1e-10 * np.abs(h_e).max())
        assert close == equal


def test_compiled_nlp_solves_as_the_interpreted_one(tmp_path, monkeypatch):
    """With jit, f, g and the derivative oracles run from one generated C library (its dense products
    reordered for contiguous access): the same solves give the same answers as CasADi's interpreter,
    to rounding (the interpreter multiplies through BLAS, in another order)."""
    monkeypatch.setenv("ERGOPLAN_CACHE", str(tmp_path))
    problem = problem_from_polygons(300, 300, [[20, 20], [280, 20], [280, 280], [20, 280]], K=5,
                                    start_poses=[[150, 150, 0.4], [80, 90, 2.0]], duration_s=3.0)
    compiled = HorizonNlp(problem, NlpSettings(jit=True))
    interpreted = HorizonNlp(problem, NlpSettings(jit=False))
    assert list(tmp_path.glob("ergoplan_horizon_*.so")), "no compiled library was built"
    rng = np.random.default_rng(5)
    for _ in range(3):
        x0 = np.array([rng.uniform(100, 200), rng.uniform(100, 200), rng.uniform(-3, 3)])
        P = rng.normal(0, 0.02, (problem.basis.K, problem.basis.K))
        params = compiled.params(x0, [10.0, 12.0], P, np.tile([60.0, 60.0], compiled.n * compiled.n_peers))
        ctrl = np.tile([10.0, 12.0], (compiled.n, 1))
        checker = SafetyChecker(problem, compiled.sagitta_mm)
        w0 = compiled.pack(ctrl, checker.simulate(x0, ctrl))
        job = compiled.job(params, w0, compiled.lbg(0.0, 0.0))
        a, b = compiled.solve(job), interpreted.solve(job)
        assert a.status == b.status and a.iterations == b.iterations
        np.testing.assert_allclose(a.w, b.w, rtol=0, atol=1e-6)
        assert np.max(np.abs(a.w - w0)) > 1e-3      # the solver moved: the comparison is not vacuous


def test_numpy_gauss_newton_block_equals_the_casadi_one():
    """The finishing window's Gauss-Newton block (numpy, through a callback) gives the same Hessian."""
    problem = problem_from_polygons(500, 500, SQUARE, K=6, n_robots=2, duration_s=4.0,
                                    start_poses=[[150, 150, 0], [350, 150, 0]])
    casadi_nlp = HorizonNlp(problem, NlpSettings(jit=False))
    numpy_nlp = HorizonNlp(problem, NlpSettings(jit=False, numpy_gauss_newton=True))
    rng = np.random.default_rng(5)
    n = casadi_nlp.n
    w = casadi_nlp.pack(rng.uniform(-60, 60, (n, 2)),
                        np.column_stack([rng.uniform(100, 400, (n, 2)), rng.uniform(-3, 3, n)]))
    params = casadi_nlp.params(np.array([250.0, 250.0, 0.3]), np.array([10.0, 20.0]),
                               rng.normal(0, 0.3, (6, 6)), rng.uniform(100, 400, (1, n, 2)))
    lam_g = rng.normal(0, 1, casadi_nlp.ng)
    h_c = np.array(casadi_nlp.solver.get_function("nlp_hess_l")(w, params, 0.7, lam_g).full())
    h_n = np.array(numpy_nlp.solver.get_function("nlp_hess_l")(w, params, 0.7, lam_g).full())
    assert np.abs(h_c).max() > 1e-3
    np.testing.assert_allclose(h_n, h_c, rtol=1e-9, atol=1e-12 * np.abs(h_c).max())
