"""The firmware under real MicroPython: the unix port from PyPI, run as a subprocess.

64-bit with double floats, no `machine` (the strict fake stands in): it catches the language and
library semantics CPython hides (no Exception.__init__, asyncio and stream details, struct and
array behaviour, allocation), not peripherals or float32.
"""
import hashlib
import json
import os
import socket
import struct
import sys
import time

import pytest

from ergofw import config
from ergofw import contract
from ergofw import log as LOG
from ergofw import planfile
from ergofw import protocol as P

import fwsim
import mpy

PORT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "port")
BENCH = os.path.join(mpy.FIRMWARE, "tools", "bench_device.py")
# mean heap allocated per Executive.step by the device bench on the unix port: 4560 bytes, 142 GC blocks
# of 32 bytes (floats boxed, as on the ESP32, whose 16-byte blocks make it about 2270 bytes there). The
# bench runs in simulated time, so the figure is the same on every run: the budget is that plus ~4 %.
# (4310 with the paper's bump manoeuvre: its bump kept the robot ~3 s in cheap manoeuvre steps; the
# schedule rejoin's short back-off tracks again at once. A tracking step allocates what it did.)
ALLOC_BUDGET_BYTES = 4750


def _model(settings):
    """The robot model (plan format 2) of a robot running config.Config(settings)."""
    return contract.from_config(config.Config(settings))


def _script(text, **settings):
    """text with each NAME_CONFIG placeholder replaced by the repr of its settings dict."""
    for name, value in settings.items():
        text = text.replace(name, repr(value))
    return text


def test_the_port_is_micropython_and_lacks_exception_init(tmp_path):
    out = mpy.run(
        "import sys\n"
        "print('impl=%s' % sys.implementation.name)\n"
        "class Old(Exception):\n"
        "    def __init__(self, m):\n"
        "        Exception.__init__(self, m)\n"
        "try:\n"
        "    Old('x')\n"
        "    print('old=ok')\n"
        "except AttributeError:\n"
        "    print('old=AttributeError')\n", cwd=str(tmp_path))
    got = mpy.values(out)
    assert got == {"impl": "micropython", "old": "AttributeError"}


def test_every_module_imports_and_the_hardware_builds_with_the_strict_fake(tmp_path):
    out = mpy.run("""
from ergofw import planfile, protocol, store, region, tracking, dimpler, bump, faults, log, config
from ergofw import clock, executive, link, main, hardware
import machine
cfg = config.Config()
hw = hardware.Hardware(cfg)
mon = bump.BumpMonitor([0.6, -0.6], hw.stop_wheels)
hw.set_wheels(50.0, 50.0)
hw.attach_bumps(mon)
machine.Pin.instances[cfg.bump_pins[0]].press()
print("pending=%d" % mon.pending)
print("duty=%d" % (hw.left.a.duty_u16() + hw.left.b.duty_u16()))
hw.start_watchdog(1000)
hw.feed_watchdog()
print("feeds=%d" % hw.wdt.feeds)
try:
    machine.Pin(3).irq(handler=None, trigger=machine.Pin.IRQ_FALLING, hard=True)
except TypeError as e:
    print("hard=%s" % e)
e = store.StoreError(7, "refused", 5)
print("store_error=%s|%d|%d" % (e, e.code, e.offset))
e = planfile.PlanFormatError(3, "bad header")
print("plan_error=%s|%d|%d" % (e, e.code, isinstance(e, ValueError)))
""", cwd=str(tmp_path))
    got = mpy.values(out)
    assert got["pending"] == "1" and got["duty"] == "0" and got["feeds"] == "1"
    assert got["hard"] == "extra keyword arguments given"
    assert got["store_error"] == "refused|7|5" and got["plan_error"] == "bad header|3|1"


# the robot of the TCP tests: the firmware defaults (the shipped jobs' robot), no localization needed
SERVER_CONFIG = {"robot_id": 1, "require_localization": False, "auth": "open"}  # the auth tests give keys
SERVER = _script("""
import sys
import asyncio
from ergofw import config, contract, store, executive, link, main
import portsim

port = int(sys.argv[1])
root = sys.argv[2]
cfg = config.Config(dict(SERVER_CONFIG, store_dir=root + "/plans", log_dir=root))
st = store.PlanStore(cfg.store_dir, 1, contract.from_config(cfg))  # as main.run builds it
act = portsim.Actuators()
exe = executive.Executive(cfg, st, act, cfg.log_dir)
handler = link.LinkHandler(1, st, exe)
done = asyncio.Event()


async def client(r, w):
    await main.tcp_client(r, w, handler, 20)
    done.set()


async def go():
    server = await asyncio.start_server(client, "127.0.0.1", port)
    control = asyncio.create_task(main.control_task(exe, act, 20))
    print("READY")
    await asyncio.wait_for(done.wait(), 60)
    control.cancel()
    server.close()
    print("state=%d" % exe.state)
    print("steps=%d" % act.steps)


asyncio.run(go())
""", SERVER_CONFIG=SERVER_CONFIG)


class _Client:
    def __init__(self, port, timeout=5.0):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        self.sock.settimeout(timeout)
        self.dec = P.FrameDecoder()
        self.pending = []

    def request(self, msg_id, payload=b""):
        self.sock.sendall(P.encode_frame(msg_id, payload))
        while not self.pending:
            data = self.sock.recv(4096)
            assert data, "the robot closed the link"
            self.pending.extend(self.dec.feed(data))
        return self.pending.pop(0)

    def close(self):
        self.sock.close()


def _connect(port, timeout=20):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return _Client(port)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _chunks(data, size=P.CHUNK_SIZE):
    return [(k, off, data[off:off + size]) for k, off in enumerate(range(0, len(data), size))]


def test_upload_over_tcp_refusals_answered_and_the_session_continues(tmp_path):
    recs = fwsim.wander_records(120, 200, seed=4)
    model = _model(SERVER_CONFIG)
    good = fwsim.plan_bytes(recs, robot_id=1, model=model)
    other_robot = fwsim.plan_bytes(recs, robot_id=2, model=model)
    sha = hashlib.sha256(good).digest()
    port = mpy.free_port()
    server = mpy.Server(SERVER, port, str(tmp_path), cwd=str(tmp_path))
    try:
        server.wait_for("READY")
        c = _connect(port)
        mid, pl = c.request(P.HELLO, P.encode_hello())
        assert mid == P.HELLO_REPLY and P.decode_hello_reply(pl)[3] == P.S_IDLE
        # CHUNK without BEGIN
        mid, pl = c.request(P.CHUNK, P.encode_chunk(0, 0, good[:64]))
        assert mid == P.NAK and P.decode_nak(pl)[2] == P.E_NO_UPLOAD
        # a size no plan can have
        mid, pl = c.request(P.BEGIN, P.encode_begin("p", 10, sha))
        assert mid == P.ERR and P.decode_err(pl)[0] == P.E_SIZE
        # a plan for another robot: refused when its header arrives
        osha = hashlib.sha256(other_robot).digest()
        assert c.request(P.BEGIN, P.encode_begin("p2", len(other_robot), osha))[0] == P.ACK
        mid, pl = c.request(P.CHUNK, P.encode_chunk(0, 0, other_robot[:P.CHUNK_SIZE]))
        assert mid == P.NAK and P.decode_nak(pl)[2] == P.E_ROBOT_ID
        # a chunk whose CRC does not match its data
        mid, pl = c.request(P.BEGIN, P.encode_begin("p1", len(good), sha))
        assert mid == P.ACK and P.decode_ack(pl)[1] == 0
        chunks = _chunks(good)
        bad = P.encode_chunk(0, 0, chunks[0][2])
        bad = bad[:12] + bytes([bad[12] ^ 0x5A]) + bad[13:]
        mid, pl = c.request(P.CHUNK, bad)
        assert mid == P.NAK and P.decode_nak(pl)[1:] == (0, P.E_BAD_CRC)
        # two good chunks, then BEGIN again: the store resumes from what it holds
        for seq, off, data in chunks[:2]:
            mid, pl = c.request(P.CHUNK, P.encode_chunk(seq, off, data))
            assert mid == P.ACK and P.decode_ack(pl)[1] == off + len(data)
        mid, pl = c.request(P.BEGIN, P.encode_begin("p1", len(good), sha))
        assert mid == P.ACK and P.decode_ack(pl)[1] == chunks[2][1]
        for seq, off, data in chunks[2:]:
            assert c.request(P.CHUNK, P.encode_chunk(seq, off, data))[0] == P.ACK
        # COMMIT with another hash than BEGIN's
        mid, pl = c.request(P.COMMIT, P.encode_commit(b"\x11" * 32))
        assert mid == P.ERR and P.decode_err(pl)[0] == P.E_SHA256
        # data that does not hash to what BEGIN said
        wrong = bytearray(good)
        wrong[-3] ^= 0xFF
        assert c.request(P.BEGIN, P.encode_begin("p1", len(good), sha))[1] == P.encode_ack(0, 0)
        for seq, off, data in _chunks(bytes(wrong)):
            assert c.request(P.CHUNK, P.encode_chunk(seq, off, data))[0] == P.ACK
        mid, pl = c.request(P.COMMIT, P.encode_commit(sha))
        assert mid == P.ERR and P.decode_err(pl)[0] == P.E_SHA256
        assert P.decode_hello_reply(c.request(P.HELLO, P.encode_hello())[1])[3] == P.S_IDLE
        # and now the good upload, on the same session
        assert c.request(P.BEGIN, P.encode_begin("p1", len(good), sha))[0] == P.ACK
        for seq, off, data in chunks:
            assert c.request(P.CHUNK, P.encode_chunk(seq, off, data))[0] == P.ACK
        mid, pl = c.request(P.COMMIT, P.encode_commit(sha))
        assert mid == P.OK and P.decode_ok(pl) == "p1"
        hello = P.decode_hello_reply(c.request(P.HELLO, P.encode_hello())[1])
        assert hello[3] == P.S_ARMED and hello[5] == "p1" and hello[6][0] == contract.model_hash(model)
        # run it a little, read the log from RAM, stop, read it from flash
        assert c.request(P.START, P.encode_start(0))[0] == P.OK
        time.sleep(0.6)
        hello = P.decode_hello_reply(c.request(P.HELLO, P.encode_hello())[1])
        assert hello[3] == P.S_RUNNING and hello[4] == 0
        off, total, data = P.decode_log_data(c.request(P.LOG_REQ, P.encode_log_req(0, 2048))[1])
        assert total > LOG.LOG_HEADER_SIZE and data[:4] == LOG.LOG_MAGIC
        assert c.request(P.STOP)[0] == P.OK
        got = b""
        while True:
            off, total, data = P.decode_log_data(c.request(P.LOG_REQ, P.encode_log_req(len(got), 2048))[1])
            got += data
            if not data or len(got) >= total:
                break
        lg = LOG.decode_log(got)
        assert lg.plan_sha256 == sha and [e[1] for e in lg.events] == [LOG.EV_START, LOG.EV_STOP]
        assert len(lg.poses) >= 3 and lg.trailing_bytes == 0
        c.close()
        code, out, err = server.stop()
    finally:
        server.stop(timeout=1)
    assert code == 0, err
    got = mpy.values(out)
    assert got["state"] == str(P.S_ARMED) and int(got["steps"]) > 20
    assert (tmp_path / "plans" / "plan.bin").read_bytes() == good


def _upload(c, data, plan_id):
    """BEGIN, every CHUNK (each ACKed), then COMMIT: COMMIT's reply."""
    sha = hashlib.sha256(data).digest()
    mid, pl = c.request(P.BEGIN, P.encode_begin(plan_id, len(data), sha))
    assert mid == P.ACK and P.decode_ack(pl)[1] == 0
    for seq, off, piece in _chunks(data):
        mid, pl = c.request(P.CHUNK, P.encode_chunk(seq, off, piece))
        assert mid == P.ACK and P.decode_ack(pl)[1] == off + len(piece)
    return c.request(P.COMMIT, P.encode_commit(sha))


def test_commit_of_a_plan_for_another_robot_model_over_tcp_is_refused_and_the_session_continues(tmp_path):
    """The contract's refusal under MicroPython: store.StoreError(E_MODEL) from COMMIT, its message
    naming each field that differs with both values, answered as ERR on the same TCP session; the
    armed plan stays armed and runs."""
    recs = fwsim.wander_records(60, 200, seed=5)
    model = _model(SERVER_CONFIG)
    good = fwsim.plan_bytes(recs, model=model)
    other_model = contract.from_config(fwsim.make_config())  # the 60 mm, 100 mm/s, 2 Hz test robot
    other = fwsim.plan_bytes(recs, model=other_model)
    assert model[0] == other_model[0] and model[1:] != other_model[1:]
    port = mpy.free_port()
    server = mpy.Server(SERVER, port, str(tmp_path), cwd=str(tmp_path))
    try:
        server.wait_for("READY")
        c = _connect(port)
        mid, pl = _upload(c, good, "good")
        assert mid == P.OK and P.decode_ok(pl) == "good"
        # every chunk is taken (robot id and CRCs are right); COMMIT refuses the model
        mid, pl = _upload(c, other, "other")
        assert mid == P.ERR
        code, message = P.decode_err(pl)
        assert code == P.E_MODEL, message
        assert message.startswith("plan made for another robot: ")
        assert "wheel_base_mm: plan 60, robot 29.6" in message
        assert "max_wheel_mm_s: plan 100, robot 75" in message
        assert "dimple_rate_hz: plan 2, robot 3.9" in message
        assert "body_diameter_mm" not in message
        # the session goes on: the old plan is still armed, the robot reports its own model's hash
        _fw, proto, rid, state, bits, plan_id, extra = P.decode_hello_reply(c.request(P.HELLO, P.encode_hello())[1])
        assert (proto, rid, state, plan_id) == (P.PROTOCOL_VERSION, 1, P.S_ARMED, "good")
        assert extra[0] == contract.model_hash(model) != contract.model_hash(other_model)
        assert c.request(P.START, P.encode_start(0))[0] == P.OK
        time.sleep(0.3)
        assert P.decode_hello_reply(c.request(P.HELLO, P.encode_hello())[1])[3] == P.S_RUNNING
        assert c.request(P.STOP)[0] == P.OK
        # and a plan of this robot's model is taken on the same session
        good2 = fwsim.plan_bytes(recs[:40], model=model)
        mid, pl = _upload(c, good2, "good2")
        assert mid == P.OK and P.decode_ok(pl) == "good2"
        hello = P.decode_hello_reply(c.request(P.HELLO, P.encode_hello())[1])
        assert hello[3] == P.S_ARMED and hello[5] == "good2"
        c.close()
        code, out, err = server.stop()
    finally:
        server.stop(timeout=1)
    assert code == 0, err
    assert mpy.values(out)["state"] == str(P.S_ARMED)
    assert (tmp_path / "plans" / "plan.bin").read_bytes() == good2
    assert sorted(os.listdir(tmp_path / "plans")) == ["plan.bin", "plan.id"]


STORE = """
import sys
import hashlib
import os
from ergofw import store

root = sys.argv[1]
a = open(sys.argv[2], "rb").read()
b = open(sys.argv[3], "rb").read()


def send(st, data, plan_id, sha, start, end):
    off = start
    while off < end:
        piece = data[off:min(end, off + 512)]
        off = st.write_chunk(off, piece, store.planfile.crc32(piece))
    return off


def armed(root):
    return store.file_sha256(root + "/plan.bin")


st = store.PlanStore(root, 1)
sa = hashlib.sha256(a).digest()
sb = hashlib.sha256(b).digest()
send(st, a, "A", sa, st.begin("A", len(a), sa), len(a))
print("commit_a=%s" % st.commit(sa))
print("armed_a=%d" % (armed(root) == sa))
half = len(b) // 2
send(st, b, "B", sb, st.begin("B", len(b), sb), half)
st = store.PlanStore(root, 1)  # a reboot in the middle of the upload
print("uploading=%d" % st.uploading())
print("resume=%d" % st.begin("B", len(b), sb))
bad = bytearray(b)
bad[len(b) - 5] ^= 0x01
send(st, bytes(bad), "B", sb, half, len(b))
try:
    st.commit(sb)
    print("bad_commit=accepted")
except store.StoreError as e:
    print("bad_commit=%d" % e.code)
print("after_bad=%s|%d" % (st.armed_plan_id(), armed(root) == sa))
print("tmp_left=%d" % (store.TMP_FILE in os.listdir(root)))
send(st, b, "B", sb, st.begin("B", len(b), sb), len(b))
print("commit_b=%s" % st.commit(sb))
print("armed_b=%d" % (armed(root) == sb))
print("files=%s" % ",".join(sorted(os.listdir(root))))
"""


def test_store_atomic_swap_and_resume_under_micropython(tmp_path):
    a = fwsim.plan_bytes(fwsim.line_records(80, 200, 30.0))
    b = fwsim.plan_bytes(fwsim.wander_records(90, 200, seed=2))
    (tmp_path / "a.bin").write_bytes(a)
    (tmp_path / "b.bin").write_bytes(b)
    root = tmp_path / "plans"
    out = mpy.run(STORE, str(root), str(tmp_path / "a.bin"), str(tmp_path / "b.bin"), cwd=str(tmp_path))
    got = mpy.values(out)
    assert got["commit_a"] == "A" and got["armed_a"] == "1"
    assert got["uploading"] == "1" and got["resume"] == str(len(b) // 2)
    assert got["bad_commit"] == str(P.E_SHA256) and got["after_bad"] == "A|1" and got["tmp_left"] == "0"
    assert got["commit_b"] == "B" and got["armed_b"] == "1"
    assert got["files"] == "plan.bin,plan.id"
    assert (root / "plan.bin").read_bytes() == b
    assert (root / "plan.id").read_text() == "B\n%s\n" % hashlib.sha256(b).hexdigest()


ROUND_TRIP = """
import sys
import struct
from ergofw import planfile, log

path = sys.argv[1]
f = open(path, "rb")
r = planfile.PlanReader(f, 1)
print("count=%d" % len(r))
print("step=%d" % r.step_ms)
print("model=%r" % ([float(v) for v in r.model],))
print("rings=%s" % repr([(k, [(float(x), float(y)) for x, y in p]) for k, p in r.rings]))
for i in range(len(r)):
    print("rec%d=%r" % (i, list(r.record(i))))
print("end=%d" % r.end_ms())
print("at=%d,%d,%d" % (r.index_at(0), r.index_at(1234), r.index_at(10 ** 7)))
r.load()
print("loaded=%r" % (list(r.record(len(r) - 1)) == list(struct.unpack_from(planfile.RECORD_FMT, open(path, "rb").read(),
                                                                          r.header.records_offset + (len(r) - 1) * 28))))
print("at_loaded=%d,%d,%d" % (r.index_at(0), r.index_at(1234), r.index_at(10 ** 7)))
# a log written under MicroPython
lg = log.RamLog(64)
lg.reset(3, b"\\x07" * 32)
lg.plan_ms = 0
for k in range(20):
    lg.pose(k * 100, 1.5 * k, 250.0 - 0.25 * k, 0.001 * k - 1.0, 1)
lg.plan_ms = 1700
lg.dimple(1750, 12.125, -3.5, 1)
lg.event(1800, log.EV_BUMP, -12345, 7.0, 8.0)
out = open(sys.argv[2], "wb")
lg.save(out)
out.close()
# a log written under CPython, decoded here
d = log.decode_log(open(sys.argv[3], "rb").read())
print("host_log=%r" % ([list(p[:5]) for p in d.poses] + [list(d.dimples[0][:4]), list(d.events[0][:5])]))
print("host_trailing=%d" % d.trailing_bytes)
"""


def test_plan_and_log_round_trips(tmp_path):
    import numpy as np
    recs = fwsim.wander_records(60, 200, seed=7)
    rings = [(planfile.RING_EXTERIOR, [(0.0, 0.0), (500.0, 0.0), (500.0, 500.0), (0.0, 500.0)]),
             (planfile.RING_HOLE, [(200.0, 200.0), (260.5, 200.0), (230.25, 260.125)])]
    model = _model({})  # the firmware defaults; the reader alone checks no model
    data = planfile.encode(1, 200, rings, recs, model)
    (tmp_path / "plan.bin").write_bytes(data)
    host = LOG.LogWriter(open(tmp_path / "host.log", "wb"), 2, b"\x01" * 32, buffer_entries=4)
    host.plan_ms = 40
    for k in range(7):
        host.pose(k * 100, 10.0 + k / 3, 20.0, 0.5 - 0.1 * k, LOG.MODE_REJOIN)
    host.dimple(150, 11.5, 20.25, LOG.DIMPLE_REJOINING)
    host.event(900, LOG.EV_FAULT, 3, 1.0, 2.0)
    host.close()
    with open(tmp_path / "host.log", "ab") as f:
        f.write(b"\x01\x02\x03")  # a power cut mid-entry
    out = mpy.run(ROUND_TRIP, str(tmp_path / "plan.bin"), str(tmp_path / "mpy.log"), str(tmp_path / "host.log"),
                  cwd=str(tmp_path))
    got = mpy.values(out)
    assert got["count"] == str(len(recs)) and got["step"] == "200"
    f32 = np.float32
    assert eval(got["model"]) == [float(f32(v)) for v in model]
    want_rings = [(k, [(float(f32(x)), float(f32(y))) for x, y in p]) for k, p in rings]
    assert eval(got["rings"]) == want_rings
    for i, r in enumerate(recs):
        mine = eval(got["rec%d" % i])
        assert mine[0] == r[0] and mine[6] == r[6]
        assert mine[1:6] == [float(f32(v)) for v in r[1:6]]  # float32 in the file, exactly
    assert got["end"] == str(recs[-1][0] + 200)
    assert got["at"] == "0,6,%d" % (len(recs) - 1) and got["at_loaded"] == got["at"]
    assert got["loaded"] == "True"
    lg = LOG.read_log(str(tmp_path / "mpy.log"))
    assert (lg.robot_id, lg.plan_sha256, lg.trailing_bytes) == (3, b"\x07" * 32, 0)
    assert len(lg.poses) == 20
    for k, p in enumerate(lg.poses):
        assert p[0] == k * 100 and p[1] == float(f32(1.5 * k)) and p[2] == float(f32(250.0 - 0.25 * k))
        assert p[3] == int((0.001 * k - 1.0) * LOG.HEADING_SCALE) / LOG.HEADING_SCALE and p[4] == 1 and p[5] == 0
    assert lg.dimples == [(1750, 12.125, -3.5, 1, 1700)]
    assert lg.events == [(1800, LOG.EV_BUMP, -12345, 7.0, 8.0, 1700)]
    host_log = eval(got["host_log"])
    want = [[k * 100, float(f32(10.0 + k / 3)), 20.0, int((0.5 - 0.1 * k) * 10000) / 10000.0, LOG.MODE_REJOIN]
            for k in range(7)]
    for mine, expected in zip(host_log[:7], want):
        assert mine == pytest.approx(expected, abs=1e-12)
    assert host_log[7] == [150, 11.5, 20.25, LOG.DIMPLE_REJOINING] and host_log[8] == [900, LOG.EV_FAULT, 3, 1.0, 2.0]
    assert got["host_trailing"] == "3"


# the shipped jobs' robot, localization required (the script sends a fix before START)
LONG_CONFIG = {"wheel_base_mm": 29.6, "max_wheel_mm_s": 75.0, "dimple_rate_hz": 3.9,
               "tool_offset_mm": [8.0, 0.0], "require_localization": True, "wait_max_ms": 1500}
LONG_RUN = _script("""
import sys
from ergofw import config, executive, log, planfile
import portsim


class Store:
    def __init__(self, path):
        self.path = path

    def has_plan(self):
        return True

    def open_armed(self):
        return planfile.PlanReader(open(self.path, "rb"), 1)

    def armed_sha256(self):
        return b"\\x05" * 32

    def armed_plan_id(self):
        return "long"


cfg = config.Config(LONG_CONFIG)
act = portsim.Actuators()
exe = executive.Executive(cfg, Store(sys.argv[1]), act, sys.argv[2])
r0 = exe.reader.record(0)
plant = portsim.Plant(r0[1] + 6.0, r0[2] - 4.0, r0[3] + 0.1, 29.6, 0.95, 1.04)
exe.on_fix(900, plant.x, plant.y, plant.th, 0)
print("start=%d" % exe.start(900, 100))
end, late_max, late_mean = portsim.run(exe, plant, act, 1000, 200000, bumps_at=((31000, 0), (71000, 1)),
                                       settle_ms=30000)
print("state=%d" % exe.state)
print("end=%d" % end)
print("dimples=%d" % exe.dimpler.count)
print("fired=%d" % act.fired)
print("bumps=%d" % exe.recovery.count)
print("late_max=%r" % late_max)
print("late_mean=%r" % late_mean)
print("pose=%r" % ([plant.x, plant.y, plant.th],))
print("faults=%d" % exe.faults.trips)
""", LONG_CONFIG=LONG_CONFIG)


def test_a_long_plan_through_the_executive_with_fixes_and_bumps(tmp_path):
    recs = fwsim.wander_records(600, 200, seed=11, max_wheel=75.0, L=29.6)  # 120 s
    (tmp_path / "plan.bin").write_bytes(fwsim.plan_bytes(recs, model=_model(LONG_CONFIG)))
    (tmp_path / "mpy").mkdir()
    (tmp_path / "cpy").mkdir()
    t0 = time.monotonic()
    out = mpy.run(LONG_RUN, str(tmp_path / "plan.bin"), str(tmp_path / "mpy"), cwd=str(tmp_path), timeout=120)
    elapsed = time.monotonic() - t0
    got = mpy.values(out)
    assert got["start"] == "0" and got["state"] == str(P.S_DONE) and got["bumps"] == "2"
    assert float(got["late_max"]) < 15.0 and float(got["late_mean"]) < 3.0  # under rejoin_mm while tracking
    assert int(got["dimples"]) == int(got["fired"]) > 200
    lg = LOG.read_log(str(tmp_path / "mpy" / "run.log"))
    codes = [e[1] for e in lg.events]
    assert codes[0] == LOG.EV_START and codes[-1] == LOG.EV_DONE and codes.count(LOG.EV_BUMP) == 2
    assert len(lg.dimples) == int(got["dimples"])
    # the same script under CPython (both in double precision): the same run
    sys.path.insert(0, PORT_DIR)
    try:
        import runpy
        import io
        import contextlib
        buf = io.StringIO()
        saved = sys.argv
        sys.argv = ["long_run", str(tmp_path / "plan.bin"), str(tmp_path / "cpy")]
        try:
            script = tmp_path / "long_run_cpython.py"
            script.write_text(LONG_RUN)
            with contextlib.redirect_stdout(buf):
                runpy.run_path(str(script), run_name="__main__")
        finally:
            sys.argv = saved
    finally:
        sys.path.remove(PORT_DIR)
    host = mpy.values(buf.getvalue())
    for key in ("state", "end", "dimples", "bumps", "faults"):
        assert host[key] == got[key], key
    for a, b in zip(eval(host["pose"]), eval(got["pose"])):
        assert abs(a - b) < 1e-6
    assert elapsed < 60


def test_allocation_per_step_within_budget_and_the_bench_runs(tmp_path):
    out = mpy.run_file(BENCH, 1500, str(tmp_path), cwd=str(tmp_path), timeout=120, heap="1M")
    got = {k: int(v) for k, v in mpy.values(out).items() if k != "platform"}
    assert got["steps"] == 1500 and got["bumps"] == 1 and got["dimples"] > 50
    assert got["gc_count"] == 1500 // 25
    assert got["float_bytes"] == 32  # a float temporary is one 32-byte block here (16 on the board)
    assert 0 < got["alloc_bytes_mean"] <= ALLOC_BUDGET_BYTES, got["alloc_bytes_mean"]
    assert got["alloc_blocks_mean"] == got["alloc_bytes_mean"] // 32
    assert got["step_us_mean"] > 0 and got["step_us_max"] >= got["step_us_mean"]
    # STOP adds EV_STOP and the fates of the planned dimples the run did not reach
    written = got["log_bytes"] - LOG.LOG_HEADER_SIZE
    assert got["log_entries"] > 300 and written % LOG.ENTRY_SIZE == 0 and written // LOG.ENTRY_SIZE > got["log_entries"]
    assert got["log_write_us"] > 0 and got["gc_full_us"] > 0
    assert not os.path.exists(tmp_path / "run.log")  # the bench cleans up after itself


def test_the_control_task_collects_every_n_cycles_and_frees_the_garbage(tmp_path):
    out = mpy.run("""
import gc
from ergofw import main
gc.collect()
base = gc.mem_alloc()
ran = [c for c in range(1, 101) if main.collect_if_due(c, 25)]
print("ran=%s" % ",".join([str(c) for c in ran]))
junk = [bytearray(100) for _ in range(400)]
junk = None
grown = gc.mem_alloc() - base
print("grown=%d" % grown)
main.collect_if_due(50, 25)
print("freed=%d" % (gc.mem_alloc() - base < grown // 4))
""", cwd=str(tmp_path))
    got = mpy.values(out)
    assert got["ran"] == "25,50,75,100" and int(got["grown"]) > 40000 and got["freed"] == "1"


USB_ROBOT = """
import sys
import asyncio
import machine
from ergofw import config, hardware, main

cfg = config.Config({"store_dir": sys.argv[1] + "/plans", "log_dir": sys.argv[1], "link": "usb",
                     "wdt_timeout_ms": 1500, "auth": "open"})
hw = hardware.Hardware(cfg)
asyncio.run(main.run(cfg, hw))
"""


def test_main_runs_under_micropython_and_answers_on_the_usb_link(tmp_path):
    """main.run as on the board (strict machine fake, watchdog, exception handler), its USB link
    read with poll and single bytes from a pipe: frames sent byte-split are answered at once."""
    robot = mpy.Server(USB_ROBOT, str(tmp_path), cwd=str(tmp_path), stdin=True)
    try:
        hello = P.encode_frame(P.HELLO, P.encode_hello())
        t0 = time.monotonic()
        robot.proc.stdin.write(hello)
        robot.proc.stdin.flush()
        (mid, pl), = robot.read_frames(1, timeout=10)
        assert mid == P.HELLO_REPLY and P.decode_hello_reply(pl)[2:4] == (1, P.S_IDLE)
        first = time.monotonic() - t0
        t0 = time.monotonic()
        robot.proc.stdin.write(hello[:5])
        robot.proc.stdin.flush()
        time.sleep(0.05)
        robot.proc.stdin.write(hello[5:] + P.encode_frame(P.STOP))
        robot.proc.stdin.flush()
        frames = robot.read_frames(2, timeout=5)
        assert [f[0] for f in frames] == [P.HELLO_REPLY, P.OK]
        assert time.monotonic() - t0 < 1.0 and first < 10
    finally:
        robot.kill()


CONTAINMENT_CONFIG = {"require_localization": False}  # the test is about containment, not localization
CONTAINMENT = _script("""
import sys
from ergofw import config, executive, faults, planfile, protocol
import portsim


class Store:
    def __init__(self, path):
        self.path = path

    def has_plan(self):
        return True

    def open_armed(self):
        return planfile.PlanReader(open(self.path, "rb"), 1)

    def armed_sha256(self):
        return b""

    def armed_plan_id(self):
        return "c"


cfg = config.Config(CONTAINMENT_CONFIG)
act = portsim.Actuators()
exe = executive.Executive(cfg, Store(sys.argv[1]), act, sys.argv[2])
exe.start(0, 0)
now = 0
oks = []
for k in range(100):
    if k == 50:
        def broken(i):
            raise OSError(5)
        exe.reader._cached = -1
        exe.reader.record = broken
    oks.append(exe.guarded_step(now))
    now += 20
print("oks=%s" % "".join(["1" if ok else "0" for ok in oks]))
print("wheels=%r" % ([act.left, act.right],))
print("state=%d" % exe.reported_state())
print("internal=%d" % (exe.faults.bits & faults.F_INTERNAL))
print("error=%s" % exe.last_error)
print("start_running=%d" % exe.start(now, 0))
exe.stop(now)
print("start_after_stop=%d" % exe.start(now, 0))
print("internal_after=%d" % (exe.faults.bits & faults.F_INTERNAL))
""", CONTAINMENT_CONFIG=CONTAINMENT_CONFIG)


def test_an_oserror_mid_run_is_contained_under_micropython(tmp_path):
    (tmp_path / "plan.bin").write_bytes(fwsim.plan_bytes(fwsim.line_records(100, 200, 30.0),
                                                          model=_model(CONTAINMENT_CONFIG)))
    out = mpy.run(CONTAINMENT, str(tmp_path / "plan.bin"), str(tmp_path), cwd=str(tmp_path))
    got = mpy.values(out)
    assert got["oks"] == "1" * 50 + "0" + "1" * 49  # one failed step; the latched steps after it are safe
    assert got["wheels"] == "[0.0, 0.0]" and got["state"] == str(P.S_FAULT)
    assert got["internal"] == "128" and got["error"].startswith("OSError")
    assert got["start_running"] == str(P.E_STATE)  # still a run: STOP first
    assert got["start_after_stop"] == "0" and got["internal_after"] == "0"  # a new START clears the latch
