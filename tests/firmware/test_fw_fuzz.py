"""Protocol fuzzing of the robot's side: random and mutated frames into `FrameDecoder` and `LinkHandler`
(under CPython with hypothesis, and a batch generated here replayed under the MicroPython port).

The properties: nothing raises; no plan is armed and no run starts; every request that is not
HELLO or LOG_REQ is answered ERR or NAK (FIX: nothing, or ERR if it does not decode; bytes that
are no frame: nothing); the decoder's buffer
stays within one frame; and a good HELLO and an authenticated STOP are served afterwards.
"""
import hashlib
import hmac
import io
import os
import random
import runpy
import struct
import sys
import zlib
from contextlib import redirect_stdout

from hypothesis import HealthCheck, given, settings, strategies as st

from ergofw import auth, contract, executive, link, store
from ergofw import protocol as P

import fwsim
import mpy

KEY = bytes(range(100, 132))
MAX_FRAME = P.FRAME_HEAD_SIZE + P.MAX_PAYLOAD + P.FRAME_CRC_SIZE
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
REQUESTS = [P.HELLO, P.BEGIN, P.CHUNK, P.COMMIT, P.START, P.STOP, P.LOG_REQ, P.FIX, P.AUTH]


def frame(msg_id, payload):
    """A frame built here from the layout in the firmware README (not with protocol.encode_frame)."""
    body = struct.pack("<BH", msg_id, len(payload)) + payload
    return b"\xa5\x5a" + body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


class KeyedRobot:
    """A robot with a fleet key, and a host that knows it (its MACs computed with CPython's hmac)."""

    def __init__(self, root):
        cfg = fwsim.make_config(auth="key", fleet_key=KEY.hex())
        self.store = store.PlanStore(os.path.join(root, "plans"), 1, contract.from_config(cfg))
        self.exe = executive.Executive(cfg, self.store, fwsim.Actuators(), root)
        self.handler = link.LinkHandler(1, self.store, self.exe, ticks_ms=lambda: 0)
        self.session = auth.Session()
        self.ks = None
        self.seq = 0

    def handshake(self):
        nh = os.urandom(16)
        rid, body = self.handler.handle(P.HELLO, P.encode_hello(nh), self.session)
        assert rid == P.HELLO_REPLY
        _mode, _n, nr, proof, signed = P.decode_hello_auth(body)
        self.ks = hmac.new(KEY, b"ergo-session\x00" + nh + nr + b"\x01\x00", hashlib.sha256).digest()
        assert hmac.new(self.ks, b"R" + signed, hashlib.sha256).digest()[:16] == proof
        self.seq = 0

    def wrap(self, msg_id, payload):
        self.seq += 1
        head = struct.pack("<BI", msg_id, self.seq)
        return head + payload + hmac.new(self.ks, b"H" + head + payload, hashlib.sha256).digest()[:16]

    def still_serves(self):
        rid, body = self.handler.handle(P.HELLO, P.encode_hello(), auth.Session())
        hello = P.decode_hello_reply(body)
        assert rid == P.HELLO_REPLY and hello[2:4] == (1, P.S_IDLE) and hello[5] == ""
        self.handshake()
        rid, body = self.handler.handle(P.AUTH, self.wrap(P.STOP, b""), self.session)
        assert (rid, P.decode_ok(body)) == (P.OK, "stopped")


def feed(robot, stream, cuts):
    """stream through a FrameDecoder in pieces cut at cuts, each frame to the handler; the replies."""
    dec = P.FrameDecoder()
    replies = []
    last = 0
    for cut in sorted(set(cuts)) + [len(stream)]:
        for msg_id, payload in dec.feed(stream[last:cut]):
            replies.append((msg_id, robot.handler.handle(msg_id, payload, robot.session)))
        assert len(dec._buf) < MAX_FRAME
        last = cut
    return replies


def check(robot, replies):
    for msg_id, reply in replies:
        if msg_id == P.FIX:  # no reply, or ERR for one that does not decode
            assert reply is None or reply[0] == P.ERR
        elif msg_id == P.HELLO:
            assert reply[0] == P.HELLO_REPLY
        elif msg_id == P.LOG_REQ:
            assert reply[0] in (P.LOG_DATA, P.ERR)
        else:
            assert reply is not None and reply[0] in (P.ERR, P.NAK), (msg_id, reply)
    assert robot.store.armed_plan_id() == "" and robot.exe.state == P.S_IDLE
    robot.still_serves()


@FUZZ
@given(stream=st.binary(max_size=3000), cuts=st.lists(st.integers(0, 3000), max_size=8))
def test_random_bytes_never_raise_and_arm_nothing(tmp_path_factory, stream, cuts):
    robot = KeyedRobot(str(tmp_path_factory.mktemp("r")))
    check(robot, feed(robot, stream, cuts))


@FUZZ
@given(frames=st.lists(st.tuples(st.sampled_from(REQUESTS + [0x00, 0x42, 0x81, 0x91, 0xFF]), st.binary(max_size=120)),
                       max_size=12),
       noise=st.binary(max_size=20))
def test_random_payloads_of_every_message_are_refused(tmp_path_factory, frames, noise):
    robot = KeyedRobot(str(tmp_path_factory.mktemp("r")))
    stream = noise.join(frame(m, p) for m, p in frames)
    check(robot, feed(robot, stream, []))


def _good_messages(data):
    sha = hashlib.sha256(data).digest()
    yield P.BEGIN, P.encode_begin("fuzz", len(data), sha)
    for off in range(0, len(data), 400):
        yield P.CHUNK, P.encode_chunk(off // 400, off, data[off:off + 400])
    yield P.COMMIT, P.encode_commit(sha)
    yield P.START, P.encode_start(0)


@FUZZ
@given(picks=st.lists(st.tuples(st.integers(0, 1000), st.sampled_from(["flip", "cut", "grow", "inner", "seq"]),
                                st.integers(0, 4000), st.integers(1, 255)), min_size=1, max_size=10))
def test_mutated_authentic_messages_are_refused(tmp_path_factory, picks):
    """Authentic AUTH messages of a whole upload, each changed before it arrives (a byte flipped, cut
    short, grown, its inner id or its seq rewritten with the MAC kept): every one refused."""
    robot = KeyedRobot(str(tmp_path_factory.mktemp("r")))
    robot.handshake()
    good = list(_good_messages(fwsim.plan_bytes(fwsim.line_records(20, 200, 30.0))))
    stream = b""
    for pick, how, where, value in picks:
        msg_id, payload = good[pick % len(good)]
        m = bytearray(robot.wrap(msg_id, payload))
        if how == "flip":
            m[where % len(m)] ^= value
        elif how == "cut":
            del m[len(m) - 1 - where % len(m):]
        elif how == "grow":
            m += bytes([value]) * (1 + where % 50)
        elif how == "inner":
            m[0] = (m[0] + value) % 256
        else:
            m[1:5] = struct.pack("<I", (robot.seq + value) % 2 ** 32)
        stream += frame(P.AUTH, bytes(m[:P.MAX_PAYLOAD]))
    replies = feed(robot, stream, [])
    assert len(replies) == len(picks)
    assert all(r[1][0] == P.ERR and P.decode_err(r[1][1])[0] in (P.E_BAD_MAC, P.E_PAYLOAD, P.E_REPLAY)
               for r in replies)
    check(robot, replies)


@FUZZ
@given(lengths=st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=6), tail=st.binary(max_size=64))
def test_frames_with_wrong_lengths_hold_at_most_one_frame_and_resynchronise(lengths, tail):
    """Heads that announce lengths the bytes do not have, then a good HELLO frame and MAX_FRAME zero bytes:
    the HELLO is found (the decoder gave up on every false head once its bytes had come)."""
    dec = P.FrameDecoder()
    stream = b"".join(b"\xa5\x5a" + struct.pack("<BH", P.BEGIN, n) + tail for n in lengths)
    got = dec.feed(stream)
    assert len(dec._buf) < MAX_FRAME
    got += dec.feed(frame(P.HELLO, b"\x03\x00"))
    for _ in range(MAX_FRAME // 1000 + 2):
        got += dec.feed(bytes(1000))
        assert len(dec._buf) < MAX_FRAME
    assert (P.HELLO, b"\x03\x00") in got


# ------------------------------------------------------------------ the same, replayed under MicroPython

REPLAY = """
import sys
from ergofw import auth, config, contract, executive, link, protocol as P, store
import portsim

root = sys.argv[1]
cfg = config.Config({"robot_id": 1, "require_localization": False, "fleet_key": sys.argv[2],
                     "store_dir": root + "/plans", "log_dir": root})
st = store.PlanStore(cfg.store_dir, 1, contract.from_config(cfg))
exe = executive.Executive(cfg, st, portsim.Actuators(), root)
h = link.LinkHandler(1, st, exe)
session = auth.Session()
dec = P.FrameDecoder()
counts = {}
with open(root + "/fuzz.bin", "rb") as f:
    stream = f.read()
pos = 0
step = 1
while pos < len(stream):
    for msg_id, payload in dec.feed(stream[pos:pos + step]):
        reply = h.handle(msg_id, payload, session)
        key = "%d:%s" % (msg_id, "-" if reply is None else reply[0])
        counts[key] = counts.get(key, 0) + 1
    pos += step
    step = step * 7 % 997 + 1
for key in sorted(counts):
    print("n%s=%d" % (key, counts[key]))
print("state=%d" % exe.state)
print("armed=%s" % st.armed_plan_id())
print("refusals=%d" % h.guard.failures)
print("hello=%d" % h.handle(P.HELLO, P.encode_hello(), auth.Session())[0])
"""


def _batch(rng, good):
    """Random and mutated frames, with garbage between them: the MicroPython batch."""
    out = []
    for k in range(400):
        kind = k % 4
        if kind == 0:
            out.append(bytes(rng.getrandbits(8) for _ in range(rng.randrange(60))))
        elif kind == 1:
            msg_id = rng.choice(REQUESTS + [0x00, 0x77, 0x91])
            out.append(frame(msg_id, bytes(rng.getrandbits(8) for _ in range(rng.randrange(80)))))
        else:
            msg_id, payload = good[rng.randrange(len(good))]
            m = bytearray(struct.pack("<BI", msg_id, k) + payload + bytes(16))
            m[rng.randrange(len(m))] ^= 1 + rng.randrange(255)
            out.append(frame(P.AUTH if kind == 2 else msg_id, bytes(m if kind == 2 else m[5:-16])))
    return b"".join(out)


def test_a_fuzz_batch_replayed_under_micropython_equals_cpython_and_arms_nothing(tmp_path):
    rng = random.Random(20)
    good = list(_good_messages(fwsim.plan_bytes(fwsim.line_records(20, 200, 30.0))))
    stream = _batch(rng, good)
    (tmp_path / "mp").mkdir()
    (tmp_path / "cp").mkdir()
    (tmp_path / "mp" / "fuzz.bin").write_bytes(stream)
    (tmp_path / "cp" / "fuzz.bin").write_bytes(stream)
    got = mpy.values(mpy.run(REPLAY, str(tmp_path / "mp"), KEY.hex(), cwd=str(tmp_path / "mp"), timeout=120))
    # the same script under CPython, with the MicroPython-side helpers on the path
    saved = sys.argv, list(sys.path)
    sys.argv = ["replay", str(tmp_path / "cp"), KEY.hex()]
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "port"))
    script = tmp_path / "replay.py"
    script.write_text(REPLAY)
    out = io.StringIO()
    try:
        with redirect_stdout(out):
            runpy.run_path(str(script), run_name="__main__")
    finally:
        sys.argv, sys.path[:] = saved
    want = mpy.values(out.getvalue())
    assert got == want
    assert got["state"] == str(P.S_IDLE) and got["armed"] == "" and got["hello"] == str(P.HELLO_REPLY)
    handled = {k: int(v) for k, v in got.items() if k.startswith("n")}
    assert sum(handled.values()) > 150
    for key in handled:
        msg_id, reply = key[1:].split(":")
        if int(msg_id) == P.FIX:
            assert reply in ("-", str(P.ERR))
        elif int(msg_id) not in (P.HELLO, P.LOG_REQ):
            assert int(reply) in (P.ERR, P.NAK), key
    assert int(got["refusals"]) == sum(v for k, v in handled.items()
                                       if int(k[1:].split(":")[0]) not in P.UNAUTHENTICATED_OK)
