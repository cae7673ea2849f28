"""The robot's link handler end to end over frames, and served on a real loopback TCP socket."""
import asyncio
import hashlib

from ergofw import link, protocol as P
from ergofw import executive, store

import fwsim


def robot(tmp_path, robot_id=1):
    cfg = fwsim.make_config(robot_id=robot_id)
    st = store.PlanStore(str(tmp_path / "plans"), robot_id)
    act = fwsim.Actuators()
    exe = executive.Executive(cfg, st, act, str(tmp_path))
    t = [0]
    return link.LinkHandler(robot_id, st, exe, ticks_ms=lambda: t[0]), exe, t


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
    fw, proto, rid_, state, faults, plan_id = P.decode_hello_reply(h.handle(P.HELLO, P.encode_hello())[1])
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
