"""Fleet authentication: HMAC-SHA256 over `hashlib.sha256` (MicroPython has no `hmac`), session keys
from fresh nonces, and the robot's guard that admits a state-changing message only with a good MAC
and a sequence number above the last one of its session.

Handshake (protocol 3, see `protocol.py`):
    host  -> HELLO(version, host nonce Nh, 16 random bytes)
    robot -> HELLO_REPLY(..., auth mode, refusal count, robot nonce Nr, proof)
             Ks = HMAC(K, "ergo-session" 0x00 | Nh | Nr | robot_id u16), proof = HMAC(Ks, "R" | reply)[:16]
    host  -> AUTH(msg_id, seq, payload, mac), mac = HMAC(Ks, "H" | msg_id u8 | seq u32 | payload)[:16]
K is the fleet key (32 bytes). The first AUTH message with a good MAC proves the host holds K; the
proof proves the robot does and that its reply is fresh (it covers Nh). Seq grows strictly within a
session, and a session lives until the next HELLO on its connection, so a recorded message is
refused on the same session (stale seq) and on any other (another Ks).
"""
import hashlib
import os
import struct

KEY_SIZE = 32
NONCE_SIZE = 16
MAC_SIZE = 16
_BLOCK = 64
_SESSION_LABEL = b"ergo-session\x00"
_HOST = b"H"
_ROBOT = b"R"

# the robot's mode, reported in HELLO_REPLY
MODE_OPEN = 0     # `auth: open`: state changes accepted without authentication
MODE_KEY = 1      # a fleet key: state changes only in an authenticated session
MODE_LOCKED = 2   # no key and not open: every state change refused
MODE_NAMES = {MODE_OPEN: "open", MODE_KEY: "key", MODE_LOCKED: "locked"}

# why a message was refused (protocol.E_* codes, kept equal there)
R_UNAUTHENTICATED = 16
R_BAD_MAC = 17
R_REPLAY = 18
EVENTS_KEPT = 16


class KeyFormatError(ValueError):
    """A fleet key that is not 64 hex digits."""


def parse_key(text):
    """The 32-byte fleet key from its hex text (surrounding whitespace ignored)."""
    s = text.strip() if isinstance(text, str) else bytes(text).decode().strip()
    if len(s) != 2 * KEY_SIZE:
        raise KeyFormatError("a fleet key is %d hex digits, found %d characters" % (2 * KEY_SIZE, len(s)))
    try:
        return bytes(int(s[i:i + 2], 16) for i in range(0, len(s), 2))
    except ValueError:
        raise KeyFormatError("a fleet key is hex digits (0-9, a-f) only")


class Hmac:
    """HMAC-SHA256 (RFC 2104) with one key: the padded key blocks are made once, each MAC is two hashes."""

    def __init__(self, key):
        key = bytes(key)
        if len(key) > _BLOCK:
            key = hashlib.sha256(key).digest()
        key = key + bytes(_BLOCK - len(key))
        self._inner = bytes(b ^ 0x36 for b in key)
        self._outer = bytes(b ^ 0x5C for b in key)

    def digest(self, *parts):
        """HMAC of the concatenation of parts (bytes-like: hashed in place, not joined)."""
        h = hashlib.sha256(self._inner)
        for p in parts:
            h.update(p)
        o = hashlib.sha256(self._outer)
        o.update(h.digest())
        return o.digest()


def hmac_sha256(key, data):
    return Hmac(key).digest(data)


def equal(a, b):
    """Constant-time comparison of two MACs."""
    if len(a) != len(b):
        return False
    acc = 0
    for i in range(len(a)):
        acc |= a[i] ^ b[i]
    return acc == 0


def session_key(fleet_key, host_nonce, robot_nonce, robot_id):
    """Ks (the host's computation; the robot's Guard uses its precomputed key pads)."""
    return Hmac(fleet_key).digest(_SESSION_LABEL, host_nonce, robot_nonce, struct.pack("<H", robot_id))


def message_mac(session_hmac, msg_id, seq, payload):
    """The host's MAC of one state-changing message."""
    return session_hmac.digest(_HOST, struct.pack("<BI", msg_id, seq), payload)[:MAC_SIZE]


def reply_proof(session_hmac, reply):
    """The robot's proof over its HELLO_REPLY (everything before the proof)."""
    return session_hmac.digest(_ROBOT, reply)[:MAC_SIZE]


def nonce():
    return os.urandom(NONCE_SIZE)


class Session:
    """One connection's authentication state on the robot (none until a HELLO with a nonce)."""

    def __init__(self):
        self.hmac = None
        self.last_seq = 0


class Guard:
    """The robot's gate: which mode it runs, its session keys, and its count of refusals.

    fleet_key: 32 bytes or None; open_mode: accept unauthenticated state changes. log: a callable
    taking one line for each refusal (the TCP robot prints it on USB; None: not printed). The
    last EVENTS_KEPT refusals are kept in `events` as (ticks_ms, msg_id, reason)."""

    def __init__(self, fleet_key=None, open_mode=False, log=None):
        self.key = Hmac(fleet_key) if fleet_key else None
        self.open = bool(open_mode)
        self.log = log
        self.failures = 0
        self.events = []

    @property
    def mode(self):
        if self.open:
            return MODE_OPEN
        return MODE_KEY if self.key is not None else MODE_LOCKED

    def hello(self, session, host_nonce, robot_id):
        """A new session on HELLO: -> the robot nonce (zeros and no session without a key or a host nonce)."""
        session.hmac = None
        session.last_seq = 0
        if self.key is None or len(host_nonce) != NONCE_SIZE:
            return bytes(NONCE_SIZE)
        robot_nonce = nonce()
        session.hmac = Hmac(self.key.digest(_SESSION_LABEL, host_nonce, robot_nonce, struct.pack("<H", robot_id)))
        return robot_nonce

    def proof(self, session, reply):
        if session.hmac is None:
            return bytes(MAC_SIZE)
        return reply_proof(session.hmac, reply)

    def check(self, session, msg_id, seq, payload, mac):
        """0 if the message is authentic and fresh (the session then moves to seq), else (reason, message)."""
        if session.hmac is None:
            if self.key is None:
                return R_UNAUTHENTICATED, "this robot has no fleet key"
            return R_UNAUTHENTICATED, "no session: send HELLO with a nonce first"
        if not equal(message_mac(session.hmac, msg_id, seq, payload), mac):
            return R_BAD_MAC, "bad MAC (another fleet key, or a forged or damaged message)"
        if seq <= session.last_seq:
            return R_REPLAY, "stale sequence number %d (last %d): a replay" % (seq, session.last_seq)
        session.last_seq = seq
        return 0

    def refused(self, now_ms, msg_id, reason, message):
        """Count and keep one refusal."""
        self.failures += 1
        self.events.append((now_ms, msg_id, reason))
        if len(self.events) > EVENTS_KEPT:
            self.events.pop(0)
        if self.log is not None:
            self.log("ergofw: auth refused message 0x%02x: %s (%d refusals)" % (msg_id, message, self.failures))


def from_config(cfg, log=None):
    """The guard a robot config asks for: `fleet_key` (64 hex digits, "" for none), `auth` ("key" or "open")."""
    key = parse_key(cfg.fleet_key) if cfg.fleet_key else None
    return Guard(key, cfg.auth == "open", log)
