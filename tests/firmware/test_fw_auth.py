"""Fleet authentication: HMAC-SHA256 against RFC 4231 and CPython's hmac (under CPython and the
MicroPython port), the handshake, and the robot's refusals of unauthenticated, forged, replayed and
stale requests, each counted in HELLO_REPLY, with no plan armed by any of them."""
import hashlib
import hmac
import os
import socket

import pytest
from hypothesis import given, settings, strategies as st

from ergofw import auth, config, contract, executive, link, store
from ergofw import protocol as P

from ergoplan.link.client import RobotClient
from ergoplan.link.transport import make_transport

import fwsim
import mpy

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))

# RFC 4231 section 4: (key, data, HMAC-SHA-256); case 5 is a truncation and case 6/7 a 131-byte key
RFC4231 = [
    (b"\x0b" * 20, b"Hi There", "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7"),
    (b"Jefe", b"what do ya want for nothing?", "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"),
    (b"\xaa" * 20, b"\xdd" * 50, "773ea91e36800e46854db8ebd09181a72959098b3ef8c122d9635514ced565fe"),
    (bytes(range(1, 26)), b"\xcd" * 50, "82558a389a443c0ea4cc819899f2083a85f0faa3e578f8077a2e3ff46729665b"),
    (b"\xaa" * 131, b"Test Using Larger Than Block-Size Key - Hash Key First",
     "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54"),
    (b"\xaa" * 131, b"This is a test using a larger than block-size key and a larger than block-size data. "
                    b"The key needs to be hashed before being used by the HMAC algorithm.",
     "9b09ffa71b942fcb27635fbcd5b0e944bfdc63644f0713938a7f51535c3a35e2"),
]


def test_hmac_matches_rfc4231_and_cpython_hmac():
    for key, data, want in RFC4231:
        assert auth.hmac_sha256(key, data).hex() == want
        assert hmac.new(key, data, hashlib.sha256).hexdigest() == want
    # case 5: truncated to 128 bits, as the link's MACs are
    key, data = b"\x0c" * 20, b"Test With Truncation"
    assert auth.hmac_sha256(key, data)[:16].hex() == "a3b6167473100ee06e0c796c2955552b"


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=200), st.lists(st.binary(max_size=300), max_size=4))
def test_hmac_over_parts_equals_cpython_hmac_of_their_concatenation(key, parts):
    assert auth.Hmac(key).digest(*parts) == hmac.new(key, b"".join(parts), hashlib.sha256).digest()


def test_hmac_under_micropython_equals_cpython(tmp_path):
    cases = [(k, d) for k, d, _ in RFC4231] + [(os.urandom(n), os.urandom(3 * n + 1)) for n in (0, 1, 32, 63, 64, 65)]
    lines = ["from ergofw import auth"]
    for key, data in cases:
        lines.append("print(auth.hmac_sha256(%r, %r).hex())" % (key, data))
    lines.append("print(auth.Hmac(b'k').digest(b'ab', memoryview(b'xcd')[1:]).hex())")
    lines.append("print(auth.parse_key(' %s\\n').hex())" % KEY.hex())
    lines.append("print(len(auth.nonce()), auth.nonce() != auth.nonce())")
    out = mpy.run("\n".join(lines) + "\n", cwd=str(tmp_path)).split()
    want = [hmac.new(k, d, hashlib.sha256).hexdigest() for k, d in cases]
    want.append(hmac.new(b"k", b"abcd", hashlib.sha256).hexdigest())
    want += [KEY.hex(), "16", "True"]
    assert out == want


def test_parse_key_refuses_other_lengths_and_non_hex_without_echoing_it():
    assert auth.parse_key(KEY.hex().upper() + "\n") == KEY
    for bad in ("", "ab" * 31, "ab" * 33, "zz" + "ab" * 31):
        with pytest.raises(auth.KeyFormatError) as e:
            auth.parse_key(bad)
        assert not bad or bad[:8] not in str(e.value)  # the text is never echoed
    with pytest.raises(config.ConfigError, match="fleet_key"):
        config.Config({"fleet_key": "12" * 10})
    with pytest.raises(config.ConfigError, match="'auth': expected one of key, open"):
        config.Config({"auth": "none"})


# ------------------------------------------------------------------ the robot's gate

def robot(tmp_path, **cfg_over):
    tmp_path.mkdir(parents=True, exist_ok=True)
    cfg = fwsim.make_config(**cfg_over)
    st_ = store.PlanStore(str(tmp_path / "plans"), 1, contract.from_config(cfg))
    exe = executive.Executive(cfg, st_, fwsim.Actuators(), str(tmp_path))
    return link.LinkHandler(1, st_, exe, ticks_ms=lambda: 0), exe


class Host:
    """The host's side of the handshake, computed here from the RFC 2104 definition with CPython's hmac."""

    def __init__(self, handler, key, session=None):
        self.h = handler
        self.key = key
        self.session = session
        self.seq = 0
        self.ks = None

    def hello(self):
        nh = os.urandom(16)
        rid, body = self.h.handle(P.HELLO, P.encode_hello(nh), self.session)
        assert rid == P.HELLO_REPLY
        mode, refusals, nr, proof, signed = P.decode_hello_auth(body)
        if mode == auth.MODE_KEY:
            self.ks = hmac.new(self.key, b"ergo-session\x00" + nh + nr + b"\x01\x00", hashlib.sha256).digest()
            assert hmac.new(self.ks, b"R" + signed, hashlib.sha256).digest()[:16] == proof
        self.seq = 0
        return mode, refusals

    def wrap(self, msg_id, payload, seq=None):
        self.seq = self.seq + 1 if seq is None else seq
        head = bytes([msg_id]) + self.seq.to_bytes(4, "little")
        mac = hmac.new(self.ks, b"H" + head + payload, hashlib.sha256).digest()[:16]
        return head + payload + mac

    def send(self, msg_id, payload, seq=None):
        return self.h.handle(P.AUTH, self.wrap(msg_id, payload, seq), self.session)


def refusals(h):
    return P.decode_hello_auth(h.handle(P.HELLO, P.encode_hello(), auth.Session())[1])[1]


def err(reply):
    assert reply[0] == P.ERR, reply
    return P.decode_err(reply[1])


def authed_upload(host, data, plan_id):
    sha = hashlib.sha256(data).digest()
    assert host.send(P.BEGIN, P.encode_begin(plan_id, len(data), sha))[0] == P.ACK
    for seq, off in enumerate(range(0, len(data), 500)):
        rid, body = host.send(P.CHUNK, P.encode_chunk(seq, off, data[off:off + 500]))
        assert rid == P.ACK, body
    return host.send(P.COMMIT, P.encode_commit(sha))


def test_a_keyed_robot_takes_an_authenticated_upload_and_refuses_everything_else(tmp_path):
    h, exe = robot(tmp_path, auth="key", fleet_key=KEY.hex())
    data = fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0))
    sha = hashlib.sha256(data).digest()
    # bare state changes: refused, counted
    for msg_id, payload in ((P.BEGIN, P.encode_begin("x", len(data), sha)), (P.CHUNK, P.encode_chunk(0, 0, data[:10])),
                            (P.COMMIT, P.encode_commit(sha)), (P.START, P.encode_start(0)), (P.STOP, b"")):
        code, message = err(h.handle(msg_id, payload))
        assert code == P.E_AUTH and "authenticated session" in message
    assert refusals(h) == 5
    # AUTH before any HELLO with a nonce: no session
    host = Host(h, KEY)
    host.ks = bytes(32)
    assert err(host.send(P.STOP, b"")) == (P.E_AUTH, "no session: send HELLO with a nonce first")
    # the handshake, then the upload arms the plan
    assert host.hello() == (auth.MODE_KEY, 6)
    rid, body = authed_upload(host, data, "p1")
    assert (rid, P.decode_ok(body)) == (P.OK, "p1") and h.store.armed_plan_id() == "p1"
    # a START recorded as it went by, replayed after the STOP on the same session, and a stale seq:
    # refused, the robot stays stopped
    frame = host.wrap(P.START, P.encode_start(0))
    assert h.handle(P.AUTH, frame)[0] == P.OK and exe.state == P.S_WAITING
    assert host.send(P.STOP, b"")[0] == P.OK
    stopped = exe.state
    assert stopped != P.S_WAITING
    assert err(h.handle(P.AUTH, frame))[0] == P.E_REPLAY
    assert err(host.send(P.START, P.encode_start(0), seq=2))[0] == P.E_REPLAY
    assert exe.state == stopped
    # the same START recorded, replayed after a new HELLO: another session key, a bad MAC
    host.hello()
    assert err(h.handle(P.AUTH, frame))[0] == P.E_BAD_MAC
    # a forged MAC, a damaged payload, a host with another key
    good = host.wrap(P.START, P.encode_start(0))
    assert err(h.handle(P.AUTH, good[:-1] + bytes([good[-1] ^ 1])))[0] == P.E_BAD_MAC
    assert err(h.handle(P.AUTH, good[:6] + bytes([good[6] ^ 1]) + good[7:]))[0] == P.E_BAD_MAC
    stranger = Host(h, OTHER_KEY)
    nh = os.urandom(16)
    body = h.handle(P.HELLO, P.encode_hello(nh))[1]
    _mode, _n, nr, proof, signed = P.decode_hello_auth(body)
    stranger.ks = hmac.new(OTHER_KEY, b"ergo-session\x00" + nh + nr + b"\x01\x00", hashlib.sha256).digest()
    assert hmac.new(stranger.ks, b"R" + signed, hashlib.sha256).digest()[:16] != proof  # the host can tell
    assert err(stranger.send(P.START, P.encode_start(0)))[0] == P.E_BAD_MAC
    assert exe.state == stopped
    assert refusals(h) == 6 + 2 + 1 + 2 + 1
    assert [e[2] for e in h.guard.events[-3:]] == [P.E_BAD_MAC] * 3
    # the real host's START in a fresh session is taken
    host.hello()
    assert host.send(P.START, P.encode_start(0))[0] == P.OK and exe.state == P.S_WAITING
    assert host.send(P.STOP, b"")[0] == P.OK


def test_sessions_are_per_connection_and_an_auth_cannot_carry_hello(tmp_path):
    h, _exe = robot(tmp_path, auth="key", fleet_key=KEY.hex())
    a, b = Host(h, KEY, auth.Session()), Host(h, KEY, auth.Session())
    a.hello()
    b.hello()
    assert a.send(P.STOP, b"")[0] == P.OK and b.send(P.STOP, b"")[0] == P.OK  # b's HELLO left a's session alone
    assert err(h.handle(P.AUTH, b.wrap(P.STOP, b""), a.session))[0] == P.E_BAD_MAC  # b's message on a's link
    assert err(a.send(P.HELLO, P.encode_hello()))[0] == P.E_PAYLOAD
    assert err(h.handle(P.AUTH, b"\x06\x01\x00", a.session))[0] == P.E_PAYLOAD


def test_a_robot_without_a_key_refuses_state_changes_unless_open(tmp_path):
    h, exe = robot(tmp_path / "locked", auth="key")
    host = Host(h, KEY)
    assert host.hello() == (auth.MODE_LOCKED, 0)
    code, message = err(h.handle(P.STOP, b""))
    assert code == P.E_AUTH and "no fleet key" in message
    host.ks = hmac.new(KEY, b"x", hashlib.sha256).digest()
    assert err(host.send(P.STOP, b"")) == (P.E_AUTH, "this robot has no fleet key")
    assert refusals(h) == 2
    # HELLO, LOG_REQ and FIX need no authentication
    assert h.handle(P.LOG_REQ, P.encode_log_req(0, 64))[0] == P.LOG_DATA
    assert h.handle(P.FIX, P.encode_fix(1.0, 2.0, 0.0, 0)) is None
    h2, exe2 = robot(tmp_path / "open", auth="open")
    assert Host(h2, KEY).hello() == (auth.MODE_OPEN, 0)
    data = fwsim.plan_bytes(fwsim.line_records(30, 200, 30.0))
    sha = hashlib.sha256(data).digest()
    assert h2.handle(P.BEGIN, P.encode_begin("p", len(data), sha))[0] == P.ACK
    assert h2.handle(P.CHUNK, P.encode_chunk(1, 0, data))[0] == P.ACK
    assert h2.handle(P.COMMIT, P.encode_commit(sha))[0] == P.OK and exe2.state == P.S_ARMED


# ------------------------------------------------------------------ under MicroPython, over TCP

KEYED_SERVER = """
import sys
import asyncio
from ergofw import config, contract, store, executive, link, main
import portsim

port, root, connections = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
cfg = config.Config({"robot_id": 1, "require_localization": False, "fleet_key": sys.argv[4],
                     "store_dir": root + "/plans", "log_dir": root})
st = store.PlanStore(cfg.store_dir, 1, contract.from_config(cfg))
act = portsim.Actuators()
exe = executive.Executive(cfg, st, act, cfg.log_dir)
handler = link.LinkHandler(1, st, exe)  # the guard from cfg, as main.run builds it
handler.guard.log = print
closed = [0]
done = asyncio.Event()


async def client(r, w):
    await main.tcp_client(r, w, handler, 20)
    closed[0] += 1
    if closed[0] >= connections:
        done.set()


async def go():
    server = await asyncio.start_server(client, "127.0.0.1", port)
    control = asyncio.create_task(main.control_task(exe, act, 20))
    print("READY")
    await asyncio.wait_for(done.wait(), 60)
    control.cancel()
    server.close()
    print("state=%d" % exe.state)
    print("refusals=%d" % handler.guard.failures)


asyncio.run(go())
"""


class RecordingTransport:
    """The client's transport, keeping every frame the host wrote (what an eavesdropper on the Wi-Fi sees)."""

    def __init__(self, inner, sent):
        self.inner, self.sent, self.address = inner, sent, inner.address

    def open(self, timeout_s):
        self.inner.open(timeout_s)

    def write(self, data):
        self.sent.extend(P.FrameDecoder().feed(data))
        self.inner.write(data)

    def read(self, max_bytes, timeout_s):
        return self.inner.read(max_bytes, timeout_s)

    def close(self):
        self.inner.close()


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _raw(port, frames):
    """Send frames on a new connection, one at a time; their replies."""
    replies = []
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        dec = P.FrameDecoder()
        for msg_id, payload in frames:
            s.sendall(P.encode_frame(msg_id, payload))
            got = []
            while not got:
                data = s.recv(4096)
                assert data, "the robot closed the link"
                got = dec.feed(data)
            replies.extend(got)
    return replies


def test_an_authenticated_upload_to_the_firmware_under_micropython_and_a_recorded_start_replayed(tmp_path):
    recs = fwsim.wander_records(60, 200, seed=3)
    cfg = {"robot_id": 1, "require_localization": False}
    data = fwsim.plan_bytes(recs, robot_id=1, model=contract.from_config(config.Config(cfg)))
    port = _free_port()
    server = mpy.Server(KEYED_SERVER, port, str(tmp_path), 3, KEY.hex(), cwd=str(tmp_path))
    sent = []
    try:
        server.wait_for("READY")
        address = "socket://127.0.0.1:%d" % port
        with RobotClient(address, timeout_s=3.0, retries=1, fleet_key=KEY,
                         transport_factory=lambda a: RecordingTransport(make_transport(a), sent)) as c:
            result = c.upload(data, "p1", 1)
            assert not result.skipped and c.last_hello.auth_name == "key"
            c.start_at(0.0)
            c.stop()
        starts = [p for m, p in sent if m == P.AUTH and p[0] == P.START]
        assert len(starts) == 1 and all(m in (P.HELLO, P.AUTH) for m, _ in sent)
        # the recorded START on a new connection: no session; after a HELLO: another session key
        first = _raw(port, [(P.AUTH, starts[0]), (P.HELLO, P.encode_hello(os.urandom(16))), (P.AUTH, starts[0])])
        assert [(m, P.decode_err(p)[0]) for m, p in (first[0], first[2])] == [(P.ERR, P.E_AUTH), (P.ERR, P.E_BAD_MAC)]
        # and a bare START
        second = _raw(port, [(P.START, P.encode_start(0)), (P.HELLO, P.encode_hello())])
        assert second[0][0] == P.ERR and P.decode_err(second[0][1])[0] == P.E_AUTH
        assert P.decode_hello_auth(second[1][1])[:2] == (auth.MODE_KEY, 3)
        code, out, err_ = server.stop()
    finally:
        server.stop(timeout=1)
    assert code == 0, err_
    got = mpy.values(out)
    assert got["state"] == str(P.S_ARMED) and got["refusals"] == "3"
    assert out.count("ergofw: auth refused message 0x05") == 3
    assert (tmp_path / "plans" / "plan.bin").read_bytes() == data
