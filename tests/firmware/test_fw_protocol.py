import struct
import random

import pytest

from ergofw import protocol as P


def test_frame_round_trip_split_and_noisy():
    frames = [(P.HELLO, P.encode_hello()), (P.CHUNK, P.encode_chunk(5, 1024, bytes(range(200)))),
              (P.STOP, b""), (P.FIX, P.encode_fix(1.0, 2.0, 0.5, 30))]
    stream = b"\x00\xa5noise" + b"".join(P.encode_frame(m, p) for m, p in frames) + b"\xa5"
    rng = random.Random(1)
    dec = P.FrameDecoder()
    got = []
    i = 0
    while i < len(stream):
        n = rng.randint(1, 17)
        got += dec.feed(stream[i:i + n])
        i += n
    assert got == frames


def test_bad_crc_is_dropped_and_decoding_resumes():
    good = P.encode_frame(P.STOP)
    bad = bytearray(P.encode_frame(P.START, P.encode_start(500)))
    bad[6] ^= 1
    dec = P.FrameDecoder()
    assert dec.feed(bytes(bad) + good) == [(P.STOP, b"")]
    assert dec.errors == 1


def test_message_round_trips():
    sha = bytes(range(32))
    assert P.decode_begin(P.encode_begin("plan-abc", 1234, sha)) == ("plan-abc", 1234, sha)
    seq, off, crc, data = P.decode_chunk(P.encode_chunk(3, 64, b"xyz"))
    assert (seq, off, data) == (3, 64, b"xyz") and P.chunk_ok(data, crc) and not P.chunk_ok(b"xyZ", crc)
    assert P.decode_ack(P.encode_ack(9, 100)) == (9, 100)
    assert P.decode_nak(P.encode_nak(9, 100, P.E_BAD_CRC)) == (9, 100, P.E_BAD_CRC)
    assert P.decode_commit(P.encode_commit(sha)) == sha
    assert P.decode_start(P.encode_start(1500)) == 1500
    assert P.decode_err(P.encode_err(P.E_ROBOT_ID, "no")) == (P.E_ROBOT_ID, "no")
    assert P.decode_log_req(P.encode_log_req(10, 256)) == (10, 256)
    assert P.decode_log_data(P.encode_log_data(10, 99, b"ab")) == (10, 99, b"ab")
    fw, proto, rid, state, faults, plan_id, extra = P.decode_hello_reply(P.encode_hello_reply(4, "pid", P.S_ARMED, 2))
    assert (fw, proto, rid, state, faults, plan_id) == (P.FIRMWARE_VERSION, P.PROTOCOL_VERSION, 4, P.S_ARMED, 2, "pid")
    assert extra == (0, P.NO_FIX_AGE, P.NO_RESET_CAUSE, P.NO_BATTERY)
    reply = P.encode_hello_reply(4, "pid", P.S_ARMED, 2, config_hash=0xDEADBEEF, fix_age_ms=10 ** 12,
                                 reset_cause=3, battery_mv=3700)
    assert P.decode_hello_reply(reply)[6] == (0xDEADBEEF, P.NO_FIX_AGE - 1, 3, 3700)  # an age too big is capped
    assert struct.unpack_from("<IIBBH", reply, 10) == (0xDEADBEEF, P.NO_FIX_AGE - 1, 3, 0, 3700)
    v1 = struct.pack("<BBBBHHH", 0, 1, 0, P.S_IDLE, 1, 4, 0) + b"\x03pid"  # a protocol-1 robot's reply
    assert P.decode_hello_reply(v1) == ((0, 1, 0), 1, 4, P.S_IDLE, 0, "pid", None)
    x, y, th, age = P.decode_fix(P.encode_fix(1.5, 2.5, -0.25, 40))
    assert (x, y, th, age) == (1.5, 2.5, -0.25, 40)


def test_malformed_payloads_raise_protocol_error():
    with pytest.raises(P.ProtocolError):
        P.decode_begin(b"\x01\x02")
    with pytest.raises(P.ProtocolError):
        P.encode_frame(P.CHUNK, bytes(P.MAX_PAYLOAD + 1))
    assert len(P.encode_chunk(0, 0, bytes(P.CHUNK_SIZE))) <= P.MAX_PAYLOAD
