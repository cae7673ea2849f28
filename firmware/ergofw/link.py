"""The robot's side of the link: protocol requests -> store / executive -> replies.

`LinkHandler.handle(msg_id, payload)` is pure dispatch (the virtual robot on the host and the
tests call it directly); `serve(reader, writer, handler)` runs it over any asyncio stream pair
(TCP on Wi-Fi, the USB serial port), under MicroPython's asyncio and CPython's alike.
`PolledReader` makes the USB serial port such a stream: on the ESP32, `sys.stdin.buffer.read(n)`
returns only once all n bytes have come (and asyncio's StreamReader asks for 512), so it reads
single bytes while `select.poll` says one is there, and sleeps a millisecond or two otherwise.

`board` (optional) reports the hardware's part of HELLO_REPLY: `reset_cause()` (an int or None)
and `battery_mv()` (an int, or None without a battery input).

`guard` (an `auth.Guard`; default: the executive's config's, or locked without one) admits the
state-changing requests: on a robot with a fleet key only inside AUTH with a good MAC and a fresh
sequence number, on an open one also bare. Each connection has its own `auth.Session` (`serve`
makes one); `handle` without one uses the handler's own.
"""
import asyncio

from ergofw import auth
from ergofw import contract
from ergofw import protocol
from ergofw import store as store_mod
from ergofw import clock


class LinkHandler:
    def __init__(self, robot_id, store, executive=None, ticks_ms=clock.ticks_ms, board=None, guard=None):
        self.robot_id = robot_id
        if guard is None:
            guard = auth.from_config(executive.cfg) if executive is not None else auth.Guard()
        self.guard = guard
        self.session = auth.Session()
        self.store = store
        self.exe = executive
        self.ticks_ms = ticks_ms
        self.board = board
        self.config_hash = 0
        if executive is not None:
            self.config_hash = contract.config_hash(executive.cfg)
        self.reset_cause = protocol.NO_RESET_CAUSE
        if board is not None:
            cause = board.reset_cause()
            if cause is not None:
                self.reset_cause = cause & 0xFF

    def _hello(self, payload, session):
        P = protocol
        _version, host_nonce = P.decode_hello(payload)
        robot_nonce = self.guard.hello(session, host_nonce, self.robot_id)
        state, faults = self._state()
        age = None
        if self.exe is not None:
            age = self.exe.fix_age_ms(self.ticks_ms())
        battery = self.board.battery_mv() if self.board is not None else None
        body = P.encode_hello_reply(self.robot_id, self.store.armed_plan_id(), state, faults,
                                    config_hash=self.config_hash,
                                    fix_age_ms=P.NO_FIX_AGE if age is None else max(0, age),
                                    reset_cause=self.reset_cause,
                                    battery_mv=P.NO_BATTERY if battery is None else max(1, min(0xFFFF, battery)),
                                    auth_mode=self.guard.mode, auth_refusals=self.guard.failures,
                                    robot_nonce=robot_nonce)
        return body + self.guard.proof(session, body)

    def _state(self):
        if self.exe is not None:
            return self.exe.reported_state(), self.exe.faults.bits
        return (protocol.S_ARMED if self.store.has_plan() else protocol.S_IDLE), 0

    def _busy(self):
        return self.exe is not None and self.exe.busy()

    def handle(self, msg_id, payload, session=None):
        """-> (reply_id, reply_payload), or None for messages without a reply (FIX)."""
        P = protocol
        if session is None:
            session = self.session
        if msg_id == P.HELLO:
            return P.HELLO_REPLY, self._hello(payload, session)
        if msg_id == P.AUTH:
            try:
                inner, seq, body, mac = P.decode_auth(payload)
            except P.ProtocolError as e:
                return self._refuse(msg_id, P.E_PAYLOAD, str(e))
            if inner in (P.HELLO, P.AUTH):
                return self._refuse(inner, P.E_PAYLOAD, "AUTH cannot carry %s" % P.NAMES[inner])
            refusal = self.guard.check(session, inner, seq, body, mac)
            if refusal:
                return self._refuse(inner, refusal[0], refusal[1])
            msg_id, payload = inner, body
        elif msg_id not in P.UNAUTHENTICATED_OK and self.guard.mode != auth.MODE_OPEN:
            if self.guard.mode == auth.MODE_KEY:
                name = P.NAMES.get(msg_id, "0x%02x" % msg_id)
                why = "%s needs an authenticated session (this robot has a fleet key)" % name
            else:
                why = "no fleet key on this robot: set fleet_key in /config.json (or auth: open)"
            return self._refuse(msg_id, P.E_AUTH, why)
        return self._dispatch(msg_id, payload)

    def _refuse(self, msg_id, code, message):
        """An authentication refusal: counted, kept, and answered ERR."""
        self.guard.refused(self.ticks_ms(), msg_id, code, message)
        return protocol.ERR, protocol.encode_err(code, message)

    def _dispatch(self, msg_id, payload):
        try:
            return self._handle(msg_id, payload)
        except protocol.ProtocolError as e:
            return protocol.ERR, protocol.encode_err(protocol.E_PAYLOAD, str(e))
        except store_mod.StoreError as e:
            if msg_id == protocol.CHUNK:
                seq = protocol.decode_chunk(payload)[0]
                return protocol.NAK, protocol.encode_nak(seq, e.offset, e.code)
            return protocol.ERR, protocol.encode_err(e.code, str(e))
        except OSError as e:
            return protocol.ERR, protocol.encode_err(protocol.E_STORAGE, "storage: %s" % (e,))

    def _handle(self, msg_id, payload):
        P = protocol
        if msg_id == P.FIX:
            if self.exe is not None:
                x, y, th, age = P.decode_fix(payload)
                self.exe.on_fix(self.ticks_ms(), x, y, th, age)
            return None
        if msg_id == P.STOP:
            if self.exe is not None:
                self.exe.stop(self.ticks_ms())
            return P.OK, P.encode_ok("stopped")
        if msg_id == P.START:
            delay = P.decode_start(payload)
            if self.exe is None:
                return P.ERR, P.encode_err(P.E_STATE, "no executive")
            code = self.exe.start(self.ticks_ms(), delay)
            if code:
                return P.ERR, P.encode_err(code, self.exe.refusal or P.ERROR_NAMES.get(code, ""))
            return P.OK, P.encode_ok("starting in %d ms" % delay)
        if msg_id in (P.PAUSE, P.RESUME, P.ABORT):
            return self._run_command(msg_id)
        if msg_id == P.LOG_REQ:
            return self._log(payload)
        if msg_id in (P.BEGIN, P.CHUNK, P.COMMIT) and self._busy():
            if msg_id == P.CHUNK:
                seq = P.decode_chunk(payload)[0]
                return P.NAK, P.encode_nak(seq, 0, P.E_STATE)
            return P.ERR, P.encode_err(P.E_STATE, "running: send STOP before uploading")
        if msg_id == P.BEGIN:
            plan_id, size, sha = P.decode_begin(payload)
            return P.ACK, P.encode_ack(0, self.store.begin(plan_id, size, sha))
        if msg_id == P.CHUNK:
            seq, offset, crc, data = P.decode_chunk(payload)
            return P.ACK, P.encode_ack(seq, self.store.write_chunk(offset, data, crc))
        if msg_id == P.COMMIT:
            sha = P.decode_commit(payload)
            if self.exe is not None:
                self.exe.close_plan()
            try:
                plan_id = self.store.commit(sha)
            finally:
                if self.exe is not None:
                    self.exe.load_plan()
            return P.OK, P.encode_ok(plan_id)
        return P.ERR, P.encode_err(P.E_UNKNOWN_MSG, "message id 0x%02x" % msg_id)

    def _run_command(self, msg_id):
        """PAUSE, RESUME, ABORT -> the executive's pause / resume / abort."""
        P = protocol
        if self.exe is None:
            return P.ERR, P.encode_err(P.E_STATE, "no executive")
        now = self.ticks_ms()
        if msg_id == P.PAUSE:
            code, word = self.exe.pause(now), "paused"
        elif msg_id == P.RESUME:
            code, word = self.exe.resume(now), "resumed"
        else:
            code, word = self.exe.abort(now), "aborted"
        if code:
            return P.ERR, P.encode_err(code, self.exe.refusal or P.ERROR_NAMES.get(code, ""))
        return P.OK, P.encode_ok(word)

    def _log(self, payload):
        P = protocol
        offset, max_len = P.decode_log_req(payload)
        max_len = min(max_len, P.CHUNK_SIZE)
        path = self.exe.log_path() if self.exe is not None else None
        if path is None:
            return P.LOG_DATA, P.encode_log_data(offset, 0, b"")
        ram = self.exe.log_bytes()
        if ram is not None:  # a run in progress (or a log flash refused): served from RAM
            total = len(ram)
            data = bytes(ram[offset:offset + max_len]) if offset < total else b""
            return P.LOG_DATA, P.encode_log_data(offset, total, data)
        try:
            with open(path, "rb") as f:
                f.seek(0, 2)
                total = f.tell()
                f.seek(min(offset, total))
                data = f.read(max_len) if offset < total else b""
        except OSError:
            total = 0
            data = b""
        return P.LOG_DATA, P.encode_log_data(offset, total, data)


class PolledReader:
    """An asyncio-style reader over a blocking stream: `read(n)` returns the bytes there are.

    poller: an object with poll(timeout_ms) -> a non-empty list while a byte can be read
    (default: select.poll() registered on stream for POLLIN)."""

    def __init__(self, stream, poller=None, size=256, idle_ms=2):
        self.stream = stream
        if poller is None:
            import select
            poller = select.poll()
            poller.register(stream, select.POLLIN)
        self.poller = poller
        self._buf = bytearray(size)
        self.idle_ms = idle_ms

    def _drain(self, n):
        k = 0
        buf = self._buf
        while k < n and self.poller.poll(0):
            b = self.stream.read(1)
            if not b:
                break
            buf[k] = b[0]
            k += 1
        return k

    async def read(self, n):
        if n > len(self._buf):
            n = len(self._buf)
        while True:
            k = self._drain(n)
            if k:
                return bytes(self._buf[:k])
            if hasattr(asyncio, "sleep_ms"):
                await asyncio.sleep_ms(self.idle_ms)
            else:
                await asyncio.sleep(self.idle_ms / 1000)


async def serve(reader, writer, handler, idle_timeout_s=None):
    """Answer frames from reader on writer until the stream closes."""
    decoder = protocol.FrameDecoder()
    session = auth.Session()
    try:
        while True:
            if idle_timeout_s is None:
                data = await reader.read(512)
            else:
                data = await asyncio.wait_for(reader.read(512), idle_timeout_s)
            if not data:
                break
            for msg_id, payload in decoder.feed(data):
                reply = handler.handle(msg_id, payload, session)
                if reply is not None:
                    writer.write(protocol.encode_frame(reply[0], reply[1]))
                    await writer.drain()
    finally:
        try:
            writer.close()
        except Exception:
            pass
