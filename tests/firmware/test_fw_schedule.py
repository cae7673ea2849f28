"""bump_rejoin "schedule": after a bump the robot gets back in step with its plan's schedule."""
from ergofw import bump
from ergofw import log as LOG
from ergofw import protocol as P

import fwsim


def test_before_the_escape_bump_the_manoeuvre_is_a_straight_back_off_and_the_wait():
    rec = bump.Recovery(bump.robot_rng(2, 5), backoff_ms=400, backoff_mm_s=40.0, wait_max_ms=1000,
                        escape_from=3, backoff_doublings=3)
    rec.start(0.3, 1.0, attempt=1)
    wait_ms = rec.wait_ms
    assert 0 <= wait_ms < 1000
    out = []
    while rec.active():
        out.append(rec.step(20, 1.0))
    assert all(w == 0.0 for _, w in out)                     # never turns
    backing = [v for v, _ in out if v != 0.0]
    assert backing and all(v == -40.0 for v in backing)      # frontal contact: straight back
    assert abs(len(backing) * 20 - 400) <= 20
    assert abs(len(out) * 20 - (400 + wait_ms)) <= 40        # then stands for the wait, then done
    # the second bump in a row backs off twice as long; from the third on, the paper's turn and escape
    rec.start(0.3, 1.0, attempt=2)
    out = []
    while rec.active():
        out.append(rec.step(20, 1.0))
    assert all(w == 0.0 for _, w in out) and abs(sum(1 for v, _ in out if v) * 20 - 800) <= 20
    rec.start(0.3, 1.0, attempt=3)
    out = []
    while rec.active():
        out.append(rec.step(20, 1.0))
    assert any(w != 0.0 for _, w in out) and any(v > 0.0 for v, _ in out)
    assert abs(sum(1 for v, _ in out if v < 0.0) * 20 - 1600) <= 20


def _bump_at(t_ms):
    def on_step(now, exe, plant, act):
        if now == t_ms:
            exe.bumps.hit(0)
    return on_step


def test_a_bump_rejoins_the_plan_in_step_with_the_schedule(tmp_path):
    """After the manoeuvre the plan clock jumps to the schedule (the time away skipped, however long),
    so the robot is back where its plan is on the common clock: the run ends when the plan does (no
    delay kept), the stretch skipped is not dimpled and every planned dimple has its fate."""
    recs = fwsim.line_records(220, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path), backoff_ms=1500, max_skip_ms=500)
    assert cfg.bump_rejoin == "schedule" and cfg.escape_from == 0
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    fwsim.run(exe, plant, act, 46000, on_step=_bump_at(7000))
    assert exe.state == P.S_DONE
    lg = LOG.read_log(str(tmp_path / "run.log"))
    ev = {e[1]: e for e in lg.events}
    assert LOG.EV_SHIFT not in ev and exe.rejoin.shifted_ms == 0 and exe.rejoin.schedule_offset_ms == 0
    bump_t, back_t, skip = ev[LOG.EV_BUMP][0], ev[LOG.EV_RECOVERED][0], ev[LOG.EV_SKIP]
    assert back_t - bump_t >= 1480                            # the back-off (and the wait drawn)
    assert abs(skip[5] - back_t) <= 20                        # plan clock after the skip: the schedule then
    assert abs(exe.rejoin.skipped_ms - (back_t - bump_t)) <= 40      # the whole time away (max_skip_ms is skip's)
    # back in step (the drive back caught up), and done when the plan ends
    late = [p for p in lg.poses if p[0] > back_t + 20000]
    assert late and all(abs(p[0] - p[5]) <= 40 for p in late)
    assert abs(ev[LOG.EV_DONE][0] - recs[-1][0]) <= 260
    # the skipped stretch left no dimples; every planned dimple has a fate
    assert not [d for d in lg.dimples if bump_t + 100 < d[4] < skip[5] - 100]
    skipped = [f for f in lg.fates if f[2] == 6]              # dimpler.MISS_SKIPPED
    assert skipped and all(bump_t - 600 <= f[1] * 500 <= skip[5] + 600 for f in skipped)
    fates = sorted(f[1] for f in lg.fates)
    assert fates == list(range(fates[0], fates[0] + len(fates)))


def test_a_robot_that_keeps_being_bumped_still_latches_the_jam_fault():
    recs = fwsim.line_records(150, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, max_bump_retries=4)
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    fwsim.run(exe, plant, act, 14000, on_step=lambda now, exe, plant, act: now % 300 == 0 and exe.bumps.hit(1))
    assert exe.bumps_in_row > 4 and exe.reported_state() == P.S_FAULT


def test_the_back_off_goes_on_while_the_switch_reads_closed():
    """The wheels may not have reversed when backoff_ms is up (slewed, behind the motors' lag): while a
    switch still reads closed the back-off goes on, up to backoff_max_ms, then the wait follows."""
    def backing_ms(contact_until_ms, backoff_max_ms):
        rec = bump.Recovery(bump.robot_rng(2, 5), backoff_ms=150, backoff_mm_s=40.0, wait_max_ms=0,
                            escape_from=0, backoff_max_ms=backoff_max_ms)
        rec.start(0.0, 0.0, attempt=1)
        t = 0
        back = 0
        while rec.active() and t < 10000:
            v, _ = rec.step(20, 0.0, t < contact_until_ms)
            back += 20 if v < 0.0 else 0
            t += 20
        return back

    def near(ms, expected_ms):
        return abs(ms - expected_ms) <= 20             # one control step
    assert near(backing_ms(0, 1500), 150)              # clear at once: the time alone
    assert near(backing_ms(600, 1500), 600)            # held: until the switch reads open
    assert near(backing_ms(5000, 1500), 1500)          # held for good: at most backoff_max_ms
    assert near(backing_ms(600, 0), 150)               # backoff_max_ms 0: the time alone
