"""The receding-horizon ergodic planner: communication, safety, limits, determinism, bad starts."""

from __future__ import annotations

import numpy as np
import pytest

from ergoplan.planners import ergodic
from ergoplan.planners.base import PlanningError, plan_metrics, problem_from_polygons, wheel_speeds

from planner_helpers import SQUARE, hole_problem, outside_count, tool_on_points


def two_robots(comm: str):
    return problem_from_polygons(500, 500, SQUARE, K=6, n_robots=2, duration_s=10.0,
                                 start_poses=[[200, 250, 0], [300, 250, 0]], communication=comm)


def test_full_communication_divides_the_task():
    """Paper sec. III: sharing coefficients makes the robots' trajectories differ more (eq. 4)."""
    het = {}
    for comm in ("full", "none"):
        problem = two_robots(comm)
        het[comm] = plan_metrics(ergodic.plan(problem), problem).heterogeneity
    assert het["full"] > 1.5 * het["none"]


def test_barrier_keeps_the_tool_out_of_a_hole():
    """Started 13 mm from a hole, facing it, with the density behind it: every waypoint, arc and chord point of
    the tool-on path, and every dimple, is inside the exact effective region."""
    problem = hole_problem()
    result = ergodic.plan(problem)
    traj = result.trajectories[0]
    assert traj.tool_on[:-1].all()
    assert outside_count(problem.region, tool_on_points(traj, problem.robot)) == 0
    assert traj.tool_xy[:, 0].max() > 330 or traj.tool_xy[:, 1].max() > 330 or traj.tool_xy[:, 1].min() < 170


def test_wheel_and_acceleration_limits_hold_at_every_record():
    problem = two_robots("full")
    result = ergodic.plan(problem)
    robot = problem.robot
    for traj in result.trajectories:
        wheels = wheel_speeds(traj, robot)
        assert np.abs(wheels).max() <= robot.max_wheel_speed_mm_s + 1e-9
        steps = np.diff(np.vstack([np.zeros((1, 2)), wheels]), axis=0)   # from rest, to the final stop
        assert np.all(wheels[-1] == 0)
        assert np.abs(steps).max() <= robot.max_accel_mm_s2 * problem.timestep_s + 1e-9
        r = robot.radius_mm
        assert traj.pose[:, :2].min() >= r and traj.pose[:, :2].max() <= 500 - r
        assert np.all(np.diff(traj.t_s) == pytest.approx(problem.timestep_s))


def test_same_problem_gives_identical_arrays():
    a = ergodic.plan(two_robots("full"))
    b = ergodic.plan(two_robots("full"))
    for ta, tb in zip(a.trajectories, b.trajectories):
        for name in ("t_s", "pose", "tool_xy", "speed_mm_s", "turn_rad_s", "tool_on", "dimples"):
            assert np.array_equal(getattr(ta, name), getattr(tb, name)), name
    assert np.array_equal(a.dimple_coefficients, b.dimple_coefficients)


def test_dimples_are_at_the_constant_rate_while_the_tool_is_on():
    problem = two_robots("none")
    traj = ergodic.plan(problem).trajectories[0]
    n = np.round(traj.dimples[:, 0] * problem.rate_hz)
    assert np.allclose(traj.dimples[:, 0] * problem.rate_hz, n)       # phase fixed at t = 0
    assert np.array_equal(n, np.arange(n[0], n[0] + len(n)))           # none skipped
    assert len(traj.dimples) == int(np.ceil(problem.duration_s * problem.rate_hz))


def test_progress_reports_every_round_and_the_final_metric():
    """The last progress metric equals the collective tool-on trajectory metric recomputed from the
    records (an independent path: records -> ergoplan.ergodic)."""
    problem = two_robots("full")
    calls = []
    result = ergodic.plan(problem, progress=lambda done, total, metric: calls.append((done, total, metric)))
    assert [c[0] for c in calls] == pytest.approx(np.arange(1, 11) * problem.execute_s)
    assert all(c[1] == problem.duration_s for c in calls)
    assert calls[-1][2] == pytest.approx(plan_metrics(result, problem).trajectory_metric, rel=1e-9)


def test_tool_in_a_hole_is_a_clear_error():
    problem = hole_problem(start_poses=[[250.0, 250.0, 0.0]])
    with pytest.raises(PlanningError, match=r"robot 1: tool point \(250\.0, 250\.0\) mm is inside a hole"):
        ergodic.plan(problem)


def test_body_off_the_workpiece_is_a_clear_error():
    problem = problem_from_polygons(500, 500, SQUARE, K=6, start_poses=[[20.0, 250.0, 0.0]], duration_s=2)
    with pytest.raises(PlanningError, match="robot 1: body centre"):
        ergodic.plan(problem)


def test_ergodic_cost_is_the_scaled_metric_at_the_horizon_end():
    """With history gain 1 the NLP's ergodic term equals ((M + T_h) / T_h)^2 times the metric of the
    known sums plus the horizon's tool points (recomputed through ergoplan.ergodic); a gain alpha
    scales only the known deficit."""
    from ergoplan.ergodic import coefficient_sums, ergodic_metric
    from ergoplan.planners._nlp import HorizonNlp, NlpSettings

    problem = problem_from_polygons(500, 500, SQUARE, K=6, duration_s=4.0, start_poses=[[200, 250, 0.3]])
    nlp = HorizonNlp(problem, NlpSettings(jit=False))
    rng = np.random.default_rng(3)
    dt, T_h = problem.timestep_s, problem.horizon_s
    known_pts = rng.uniform(60, 440, (40, 2))
    S, M = dt * coefficient_sums(known_pts, problem.basis), dt * len(known_pts)
    states = np.column_stack([rng.uniform(60, 440, (nlp.n, 2)), rng.uniform(-3, 3, nlp.n)])
    w = nlp.pack(rng.uniform(-50, 50, (nlp.n, 2)), states)
    c_end = (S + dt * coefficient_sums(states[:, :2], problem.basis)) / (M + T_h)
    expected = ((M + T_h) / T_h) ** 2 * ergodic_metric(c_end, problem.phi_k, problem.basis)
    for gain in (1.0, 10.0):
        P = ergodic.known_offset(S, M, problem.phi_k, T_h, ergodic.ErgodicSettings(history_gain=gain))
        cost = float(nlp.ergodic_cost(w, nlp.params(states[0], [0, 0], P, np.zeros(0))))
        if gain == 1.0:
            assert cost == pytest.approx(expected, rel=1e-9)
        else:
            R = gain * (S - problem.phi_k * M) / T_h + (c_end * (M + T_h) - S) / T_h - problem.phi_k
            assert cost == pytest.approx(float(np.sum(problem.basis.lambda_k * R ** 2)), rel=1e-9)
