"""The robot's motion (planners/kinematics.py) against an independent numerical integration of the
unicycle, and sinc against sin(a)/a."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ergoplan.planners.kinematics import (SINC_SERIES_MAX_RAD, RobotModel, sinc, sinc_series, step_pose,
                                          step_pose_scalar, tool_point, tool_step_length_mm)


def integrate(pose, v, w, dt_s, offset=(0.0, 0.0), substeps=20000):
    """Classical Runge-Kutta on x' = v cos th, y' = v sin th, th' = w; the tool point's path length by
    summing its chords over the substeps."""
    def f(s):
        return np.array([v * math.cos(s[2]), v * math.sin(s[2]), w])
    s = np.array(pose, float)
    h = dt_s / substeps
    length, tool = 0.0, tool_point(s, offset)
    for _ in range(substeps):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        nxt = tool_point(s, offset)
        length += float(np.hypot(*(nxt - tool)))
        tool = nxt
    return s, length


def test_sinc_is_sin_over_a_on_both_sides_of_the_series_range():
    a = np.array([0.0, 1e-9, 0.3, -0.51, 0.99, 1.0, 1.01, -2.5, 3.0, 10.0])
    exact = np.array([1.0] + [math.sin(x) / x for x in a[1:]])
    # within the series' range the error is below its next term, a^8 / 9!; beyond it sin(a)/a itself
    bound = np.where(np.abs(a) <= SINC_SERIES_MAX_RAD, a ** 8 / math.factorial(9), 1e-16)
    assert np.all(np.abs(sinc(a) - exact) <= bound)
    far = np.abs(a) > SINC_SERIES_MAX_RAD
    assert np.array_equal(sinc(a)[far], np.sin(a[far]) / a[far])
    assert all(sinc(float(x)) == y for x, y in zip(a, sinc(a)))          # floats: the same numbers


def test_sinc_series_is_the_same_numbers_as_a_casadi_symbol():
    a = ca.SX.sym("a")
    fn = ca.Function("s", [a], [sinc_series(a)])
    for x in (0.0, 0.2, -0.5, 0.9):
        assert float(fn(x)) == sinc_series(x)


def test_step_matches_runge_kutta_for_any_turn_rate():
    """Straight, gentle, the shipped robots' sharpest, and beyond the series' range (a spin of 2.5 rad
    per half step), each from a few headings."""
    dt = 0.2
    for v, w in [(60.0, 0.0), (40.0, 0.8), (0.0, 5.07), (-30.0, -5.07), (75.0, 25.0), (10.0, -40.0)]:
        for heading in (0.0, 1.1, -2.9):
            pose = np.array([100.0, 50.0, heading])
            wheels = np.array([v - 0.5 * w * 29.6, v + 0.5 * w * 29.6])
            truth, _ = integrate(pose, v, w, dt, substeps=500)
            half = abs(0.5 * w * dt)
            # within the series' range its error is below the next term, a^8 / 9!, of the chord
            series_mm = abs(v) * dt * half ** 8 / math.factorial(9) if half <= SINC_SERIES_MAX_RAD else 0.0
            assert np.allclose(step_pose(pose, wheels, dt, 29.6), truth, atol=series_mm + 1e-9, rtol=0)
            assert np.allclose(step_pose_scalar(*pose, *wheels, dt, 29.6), truth, atol=series_mm + 1e-9, rtol=0)


def test_scalar_step_is_the_array_step_to_the_bit():
    rng = np.random.default_rng(5)
    poses = rng.uniform([0, 0, -3], [500, 500, 3], (200, 3))
    wheels = rng.uniform(-75, 75, (200, 2))
    batch = step_pose(poses, wheels, 0.2, 29.6)
    scalar = np.array([step_pose_scalar(*p, *u, 0.2, 29.6) for p, u in zip(poses, wheels)])
    assert np.array_equal(batch, scalar)


def test_tool_point_and_its_arc_length_with_an_offset():
    robot = RobotModel(29.6, 75.0, 200.0, 75.0, (12.0, -4.0))
    pose = np.array([200.0, 150.0, 0.7])
    assert np.allclose(tool_point(pose, robot.tool_offset_mm),
                       pose[:2] + [12 * math.cos(0.7) + 4 * math.sin(0.7), 12 * math.sin(0.7) - 4 * math.cos(0.7)])
    for v, w in [(50.0, 1.5), (0.0, -4.0), (30.0, 0.0)]:
        wheels = np.array([v - 0.5 * w * 29.6, v + 0.5 * w * 29.6])
        _, length = integrate(pose, v, w, 0.2, robot.tool_offset_mm, substeps=3000)
        assert math.isclose(float(tool_step_length_mm(wheels, 0.2, robot)), length, rel_tol=1e-7)
