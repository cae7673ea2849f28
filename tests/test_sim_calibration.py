"""Calibrating the firmware's motor model on the twin: ergofw.motor.fit recovers the motor lag and
the per-wheel gains injected into the simulated body from the commands and the camera's fixes."""

import numpy as np
import pytest

from ergofw import motor
from ergoplan.sim.robot import Body
from ergoplan.sim.sensors import Camera


def calibration_run(lag_ms, gains, slip, seed, repeats=3):
    rng = np.random.default_rng(seed)
    body = Body(150.0, 150.0, 0.3, 29.6, 37.5, (0.0, 0.0), lag_ms, slip, 1000.0, rng)
    cam = Camera(30.0, 50.0, 0.0, 0.5, np.radians(0.5), np.random.default_rng(seed + 1))
    t0, left, right = motor.calibration_commands(40.0, 600)
    span = t0[-1] + 600
    cmd_t = [t + k * span for k in range(repeats) for t in t0]
    cmd_l = left * repeats
    cmd_r = right * repeats
    fixes = []
    j = 0
    for t in range(0, span * repeats, 5):
        cam.capture(t, [body])
        for deliver, _, x, y, th in cam.due(t):
            fixes.append((deliver - 50, x, y, th))    # stamped with the time taken (latency known)
        while j + 1 < len(cmd_t) and cmd_t[j + 1] <= t:
            j += 1
        body.step(gains[0] * cmd_l[j], gains[1] * cmd_r[j], 5, 300.0)
    f = np.array(fixes)
    return motor.fit(cmd_t, cmd_l, cmd_r, list(f[:, 0]), list(f[:, 1]), list(f[:, 2]), list(f[:, 3]), 29.6)


@pytest.mark.parametrize("lag_ms,gains", [(60.0, (1.0, 1.0)), (30.0, (0.95, 1.03)), (110.0, (1.04, 0.97))])
def test_fit_recovers_the_injected_lag_and_wheel_gains(lag_ms, gains):
    tau, gl, gr = calibration_run(lag_ms, gains, 0.0, seed=7)
    assert abs(tau - lag_ms) < 6.0
    assert abs(gl - gains[0]) < 0.01 and abs(gr - gains[1]) < 0.01


def test_fit_recovers_the_mean_slip_as_the_wheel_gain():
    """With the twin's slip (2 % mean, varying per wheel by half of it, 1 s correlation) the gains
    come out as 1 - slip within the variation's average over the run."""
    tau, gl, gr = calibration_run(60.0, (1.0, 1.0), 0.02, seed=3, repeats=4)
    assert abs(tau - 60.0) < 8.0
    assert abs(gl - 0.98) < 0.01 and abs(gr - 0.98) < 0.01
