"""The host facing a misbehaving robot: a fake robot on 127.0.0.1 that claims a huge log, sends frames
whose lengths lie, floods garbage, stalls mid-frame or sends replies that do not decode. Every command
ends within its --timeout and --retries budget, in bounded memory, exit 4, naming the robot and why."""

import os
import socket
import struct
import threading
import time
import tracemalloc
import zlib

import pytest

from ergofw import protocol as P
from ergoplan.link.client import MAX_LOG_BYTES, LinkError, RobotClient

from test_upload import make_plan

TIMEOUT = ["--timeout", "0.3", "--retries", "1"]
BUDGET_S = 2 * 0.3 * 2 + 5.0  # two tries of 0.3 s per request or two, the plan folder read, a loaded machine


def frame(msg_id, payload):
    body = struct.pack("<BH", msg_id, len(payload)) + payload
    return b"\xa5\x5a" + body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)


def hello_reply(robot_id=1, proto=P.PROTOCOL_VERSION):
    """An open robot's HELLO_REPLY, built from the layout in schemas/README.md."""
    return (struct.pack("<BBBBHHH", 0, 3, 0, P.S_ARMED, proto, robot_id, 0)
            + struct.pack("<IIBBH", 0, 5, 0xFF, 0, 0) + b"\x00"
            + struct.pack("<BBI16s", 0, 0, 0, bytes(16)) + bytes(16))


class FakeRobot:
    """A robot server on 127.0.0.1: respond(msg_id, payload, send) answers each frame (send writes bytes;
    a behaviour that stalls simply sends nothing more). Stopped, and its thread joined, by close()."""

    def __init__(self, respond):
        self.respond = respond
        self.listener = socket.socket()
        self.listener.bind(("127.0.0.1", 0))
        self.listener.listen(4)
        self.listener.settimeout(0.1)
        self.port = self.listener.getsockname()[1]
        self.address = f"socket://127.0.0.1:{self.port}"
        self.stopped = threading.Event()
        self.requests = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while not self.stopped.is_set():
            try:
                conn, _ = self.listener.accept()
            except (socket.timeout, OSError):
                continue
            with conn:
                conn.settimeout(0.05)
                dec = P.FrameDecoder()

                def send(data):
                    try:
                        conn.sendall(data)
                    except OSError:
                        pass

                while not self.stopped.is_set():
                    try:
                        data = conn.recv(4096)
                    except socket.timeout:
                        continue
                    except OSError:
                        break
                    if not data:
                        break
                    for msg_id, payload in dec.feed(data):
                        self.requests.append(msg_id)
                        self.respond(msg_id, payload, send)

    def close(self):
        self.stopped.set()
        self.listener.close()
        self.thread.join(timeout=5)
        assert not self.thread.is_alive()


@pytest.fixture
def fake():
    made = []

    def make(respond):
        robot = FakeRobot(respond)
        made.append(robot)
        return robot

    yield make
    for robot in made:
        robot.close()


def timed(cli, *args):
    """cli(*args), its wall time and its peak of traced memory (the CLI's modules imported beforehand)."""
    cli("--help")
    tracemalloc.start()
    t0 = time.monotonic()
    try:
        result = cli(*args)
    finally:
        elapsed = time.monotonic() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return result, elapsed, peak


def answers_hello(then):
    def respond(msg_id, payload, send):
        if msg_id == P.HELLO:
            send(frame(P.HELLO_REPLY, hello_reply()))
        else:
            then(msg_id, payload, send)
    return respond


def test_a_robot_that_claims_a_huge_log_is_refused_before_it_is_read(cli, fake, tmp_path):
    folder = tmp_path / "p.plan"
    make_plan(folder, [1], n=50)

    def log(msg_id, payload, send):
        offset, _ = P.decode_log_req(payload)
        send(frame(P.LOG_DATA, struct.pack("<II", offset, 0xFFFFFFF0) + os.urandom(1024)))

    robot = fake(answers_hello(log))
    result, elapsed, peak = timed(cli, "fetch-logs", folder, "-o", tmp_path / "logs", "--robot",
                                  f"1={robot.address}", *TIMEOUT)
    assert result.code == 4
    assert f"robot 1 ({robot.address}): the robot reports a log of 4,294,967,280 bytes, over the" in result.err
    assert elapsed < BUDGET_S and peak < 20e6
    assert robot.requests.count(P.LOG_REQ) == 1


def test_a_robot_that_trickles_its_log_a_byte_at_a_time_is_refused(fake):
    def log(msg_id, payload, send):
        offset, _ = P.decode_log_req(payload)
        send(frame(P.LOG_DATA, struct.pack("<II", offset, MAX_LOG_BYTES) + b"x"))

    robot = fake(answers_hello(log))
    with RobotClient(robot.address, timeout_s=0.3, retries=1) as client:
        with pytest.raises(LinkError, match="sent 1 bytes of its log at offset 0, expected 1024"):
            client.fetch_log()


@pytest.mark.parametrize("behaviour, reason", [
    ("lying-length", "no reply to HELLO after 2 tries of 0.3 s"),
    ("stall-mid-frame", "no reply to HELLO after 2 tries of 0.3 s"),
    ("garbage-flood", "no reply to HELLO after 2 tries of 0.3 s"),
    ("short-reply", "malformed HELLO_REPLY"),
    ("bad-plan-id", "malformed HELLO_REPLY"),
    ("old-protocol", "speaks link protocol 2"),
])
def test_a_robot_that_answers_hello_badly_is_named_within_the_time_budget(cli, fake, behaviour, reason):
    flood = os.urandom(64 * 1024).replace(b"\xa5", b"\x00")  # no SYNC: never a frame

    def respond(msg_id, payload, send):
        if behaviour == "lying-length":
            send(b"\xa5\x5a" + struct.pack("<BH", P.HELLO_REPLY, 2000) + os.urandom(30))
        elif behaviour == "stall-mid-frame":
            send(frame(P.HELLO_REPLY, hello_reply())[:7])
        elif behaviour == "garbage-flood":
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                send(flood)
        elif behaviour == "short-reply":
            send(frame(P.HELLO_REPLY, b"\x00\x03"))
        elif behaviour == "bad-plan-id":
            reply = bytearray(hello_reply())
            reply[22] = 200  # a plan id longer than the reply
            send(frame(P.HELLO_REPLY, bytes(reply)))
        else:
            send(frame(P.HELLO_REPLY, hello_reply(proto=2)))

    robot = fake(respond)
    result, elapsed, peak = timed(cli, "status", "--robot", f"1={robot.address}", *TIMEOUT)
    assert result.code == 4, result.err
    assert f"robot 1 ({robot.address}): " in result.err and reason in result.err
    assert elapsed < BUDGET_S + (2.0 if behaviour == "garbage-flood" else 0.0)
    assert peak < 20e6


@pytest.mark.parametrize("reply, stop_code", [(frame(P.ERR, b""), 4), (frame(P.ACK, b"\x00"), 4),
                                              (frame(P.OK, b"\xff\xfe"), 0)])
def test_replies_that_do_not_decode_are_a_named_link_error(cli, fake, tmp_path, reply, stop_code):
    """An ERR without its code, an ACK too short, an OK whose text is not UTF-8 (STOP takes any OK)."""
    folder = tmp_path / "p.plan"
    make_plan(folder, [1], n=50)
    robot = fake(answers_hello(lambda msg_id, payload, send: send(reply)))
    stop = cli("stop", "--robot", f"1={robot.address}", *TIMEOUT)
    upload = cli("upload", folder, "--robot", f"1={robot.address}", "--force", *TIMEOUT)
    assert (stop.code, upload.code) == (stop_code, 4)
    for result in (stop, upload):
        assert "Traceback" not in result.err and "ProtocolError" not in result.err
    assert f"robot 1 ({robot.address}): " in upload.err
    if reply[2] == P.ERR:
        assert "malformed reply from the robot" in stop.err and "malformed reply from the robot" in upload.err


def test_a_robot_that_refuses_the_authentication_is_named_with_its_reason(cli, fake, tmp_path):
    folder = tmp_path / "p.plan"
    make_plan(folder, [1], n=50)
    refusal = frame(P.ERR, bytes([P.E_BAD_MAC]) + b"bad MAC (another fleet key, or a forged or damaged message)")
    robot = fake(answers_hello(lambda msg_id, payload, send: send(refusal)))
    result = cli("upload", folder, "--robot", f"1={robot.address}", *TIMEOUT)
    assert result.code == 4
    assert (f"robot 1 ({robot.address}): robot refused the upload: bad MAC (bad MAC (another fleet key, "
            "or a forged or damaged message))") in result.err
    assert robot.requests == [P.HELLO, P.BEGIN]
