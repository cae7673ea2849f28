"""The whole run loop on the host: the executive around a simulated robot."""
import math
import random

from ergofw import faults as F
from ergofw import log as LOG
from ergofw import protocol as P

import fwsim


def tracking_errors(samples, reader_ref_of):
    return [math.hypot(s[4][0] - s[1], s[4][1] - s[2]) for s in samples if s[4] is not None]


def test_real_plan_converges_with_latency_and_wheel_mismatch(tmp_path):
    recs = fwsim.wander_records(300, 200, seed=3)  # 60 s
    # an uncalibrated robot (wheel gains 7 % and 5 % off its config) takes each fix as is
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path), loc_latency_ms=100,
                                        require_localization=True, fix_gain=1.0)
    r0 = recs[0]
    plant = fwsim.Plant(r0[1] + 12.0, r0[2] - 8.0, r0[3] + 0.3, cfg.wheel_base_mm, wheel_gain=(0.93, 1.05))
    exe.on_fix(900, plant.x, plant.y, plant.th, 0)
    assert exe.start(900, 100) == 0
    samples = fwsim.run(exe, plant, act, 58000, fix_every_ms=100, latency_ms=100, rng=random.Random(0),
                        fix_noise_mm=0.3)
    errs = [math.hypot(s[4][0] - s[1], s[4][1] - s[2]) for s in samples if s[4] is not None]
    assert errs[0] > 10.0
    late = errs[len(errs) // 4:]
    assert max(late) < 3.0, max(late)
    assert sum(late) / len(late) < 1.0
    assert exe.faults.trips == 0
    assert exe.dimpler.count > 50


def test_without_latency_compensation_it_tracks_worse(tmp_path):
    recs = fwsim.wander_records(150, 200, seed=5)

    def mean_err(cfg_latency):
        exe, act, cfg = fwsim.new_executive(recs, loc_latency_ms=cfg_latency)
        r0 = recs[0]
        plant = fwsim.Plant(r0[1], r0[2], r0[3], cfg.wheel_base_mm, wheel_gain=(0.93, 1.05))
        exe.on_fix(900, plant.x, plant.y, plant.th, 0)
        exe.start(900, 100)
        s = fwsim.run(exe, plant, act, 28000, fix_every_ms=100, latency_ms=200, sender_knows_age=False)
        e = [math.hypot(x[4][0] - x[1], x[4][1] - x[2]) for x in s[200:]]
        return sum(e) / len(e)

    assert mean_err(200) < 0.5 * mean_err(0)


def test_plan_runs_to_the_end_and_logs(tmp_path):
    recs = fwsim.line_records(50, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path))
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    fwsim.run(exe, plant, act, 12000)
    assert exe.state == P.S_DONE
    lg = LOG.read_log(str(tmp_path / "run.log"))
    codes = [e[1] for e in lg.events]
    assert codes[0] == LOG.EV_START and codes[-1] == LOG.EV_DONE
    assert len(lg.dimples) == exe.dimpler.count == len(act.fired)
    # 10 s of tool-on at 2 Hz
    assert 18 <= len(lg.dimples) <= 21
    assert abs(plant.x - (recs[-1][1] + 30.0 * 0.2)) < 2.0
    assert lg.poses and all(p[4] in (LOG.MODE_TRACK,) for p in lg.poses)
    assert lg.plan_sha256 == exe.store.armed_sha256()


def test_localization_loss_stops_tool_and_wheels_then_resumes():
    recs = fwsim.line_records(100, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, require_localization=True, loc_timeout_ms=300)
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.on_fix(1000, plant.x, plant.y, plant.th, 0)
    exe.start(1000, 0)
    seen = {"stopped_steps": 0, "fired_while_lost": 0, "max_lag": 0}
    fired_before = [0]

    def on_step(now, exe, plant, act):
        seen["max_lag"] = max(seen["max_lag"], exe.run_ms - exe.plan_clock.t_ms)
        if exe.faults.bits & F.F_LOC_LOST:
            seen["stopped_steps"] += 1
            assert act.left == 0.0 and act.right == 0.0
            if len(act.fired) > fired_before[0]:
                seen["fired_while_lost"] += 1
        fired_before[0] = len(act.fired)

    # fixes for 5 s, none for 3 s, then again
    def fixes(now):
        return not (6000 <= now < 9000)

    now = 1000
    while now < 21000:
        if now % 100 == 0 and fixes(now):
            exe.on_fix(now, plant.x, plant.y, plant.th, -cfg.loc_latency_ms)
        exe.step(now)
        on_step(now, exe, plant, act)
        plant.step(act.left, act.right, 20)
        now += 20
    assert seen["stopped_steps"] > 100 and seen["fired_while_lost"] == 0
    assert not exe.faults.bits & F.F_LOC_LOST
    assert exe.mode == LOG.MODE_TRACK
    # the plan clock held during the outage, then caught up (no faster than 1.5x), never ahead
    assert 2500 < seen["max_lag"] < 3400
    assert exe.plan_clock.t_ms == exe.run_ms


def test_bump_recovery_rejoins_the_plan(tmp_path):
    """The paper's manoeuvre (back off, turn to a random heading, escape, wait), then the drive back."""
    recs = fwsim.line_records(150, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path), escape_from=1, backoff_ms=400)
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    events = []

    def on_step(now, exe, plant, act):
        if now == 6000:
            exe.bumps.hit(0)  # what the interrupt does
            assert act.left == 0.0 and act.right == 0.0
            events.append(now)

    samples = fwsim.run(exe, plant, act, 29000, on_step=on_step)
    modes = [s[5] for s in samples]
    assert LOG.MODE_RECOVER in modes and LOG.MODE_REJOIN in modes
    assert modes[-1] == LOG.MODE_TRACK
    err = math.hypot(samples[-1][4][0] - plant.x, samples[-1][4][1] - plant.y)
    assert err < 2.0
    # no dimple while recovering or rejoining
    lg_dimples = exe.dimpler.count
    exe.stop(30000)
    lg = LOG.read_log(str(tmp_path / "run.log"))
    assert len(lg.dimples) == lg_dimples
    assert [e[1] for e in lg.events if e[1] == LOG.EV_BUMP] == [LOG.EV_BUMP]
    bump_t = [e[0] for e in lg.events if e[1] == LOG.EV_BUMP][0]
    back_t = [e[0] for e in lg.events if e[1] == LOG.EV_RECOVERED][0]
    assert not [d for d in lg.dimples if bump_t <= d[0] <= back_t]
    assert lg.events[-1][1] == LOG.EV_STOP


def test_stop_always_works_and_start_needs_a_plan():
    recs = fwsim.line_records(20, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs)
    assert exe.start(0, 500) == 0
    assert exe.start(0, 500) == P.E_STATE
    exe.step(100)
    assert exe.state == P.S_WAITING
    exe.step(600)
    assert exe.state == P.S_RUNNING
    exe.stop(620)
    assert exe.state == P.S_ARMED and act.left == act.right == 0.0
    exe.stop(640)  # twice is fine
    exe.store.data = None
    exe.load_plan()
    assert exe.start(700, 0) == P.E_NO_PLAN and exe.state == P.S_IDLE


def _bump_at(times):
    def on_step(now, exe, plant, act):
        if now in times:
            exe.bumps.hit(0)
    return on_step


def test_after_a_bump_the_robot_rejoins_where_its_plan_is_now(tmp_path):
    """The plan clock skips ahead to the schedule after the manoeuvre (not back to the spot left,
    which, when two plans cross at that moment, is on the other robot's way); the log records the
    plan clock of every entry and the skip."""
    recs = fwsim.line_records(220, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path), bump_rejoin="skip", escape_from=1,
                                        backoff_ms=400, wait_max_ms=2000)
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    fwsim.run(exe, plant, act, 40000, on_step=_bump_at({6000}))
    exe.stop(41000)
    lg = LOG.read_log(str(tmp_path / "run.log"))
    ev = {e[1]: e for e in lg.events}
    bump_t, bump_plan = ev[LOG.EV_BUMP][0], ev[LOG.EV_BUMP][5]
    back_t, skip = ev[LOG.EV_RECOVERED][0], ev[LOG.EV_SKIP]
    assert abs(bump_t - bump_plan) <= 40                       # on schedule until the bump
    assert back_t - bump_t > 1000
    # the skip: from where it left (the plan clock held) to the schedule at that moment
    assert skip[0] == back_t and abs(skip[5] - back_t) <= 20
    assert abs(skip[2] * 100 - (back_t - bump_plan)) <= 120
    held = [p for p in lg.poses if bump_t < p[0] < back_t]
    assert held and all(abs(p[5] - bump_plan) <= 20 for p in held)
    # back on the plan: tracking, then (after catching up the drive back) on schedule again
    tracking = [p for p in lg.poses if p[0] > back_t + 6000]
    assert tracking and all(p[4] == LOG.MODE_TRACK for p in tracking)
    assert all(abs(p[0] - p[5]) <= 20 for p in lg.poses if p[0] > 32000)
    after = [d for d in lg.dimples if d[0] > back_t]
    assert len(after) > 10
    for d in after:                                            # on the planned line at its plan time
        assert abs(d[1] - (recs[0][1] + 30.0 * d[4] / 1000.0)) < 3.5 and abs(d[2] - recs[0][2]) < 3.5
    assert exe.rejoin.skipped_ms == skip[2] * 100 + (exe.rejoin.skipped_ms % 100)


def test_shift_rejoins_where_it_left_and_delays_the_schedule(tmp_path):
    """bump_rejoin "shift": back where it left the plan (nothing skipped), the schedule delayed by the
    time away plus the random shift, no catch-up afterwards, every planned dimple placed."""
    recs = fwsim.line_records(220, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path), shift_max_ms=1000, bump_rejoin="shift")
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    fwsim.run(exe, plant, act, 60000, on_step=_bump_at({6000}))
    lg = LOG.read_log(str(tmp_path / "run.log"))
    ev = {e[1]: e for e in lg.events}
    assert LOG.EV_SKIP not in ev and exe.rejoin.skipped_ms == 0
    bump_t, bump_plan = ev[LOG.EV_BUMP][0], ev[LOG.EV_BUMP][5]
    shift = ev[LOG.EV_SHIFT]
    back_t = shift[0]
    assert abs(shift[5] - bump_plan) <= 40                     # rejoined where it left
    assert abs(exe.rejoin.schedule_offset_ms - exe.rejoin.shifted_ms) <= 1
    assert back_t - bump_t <= exe.rejoin.shifted_ms <= back_t - bump_t + 1000 + 40   # time away + the random shift
    # after it: the plan clock runs at the wall clock's rate, the schedule's delay kept
    late = [p for p in lg.poses if p[0] > back_t + 3000 and p[4] == LOG.MODE_TRACK]
    assert late and all(abs((p[0] - p[5]) - exe.rejoin.shifted_ms) <= 40 for p in late)
    assert exe.state == P.S_DONE
    # every planned dimple on the sheet placed (the line leaves the 500 mm square: those are outside)
    placed = [f for f in lg.fates if f[2] in (1, 2)]
    outside = [f for f in lg.fates if f[2] == 4]
    assert len(placed) == len(lg.dimples) == sum(1 for f in lg.fates if f[4] <= 500.0) > 25
    assert len(placed) + len(outside) == len(lg.fates) and all(f[4] > 500.0 for f in outside)


def test_the_skip_is_bounded_and_the_rest_is_caught_up():
    recs = fwsim.line_records(200, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, max_skip_ms=500, wait_max_ms=0, bump_rejoin="skip", escape_from=1,
                                        backoff_ms=400)
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    lags = []

    def on_step(now, exe, plant, act):
        if now == 6000:
            exe.bumps.hit(0)
        if exe.mode == LOG.MODE_TRACK:
            lags.append(exe.run_ms - exe.plan_clock.t_ms)

    fwsim.run(exe, plant, act, 30000, on_step=on_step)
    assert exe.rejoin.skipped_ms == 500
    assert max(lags) > 800                                     # more than the skip was left to catch up
    assert exe.plan_clock.t_ms == exe.run_ms and exe.mode == LOG.MODE_TRACK


def test_bumps_without_progress_latch_the_jam_fault(tmp_path):
    """A robot that keeps bumping without getting back onto its plan stops after max_bump_retries
    retries (F_JAMMED, state FAULT) until the next START, instead of pushing on for ever."""
    recs = fwsim.line_records(150, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path), max_bump_retries=4)
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    fwsim.run(exe, plant, act, 12000, on_step=_bump_at(set(range(4000, 4000 + 6 * 700, 700))))
    assert exe.faults.bits & F.F_JAMMED and exe.reported_state() == P.S_FAULT
    assert act.left == act.right == 0.0 and exe.mode == LOG.MODE_FAULT
    stopped_at = (plant.x, plant.y)
    fwsim.run(exe, plant, act, 3000, start_ms=13000)
    assert (plant.x, plant.y) == stopped_at                   # latched: it stays stopped
    exe.stop(16000)
    lg = LOG.read_log(str(tmp_path / "run.log"))
    faults = [e for e in lg.events if e[1] == LOG.EV_FAULT]
    assert faults and faults[0][2] & F.F_JAMMED
    bumps = [e[0] for e in lg.events if e[1] == LOG.EV_BUMP]
    assert len(bumps) == 6 and faults[0][0] == bumps[4]      # the fifth bump is one retry too many
    # a new START clears it
    assert exe.start(16000, 0) == 0
    exe.step(16000)
    assert not exe.faults.bits & F.F_JAMMED


def test_isolated_bumps_do_not_add_up_to_a_jam():
    recs = fwsim.line_records(300, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, max_bump_retries=2)
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    fwsim.run(exe, plant, act, 55000, on_step=_bump_at({5000, 17000, 29000, 41000}))
    assert not exe.faults.bits & F.F_JAMMED and exe.recovery.count == 4
