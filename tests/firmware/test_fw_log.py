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
    assert (lg.robot_id, lg.version, lg.plan_sha256) == (3, 1, b"\x01" * 32)
    assert len(lg.poses) == 10 and lg.poses[3][:3] == (300, 13.0, 20.0)
    assert lg.poses[0][3] == pytest.approx(-1.25, abs=1e-4) and lg.poses[0][4] == L.MODE_TRACK
    assert lg.dimples == [(150, 11.5, 20.25, L.DIMPLE_REJOINING)]
    assert lg.events == [(0, L.EV_START, 0, 0.0, 0.0), (900, L.EV_FAULT, 3, 1.0, 2.0)]
    assert lg.trailing_bytes == 3


def test_layout_and_errors():
    assert struct.calcsize(L.LOG_HEADER_FMT) == L.LOG_HEADER_SIZE
    assert struct.calcsize(L.ENTRY_FMT) == L.ENTRY_SIZE
    with pytest.raises(L.LogFormatError):
        L.decode_log(b"ERGP" + bytes(60))
    with pytest.raises(L.LogFormatError):
        L.decode_log(b"ERGL")
