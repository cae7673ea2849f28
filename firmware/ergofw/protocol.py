"""The host <-> robot link protocol: versions, message ids, framing and payloads (no I/O).

Frame: SYNC (2 bytes 0xA5 0x5A), msg_id u8, payload length u16, payload, crc32 u32 of the bytes
from msg_id to the end of the payload; little-endian. `encode_frame` builds one, `FrameDecoder`
finds them in a byte stream and resynchronises after noise or a bad CRC.

Every request gets exactly one reply (FIX, the localization feed, gets none). Upload:
HELLO -> HELLO_REPLY (fw version, protocol version, robot id, state, faults, config hash, age of
the last localization fix, reset cause, battery voltage, armed plan id);
BEGIN(plan id, size, sha256) -> ACK(0, offset to resume from) | ERR;
CHUNK(seq, offset, crc32, data) -> ACK(seq, next offset) | NAK(seq, expected offset, reason);
COMMIT(sha256) -> OK | ERR (the robot arms the plan only when OK; E_MODEL when the plan's robot
model is not the robot's own, the message naming each field and both values).
Run: START(delay_ms) -> OK | ERR (E_NO_FIX without a fresh fix when localization is required);
STOP -> OK (always); LOG_REQ(offset, max_len) -> LOG_DATA.
PAUSE -> OK | ERR(E_STATE): wheels and tool off, the plan clock held, the robot stays put (state
PAUSED); RESUME -> OK | ERR(E_STATE): the run goes on from the plan time it paused at; ABORT -> OK
(always): a run in progress or paused ends for good (state ABORTED; START runs the plan again).
PAUSE of a paused robot and RESUME of a running one are OK (a retry whose first reply was lost).

Protocol 2 added the HELLO_REPLY fields after faults and the E_MODEL / E_NO_FIX codes.
Protocol 3 (this one) added fleet authentication (`auth.py`): HELLO carries the host's nonce,
HELLO_REPLY the robot's auth mode, refusal count, nonce and proof, and a state-changing request
(every message but HELLO, LOG_REQ and FIX) travels inside AUTH(msg_id, seq, payload, mac); the
reply is the inner message's own. Refusals: E_AUTH, E_BAD_MAC, E_REPLAY.
"""
import struct

try:
    from micropython import const
except ImportError:  # CPython
    def const(x):
        return x

from ergofw import auth
from ergofw import planfile

FIRMWARE_VERSION = (0, 2, 0)
PROTOCOL_VERSION = const(3)
PLAN_FORMAT_VERSION = planfile.FORMAT_VERSION

SYNC = b"\xa5\x5a"
FRAME_HEAD_FMT = "<2sBH"
FRAME_HEAD_SIZE = const(5)
FRAME_CRC_SIZE = const(4)
MAX_PAYLOAD = const(2048)
CHUNK_SIZE = const(1024)  # default data bytes per CHUNK, fits MAX_PAYLOAD with its head
MAX_PLAN_ID = const(64)

# requests (host -> robot)
HELLO = const(0x01)
BEGIN = const(0x02)
CHUNK = const(0x03)
COMMIT = const(0x04)
START = const(0x05)
STOP = const(0x06)
LOG_REQ = const(0x07)
FIX = const(0x08)
PAUSE = const(0x09)
RESUME = const(0x0A)
ABORT = const(0x0B)
AUTH = const(0x0C)     # envelope: an authenticated state-changing request
# replies (robot -> host)
HELLO_REPLY = const(0x81)
ACK = const(0x83)
NAK = const(0x84)
LOG_DATA = const(0x87)
OK = const(0x90)
ERR = const(0x91)

NAMES = {HELLO: "HELLO", BEGIN: "BEGIN", CHUNK: "CHUNK", COMMIT: "COMMIT", START: "START",
         STOP: "STOP", LOG_REQ: "LOG_REQ", FIX: "FIX",
         PAUSE: "PAUSE", RESUME: "RESUME", ABORT: "ABORT", HELLO_REPLY: "HELLO_REPLY", ACK: "ACK",
         NAK: "NAK", LOG_DATA: "LOG_DATA", OK: "OK", ERR: "ERR", AUTH: "AUTH"}
# requests any host may send without authentication: they change nothing the robot does
# (FIX feeds the estimator: see the firmware README on what that leaves open); every other request,
# including any added later, needs an authenticated session on a robot with a fleet key
UNAUTHENTICATED_OK = (HELLO, LOG_REQ, FIX)

# error / NAK reason codes (shared with store.StoreError.code)
E_BAD_CRC = const(1)
E_BAD_OFFSET = const(2)
E_SHA256 = const(3)
E_ROBOT_ID = const(4)
E_VERSION = const(5)
E_FORMAT = const(6)
E_SIZE = const(7)
E_STATE = const(8)
E_NO_PLAN = const(9)
E_UNKNOWN_MSG = const(10)
E_PAYLOAD = const(11)
E_STORAGE = const(12)
E_NO_UPLOAD = const(13)
E_MODEL = const(14)
E_NO_FIX = const(15)
E_AUTH = const(16)      # unauthenticated: no session, no fleet key on the robot, or a bare request
E_BAD_MAC = const(17)
E_REPLAY = const(18)    # a sequence number not above the session's last

ERROR_NAMES = {E_BAD_CRC: "bad crc", E_BAD_OFFSET: "bad offset", E_SHA256: "sha256 mismatch",
               E_ROBOT_ID: "wrong robot id", E_VERSION: "unknown plan format version",
               E_FORMAT: "bad plan file", E_SIZE: "size mismatch", E_STATE: "not allowed now",
               E_NO_PLAN: "no plan armed", E_UNKNOWN_MSG: "unknown message",
               E_PAYLOAD: "malformed payload", E_STORAGE: "storage error",
               E_NO_UPLOAD: "no upload in progress", E_MODEL: "robot model mismatch",
               E_NO_FIX: "no fresh localization fix", E_AUTH: "not authenticated",
               E_BAD_MAC: "bad MAC", E_REPLAY: "replayed or stale message"}

# HELLO_REPLY "none" values
NO_FIX_AGE = const(0xFFFFFFFF)   # fix_age_ms: no fix since boot
NO_RESET_CAUSE = const(0xFF)     # reset_cause: the port has no machine.reset_cause()
NO_BATTERY = const(0)            # battery_mv: the board has no battery input
# machine.reset_cause() values of the ESP32 port
RESET_NAMES = {1: "power-on", 2: "hard", 3: "watchdog", 4: "deep-sleep", 5: "soft"}

# robot states reported in HELLO_REPLY
S_IDLE = const(0)      # no plan armed
S_ARMED = const(1)     # plan armed, not running
S_WAITING = const(2)   # START received, waiting for its delay
S_RUNNING = const(3)
S_DONE = const(4)
S_FAULT = const(5)     # faulted: a stopping fault (wheels and tool off) or a contained exception
S_PAUSED = const(6)    # PAUSE received: wheels and tool off, plan clock held, until RESUME or ABORT
S_ABORTED = const(7)   # ABORT received: the run ended before its plan did


class ProtocolError(ValueError):
    """A payload that does not decode as its message says."""


def _crc32(data):
    return planfile.crc32(data)


def encode_frame(msg_id, payload=b""):
    """One frame around payload."""
    n = len(payload)
    if n > MAX_PAYLOAD:
        raise ProtocolError("payload of %d bytes exceeds %d" % (n, MAX_PAYLOAD))
    body = struct.pack("<BH", msg_id, n) + bytes(payload)
    return SYNC + body + struct.pack("<I", _crc32(body))


class FrameDecoder:
    """Incremental frame finder: `feed(data)` returns the complete frames [(msg_id, payload)].

    Bytes before a SYNC, frames with a bad CRC and impossible lengths are dropped and counted in
    `errors`; decoding then resumes at the next SYNC.
    """

    def __init__(self):
        self._buf = b""
        self.errors = 0

    def feed(self, data):
        buf = self._buf + bytes(data)
        out = []
        pos = 0
        while True:
            i = buf.find(SYNC, pos)
            if i < 0:
                # keep a trailing first SYNC byte, it may start the next frame
                pos = len(buf) - 1 if len(buf) > pos and buf[-1] == SYNC[0] else len(buf)
                break
            pos = i
            if len(buf) - pos < FRAME_HEAD_SIZE:
                break
            msg_id, n = struct.unpack_from("<BH", buf, pos + 2)
            if n > MAX_PAYLOAD:
                self.errors += 1
                pos += 2
                continue
            total = FRAME_HEAD_SIZE + n + FRAME_CRC_SIZE
            if len(buf) - pos < total:
                break
            body = buf[pos + 2:pos + FRAME_HEAD_SIZE + n]
            crc = struct.unpack_from("<I", buf, pos + FRAME_HEAD_SIZE + n)[0]
            if crc != _crc32(body):
                self.errors += 1
                pos += 2
                continue
            out.append((msg_id, body[3:]))
            pos += total
        self._buf = buf[pos:]
        return out


def _str_field(s):
    b = s.encode() if isinstance(s, str) else bytes(s)
    if len(b) > MAX_PLAN_ID:
        raise ProtocolError("plan id longer than %d bytes" % MAX_PLAN_ID)
    return struct.pack("<B", len(b)) + b


def _get_str(payload, off):
    if off >= len(payload):
        raise ProtocolError("payload ends before a string field")
    n = payload[off]
    s = bytes(payload[off + 1:off + 1 + n])
    if len(s) != n:
        raise ProtocolError("string field truncated")
    return s.decode(), off + 1 + n


def _unpack(fmt, payload, off=0):
    if len(payload) < off + struct.calcsize(fmt):
        raise ProtocolError("payload of %d bytes too short for %s" % (len(payload), fmt))
    return struct.unpack_from(fmt, payload, off)


# --- HELLO
def encode_hello(host_nonce=b""):
    """HELLO: the host's protocol version, then its nonce (16 bytes) when it holds a fleet key."""
    return struct.pack("<H", PROTOCOL_VERSION) + bytes(host_nonce)


def decode_hello(payload):
    """-> (host protocol version (0 if the host sent none), host nonce (b"" if none))."""
    if len(payload) < 2:
        return 0, b""
    nonce = bytes(payload[2:2 + auth.NONCE_SIZE])
    return _unpack("<H", payload)[0], nonce if len(nonce) == auth.NONCE_SIZE else b""


HELLO_HEAD_FMT = "<BBBBHHH"   # fw version a, b, c, state, protocol version, robot id, faults
HELLO_V2_FMT = "<IIBBH"        # config hash, fix age ms, reset cause, 0, battery mV
HELLO_V3_FMT = "<BBI16s"       # after the plan id: auth mode, 0, auth refusals, robot nonce; then the proof


def encode_hello_reply(robot_id, plan_id, state=S_IDLE, faults=0, fw_version=FIRMWARE_VERSION, config_hash=0,
                       fix_age_ms=NO_FIX_AGE, reset_cause=NO_RESET_CAUSE, battery_mv=NO_BATTERY,
                       auth_mode=auth.MODE_OPEN, auth_refusals=0, robot_nonce=bytes(auth.NONCE_SIZE)):
    """HELLO_REPLY up to its proof (the robot appends the 16-byte proof, `auth.reply_proof`)."""
    if fix_age_ms != NO_FIX_AGE and fix_age_ms > NO_FIX_AGE - 1:
        fix_age_ms = NO_FIX_AGE - 1  # an age too big to send is still an age, not "none"
    return (struct.pack(HELLO_HEAD_FMT, fw_version[0], fw_version[1], fw_version[2], state,
                        PROTOCOL_VERSION, robot_id, faults)
            + struct.pack(HELLO_V2_FMT, config_hash, fix_age_ms, reset_cause, 0, battery_mv)
            + _str_field(plan_id)
            + struct.pack(HELLO_V3_FMT, auth_mode, 0, min(auth_refusals, 0xFFFFFFFF), bytes(robot_nonce)))


def decode_hello_reply(payload):
    """-> (fw_version (a, b, c), protocol_version, robot_id, state, faults, plan_id str, extra).

    extra: (config_hash, fix_age_ms, reset_cause, battery_mv) raw (see the NO_* values), or None
    from a protocol 1 robot (whose reply has only the first six). The protocol 3 part: `decode_hello_auth`."""
    a, b, c, state, proto, robot_id, faults = _unpack(HELLO_HEAD_FMT, payload)
    if proto < 2:
        plan_id, _ = _get_str(payload, 10)
        return (a, b, c), proto, robot_id, state, faults, plan_id, None
    config_hash, fix_age, reset_cause, _r, battery_mv = _unpack(HELLO_V2_FMT, payload, 10)
    plan_id, _ = _get_str(payload, 22)
    return (a, b, c), proto, robot_id, state, faults, plan_id, (config_hash, fix_age, reset_cause, battery_mv)


def decode_hello_auth(payload):
    """-> (auth mode, refusals, robot nonce, proof, the signed bytes) of a protocol 3 HELLO_REPLY."""
    _plan_id, off = _get_str(payload, 22)
    mode, _r, refusals, robot_nonce = _unpack(HELLO_V3_FMT, payload, off)
    end = off + struct.calcsize(HELLO_V3_FMT)
    proof = bytes(payload[end:end + auth.MAC_SIZE])
    if len(proof) != auth.MAC_SIZE:
        raise ProtocolError("HELLO_REPLY ends before its proof")
    return mode, refusals, robot_nonce, proof, bytes(payload[:end])


# --- AUTH: the envelope of a state-changing request
AUTH_HEAD_FMT = "<BI"   # inner msg_id, seq
AUTH_OVERHEAD = const(21)  # head 5 + MAC 16


def encode_auth(msg_id, seq, payload, mac):
    return struct.pack(AUTH_HEAD_FMT, msg_id, seq) + bytes(payload) + bytes(mac)


def decode_auth(payload):
    """-> (inner msg_id, seq, inner payload, mac)."""
    if len(payload) < AUTH_OVERHEAD:
        raise ProtocolError("AUTH of %d bytes, shorter than its %d-byte head and MAC" % (len(payload), AUTH_OVERHEAD))
    msg_id, seq = struct.unpack_from(AUTH_HEAD_FMT, payload, 0)
    n = len(payload) - auth.MAC_SIZE
    return msg_id, seq, bytes(payload[5:n]), bytes(payload[n:])


def authenticate(session_hmac, seq, msg_id, payload):
    """The AUTH payload that carries msg_id's payload with its MAC (host side)."""
    return encode_auth(msg_id, seq, payload, auth.message_mac(session_hmac, msg_id, seq, payload))


# --- BEGIN
def encode_begin(plan_id, total_size, sha256):
    if len(sha256) != 32:
        raise ProtocolError("sha256 must be 32 bytes")
    return struct.pack("<I32s", total_size, bytes(sha256)) + _str_field(plan_id)


def decode_begin(payload):
    """-> (plan_id, total_size, sha256 bytes)."""
    size, sha = _unpack("<I32s", payload)
    plan_id, _ = _get_str(payload, 36)
    return plan_id, size, sha


# --- CHUNK
def encode_chunk(seq, offset, data):
    return struct.pack("<III", seq, offset, _crc32(data)) + bytes(data)


def decode_chunk(payload):
    """-> (seq, offset, crc32, data); the crc is checked by the receiver (see `chunk_ok`)."""
    seq, offset, crc = _unpack("<III", payload)
    return seq, offset, crc, bytes(payload[12:])


def chunk_ok(data, crc):
    return _crc32(data) == crc


def encode_ack(seq, offset):
    return struct.pack("<II", seq, offset)


def decode_ack(payload):
    """-> (seq, next_offset)."""
    return _unpack("<II", payload)


def encode_nak(seq, offset, reason):
    return struct.pack("<IIB", seq, offset, reason)


def decode_nak(payload):
    """-> (seq, expected_offset, reason)."""
    return _unpack("<IIB", payload)


# --- COMMIT, START, STOP
def encode_commit(sha256):
    return struct.pack("<32s", bytes(sha256))


def decode_commit(payload):
    return _unpack("<32s", payload)[0]


def encode_start(delay_ms):
    return struct.pack("<I", delay_ms)


def decode_start(payload):
    return _unpack("<I", payload)[0]


def encode_stop():
    return b""


# --- OK / ERR
def encode_ok(message=""):
    return message.encode()


def decode_ok(payload):
    return bytes(payload).decode()


def encode_err(code, message=""):
    return struct.pack("<B", code) + message.encode()[:400]


def decode_err(payload):
    """-> (code, message)."""
    code = _unpack("<B", payload)[0]
    return code, bytes(payload[1:]).decode()


# --- logs
def encode_log_req(offset, max_len=CHUNK_SIZE):
    return struct.pack("<IH", offset, max_len)


def decode_log_req(payload):
    """-> (offset, max_len)."""
    return _unpack("<IH", payload)


def encode_log_data(offset, total, data):
    return struct.pack("<II", offset, total) + bytes(data)


def decode_log_data(payload):
    """-> (offset, total_size, data)."""
    offset, total = _unpack("<II", payload)
    return offset, total, bytes(payload[8:])


# --- localization fix
def encode_fix(x_mm, y_mm, heading_rad, age_ms=0):
    """A pose fix: where the robot centre was age_ms before this message was sent."""
    return struct.pack("<fffH", x_mm, y_mm, heading_rad, age_ms)


def decode_fix(payload):
    """-> (x_mm, y_mm, heading_rad, age_ms)."""
    return _unpack("<fffH", payload)
