"""One robot over one transport: hello, upload, start, stop and fetch-log, with bounded waits.

Every request waits at most `timeout_s` for its reply and is sent at most `1 + retries` times; a
dropped connection is reopened (at most `reconnects` times, with a short back-off) and the operation
continues where the robot says it stands. Upload (the robot side is `ergofw.store.PlanStore`):

    HELLO  -> identity check (robot id, protocol version); skip if the plan is already armed
    BEGIN(plan id, size, sha256) -> ACK(0, offset): the robot resumes from the bytes it holds
    CHUNK(seq, offset, crc32, data) -> ACK(seq, next offset) | NAK(seq, expected offset, reason)
        a timeout or a NAK for a bad CRC resends the chunk; a NAK for a bad offset moves to the
        robot's offset; any other NAK ends the upload
    COMMIT(sha256) -> OK(plan id): the robot has checked the file and armed it | ERR: old plan kept

Sequence numbers grow over the whole session (also across reconnects), so a late reply to an
earlier try can never be taken for the reply to this one.

Authentication (`ergofw.auth`): with a fleet key, HELLO carries a fresh host nonce and the robot's
reply must prove the key; every request but HELLO, LOG_REQ and FIX then goes inside AUTH with the
session's MAC and a new sequence number per try (a resend is a new message, never a replay). A
robot that runs with a key is not sent a state change without one (and one without a key, unless
open, none at all): the LinkError says so before anything is sent.
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections import deque
from typing import Callable

from ergofw import auth
from ergofw import planfile
from ergofw import protocol as P

from .replies import Hello, LinkError, UploadResult, error_name
from .transport import Transport, TransportClosed, TransportError, make_transport

DEFAULT_TIMEOUT_S = 2.0
DEFAULT_RETRIES = 5
DEFAULT_RECONNECTS = 5
MAX_LOG_BYTES = 64 * 1024 * 1024  # the most log a robot may claim: hours of run at 20 bytes an entry are ~10 MB
MAX_CHUNK = P.MAX_PAYLOAD - 12 - P.AUTH_OVERHEAD  # CHUNK's head is seq, offset, crc32; AUTH's head and MAC

Progress = Callable[[int, int], None]  # (done_bytes, total_bytes)


class RobotClient:
    """The host's end of the link to one robot at `address` (see `transport.check_address`).

    Use as a context manager, or call `connect()` and `close()`. Not thread-safe: one client per
    robot per thread (the fleet runs one thread per robot).
    """

    def __init__(self, address: str, *, timeout_s: float = DEFAULT_TIMEOUT_S, retries: int = DEFAULT_RETRIES,
                 reconnects: int = DEFAULT_RECONNECTS, chunk_size: int = P.CHUNK_SIZE,
                 transport_factory: Callable[[str], Transport] = make_transport, fleet_key: bytes | None = None):
        if not 0 < chunk_size <= MAX_CHUNK:
            raise ValueError(f"chunk_size must be in 1..{MAX_CHUNK}, got {chunk_size}")
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        self.address = address
        self.timeout_s = timeout_s
        self.retries = retries
        self.reconnects = reconnects
        self.chunk_size = chunk_size
        self._factory = transport_factory
        self._transport: Transport | None = None
        self._decoder = P.FrameDecoder()
        self._frames: deque = deque()
        self._seq = 0
        self.retry_count = 0
        self.resume_count = 0
        self.chunk_bytes = 0  # chunk data bytes written to the link, retransmissions included
        self.last_hello: Hello | None = None
        if fleet_key is not None and len(fleet_key) != auth.KEY_SIZE:
            raise ValueError(f"a fleet key is {auth.KEY_SIZE} bytes, got {len(fleet_key)}")
        self.fleet_key = fleet_key
        self._session: auth.Hmac | None = None  # this connection's session, from its last HELLO
        self._auth_seq = 0
        self._robot_mode: int | None = None      # the robot's auth mode, from this connection's HELLO

    # ------------------------------------------------------------ connection
    def connect(self) -> "RobotClient":
        self.close()
        transport = self._factory(self.address)
        transport.open(self.timeout_s)
        self._transport = transport
        self._decoder = P.FrameDecoder()
        self._frames.clear()
        self._session = None  # a new connection is a new session: HELLO again
        self._robot_mode = None
        self._auth_seq = 0
        return self

    def close(self) -> None:
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()

    def __enter__(self) -> "RobotClient":
        if self._transport is None:
            self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _reconnect(self, cause: Exception) -> None:
        """Reopen after a dropped link, a bounded number of times in all."""
        last: Exception = cause
        while self.resume_count < self.reconnects:
            self.resume_count += 1
            time.sleep(min(0.1 * 2 ** (self.resume_count - 1), 1.0))
            try:
                self.connect()
                return
            except TransportError as exc:
                last = exc
        raise LinkError(f"link lost and not regained after {self.reconnects} reconnections: {last}")

    def _resilient(self, operation: Callable[[], object]):
        """Run operation, reconnecting and running it again (it must resume) when the link drops."""
        while True:
            try:
                if self._transport is None:
                    self.connect()
                return operation()
            except TransportClosed as exc:
                self.close()
                self._reconnect(exc)
            except (P.ProtocolError, UnicodeDecodeError, struct.error) as exc:
                raise LinkError(f"malformed reply from the robot: {exc}", P.E_PAYLOAD) from None

    # ------------------------------------------------------------ frames
    def _exchange(self, msg_id: int, payload: bytes, accept: Callable[[int, bytes], bool]):
        """Send one frame; the first reply that `accept` takes within timeout_s, or None.

        Replies it does not take (late answers to an earlier try) are dropped.
        """
        assert self._transport is not None
        if msg_id not in P.UNAUTHENTICATED_OK:
            msg_id, payload = self._authenticated(msg_id, payload)
        self._frames.clear()
        self._transport.write(P.encode_frame(msg_id, payload))
        deadline = time.monotonic() + self.timeout_s
        while True:
            while self._frames:
                rid, body = self._frames.popleft()
                if accept(rid, body):
                    return rid, body
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            data = self._transport.read(4096, left)
            if data:
                self._frames.extend(self._decoder.feed(data))

    def _authenticated(self, msg_id: int, payload: bytes) -> tuple[int, bytes]:
        """The frame a state-changing request goes in: AUTH with a new seq, or bare to an open robot."""
        if self._robot_mode is None:
            self.hello()
        robot = self.last_hello.robot_id if self.last_hello else "?"
        if self._robot_mode == auth.MODE_OPEN:
            return msg_id, payload
        if self._robot_mode == auth.MODE_LOCKED:
            raise LinkError(f"robot {robot} has no fleet key and refuses every change: set fleet_key in its "
                            "/config.json (or auth: open)", P.E_AUTH)
        if self._session is None:
            raise LinkError(f"robot {robot} requires fleet authentication: give --key-file with the fleet key",
                            P.E_AUTH)
        self._auth_seq += 1
        return P.AUTH, P.authenticate(self._session, self._auth_seq, msg_id, payload)

    def _request(self, msg_id: int, payload: bytes, accept: Callable[[int, bytes], bool]):
        """_exchange, sent again on a timeout, at most 1 + retries times."""
        for attempt in range(self.retries + 1):
            if attempt:
                self.retry_count += 1
            reply = self._exchange(msg_id, payload, accept)
            if reply is not None:
                return reply
        raise LinkError(f"no reply to {P.NAMES.get(msg_id, msg_id)} after "
                        f"{self.retries + 1} tries of {self.timeout_s:g} s")

    # ------------------------------------------------------------ requests
    def hello(self) -> Hello:
        """Who the robot is, what it runs and what it has armed."""
        def op():
            host_nonce = auth.nonce() if self.fleet_key is not None else b""
            t0 = time.monotonic()
            _, body = self._request(P.HELLO, P.encode_hello(host_nonce), lambda rid, _b: rid == P.HELLO_REPLY)
            rtt = time.monotonic() - t0
            try:
                fw, proto, robot_id, state, faults, plan_id, extra = P.decode_hello_reply(body)
                if extra is None or proto < 3:  # an older robot: refused below by its version
                    return Hello(tuple(fw), proto, robot_id, state, faults, plan_id, rtt), None
                mode, refusals, robot_nonce, proof, signed = P.decode_hello_auth(body)
            except (P.ProtocolError, UnicodeDecodeError) as exc:
                raise LinkError(f"malformed HELLO_REPLY: {exc}") from None
            config_hash, age, cause, mv = extra
            hello = Hello(tuple(fw), proto, robot_id, state, faults, plan_id, rtt, config_hash,
                          None if age == P.NO_FIX_AGE else age, None if cause == P.NO_RESET_CAUSE else cause,
                          None if mv == P.NO_BATTERY else mv, mode, refusals)
            session = None
            if self.fleet_key is not None and mode == auth.MODE_KEY:
                session = auth.Hmac(auth.session_key(self.fleet_key, host_nonce, robot_nonce, robot_id))
                if not auth.equal(auth.reply_proof(session, signed), proof):
                    raise LinkError(f"robot {robot_id} did not prove the fleet key in its HELLO_REPLY "
                                    "(it holds another key, or it is not our robot)", P.E_BAD_MAC)
            return hello, session

        hello, session = self._resilient(op)
        if hello.protocol_version != P.PROTOCOL_VERSION:
            raise LinkError(f"robot {hello.robot_id} speaks link protocol "
                            f"{hello.protocol_version}, this ergoplan speaks {P.PROTOCOL_VERSION}: "
                            "update its firmware", P.E_VERSION)
        self.last_hello = hello
        self._session = session
        self._robot_mode = hello.auth_mode
        self._auth_seq = 0
        return hello

    def expect_robot(self, robot_id: int) -> Hello:
        """HELLO, and refuse (before anything else is sent) a robot whose id is not robot_id."""
        hello = self.hello()
        if hello.robot_id != robot_id:
            raise LinkError(f"the robot there is robot {hello.robot_id}, not robot {robot_id}: nothing sent",
                            P.E_ROBOT_ID)
        return hello

    def upload(self, data: bytes, plan_id: str, robot_id: int, *, force: bool = False,
               progress: Progress | None = None, sha256: bytes | None = None) -> UploadResult:
        """Put one plan file on the robot and have it armed; skipped if plan_id is armed (unless force).

        sha256 defaults to the file's own (a test can pass another to see the robot refuse it).
        """
        head = planfile.decode_header(data[:planfile.HEADER_SIZE])
        if head.robot_id != robot_id:
            raise LinkError(f"the plan file is for robot {head.robot_id}, not robot {robot_id}", P.E_ROBOT_ID)
        size = len(data)
        hello = self.expect_robot(robot_id)
        if hello.plan_id == plan_id and not force:
            if progress:
                progress(size, size)
            return UploadResult(robot_id, plan_id, True, size, 0, self.retry_count, self.resume_count)
        if hello.busy:
            raise LinkError(f"robot {robot_id} is {hello.state_name}: run `ergoplan stop` before uploading",
                            P.E_STATE)
        digest = sha256 if sha256 is not None else hashlib.sha256(data).digest()
        state = {"committed": False}
        sent_before = self.chunk_bytes

        def op():
            if state["committed"] or self.resume_count:
                # after a reconnection: same robot? and did the COMMIT already get through?
                again = self.expect_robot(robot_id)
                if state["committed"] and again.plan_id == plan_id:
                    return
            offset = self._begin(plan_id, size, digest)
            while offset < size:
                chunk = data[offset:offset + self.chunk_size]
                offset = self._chunk(offset, chunk, size)
                if progress:
                    progress(offset, size)
            state["committed"] = True
            self._commit(digest, plan_id)

        self._resilient(op)
        if progress:
            progress(size, size)
        return UploadResult(robot_id, plan_id, False, size, self.chunk_bytes - sent_before, self.retry_count,
                            self.resume_count)

    def _begin(self, plan_id: str, size: int, digest: bytes) -> int:
        rid, body = self._request(P.BEGIN, P.encode_begin(plan_id, size, digest),
                                  lambda rid, b: rid == P.ERR or (rid == P.ACK and P.decode_ack(b)[0] == 0))
        if rid == P.ERR:
            code, message = P.decode_err(body)
            raise LinkError(f"robot refused the upload: {error_name(code)} ({message})", code)
        offset = P.decode_ack(body)[1]
        if not 0 <= offset <= size:
            raise LinkError(f"robot asked to resume at {offset}, outside the {size}-byte file", P.E_BAD_OFFSET)
        return offset

    def _chunk(self, offset: int, chunk: bytes, size: int) -> int:
        """Send one chunk until it is acknowledged; returns the robot's next offset."""
        self._seq += 1
        seq = self._seq
        payload = P.encode_chunk(seq, offset, chunk)

        def accept(rid, body):
            return rid == P.ERR or (rid in (P.ACK, P.NAK) and len(body) >= 8 and P.decode_ack(body[:8])[0] == seq)

        for attempt in range(self.retries + 1):
            if attempt:
                self.retry_count += 1
            self.chunk_bytes += len(chunk)
            reply = self._exchange(P.CHUNK, payload, accept)
            if reply is None:
                continue  # lost chunk or lost ACK: the robot acknowledges a repeat again
            rid, body = reply
            if rid == P.ACK:
                next_offset = P.decode_ack(body)[1]
                if not 0 <= next_offset <= size:
                    raise LinkError(f"robot acknowledged offset {next_offset} of a {size}-byte file")
                return next_offset
            if rid == P.NAK:
                _, expected, reason = P.decode_nak(body)
                if reason == P.E_BAD_CRC:
                    continue
                if reason == P.E_BAD_OFFSET and 0 <= expected <= size:
                    return expected
                raise LinkError(f"robot refused the chunk at {offset}: {error_name(reason)}", reason)
            code, message = P.decode_err(body)
            raise LinkError(f"robot refused the chunk at {offset}: {error_name(code)} ({message})", code)
        raise LinkError(f"chunk at offset {offset} not acknowledged after {self.retries + 1} tries "
                        f"of {self.timeout_s:g} s")

    def _commit(self, digest: bytes, plan_id: str) -> None:
        for attempt in range(self.retries + 1):
            if attempt:
                self.retry_count += 1
            reply = self._exchange(P.COMMIT, P.encode_commit(digest), lambda rid, _b: rid in (P.OK, P.ERR))
            if reply is None:
                continue
            rid, body = reply
            if rid == P.OK:
                armed = P.decode_ok(body)
                if armed != plan_id:
                    raise LinkError(f"robot armed plan {armed!r}, expected {plan_id!r}")
                return
            code, message = P.decode_err(body)
            if code == P.E_NO_UPLOAD and attempt:
                # the first COMMIT got through and its OK was lost: ask what is armed
                if self.hello().plan_id == plan_id:
                    return
            raise LinkError(f"robot refused the plan, its previous plan stays armed: {error_name(code)} "
                            f"({message})", code)
        raise LinkError(f"no reply to COMMIT after {self.retries + 1} tries of {self.timeout_s:g} s")

    def start_at(self, start_monotonic: float, one_way_s: float = 0.0) -> int:
        """START so that the run begins at start_monotonic (this host's time.monotonic()); each try
        recomputes the delay, so a retry aims at the same instant. Returns the delay sent, in ms."""
        sent = {"delay": 0}

        def op():
            for attempt in range(self.retries + 1):
                if attempt:
                    self.retry_count += 1
                delay_ms = max(0, int(round((start_monotonic - time.monotonic() - one_way_s) * 1000)))
                sent["delay"] = delay_ms
                reply = self._exchange(P.START, P.encode_start(delay_ms), lambda rid, _b: rid in (P.OK, P.ERR))
                if reply is None:
                    continue
                rid, body = reply
                if rid == P.OK:
                    return
                code, message = P.decode_err(body)
                if code == P.E_STATE and attempt and self.hello().state in (P.S_WAITING, P.S_RUNNING):
                    return  # an earlier START got through, its OK was lost
                raise LinkError(f"robot refused START: {error_name(code)} ({message})", code)
            raise LinkError(f"no reply to START after {self.retries + 1} tries of {self.timeout_s:g} s")

        self._resilient(op)
        return sent["delay"]

    def stop(self) -> None:
        """STOP: wheels and tool off, the run ends (always accepted)."""
        def op():
            rid, body = self._request(P.STOP, P.encode_stop(), lambda rid, _b: rid in (P.OK, P.ERR))
            if rid == P.ERR:
                code, message = P.decode_err(body)
                raise LinkError(f"robot refused STOP: {error_name(code)} ({message})", code)

        self._resilient(op)

    def _run_command(self, msg_id: int) -> None:
        rid, body = self._resilient(lambda: self._request(msg_id, b"", lambda rid, _b: rid in (P.OK, P.ERR)))
        if rid == P.ERR:
            code, message = P.decode_err(body)
            raise LinkError(f"robot refused {P.NAMES[msg_id]}: {error_name(code)} ({message})", code)

    def pause(self) -> None:
        """PAUSE: wheels and tool off, the plan clock held (refused unless running, waiting or paused)."""
        self._run_command(P.PAUSE)

    def resume(self) -> None:
        """RESUME: the run goes on from where it paused (refused unless paused or running)."""
        self._run_command(P.RESUME)

    def abort(self) -> None:
        """ABORT: a run in progress or paused ends for good (always accepted)."""
        self._run_command(P.ABORT)

    def fetch_log(self, progress: Progress | None = None, start: bytes = b"") -> bytes:
        """The robot's as-built log (ergofw.log format) as it is now; b"" if it has none. start: its first
        bytes, already fetched (only the rest is asked for, unless the log's first bytes are no longer those: a new
        log, all fetched again; a log now shorter than start raises)."""
        got = bytearray(start)
        if start:
            head = len(start) if len(start) < 64 else 64  # the log's header and first entry: the same log?
            def same_log():
                _, body = self._request(P.LOG_REQ, P.encode_log_req(0, head),
                                        lambda rid, b: rid == P.LOG_DATA and len(b) >= 8 and P.decode_log_data(b)[0] == 0)
                return P.decode_log_data(body)[2] == bytes(start[:head])
            if not self._resilient(same_log):
                got = bytearray()

        def op():
            while True:
                offset = len(got)
                _, body = self._request(
                    P.LOG_REQ, P.encode_log_req(offset, P.CHUNK_SIZE),
                    lambda rid, b: rid == P.LOG_DATA and len(b) >= 8 and P.decode_log_data(b)[0] == offset)
                _, total, data = P.decode_log_data(body)
                if total < offset:
                    raise LinkError(f"the robot's log shrank to {total} bytes while being read (a new run?)")
                if total > MAX_LOG_BYTES:
                    raise LinkError(f"the robot reports a log of {total:,} bytes, over the {MAX_LOG_BYTES:,}-byte "
                                    "limit: not read")
                want = min(P.CHUNK_SIZE, total - offset)
                if data and len(data) != want:
                    raise LinkError(f"the robot sent {len(data)} bytes of its log at offset {offset}, "
                                    f"expected {want} (of {total})")
                got.extend(data)
                if progress:
                    progress(len(got), max(total, len(got)))
                if len(got) >= total:
                    return
                if not data:
                    raise LinkError(f"the robot's log shrank to {total} bytes while being read (a new run?)")

        self._resilient(op)
        return bytes(got)
