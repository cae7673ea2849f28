"""The robot's link handler end to end over frames, and served on a real loopback TCP socket."""
import asyncio
import hashlib

from ergofw import contract, link, protocol as P
from ergofw import executive, store

import fwsim


class Board:
    def __init__(self, cause=3, battery_mv=3712):
        self.cause = cause
        self.mv = battery_mv

    def reset_cause(self):
        return self.cause

    def battery_mv(self):
        return self.mv


def robot(tmp_path, robot_id=1, board=None, **cfg_over):
    cfg = fwsim.make_config(robot_id=robot_id, **cfg_over)
    st = store.PlanStore(str(tmp_path / "plans"), robot_id, contract.from_config(cfg))
    act = fwsim.Actuators()
    exe = executive.Executive(cfg, st, act, str(tmp_path))
    t = [0]
    return link.LinkHandler(robot_id, st, exe, ticks_ms=lambda: t[0], board=board), exe, t


def upload(h, data, plan_id, chunk=300):
    sha = hashlib.sha256(data).digest()
    rid, body = h.handle(P.BEGIN, P.encode_begin(plan_id, len(data), sha))
    assert rid == P.ACK
    off = P.decode_ack(body)[1]
    seq = 1
    while off < len(data):
        rid, body = h.handle(P.CHUNK, P.encode_chunk(seq, off, data[off:off + chunk]))
        assert rid == P.ACK, P.decode_nak(body)
        assert P.decode_ack(body)[0] == seq
        off = P.decode_ack(body)[1]
        seq += 1
    return h.handle(P.COMMIT, P.encode_commit(sha))


def test_upload_start_stop_and_fetch_log(tmp_path):
    h, exe, t = robot(tmp_path)
    data = fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0))
    assert P.decode_hello_reply(h.handle(P.HELLO, b"")[1])[3] == P.S_IDLE
    rid, body = upload(h, data, "plan-1")
    assert (rid, P.decode_ok(body)) == (P.OK, "plan-1")
    fw, proto, rid_, state, faults, plan_id, _extra = P.decode_hello_reply(h.handle(P.HELLO, P.encode_hello())[1])
    assert (state, plan_id, rid_) == (P.S_ARMED, "plan-1", 1)
    assert h.handle(P.START, P.encode_start(100))[0] == P.OK
    assert h.handle(P.BEGIN, P.encode_begin("x", 100, bytes(32)))[0] == P.ERR  # not while running
    for k in range(100):
        t[0] = k * 20
        h.handle(P.FIX, P.encode_fix(*exe.estimator.pose(), age_ms=0))
        exe.step(t[0])
    assert h.handle(P.STOP, b"")[0] == P.OK
    got = b""
    while True:
        rid, body = h.handle(P.LOG_REQ, P.encode_log_req(len(got), 100))
        off, total, chunk = P.decode_log_data(body)
        got += chunk
        if len(got) >= total:
            break
    from ergofw import log as L
    lg = L.decode_log(got)
    assert lg.events[0][1] == L.EV_START and lg.events[-1][1] == L.EV_STOP and lg.poses


def test_bad_chunk_wrong_robot_and_wrong_hash(tmp_path):
    h, exe, t = robot(tmp_path)
    good = fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0))
    assert upload(h, good, "good")[0] == P.OK
    sha = hashlib.sha256(good).digest()
    h.handle(P.BEGIN, P.encode_begin("again", len(good), sha))
    bad = bytearray(P.encode_chunk(1, 0, good[:200]))
    bad[20] ^= 1
    rid, body = h.handle(P.CHUNK, bytes(bad))
    assert rid == P.NAK and P.decode_nak(body) == (1, 0, P.E_BAD_CRC)
    other = fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0), robot_id=2)
    rid, body = upload_until_refused(h, other)
    assert rid == P.NAK and P.decode_nak(body)[2] == P.E_ROBOT_ID
    h.handle(P.BEGIN, P.encode_begin("liar", len(good), bytes(32)))
    h.handle(P.CHUNK, P.encode_chunk(1, 0, good))
    rid, body = h.handle(P.COMMIT, P.encode_commit(bytes(32)))
    assert rid == P.ERR and P.decode_err(body)[0] == P.E_SHA256
    assert P.decode_hello_reply(h.handle(P.HELLO, b"")[1])[5] == "good"
    assert exe.reader is not None and exe.state == P.S_ARMED


def upload_until_refused(h, data):
    sha = hashlib.sha256(data).digest()
    h.handle(P.BEGIN, P.encode_begin("other", len(data), sha))
    return h.handle(P.CHUNK, P.encode_chunk(1, 0, data[:300]))


def test_served_over_loopback_tcp(tmp_path):
    h, exe, t = robot(tmp_path)

    async def main():
        server = await asyncio.start_server(lambda r, w: link.serve(r, w, h, idle_timeout_s=5), "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.write(P.encode_frame(P.HELLO, P.encode_hello()) + P.encode_frame(P.STOP))
        await writer.drain()
        dec = P.FrameDecoder()
        frames = []
        while len(frames) < 2:
            frames += dec.feed(await asyncio.wait_for(reader.read(256), 5))
        writer.close()
        server.close()
        await server.wait_closed()
        return frames

    frames = asyncio.run(asyncio.wait_for(main(), 10))
    assert [f[0] for f in frames] == [P.HELLO_REPLY, P.OK]
    assert P.decode_hello_reply(frames[0][1])[2] == 1


def hello(h):
    return P.decode_hello_reply(h.handle(P.HELLO, b"")[1])


def test_commit_of_a_plan_for_another_robot_model_is_refused_naming_fields_and_the_old_plan_stays(tmp_path):
    h, exe, t = robot(tmp_path)
    good = fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0))
    assert upload(h, good, "good")[0] == P.OK
    jobs_robot = (75.0, 29.6, 75.0, 200.0, 0.0, 0.0, 3.9)  # the plan's; this robot has 60 mm, 100 mm/s, 2 Hz
    other = fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0), model=jobs_robot)
    rid, body = upload(h, other, "other")
    code, message = P.decode_err(body)
    assert rid == P.ERR and code == P.E_MODEL
    assert "wheel_base_mm: plan 29.6, robot 60" in message
    assert "max_wheel_mm_s: plan 75, robot 100" in message and "dimple_rate_hz: plan 3.9, robot 2" in message
    assert "body_diameter_mm" not in message
    assert hello(h)[5] == "good" and exe.state == P.S_ARMED
    assert exe.reader is not None and exe.reader.model == contract.from_config(exe.cfg)


def test_an_armed_plan_that_no_longer_matches_the_config_is_not_loaded_at_boot(tmp_path):
    h, exe, t = robot(tmp_path)
    assert upload(h, fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0)), "p")[0] == P.OK
    exe.close_plan()
    h2, exe2, t2 = robot(tmp_path, wheel_base_mm=29.6)  # the robot rebooted with another config.json
    assert exe2.reader is None and exe2.state == P.S_IDLE
    assert exe2.plan_error == "armed plan made for another robot: wheel_base_mm: plan 60, robot 29.6"
    rid, body = h2.handle(P.START, P.encode_start(100))
    assert rid == P.ERR and P.decode_err(body) == (P.E_MODEL, exe2.plan_error)
    _fw, _proto, _rid, state, faults, plan_id, (chash, _age, _cause, _mv) = hello(h2)
    assert state == P.S_IDLE and plan_id == "p"  # the file is still there; the host sees the hash differ
    assert chash == contract.config_hash(exe2.cfg) != contract.config_hash(exe.cfg)


def test_hello_reports_config_hash_fix_age_reset_cause_and_battery(tmp_path):
    h, exe, t = robot(tmp_path, board=Board(cause=3, battery_mv=3712))
    *_, extra = hello(h)
    assert extra == (contract.config_hash(exe.cfg), P.NO_FIX_AGE, 3, 3712)
    t[0] = 1000
    h.handle(P.FIX, P.encode_fix(10.0, 20.0, 0.5, 0))
    t[0] = 1234
    assert hello(h)[6][1] == 234
    (tmp_path / "bare").mkdir()
    h_bare, _exe, _t = robot(tmp_path / "bare", board=Board(cause=None, battery_mv=None))
    assert hello(h_bare)[6][2:] == (P.NO_RESET_CAUSE, P.NO_BATTERY)


def test_start_needs_a_fresh_fix_when_localization_is_required(tmp_path):
    h, exe, t = robot(tmp_path, require_localization=True, loc_timeout_ms=500)
    assert upload(h, fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0)), "p")[0] == P.OK
    rid, body = h.handle(P.START, P.encode_start(100))
    assert rid == P.ERR and P.decode_err(body) == (P.E_NO_FIX, "no localization fix yet (require_localization is on)")
    t[0] = 1000
    h.handle(P.FIX, P.encode_fix(50.0, 100.0, 0.0, 0))
    t[0] = 1501
    rid, body = h.handle(P.START, P.encode_start(100))
    assert rid == P.ERR
    assert P.decode_err(body) == (P.E_NO_FIX, "last localization fix 501 ms old, over loc_timeout_ms 500")
    assert exe.state == P.S_ARMED
    t[0] = 1500
    assert h.handle(P.START, P.encode_start(100))[0] == P.OK and exe.state == P.S_WAITING
