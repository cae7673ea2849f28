"""The motor model, its inversion (feedforward) against the analytic first-order response, and the
wheel slew limit at the plan's acceleration limit."""
import io
import math

import fwsim
from ergofw import log as LOG
from ergofw import motor, planfile

STEP_MS = 200


def step_plan(v0, v1, t_step_ms, n=20):
    """Straight line at speed v0, then v1 from t_step_ms on (a record boundary)."""
    recs = []
    x = 0.0
    for i in range(n):
        t = i * STEP_MS
        v = v0 if t < t_step_ms else v1
        recs.append((t, x, 100.0, 0.0, v, 0.0, 1))
        x += v * STEP_MS * 0.001
    return planfile.PlanReader(io.BytesIO(fwsim.plan_bytes(recs, step_ms=STEP_MS)), 1)


def test_motor_model_is_the_exact_first_order_response():
    m = motor.MotorModel(60.0)
    mean, _ = m.advance(40.0, 40.0, 20)
    assert abs(m.left - 40.0 * (1 - math.exp(-20 / 60))) < 1e-9
    # mean over the period = travel / dt of the analytic response
    travel = 40.0 * (0.02 - 0.06 * (1 - math.exp(-20 / 60)))
    assert abs(mean - travel / 0.02) < 1e-9


def test_smoothed_command_is_the_plans_mean_over_one_step():
    r = step_plan(10.0, 50.0, 1000)
    for t, want in ((800.0, 10.0), (900.0, 10.0), (950.0, 20.0), (1000.0, 30.0), (1050.0, 40.0), (1100.0, 50.0)):
        assert abs(motor.smoothed_command(r, t)[0] - want) < 1e-4
    assert motor.smoothed_command(r, -150.0) == (0.0, 0.0)          # at rest before the start
    assert abs(motor.smoothed_command(r, -50.0)[0] - 2.5) < 1e-4     # a quarter of the window on the first record


def test_feedforward_step_response_matches_the_analytic_lag():
    """Wheels lagging tau behind commands u(t) = v_d(t + tau) follow v_d, the plan's speed averaged over
    one step (a ramp of slope a = dv / step across the boundary): the analytic response of the lag to
    that ramp advanced by tau is v0 + a [(t - ts) - tau (1 - exp(-(t - ts) / tau))] during it
    (ts = boundary - step / 2 - tau), the travel error never exceeds a tau^2 / 2 + dv step / 8 and
    vanishes after the ramp; without feedforward the wheel ends dv tau behind in travel."""
    tau = 60.0
    v0, v1, tb = 10.0, 50.0, 1000
    r = step_plan(v0, v1, tb)
    a = (v1 - v0) / (STEP_MS * 0.001)
    ts = tb - STEP_MS / 2 - tau
    m = motor.MotorModel(tau)
    m.left = m.right = v0
    bare = motor.MotorModel(tau)
    bare.left = bare.right = v0
    travel = travel_bare = travel_plan = 0.0
    worst = 0.0
    for t in range(400, 2000):              # 1 ms steps, command held over each
        u = motor.feedforward(r, t + 0.5, tau)[0]
        before = m.left
        m.advance(u, u, 1)
        travel += 0.5 * (before + m.left) * 0.001
        b0 = bare.left
        plan_v = v0 if t < tb else v1
        bare.advance(plan_v, plan_v, 1)
        travel_bare += 0.5 * (b0 + bare.left) * 0.001
        travel_plan += plan_v * 0.001
        if ts + 5 <= t + 1 <= ts + STEP_MS:
            dt = (t + 1 - ts) * 0.001
            want = v0 + a * (dt - tau * 0.001 * (1 - math.exp(-dt / (tau * 0.001))))
            assert abs(m.left - want) < 0.15, (t, m.left, want)
        worst = max(worst, abs(travel - travel_plan))
    bound = a * (tau * 0.001) ** 2 / 2 + (v1 - v0) * STEP_MS * 0.001 / 8
    assert worst <= bound + 0.01, (worst, bound)
    assert abs(travel - travel_plan) < 0.01                               # no travel lost after the ramp
    assert abs((travel_plan - travel_bare) - (v1 - v0) * tau * 0.001) < 0.01   # the lag's loss, analytic


def test_slew_limit_holds_the_modelled_wheels_within_the_acceleration_limit():
    """Every step, the modelled wheel speed changes by at most a_max dt: on a plan that steps its speed,
    through a bump's stop (an interrupt stop is exempt: the wheels stop at once) and the back-off."""
    recs = fwsim.line_records(100, 200, 60.0)
    recs = [(r[0], r[1], r[2], r[3], 10.0 if (r[0] // 1000) % 2 else 60.0, 0.0, 1) for r in recs]
    exe, act, cfg = fwsim.new_executive(recs, motor_tau_ms=60.0, max_accel_mm_s2=200.0, wait_max_ms=0)
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    speeds = []

    def on_step(now, exe, plant, act):
        if now == 6000:
            exe.bumps.hit(0)
        speeds.append((now, exe.motor.left, exe.motor.right, exe.mode, exe.bumps.pending))

    fwsim.run(exe, plant, act, 12000, on_step=on_step)
    a_dt = cfg.max_accel_mm_s2 * 0.02
    modes = set()
    for (t0, l0, r0, _, _), (t1, l1, r1, mode, _) in zip(speeds, speeds[1:]):
        if t1 == 6000 + 20:
            continue  # the bump's stop
        assert abs(l1 - l0) <= a_dt + 1e-9 and abs(r1 - r0) <= a_dt + 1e-9, (t1, l0, l1)
        modes.add(mode)
    assert LOG.MODE_RECOVER in modes and LOG.MODE_TRACK in modes
