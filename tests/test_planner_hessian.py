"""The structured Hessian of the horizon NLP (Gauss-Newton part from separable cosine tables, mirrored
symmetric blocks, per-point curvature) equals CasADi's automatic one."""

from __future__ import annotations

import numpy as np
import pytest

from ergoplan.planners._nlp import HorizonNlp, NlpSettings
from ergoplan.planners.base import RobotModel, problem_from_polygons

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
