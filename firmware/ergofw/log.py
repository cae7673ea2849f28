"""The as-built log: what the robot did, compact; its writers and its decoder.

The robot logs a run into a RAM buffer (`RamLog`) and writes it to flash only while halted (a
fault, STOP, DONE): on the ESP32-S3 a flash write stalls the cache, both cores and the bump
interrupt. `LogWriter` streams to a file through a small buffer (host tools).

Little-endian. A header (LOG_HEADER_FMT "<4sHHHH32s", 44 bytes): magic b"ERGL", version
(LOG_VERSION), header_len, entry_len (20), robot_id, sha256 of the plan that was run (zeros if
unknown). Then entries (ENTRY_FMT "<BBhIIff", 20 bytes each): kind u8, flags u8, aux i16, t_ms
u32 (ms since START's delay ended), plan_ms u32 (the plan clock then: the plan time the robot
was following, which lags the run time after a bump or a fault), a, b float32:

    KIND_POSE    flags = run mode (MODE_*), aux = heading * 10000 (rad), a, b = x_mm, y_mm
                 (estimated robot centre)
    KIND_DIMPLE  flags = DIMPLE_* bits, aux = 0, a, b = estimated tool point x_mm, y_mm
    KIND_EVENT   flags = EV_* code, aux = argument (fault bits, ...), a, b = robot x_mm, y_mm
    KIND_FATE    (version 3) what became of one planned dimple: flags = FATE_* (dimpler.FATE_PLACED,
                 FATE_MADE_UP, or MISS_* with the reason it was missed), aux = placement error
                 (placed: estimated tool point to the planned point) or closest approach (missed) in
                 micrometres (clipped at 32767), the plan_ms field holds the dimple's index n (its
                 planned instant is n / rate_hz), a, b = where it was placed (estimated), or the
                 planned point if it was missed. A position-synchronized KIND_DIMPLE carries the
                 planned instant of the dimple it placed as its plan_ms.

Version 1 logs (ENTRY_FMT_V1 "<BBhIff", 16 bytes: no plan_ms) still decode; their entries carry
plan_ms None; version 2 logs (no KIND_FATE) decode with no fates. A power cut can leave a partial last entry: the decoder ignores it and reports it.
"""
import struct

try:
    from micropython import const
except ImportError:  # CPython
    def const(x):
        return x

LOG_MAGIC = b"ERGL"
LOG_VERSION = const(3)
LOG_HEADER_FMT = "<4sHHHH32s"
LOG_HEADER_SIZE = const(44)
ENTRY_FMT = "<BBhIIff"
ENTRY_SIZE = const(20)
ENTRY_FMT_V1 = "<BBhIff"   # version 1: no plan clock
ENTRY_SIZE_V1 = const(16)
HEADING_SCALE = 10000.0

KIND_POSE = const(1)
KIND_DIMPLE = const(2)
KIND_EVENT = const(3)
KIND_FATE = const(4)

# KIND_POSE flags: the executive's mode
MODE_IDLE = const(0)
MODE_TRACK = const(1)
MODE_REJOIN = const(2)
MODE_RECOVER = const(3)
MODE_FAULT = const(4)
MODE_DONE = const(5)

# KIND_DIMPLE flags
DIMPLE_REJOINING = const(1)  # fired while rejoining after a recovery or a fault

# KIND_EVENT codes
EV_START = const(1)
EV_STOP = const(2)
EV_DONE = const(3)
EV_BUMP = const(4)       # aux = heading drawn, * 10000
EV_FAULT = const(5)      # aux = fault bits now set
EV_FAULT_CLEAR = const(6)
EV_RECOVERED = const(7)
EV_SKIP = const(8)       # rejoining ahead of where it left the plan: aux = plan time skipped / 100 ms
EV_SHIFT = const(9)      # the plan's schedule delayed after a bump: aux = delay / 100 ms (time away + random)
EV_PAUSE = const(10)     # PAUSE: wheels and tool off, the plan clock held
EV_RESUME = const(11)    # RESUME: aux = time paused / 100 ms (at most 32767); the run time skips it
EV_ABORT = const(12)     # ABORT: the run ends before its plan


class LogWriter:
    """Appends entries to a binary stream through a fixed RAM buffer (no allocation per entry).

    Each entry is stamped with the plan clock `plan_ms` (set by the executive every control step;
    None: the run time, i.e. a run that never left its schedule)."""

    def __init__(self, stream, robot_id, plan_sha256=b"", buffer_entries=32):
        self.stream = stream
        self._buf = bytearray(ENTRY_SIZE * buffer_entries)
        self._cap = buffer_entries
        self._n = 0
        self.entries = 0
        self.plan_ms = None
        sha = bytes(plan_sha256)[:32]
        sha = sha + b"\x00" * (32 - len(sha))
        stream.write(struct.pack(LOG_HEADER_FMT, LOG_MAGIC, LOG_VERSION, LOG_HEADER_SIZE, ENTRY_SIZE,
                                 robot_id, sha))

    def _put(self, kind, flags, aux, t_ms, a, b, plan=None):
        if aux > 32767:
            aux = 32767
        elif aux < -32768:
            aux = -32768
        p = plan if plan is not None else (t_ms if self.plan_ms is None else self.plan_ms)
        if p < 0:
            p = 0
        struct.pack_into(ENTRY_FMT, self._buf, self._n * ENTRY_SIZE, kind, flags & 0xFF, aux,
                         t_ms & 0xFFFFFFFF, int(p) & 0xFFFFFFFF, a, b)
        self._n += 1
        self.entries += 1
        if self._n >= self._cap:
            self.flush()

    def pose(self, t_ms, x_mm, y_mm, heading_rad, mode):
        self._put(KIND_POSE, mode, int(heading_rad * HEADING_SCALE), t_ms, x_mm, y_mm)

    def dimple(self, t_ms, x_mm, y_mm, flags=0, plan_ms=None):
        """plan_ms: the planned instant of the dimple placed (position-synchronized), else the plan clock."""
        self._put(KIND_DIMPLE, flags, 0, t_ms, x_mm, y_mm, plan_ms)

    def fate(self, t_ms, index, fate, err_mm, x_mm, y_mm):
        """Planned dimple `index`: placed (fate FATE_PLACED / FATE_MADE_UP) with error err_mm at
        (x_mm, y_mm), or missed (a MISS_* reason) with its closest approach err_mm, at its point."""
        um = err_mm * 1000.0
        self._put(KIND_FATE, fate, int(um) if um < 32767.0 else 32767, t_ms, x_mm, y_mm, index)

    def event(self, t_ms, code, arg=0, x_mm=0.0, y_mm=0.0):
        self._put(KIND_EVENT, code, arg, t_ms, x_mm, y_mm)

    def flush(self):
        if self._n:
            self.stream.write(memoryview(self._buf)[:self._n * ENTRY_SIZE])
            self._n = 0
        if hasattr(self.stream, "flush"):
            self.stream.flush()

    def close(self):
        self.flush()
        self.stream.close()


class RamLog:
    """The run's log in one preallocated RAM buffer, written to flash only when asked (`save`).

    Same entry API as LogWriter. The buffer holds the header and `capacity` entries; entries
    beyond it are dropped and counted (`dropped`). `save(stream)` writes what was not yet
    written (the header first), so a run can be saved in parts while the robot is halted."""

    def __init__(self, capacity):
        self.capacity = capacity
        self._buf = bytearray(LOG_HEADER_SIZE + ENTRY_SIZE * capacity)
        self.reset(0, b"")

    def reset(self, robot_id, plan_sha256=b""):
        """Start a new log (the buffer is reused)."""
        sha = bytes(plan_sha256)[:32]
        sha = sha + b"\x00" * (32 - len(sha))
        struct.pack_into(LOG_HEADER_FMT, self._buf, 0, LOG_MAGIC, LOG_VERSION, LOG_HEADER_SIZE,
                         ENTRY_SIZE, robot_id, sha)
        self._end = LOG_HEADER_SIZE
        self._saved = 0
        self.entries = 0
        self.dropped = 0
        self.plan_ms = None

    def _put(self, kind, flags, aux, t_ms, a, b, plan=None):
        if self._end + ENTRY_SIZE > len(self._buf):
            self.dropped += 1
            return
        if aux > 32767:
            aux = 32767
        elif aux < -32768:
            aux = -32768
        p = plan if plan is not None else (t_ms if self.plan_ms is None else self.plan_ms)
        if p < 0:
            p = 0
        struct.pack_into(ENTRY_FMT, self._buf, self._end, kind, flags & 0xFF, aux,
                         t_ms & 0xFFFFFFFF, int(p) & 0xFFFFFFFF, a, b)
        self._end += ENTRY_SIZE
        self.entries += 1

    def pose(self, t_ms, x_mm, y_mm, heading_rad, mode):
        self._put(KIND_POSE, mode, int(heading_rad * HEADING_SCALE), t_ms, x_mm, y_mm)

    def dimple(self, t_ms, x_mm, y_mm, flags=0, plan_ms=None):
        """plan_ms: the planned instant of the dimple placed (position-synchronized), else the plan clock."""
        self._put(KIND_DIMPLE, flags, 0, t_ms, x_mm, y_mm, plan_ms)

    def fate(self, t_ms, index, fate, err_mm, x_mm, y_mm):
        """As LogWriter.fate."""
        um = err_mm * 1000.0
        self._put(KIND_FATE, fate, int(um) if um < 32767.0 else 32767, t_ms, x_mm, y_mm, index)

    def event(self, t_ms, code, arg=0, x_mm=0.0, y_mm=0.0):
        self._put(KIND_EVENT, code, arg, t_ms, x_mm, y_mm)

    def saved(self):
        """Bytes already written by save (0: the log file has not been started)."""
        return self._saved

    def unsaved(self):
        return self._end - self._saved

    def data(self):
        """The log bytes so far (a memoryview: no copy)."""
        return memoryview(self._buf)[:self._end]

    def save(self, stream):
        """Write the bytes not yet written to stream; on an error they stay unsaved."""
        if self._end > self._saved:
            stream.write(memoryview(self._buf)[self._saved:self._end])
            self._saved = self._end


class LogFormatError(ValueError):
    pass


class AsBuiltLog:
    """A decoded log: lists of tuples, in file order.

    poses   (t_ms, x_mm, y_mm, heading_rad, mode, plan_ms)
    dimples (t_ms, x_mm, y_mm, flags, plan_ms)
    events  (t_ms, code, arg, x_mm, y_mm, plan_ms)
    fates   (t_ms, index, fate, error_mm, x_mm, y_mm)   version 3: every planned dimple's fate

t_ms is the run time, plan_ms the plan clock (None in a version 1 log, which has none).
    """

    def __init__(self, robot_id, version, plan_sha256):
        self.robot_id = robot_id
        self.version = version
        self.plan_sha256 = plan_sha256
        self.poses = []
        self.dimples = []
        self.events = []
        self.fates = []
        self.trailing_bytes = 0   # a partial last entry (power cut while writing)
        self.unknown_entries = 0  # entries of a kind this decoder does not know (skipped)


def decode_log(data):
    """AsBuiltLog from the bytes of a log file; raises LogFormatError if it is not one."""
    if len(data) < LOG_HEADER_SIZE:
        raise LogFormatError("log shorter than its %d-byte header" % LOG_HEADER_SIZE)
    magic, version, header_len, entry_len, robot_id, sha = struct.unpack_from(LOG_HEADER_FMT, data, 0)
    if magic != LOG_MAGIC:
        raise LogFormatError("not an ergoplan log: magic %r, expected %r" % (magic, LOG_MAGIC))
    if version == LOG_VERSION or version == 2:
        min_entry = ENTRY_SIZE
    elif version == 1:
        min_entry = ENTRY_SIZE_V1
    else:
        raise LogFormatError("log version %d, this decoder reads 1 to %d" % (version, LOG_VERSION))
    if header_len < LOG_HEADER_SIZE or entry_len < min_entry:
        raise LogFormatError("log header_len %d / entry_len %d too small" % (header_len, entry_len))
    out = AsBuiltLog(robot_id, version, bytes(sha))
    off = header_len
    n = len(data)
    while off + entry_len <= n:
        if version == 1:
            kind, flags, aux, t_ms, a, b = struct.unpack_from(ENTRY_FMT_V1, data, off)
            plan_ms = None
        else:
            kind, flags, aux, t_ms, plan_ms, a, b = struct.unpack_from(ENTRY_FMT, data, off)
        if kind == KIND_POSE:
            out.poses.append((t_ms, a, b, aux / HEADING_SCALE, flags, plan_ms))
        elif kind == KIND_DIMPLE:
            out.dimples.append((t_ms, a, b, flags, plan_ms))
        elif kind == KIND_EVENT:
            out.events.append((t_ms, flags, aux, a, b, plan_ms))
        elif kind == KIND_FATE and version >= 3:
            out.fates.append((t_ms, plan_ms, flags, aux / 1000.0, a, b))
        else:
            out.unknown_entries += 1
        off += entry_len
    out.trailing_bytes = n - off
    return out


def read_log(path):
    """decode_log of the file at path."""
    with open(path, "rb") as f:
        return decode_log(f.read())
