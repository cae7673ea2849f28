"""The de-correlation protocol: headings in the half plane away from the contact, independent."""
import math

from ergofw import bump

import fwsim


def test_xorshift_reference_values_and_determinism():
    g = bump.XorShift32(0)
    h = bump.XorShift32(0)
    a = [g.next_u32() for _ in range(5)]
    assert a == [h.next_u32() for _ in range(5)]
    # one xorshift32 step from a known state (Marsaglia 2003, 13/17/5)
    x = bump.XorShift32(1)
    x.state = 1
    assert x.next_u32() == 270369
    assert all(0 <= v < 2 ** 32 for v in a)


def test_headings_lie_in_the_half_plane_away_from_contact():
    rng = bump.robot_rng(3)
    for k in range(5000):
        contact = (k * 0.7) % (2 * math.pi) - math.pi
        h = bump.escape_heading(rng, contact)
        # pointing away: negative component along the contact direction
        assert math.cos(h - contact) < 1e-9
    # and they fill the half plane: the offset from "straight away" is uniform on (-pi/2, pi/2)
    rng = bump.robot_rng(3)
    offs = [bump._wrap(bump.escape_heading(rng, 0.0) - math.pi) for _ in range(20000)]
    assert abs(sum(offs) / len(offs)) < 0.03
    var = sum(o * o for o in offs) / len(offs)
    assert abs(var - math.pi ** 2 / 12) < 0.03
    assert min(offs) < -1.5 and max(offs) > 1.5


def pearson(a, b):
    n = len(a)
    ma = sum(a) / n
    mb = sum(b) / n
    cov = sum((x - ma) * (y - mb) for x, y in zip(a, b))
    va = sum((x - ma) ** 2 for x in a)
    vb = sum((y - mb) ** 2 for y in b)
    return cov / math.sqrt(va * vb)


def test_robots_draw_independent_headings():
    n = 5000
    robots = [bump.robot_rng(i) for i in range(1, 5)]
    # two robots in a head-on collision: contacts opposite
    draws = [[bump.escape_heading(r, 0.0 if i % 2 else math.pi) for _ in range(n)] for i, r in enumerate(robots)]
    for i in range(4):
        for j in range(i + 1, 4):
            for f in (math.cos, math.sin):
                r = pearson([f(a) for a in draws[i]], [f(b) for b in draws[j]])
                assert abs(r) < 4 / math.sqrt(n), (i, j, r)
    # neighbouring robot ids and seeds give different streams; the same id and seed the same one
    assert bump.robot_rng(1).next_u32() != bump.robot_rng(2).next_u32()
    assert bump.robot_rng(1, seed=1).next_u32() != bump.robot_rng(1, seed=2).next_u32()
    assert bump.robot_rng(7, 9).next_u32() == bump.robot_rng(7, 9).next_u32()
    # successive draws of one robot are uncorrelated too
    a = draws[0]
    assert abs(pearson([math.sin(x) for x in a[:-1]], [math.sin(x) for x in a[1:]])) < 4 / math.sqrt(n)


def test_interrupt_stops_wheels_and_monitor_reports_contact():
    act = fwsim.Actuators()
    act.left = act.right = 50.0
    mon = bump.BumpMonitor([math.radians(35), math.radians(-35)], act.stop_wheels)
    irq = mon.handler(1)
    irq(None)
    assert act.left == act.right == 0.0 and mon.pending
    assert abs(mon.take() - math.radians(-35)) < 1e-9
    assert mon.take() is None
    mon.hit(0)
    mon.hit(1)
    assert abs(mon.take()) < 1e-9  # both: straight ahead


def test_recovery_turns_to_the_drawn_heading_then_escapes():
    rec = bump.Recovery(bump.robot_rng(1), backoff_ms=200, escape_ms=400)
    x, y, th = 0.0, 0.0, 0.4
    heading = rec.start(0.0, th)
    assert math.cos(heading - th) <= 0.0
    from ergofw import tracking as T
    phases = set()
    t = 0
    while rec.active() and t < 10000:
        v, w = rec.step(20, th)
        phases.add(rec.phase)
        x, y, th = T.integrate(x, y, th, v, w, 0.02)
        t += 20
    assert not rec.active() and t < 6000
    assert abs(bump._wrap(th - heading)) < 0.1
    # it moved away from the contact point ahead of it
    assert x * math.cos(0.4) + y * math.sin(0.4) < 0.0


def test_recovery_waits_a_random_time_from_the_robots_generator():
    """After the escape the robot waits uniform [0, wait_max_ms): robots that bumped together leave
    at independent times (the draws come from each robot's own stream)."""
    waits = {}
    for rid in (1, 2):
        rec = bump.Recovery(bump.robot_rng(rid), backoff_ms=100, escape_ms=100, wait_max_ms=1000)
        waits[rid] = []
        for k in range(3000):
            rec.start(0.0, 0.0)
            waits[rid].append(rec.wait_ms)
    for w in waits.values():
        assert min(w) >= 0 and max(w) < 1000
        assert abs(sum(w) / len(w) - 500) < 20
    assert abs(pearson(waits[1], waits[2])) < 4 / math.sqrt(3000)
    # the wait is a phase of its own, wheels stopped, after the escape
    rec = bump.Recovery(bump.robot_rng(4), backoff_ms=100, escape_ms=200, wait_max_ms=1000)
    rec.start(0.0, 0.0)
    rec.wait_ms = 600
    th, t, waited = rec.heading, 0, 0
    while rec.active():
        v, w = rec.step(20, th)
        if rec.phase == bump.P_WAIT:
            assert v == 0.0 and w == 0.0
            waited += 20
        t += 20
    assert 580 <= waited <= 620
    # without a wait configured the manoeuvre is the old one
    assert bump.Recovery(bump.robot_rng(1)).wait_max_ms == 0


def test_the_wait_window_doubles_with_bumps_in_a_row_when_configured():
    rec = bump.Recovery(bump.robot_rng(2), wait_max_ms=500, wait_doublings=2)
    assert [rec.wait_window_ms(a) for a in (0, 1, 2, 3, 4, 9)] == [500, 500, 1000, 2000, 2000, 2000]
    waits = []
    for _ in range(2000):
        rec.start(0.0, 0.0, attempt=3)
        waits.append(rec.wait_ms)
    assert max(waits) < 2000 and abs(sum(waits) / len(waits) - 1000) < 60
    assert bump.Recovery(bump.robot_rng(2), wait_max_ms=500).wait_window_ms(5) == 500   # off by default
