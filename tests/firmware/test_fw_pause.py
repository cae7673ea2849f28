"""PAUSE / RESUME / ABORT in the executive and the link handler, under CPython with a simulated plant."""
from ergofw import log as LOG
from ergofw import protocol as P

import fwsim


def _pause_at(t_pause, t_resume=None):
    """An on_step hook that pauses the run at t_pause and resumes it at t_resume (ms)."""
    def hook(now, exe, plant, act):
        if now == t_pause:
            assert exe.pause(now) == 0
        if t_resume is not None and now == t_resume:
            assert exe.resume(now) == 0
    return hook


def test_pause_holds_the_plan_clock_stops_and_resume_finishes(tmp_path):
    recs = fwsim.line_records(40, 200, 30.0)  # 8 s of plan, the tool on throughout
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path))
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)
    seen = []

    def hook(now, exe, plant, act):
        _pause_at(4000, 9000)(now, exe, plant, act)
        seen.append((now, exe.state, exe.plan_clock.t_ms, plant.x, act.left, act.right, exe.dimpler.count))

    fwsim.run(exe, plant, act, 16000, on_step=hook)
    assert exe.state == P.S_DONE
    paused = [s for s in seen if 4000 <= s[0] < 9000]
    assert {s[1] for s in paused} == {P.S_PAUSED}
    assert len({s[2] for s in paused}) == 1                    # the plan clock held
    assert max(s[3] for s in paused) - min(s[3] for s in paused) < 1e-6  # stayed put
    assert all(s[4] == s[5] == 0.0 for s in paused)             # wheels off
    assert len({s[6] for s in paused}) == 1                     # no dimple
    lg = LOG.read_log(str(tmp_path / "run.log"))
    codes = [e[1] for e in lg.events]
    assert codes == [LOG.EV_START, LOG.EV_PAUSE, LOG.EV_RESUME, LOG.EV_DONE]
    pause_ev, resume_ev = lg.events[1], lg.events[2]
    assert pause_ev[5] == resume_ev[5]                            # same plan time either side
    assert resume_ev[2] == 50                                     # 5 s paused, in 100 ms
    # the run time skips the pause: nothing in the log between the two, and the plan still ends
    between = [d for d in lg.dimples if pause_ev[0] < d[0] < resume_ev[0]]
    assert not between
    assert abs(lg.events[-1][5] - recs[-1][0]) <= 200


def test_abort_ends_the_run_and_start_runs_again(tmp_path):
    recs = fwsim.line_records(40, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs, log_dir=str(tmp_path))
    plant = fwsim.Plant(recs[0][1], recs[0][2], 0.0, cfg.wheel_base_mm)
    exe.start(1000, 0)

    def hook(now, exe, plant, act):
        if now == 3000:
            assert exe.pause(now) == 0
        if now == 3500:
            assert exe.abort(now) == 0

    fwsim.run(exe, plant, act, 6000, on_step=hook)
    assert exe.state == P.S_ABORTED and act.left == act.right == 0.0
    assert exe.resume(7000) == P.E_STATE and exe.pause(7000) == P.E_STATE
    codes = [e[1] for e in LOG.read_log(str(tmp_path / "run.log")).events]
    assert codes == [LOG.EV_START, LOG.EV_PAUSE, LOG.EV_ABORT]
    assert exe.start(8000, 0) == 0 and exe.state == P.S_WAITING


def test_link_pause_resume_abort_and_hello_states():
    from ergofw import link
    recs = fwsim.line_records(40, 200, 30.0)
    exe, act, cfg = fwsim.new_executive(recs)
    now = [1000]
    h = link.LinkHandler(cfg.robot_id, exe.store, exe, ticks_ms=lambda: now[0])

    def state():
        return P.decode_hello_reply(h.handle(P.HELLO, P.encode_hello())[1])[3]

    assert state() == P.S_ARMED
    rid, body = h.handle(P.PAUSE, b"")
    assert rid == P.ERR and P.decode_err(body)[0] == P.E_STATE
    assert h.handle(P.START, P.encode_start(0))[0] == P.OK
    exe.step(1000)
    assert state() == P.S_RUNNING
    assert h.handle(P.PAUSE, b"")[0] == P.OK and state() == P.S_PAUSED
    assert h.handle(P.PAUSE, b"")[0] == P.OK  # a retry: still paused
    assert h.handle(P.BEGIN, P.encode_begin("x", 10, b"\0" * 32))[0] == P.ERR  # no upload while paused
    assert h.handle(P.RESUME, b"")[0] == P.OK and state() == P.S_RUNNING
    assert h.handle(P.RESUME, b"")[0] == P.OK
    assert h.handle(P.ABORT, b"")[0] == P.OK and state() == P.S_ABORTED
    assert h.handle(P.ABORT, b"")[0] == P.OK and state() == P.S_ABORTED
    rid, body = h.handle(P.RESUME, b"")
    assert rid == P.ERR and P.decode_err(body)[0] == P.E_STATE
