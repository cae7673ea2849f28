import math
import random

import pytest

from ergofw import tracking as T


L = 60.0
VMAX = 100.0


def closed_loop(ref_fn, start, duration_s, gains, dt_s=0.02):
    """Track ref_fn(t) -> (x, y, th, v, w) with the law, saturating the wheels; -> errors over time."""
    x, y, th = start
    errs = []
    t = 0.0
    while t < duration_s:
        ref = ref_fn(t)
        v, w = T.track((x, y, th), ref, gains)
        v, w = T.saturate(v, w, L, VMAX)
        x, y, th = T.integrate(x, y, th, v, w, dt_s)
        t += dt_s
        r = ref_fn(t)
        errs.append((t, math.hypot(r[0] - x, r[1] - y), abs(T.wrap_angle(r[2] - th))))
    return errs


def settled(errs, after_s):
    return max(e for t, e, _ in errs if t >= after_s), max(h for t, _, h in errs if t >= after_s)


GAINS = T.Gains(bandwidth_rad_s=2.0, damping=0.7, v_ref_mm_s=30.0)


def test_straight_line_converges_from_offset():
    ref = lambda t: (30.0 * t, 0.0, 0.0, 30.0, 0.0)
    errs = closed_loop(ref, (-20.0, 25.0, 0.6), 20.0, GAINS)
    assert errs[0][1] > 20.0
    pos, head = settled(errs, 10.0)
    assert pos < 0.5 and head < 0.01


def test_circle_converges_from_offset():
    R, v = 100.0, 40.0
    w = v / R
    ref = lambda t: (R * math.sin(w * t), R - R * math.cos(w * t), w * t, v, w)
    errs = closed_loop(ref, (15.0, -20.0, -0.5), 30.0, GAINS)
    pos, head = settled(errs, 15.0)
    assert pos < 0.5 and head < 0.01


def test_bandwidth_sets_the_speed_of_convergence():
    ref = lambda t: (30.0 * t, 0.0, 0.0, 30.0, 0.0)
    slow = closed_loop(ref, (0.0, 10.0, 0.0), 6.0, T.Gains(1.0, 0.7, 30.0))
    fast = closed_loop(ref, (0.0, 10.0, 0.0), 6.0, T.Gains(3.0, 0.7, 30.0))
    assert settled(fast, 3.0)[0] < 0.2 * settled(slow, 3.0)[0]


def test_saturation_keeps_curvature_and_limits():
    rng = random.Random(0)
    for _ in range(2000):
        v = rng.uniform(-300, 300)
        w = rng.uniform(-8, 8)
        vs, ws = T.saturate(v, w, L, VMAX)
        vl, vr = T.wheel_speeds(vs, ws, L)
        assert max(abs(vl), abs(vr)) <= VMAX + 1e-9
        assert vs * w == pytest.approx(ws * v, abs=1e-9)  # same curvature w / v
        assert vs * v >= 0 and ws * w >= 0  # same direction
        if max(abs(a) for a in T.wheel_speeds(v, w, L)) <= VMAX:
            assert (vs, ws) == (v, w)


def test_integrate_matches_fine_euler():
    x, y, th = 1.0, 2.0, 0.3
    ex, ey, eth = x, y, th
    for _ in range(10000):
        ex += 40 * math.cos(eth) * 1e-4
        ey += 40 * math.sin(eth) * 1e-4
        eth += 0.7 * 1e-4
    got = T.integrate(x, y, th, 40.0, 0.7, 1.0)
    assert got[0] == pytest.approx(ex, abs=0.01) and got[1] == pytest.approx(ey, abs=0.01)
    assert got[2] == pytest.approx(eth, abs=1e-9)


def test_estimator_predicts_a_late_fix_forward():
    est = T.PoseEstimator(latency_ms=0)
    td = lambda a, b: a - b
    est.reset(0.0, 0.0, 0.0, 0)
    true = (0.0, 0.0, 0.0)
    # drive an arc with commands changing every 20 ms; the estimator's odometry is biased
    history = {}
    for k in range(100):
        t = k * 20
        v, w = 40.0, 0.5 + 0.01 * k
        est.propagate(t, td)
        est.set_command(t, v * 0.9, w * 0.9)  # the estimator believes slightly slower wheels
        history[t] = true
        true = T.integrate(true[0], true[1], true[2], v * 0.9, w * 0.9, 0.02)
    now = 2000
    history[now] = true
    # a fix of where the robot really was 300 ms ago
    est.x += 15.0  # drift the estimate away
    est.fix(now, *history[now - 300], age_ms=300, ticks_diff=td)
    assert math.hypot(est.x - true[0], est.y - true[1]) < 0.05
    assert abs(T.wrap_angle(est.th - true[2])) < 1e-4


def test_plan_clock_catches_up_within_limits_and_holds_when_far():
    pc = T.PlanClock(max_catchup=0.5, catchup_time_ms=1000, slow_mm=5, hold_mm=10, wheel_base_mm=L,
                     max_wheel_mm_s=VMAX)
    pc.reset(0)
    # held back 3 s: catches up at most 1.5x, and only as fast as the wheels allow
    for k in range(100):
        pc.update(3000 + 20 * k, 0.0, 20, 30.0, 0.0)
    assert pc.t_ms == pytest.approx(100 * 20 * 1.5)
    pc.reset(0)
    assert pc.update(3000, 0.0, 20, 80.0, 0.0) == pytest.approx(VMAX / 80.0)
    assert pc.update(3000, 20.0, 20, 30.0, 0.0) == 0.0  # far from the plan: wait
    assert 0.0 < pc.update(3000, 7.5, 20, 30.0, 0.0) < 1.5
    pc.reset(1000)
    assert pc.update(1020, 0.0, 20) == 1.0 and pc.t_ms == 1020  # on schedule: real time


def _plan_clock_rule(t_ms, schedule_ms, error_mm, dt_ms, ff_speed, ff_turn, max_rate, pc):
    """The plan clock's rule as the docstrings state it, written out once more: (t, rate, capped)."""
    lag = schedule_ms - t_ms
    rate = 1.0
    if lag > 0:
        rate = 1.0 + min(pc.max_catchup, lag / pc.catchup_time_ms)
        m = max(abs(ff_speed - 0.5 * pc.wheel_base_mm * ff_turn), abs(ff_speed + 0.5 * pc.wheel_base_mm * ff_turn))
        if m > 0:
            rate = max(1.0, min(rate, pc.max_wheel_mm_s / m))
    elif lag < 0:
        rate = 0.0
    capped = max_rate is not None and rate > max_rate
    if capped:
        rate = max_rate
    if error_mm >= pc.hold_mm:
        rate = 0.0
    elif error_mm > pc.slow_mm:
        rate *= (pc.hold_mm - error_mm) / (pc.hold_mm - pc.slow_mm)
    t = t_ms + rate * dt_ms
    if lag >= 0 and t > schedule_ms:
        t = schedule_ms
        rate = (t - t_ms) / dt_ms
    return t, rate, capped


def test_plan_clock_steps_as_its_rule_says_in_the_caught_up_case_and_out_of_it():
    """The caught-up step (lag within one step, no cap, no slowing: the usual one) takes a shortcut;
    every case gives what the full rule gives."""
    import random
    rnd = random.Random(5)
    pc = T.PlanClock(max_catchup=0.5, catchup_time_ms=1000, slow_mm=5, hold_mm=10, wheel_base_mm=L,
                     max_wheel_mm_s=VMAX)
    shortcut = 0
    for _ in range(2000):
        t0 = rnd.choice([1000.0, 1000.5, 999.25])
        dt = rnd.choice([20, 10, 1])
        lag = rnd.choice([0.5, 1.0, dt - 0.25, dt, dt + 1.0, 300.0, -3.0, 0.0])
        err = rnd.choice([0.0, 4.9, 5.0, 7.5, 10.0, 12.0])
        cap = rnd.choice([None, 2.0, 1.5, 1.2, 0.8])
        ff = rnd.choice([(30.0, 0.0), (80.0, 0.0), (60.0, 2.0), (0.0, 0.0)])
        pc.reset(0)
        pc.t_ms = t0
        got = pc.update(t0 + lag, err, dt, ff[0], ff[1], cap)
        want = _plan_clock_rule(t0, t0 + lag, err, dt, ff[0], ff[1], cap, pc)
        assert (pc.t_ms, got, pc.capped) == pytest.approx(want, rel=1e-12, abs=1e-12)
        shortcut += 0 < lag <= dt and err <= 5.0 and (cap is None or cap >= 1.5)
    assert shortcut > 100
