import io
import struct

import pytest

from ergofw import log as L


def test_round_trip_and_partial_tail():
    buf = io.BytesIO()
    w = L.LogWriter(buf, 3, b"\x01" * 32, buffer_entries=4)
    w.event(0, L.EV_START)
    for k in range(10):
        w.pose(k * 100, 10.0 + k, 20.0, -1.25, L.MODE_TRACK)
    w.dimple(150, 11.5, 20.25, L.DIMPLE_REJOINING)
    w.event(900, L.EV_FAULT, 3, 1.0, 2.0)
    w.flush()
    data = buf.getvalue()
    assert len(data) == L.LOG_HEADER_SIZE + 13 * L.ENTRY_SIZE
    lg = L.decode_log(data + b"\x02\x00\x00")  # a power cut mid-entry
    assert (lg.robot_id, lg.version, lg.plan_sha256) == (3, L.LOG_VERSION, b"\x01" * 32)
    assert len(lg.poses) == 10 and lg.poses[3][:3] == (300, 13.0, 20.0)
    assert lg.poses[0][3] == pytest.approx(-1.25, abs=1e-4) and lg.poses[0][4] == L.MODE_TRACK
    # no plan clock given: the plan time is the run time
    assert lg.poses[3][5] == 300
    assert lg.dimples == [(150, 11.5, 20.25, L.DIMPLE_REJOINING, 150)]
    assert lg.events == [(0, L.EV_START, 0, 0.0, 0.0, 0), (900, L.EV_FAULT, 3, 1.0, 2.0, 900)]
    assert lg.trailing_bytes == 3


def test_entries_carry_the_plan_clock():
    """After a bump the plan clock lags the run time (held), then jumps (skip): both are logged."""
    buf = io.BytesIO()
    w = L.LogWriter(buf, 1)
    w.plan_ms = 0
    w.pose(0, 0.0, 0.0, 0.0, L.MODE_TRACK)
    w.plan_ms = 4000
    w.event(6500, L.EV_BUMP, 1234)
    w.pose(6500, 1.0, 2.0, 0.5, L.MODE_RECOVER)
    w.plan_ms = 9000
    w.event(9000, L.EV_SKIP, 50)
    w.dimple(9500, 3.0, 4.0)
    w.flush()
    lg = L.decode_log(buf.getvalue())
    assert [p[0] for p in lg.poses] == [0, 6500] and [p[5] for p in lg.poses] == [0, 4000]
    assert lg.events[0][5] == 4000 and lg.events[1][:3] == (9000, L.EV_SKIP, 50)
    assert lg.dimples == [(9500, 3.0, 4.0, 0, 9000)]


def test_version_1_logs_still_decode():
    """A log written by the version-1 firmware (16-byte entries, no plan clock) reads, plan_ms None."""
    head = struct.pack(L.LOG_HEADER_FMT, L.LOG_MAGIC, 1, L.LOG_HEADER_SIZE, L.ENTRY_SIZE_V1, 5, b"\x02" * 32)
    body = (struct.pack(L.ENTRY_FMT_V1, L.KIND_EVENT, L.EV_START, 0, 0, 1.0, 2.0)
            + struct.pack(L.ENTRY_FMT_V1, L.KIND_POSE, L.MODE_TRACK, 5000, 100, 1.5, 2.5)
            + struct.pack(L.ENTRY_FMT_V1, L.KIND_DIMPLE, 0, 0, 150, 1.75, 2.5))
    lg = L.decode_log(head + body + b"\x01")
    assert (lg.robot_id, lg.version) == (5, 1) and lg.trailing_bytes == 1
    assert lg.poses == [(100, 1.5, 2.5, 0.5, L.MODE_TRACK, None)]
    assert lg.dimples == [(150, 1.75, 2.5, 0, None)]
    assert lg.events == [(0, L.EV_START, 0, 1.0, 2.0, None)]


def test_layout_and_errors():
    assert struct.calcsize(L.LOG_HEADER_FMT) == L.LOG_HEADER_SIZE
    assert struct.calcsize(L.ENTRY_FMT) == L.ENTRY_SIZE
    assert struct.calcsize(L.ENTRY_FMT_V1) == L.ENTRY_SIZE_V1
    with pytest.raises(L.LogFormatError):
        L.decode_log(b"ERGP" + bytes(60))
    with pytest.raises(L.LogFormatError):
        L.decode_log(b"ERGL")
    future = struct.pack(L.LOG_HEADER_FMT, L.LOG_MAGIC, 4, L.LOG_HEADER_SIZE, L.ENTRY_SIZE, 1, bytes(32))
    with pytest.raises(L.LogFormatError, match="version 4"):
        L.decode_log(future)
    short = struct.pack(L.LOG_HEADER_FMT, L.LOG_MAGIC, 2, L.LOG_HEADER_SIZE, L.ENTRY_SIZE_V1, 1, bytes(32))
    with pytest.raises(L.LogFormatError, match="too small"):
        L.decode_log(short)


def test_fates_round_trip_and_version_2_logs_decode_without_them():
    buf = io.BytesIO()
    w = L.LogWriter(buf, 2, b"")
    w.plan_ms = 900
    w.dimple(1000, 1.5, 2.5, 0, 1025)
    w.fate(1000, 4, 1, 0.4321, 1.5, 2.5)
    w.fate(1200, 5, 3, 99.0, 7.0, 8.0)             # clipped at 32.767 mm
    w.flush()
    lg = L.decode_log(buf.getvalue())
    assert lg.dimples == [(1000, 1.5, 2.5, 0, 1025)]
    assert lg.fates == [(1000, 4, 1, 0.432, 1.5, 2.5), (1200, 5, 3, 32.767, 7.0, 8.0)]
    v2 = bytearray(buf.getvalue())
    struct.pack_into("<H", v2, 4, 2)                 # the same bytes as a version-2 log
    lg2 = L.decode_log(bytes(v2))
    assert lg2.version == 2 and lg2.fates == [] and lg2.unknown_entries == 2 and len(lg2.dimples) == 1
