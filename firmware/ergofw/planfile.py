"""The per-robot binary plan file: one layout that the host writer and the robot reader share.

Everything little-endian. Layout (offsets in bytes):

    header   HEADER_FMT, HEADER_SIZE (68) bytes; header_len says how many
    region   region_len bytes at header_len: the effective safe tool region
    records  record_count * record_len bytes at header_len + region_len

Header fields, in order (HEADER_FMT = "<4sHHHHIIIIII7fI"):
    magic b"ERGP", version (FORMAT_VERSION), header_len, record_len (RECORD_SIZE), robot_id,
    flags (0), record_count, step_ms (the plan's control step: each record's command is held this
    long), region_len, region_crc32, records_crc32, the robot model the plan was made for (7 float32,
    MODEL_FMT, in `ergofw.contract.MODEL_FIELDS` order: body_diameter_mm, wheel_base_mm,
    max_wheel_mm_s, max_accel_mm_s2, tool_offset_x_mm, tool_offset_y_mm, dimple_rate_hz),
    header_crc32 = crc32 of the header bytes before this field (the model included).

Version 1 (a 40-byte header without the model) is refused: a plan that does not say which robot
it was made for cannot be checked against the robot (recompile it).

Region section: REGION_HEAD_FMT "<HH" ring_count, reserved 0; then per ring RING_HEAD_FMT "<BBH"
kind (RING_EXTERIOR 0 | RING_HOLE 1), reserved 0, point_count; then point_count float32 (x_mm, y_mm)
pairs, the ring open (first point not repeated). Several exteriors are allowed (a MultiPolygon):
a point is inside the region iff it is inside some exterior ring and inside no hole ring.

Record (RECORD_FMT "<I5fB3x", 28 bytes): t_ms u32, x_mm, y_mm, heading_rad, speed_mm_s,
turn_rad_s float32 (robot centre pose; speed and turn rate are the command held from this record
to the next), flags u8 (bit 0 REC_TOOL_ON), 3 pad bytes.

Pure: struct and a crc32 only, so it runs under CPython and MicroPython alike.
"""
import struct
from array import array

try:
    from micropython import const
except ImportError:  # CPython
    def const(x):
        return x

try:
    from binascii import crc32 as _crc32
except ImportError:  # a port built without binascii.crc32
    _crc32 = None

MAGIC = b"ERGP"
FORMAT_VERSION = const(2)
HEADER_FMT = "<4sHHHHIIIIII7fI"
HEADER_SIZE = const(68)
HEADER_CRC_OFFSET = const(64)  # header_crc32 covers bytes [0, 64)
MODEL_OFFSET = const(36)
MODEL_FMT = "<7f"
MODEL_COUNT = const(7)
RECORD_FMT = "<I5fB3x"
RECORD_SIZE = const(28)
REGION_HEAD_FMT = "<HH"
RING_HEAD_FMT = "<BBH"
POINT_FMT = "<ff"

RING_EXTERIOR = const(0)
RING_HOLE = const(1)
REC_TOOL_ON = const(1)

# record tuple indices
R_T_MS = const(0)
R_X = const(1)
R_Y = const(2)
R_HEADING = const(3)
R_SPEED = const(4)
R_TURN = const(5)
R_FLAGS = const(6)

# PlanFormatError.code values
E_MAGIC = const(1)
E_VERSION = const(2)
E_HEADER_CRC = const(3)
E_REGION_CRC = const(4)
E_RECORDS_CRC = const(5)
E_TRUNCATED = const(6)
E_LAYOUT = const(7)
E_VALUE = const(8)


class PlanFormatError(ValueError):
    """A plan file that is not one this reader accepts; `code` is one of the E_* constants."""

    def __init__(self, code, message):
        super().__init__(message)
        self.code = code


_table = None


def _crc32_soft(data, crc=0):
    global _table
    if _table is None:
        _table = []
        for n in range(256):
            c = n
            for _ in range(8):
                c = (c >> 1) ^ 0xEDB88320 if c & 1 else c >> 1
            _table.append(c)
    crc = crc ^ 0xFFFFFFFF
    tab = _table
    for b in data:
        crc = tab[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def crc32(data, crc=0):
    """IEEE CRC-32 of data (as zlib.crc32), continuing from crc; an unsigned 32-bit int."""
    if _crc32 is not None:
        return _crc32(data, crc) & 0xFFFFFFFF
    return _crc32_soft(data, crc)


class Header:
    """The decoded header; attribute names are the field names of the module docstring."""

    def __init__(self, version, header_len, record_len, robot_id, flags, record_count, step_ms,
                 region_len, region_crc32, records_crc32, model, header_crc32):
        self.version = version
        self.header_len = header_len
        self.record_len = record_len
        self.robot_id = robot_id
        self.flags = flags
        self.record_count = record_count
        self.step_ms = step_ms
        self.region_len = region_len
        self.region_crc32 = region_crc32
        self.records_crc32 = records_crc32
        self.model = model
        self.header_crc32 = header_crc32

    @property
    def records_offset(self):
        return self.header_len + self.region_len

    @property
    def file_size(self):
        return self.header_len + self.region_len + self.record_count * self.record_len

    @property
    def duration_ms(self):
        return self.record_count * self.step_ms


def encode_region(rings):
    """Region section bytes from rings: a sequence of (kind, points), points [(x_mm, y_mm), ...]."""
    parts = [struct.pack(REGION_HEAD_FMT, len(rings), 0)]
    for ring in rings:
        kind, points = ring
        if kind != RING_EXTERIOR and kind != RING_HOLE:
            raise PlanFormatError(E_VALUE, "ring kind must be 0 (exterior) or 1 (hole), got %r" % (kind,))
        pts = [(float(p[0]), float(p[1])) for p in points]
        if len(pts) > 1 and pts[0] == pts[-1]:
            pts = pts[:-1]  # stored open
        if len(pts) < 3:
            raise PlanFormatError(E_VALUE, "a ring needs at least 3 distinct points, got %d" % len(pts))
        if len(pts) > 0xFFFF:
            raise PlanFormatError(E_VALUE, "a ring holds at most 65535 points, got %d" % len(pts))
        parts.append(struct.pack(RING_HEAD_FMT, kind, 0, len(pts)))
        for x, y in pts:
            parts.append(struct.pack(POINT_FMT, x, y))
    return b"".join(parts)


def decode_region(data):
    """Rings [(kind, [(x_mm, y_mm), ...]), ...] from region section bytes."""
    if len(data) < 4:
        raise PlanFormatError(E_TRUNCATED, "region section shorter than its 4-byte head")
    count = struct.unpack_from(REGION_HEAD_FMT, data, 0)[0]
    off = 4
    rings = []
    for _ in range(count):
        if off + 4 > len(data):
            raise PlanFormatError(E_LAYOUT, "region section ends inside ring %d's head" % len(rings))
        kind, _r, n = struct.unpack_from(RING_HEAD_FMT, data, off)
        off += 4
        if off + 8 * n > len(data):
            raise PlanFormatError(E_LAYOUT, "region section ends inside ring %d" % len(rings))
        pts = []
        for _i in range(n):
            pts.append(struct.unpack_from(POINT_FMT, data, off))
            off += 8
        rings.append((kind, pts))
    if off != len(data):
        raise PlanFormatError(E_LAYOUT, "region section has %d bytes after its last ring" % (len(data) - off))
    return rings


def encode_record(rec):
    """28 bytes of one record tuple (t_ms, x_mm, y_mm, heading_rad, speed_mm_s, turn_rad_s, flags)."""
    return struct.pack(RECORD_FMT, int(rec[0]), rec[1], rec[2], rec[3], rec[4], rec[5], int(rec[6]) & 0xFF)


def _check_model(model):
    if len(model) != MODEL_COUNT:
        raise PlanFormatError(E_VALUE, "a robot model has %d values, got %d" % (MODEL_COUNT, len(model)))
    for v in model:
        if v != v or abs(v) == float("inf"):
            raise PlanFormatError(E_VALUE, "robot model values must be finite, got %r" % (v,))


def encode_header(robot_id, step_ms, record_count, region_len, region_crc, records_crc, model, flags=0):
    """The HEADER_SIZE header bytes, header_crc32 included; model: MODEL_COUNT floats."""
    _check_model(model)
    fields = (MAGIC, FORMAT_VERSION, HEADER_SIZE, RECORD_SIZE, robot_id, flags, record_count, step_ms,
              region_len, region_crc, records_crc) + tuple(float(v) for v in model) + (0,)
    head = struct.pack(HEADER_FMT, *fields)
    hcrc = crc32(head[:HEADER_CRC_OFFSET])
    return head[:HEADER_CRC_OFFSET] + struct.pack("<I", hcrc)


def encode(robot_id, step_ms, region_rings, records, model, flags=0):
    """The whole plan file as bytes.

    robot_id: 0..65535; step_ms: the nominal record step; region_rings: [(kind, points), ...];
    model: the robot model (MODEL_COUNT floats, `ergofw.contract.MODEL_FIELDS` order);
    records: tuples (t_ms, x_mm, y_mm, heading_rad, speed_mm_s, turn_rad_s, flags) with t_ms
    non-decreasing (flags may be a bool meaning tool on).
    """
    if not 0 <= robot_id <= 0xFFFF:
        raise PlanFormatError(E_VALUE, "robot_id must be in 0..65535, got %r" % (robot_id,))
    if not 0 < step_ms <= 0xFFFFFFFF:
        raise PlanFormatError(E_VALUE, "step_ms must be a positive integer, got %r" % (step_ms,))
    region = encode_region(region_rings)
    parts = []
    last_t = -1
    for rec in records:
        t = int(rec[0])
        if t < last_t or t < 0 or t > 0xFFFFFFFF:
            raise PlanFormatError(E_VALUE, "record %d: t_ms %d is negative or before %d" % (len(parts), t, last_t))
        last_t = t
        parts.append(encode_record(rec))
    body = b"".join(parts)
    head = encode_header(robot_id, int(step_ms), len(parts), len(region), crc32(region), crc32(body), model,
                         flags)
    return head + region + body


def decode_header(data):
    """Header from the first HEADER_SIZE bytes; checks magic, version, header CRC and record size."""
    if len(data) < 6:
        raise PlanFormatError(E_TRUNCATED, "plan header needs %d bytes, got %d" % (HEADER_SIZE, len(data)))
    magic, version = struct.unpack_from("<4sH", data, 0)
    if magic != MAGIC:
        raise PlanFormatError(E_MAGIC, "not a plan file: magic %r, expected %r" % (magic, MAGIC))
    if version != FORMAT_VERSION:
        extra = " (format 1 has no robot model: recompile the plan)" if version == 1 else ""
        raise PlanFormatError(E_VERSION, "plan format version %d, this firmware reads %d%s"
                              % (version, FORMAT_VERSION, extra))
    if len(data) < HEADER_SIZE:
        raise PlanFormatError(E_TRUNCATED, "plan header needs %d bytes, got %d" % (HEADER_SIZE, len(data)))
    f = struct.unpack_from(HEADER_FMT, data, 0)
    if crc32(data[:HEADER_CRC_OFFSET]) != f[18]:
        raise PlanFormatError(E_HEADER_CRC, "plan header CRC mismatch")
    h = Header(f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8], f[9], f[10], tuple(f[11:18]), f[18])
    if h.header_len < HEADER_SIZE or h.record_len < RECORD_SIZE:
        raise PlanFormatError(E_LAYOUT, "header_len %d / record_len %d below %d / %d"
                              % (h.header_len, h.record_len, HEADER_SIZE, RECORD_SIZE))
    return h


def _read_exact(stream, n):
    data = stream.read(n)
    if data is None or len(data) != n:
        raise PlanFormatError(E_TRUNCATED, "file ends early: wanted %d bytes, got %d" % (n, 0 if data is None else len(data)))
    return data


class PlanReader:
    """Reads a plan from a seekable binary stream.

    Validates the header (and its CRC) and the region (and its CRC) on opening. Records are read
    from the stream on demand (`record(i)` seeks) until `load()` reads them all into RAM (and
    checks their CRC): from then on the stream is not touched, so a run reads no flash. The last
    record decoded is cached (the control step asks for the same one ~10 times in a row).
    """

    def __init__(self, stream, robot_id=None):
        self.stream = stream
        stream.seek(0)
        head = _read_exact(stream, HEADER_SIZE)
        self.header = decode_header(head)
        h = self.header
        if robot_id is not None and h.robot_id != robot_id:
            raise PlanFormatError(E_VALUE, "plan is for robot %d, this is robot %d" % (h.robot_id, robot_id))
        stream.seek(h.header_len)
        region = _read_exact(stream, h.region_len)
        if crc32(region) != h.region_crc32:
            raise PlanFormatError(E_REGION_CRC, "plan region CRC mismatch")
        self.rings = decode_region(region)
        self._offset = h.records_offset
        self._buf = bytearray(h.record_len)
        self._cached = -1
        self._cached_rec = None
        self._cache_i = [-1, -1, -1, -1]   # a few more records decoded lately (the control step reads
        self._cache_r = [None, None, None, None]  # 2-4 neighbours per step: no re-decoding)
        self._cache_k = 0
        self._last = 0
        self.records = None  # all records' bytes once loaded
        self._t = None       # their t_ms, as array("i")

    def load(self):
        """Read every record into RAM and check the records CRC (PlanFormatError if it fails)."""
        h = self.header
        size = h.record_count * h.record_len
        buf = bytearray(size)
        self.stream.seek(self._offset)
        got = self.stream.readinto(buf) if size else 0
        if got != size:
            raise PlanFormatError(E_TRUNCATED, "file ends inside the records: %d of %d bytes" % (got or 0, size))
        if crc32(buf) != h.records_crc32:
            raise PlanFormatError(E_RECORDS_CRC, "plan records CRC mismatch")
        t = array("i", range(h.record_count))
        for i in range(h.record_count):
            t[i] = struct.unpack_from("<I", buf, i * h.record_len)[0]
        self.records = buf
        self._t = t
        self._cached = -1
        self._cache_i = [-1, -1, -1, -1]

    def loaded(self):
        return self.records is not None

    def __len__(self):
        return self.header.record_count

    @property
    def robot_id(self):
        return self.header.robot_id

    @property
    def step_ms(self):
        return self.header.step_ms

    @property
    def model(self):
        """The robot model the plan was made for (float32 values, contract.MODEL_FIELDS order)."""
        return self.header.model

    def record(self, i):
        """Record i as a tuple (t_ms, x_mm, y_mm, heading_rad, speed_mm_s, turn_rad_s, flags)."""
        if i == self._cached:
            return self._cached_rec
        ci = self._cache_i
        for k in range(4):
            if ci[k] == i:
                rec = self._cache_r[k]
                self._cached = i
                self._cached_rec = rec
                return rec
        if not 0 <= i < self.header.record_count:
            raise IndexError("record %d of %d" % (i, self.header.record_count))
        if self.records is not None:
            rec = struct.unpack_from(RECORD_FMT, self.records, i * self.header.record_len)
        else:
            self.stream.seek(self._offset + i * self.header.record_len)
            n = self.stream.readinto(self._buf)
            if n != len(self._buf):
                raise PlanFormatError(E_TRUNCATED, "file ends inside record %d" % i)
            rec = struct.unpack_from(RECORD_FMT, self._buf, 0)
        self._cached = i
        self._cached_rec = rec
        k = self._cache_k
        ci[k] = i
        self._cache_r[k] = rec
        self._cache_k = (k + 1) & 3
        return rec

    def t_ms(self, i):
        """t_ms of record i (no allocation once loaded)."""
        if self._t is not None:
            return self._t[i]
        return self.record(i)[R_T_MS]

    def __iter__(self):
        for i in range(self.header.record_count):
            yield self.record(i)

    def end_ms(self):
        """Plan time of the last record plus one step: when the plan is over."""
        n = self.header.record_count
        if n == 0:
            return 0
        return self.record(n - 1)[R_T_MS] + self.header.step_ms

    def index_at(self, t_ms):
        """Index of the last record with record.t_ms <= t_ms (0 before the first).

        Scans forward from the previous answer (the usual case: time goes forward), else
        bisects, so a call costs a read or two.
        """
        n = self.header.record_count
        if n == 0:
            raise IndexError("plan has no records")
        i = self._last
        if self.t_ms(i) <= t_ms:
            steps = 0
            while i + 1 < n and self.t_ms(i + 1) <= t_ms:
                i += 1
                steps += 1
                if steps > 8:
                    i = self._bisect(i, n, t_ms)
                    break
        else:
            i = self._bisect(0, i, t_ms)
        self._last = i
        return i

    def _bisect(self, lo, hi, t_ms):
        # last index in [lo, hi) with t <= t_ms, or lo
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if self.t_ms(mid) <= t_ms:
                lo = mid
            else:
                hi = mid
        return lo


def verify_stream(stream):
    """True iff the stream holds a complete plan whose header, region and records CRCs all match."""
    try:
        stream.seek(0)
        h = decode_header(_read_exact(stream, HEADER_SIZE))
        stream.seek(h.header_len)
        if crc32(_read_exact(stream, h.region_len)) != h.region_crc32:
            return False
        remaining = h.record_count * h.record_len
        crc = 0
        buf = bytearray(512)
        mv = memoryview(buf)
        while remaining > 0:
            n = stream.readinto(mv[:min(remaining, 512)])
            if not n:
                return False
            crc = crc32(mv[:n], crc)
            remaining -= n
        if crc != h.records_crc32:
            return False
        return not stream.read(1)  # nothing after the records
    except PlanFormatError:
        return False
