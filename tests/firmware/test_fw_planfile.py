import io
import struct
import zlib

import pytest

from ergofw import planfile as pf

RINGS = [(pf.RING_EXTERIOR, [(0, 0), (100, 0), (100, 80), (0, 80), (0, 0)]),
         (pf.RING_HOLE, [(40, 30), (60, 30), (60, 50), (40, 50)]),
         (pf.RING_EXTERIOR, [(200, 0), (250, 0), (225, 40)])]


MODEL = (75.0, 29.6, 75.0, 200.0, 1.5, -2.0, 3.9)


def records(n=50, step=200):
    return [(i * step, 1.5 * i, 80 - i, 0.01 * i, 30.0 + i, -0.2 + 0.01 * i, i % 2) for i in range(n)]


def test_layout_constants():
    assert struct.calcsize(pf.HEADER_FMT) == pf.HEADER_SIZE == 68
    assert struct.calcsize(pf.RECORD_FMT) == pf.RECORD_SIZE == 28
    assert pf.HEADER_CRC_OFFSET == pf.HEADER_SIZE - 4


def test_crc32_matches_zlib_both_ways():
    data = bytes(range(256)) * 3
    assert pf.crc32(data) == zlib.crc32(data)
    assert pf._crc32_soft(data) == zlib.crc32(data)
    assert pf._crc32_soft(data[100:], pf._crc32_soft(data[:100])) == zlib.crc32(data)


def test_round_trip():
    recs = records()
    data = pf.encode(7, 200, RINGS, recs, MODEL)
    h = pf.decode_header(data)
    assert (h.version, h.robot_id, h.record_count, h.step_ms, h.header_len, h.record_len) == (2, 7, 50, 200, 68, 28)
    assert len(data) == h.file_size
    r = pf.PlanReader(io.BytesIO(data), robot_id=7)
    assert len(r) == 50
    assert [k for k, _ in r.rings] == [0, 1, 0]
    assert r.rings[0][1] == [(0, 0), (100, 0), (100, 80), (0, 80)]  # stored open
    for got, want in zip(r, recs):
        assert got[0] == want[0] and got[6] == want[6]
        for a, b in zip(got[1:6], want[1:6]):
            assert a == pytest.approx(b, rel=1e-6)
    assert r.record(49)[0] == 49 * 200
    assert r.end_ms() == 50 * 200
    assert pf.verify_stream(io.BytesIO(data))


def test_index_at_forward_and_backward():
    r = pf.PlanReader(io.BytesIO(pf.encode(1, 200, RINGS, records(200), MODEL)))
    for t, want in [(0, 0), (199, 0), (200, 1), (5000, 25), (5001, 25), (39999, 199), (10 ** 7, 199), (300, 1), (-5, 0)]:
        assert r.index_at(t) == want, t


@pytest.mark.parametrize("where", ["header", "region", "records"])
def test_flipped_byte_is_detected(where):
    data = bytearray(pf.encode(3, 200, RINGS, records(), MODEL))
    h = pf.decode_header(bytes(data))
    pos = {"header": 20, "region": h.header_len + 9, "records": h.records_offset + 28 * 10 + 6}[where]
    data[pos] ^= 0x10
    assert not pf.verify_stream(io.BytesIO(bytes(data)))
    if where != "records":
        with pytest.raises(pf.PlanFormatError) as e:
            pf.PlanReader(io.BytesIO(bytes(data)))
        assert e.value.code == {"header": pf.E_HEADER_CRC, "region": pf.E_REGION_CRC}[where]


def test_truncated_and_extended_files_fail_verify():
    data = pf.encode(3, 200, RINGS, records(), MODEL)
    assert not pf.verify_stream(io.BytesIO(data[:-1]))
    assert not pf.verify_stream(io.BytesIO(data[:30]))
    assert not pf.verify_stream(io.BytesIO(data + b"\0"))


def test_unknown_version_and_magic_and_robot():
    data = bytearray(pf.encode(3, 200, RINGS, records(3), MODEL))
    with pytest.raises(pf.PlanFormatError) as e:
        pf.PlanReader(io.BytesIO(bytes(data)), robot_id=4)
    assert "robot 3" in str(e.value)
    v3 = bytearray(data)
    struct.pack_into("<H", v3, 4, 3)
    struct.pack_into("<I", v3, 64, zlib.crc32(bytes(v3[:64])))
    with pytest.raises(pf.PlanFormatError) as e:
        pf.decode_header(bytes(v3))
    assert e.value.code == pf.E_VERSION
    with pytest.raises(pf.PlanFormatError) as e:
        pf.decode_header(b"XXXX" + bytes(data[4:]))
    assert e.value.code == pf.E_MAGIC


def test_encode_validates():
    with pytest.raises(pf.PlanFormatError):
        pf.encode(1, 200, [(pf.RING_EXTERIOR, [(0, 0), (1, 1)])], [], MODEL)
    with pytest.raises(pf.PlanFormatError):
        pf.encode(1, 200, RINGS, [(200, 0, 0, 0, 0, 0, 0), (0, 0, 0, 0, 0, 0, 0)], MODEL)
    with pytest.raises(pf.PlanFormatError):
        pf.encode(1, 200, [(5, [(0, 0), (1, 0), (0, 1)])], [], MODEL)


def test_reader_reads_records_lazily():
    class CountingIO(io.BytesIO):
        biggest = 0

        def read(self, n=-1):
            CountingIO.biggest = max(CountingIO.biggest, n if n >= 0 else 10 ** 9)
            return super().read(n)

    data = pf.encode(1, 200, RINGS, records(2000), MODEL)
    r = pf.PlanReader(CountingIO(data))
    assert sum(1 for _ in r) == 2000
    assert CountingIO.biggest < 1000  # header and region reads only; records go through readinto


def test_the_header_carries_the_robot_model_as_float32_under_its_crc():
    data = pf.encode(7, 200, RINGS, records(), MODEL)
    want = struct.unpack("<7f", struct.pack("<7f", *MODEL))  # the float32 values
    assert pf.decode_header(data).model == want
    assert struct.unpack_from("<7f", data, 36) == want  # at bytes 36..63, as documented
    assert pf.PlanReader(io.BytesIO(data)).model == want
    for pos in (36, 40, 63):  # any model byte changed: the header CRC fails
        bad = bytearray(data)
        bad[pos] ^= 0x01
        with pytest.raises(pf.PlanFormatError) as e:
            pf.decode_header(bytes(bad))
        assert e.value.code == pf.E_HEADER_CRC
    with pytest.raises(pf.PlanFormatError):
        pf.encode(7, 200, RINGS, records(), MODEL[:6])
    with pytest.raises(pf.PlanFormatError):
        pf.encode(7, 200, RINGS, records(), MODEL[:6] + (float("nan"),))


def test_a_version_1_file_is_refused_with_a_clear_message():
    """A format-1 file as the old writer made it: 40-byte header, no model."""
    region = pf.encode_region(RINGS)
    body = b"".join(pf.encode_record(r) for r in records(5))
    head = struct.pack("<4sHHHHIIIIII", b"ERGP", 1, 40, 28, 3, 0, 5, 200, len(region), zlib.crc32(region),
                       zlib.crc32(body))
    v1 = head + struct.pack("<I", zlib.crc32(head)) + region + body
    with pytest.raises(pf.PlanFormatError) as e:
        pf.PlanReader(io.BytesIO(v1))
    assert e.value.code == pf.E_VERSION
    assert "version 1" in str(e.value) and "reads 2" in str(e.value) and "recompile" in str(e.value)
    assert not pf.verify_stream(io.BytesIO(v1))
