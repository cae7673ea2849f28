import hashlib
import os

import pytest

from ergofw import planfile as pf
from ergofw import protocol as P
from ergofw.store import PlanStore, StoreError

import fwsim


def plan(robot_id=1, n=40, speed=30.0):
    return fwsim.plan_bytes(fwsim.line_records(n, 200, speed), robot_id=robot_id)


def upload(store, data, plan_id, chunk=100, sha=None):
    sha = sha or hashlib.sha256(data).digest()
    off = store.begin(plan_id, len(data), sha)
    while off < len(data):
        piece = data[off:off + chunk]
        off = store.write_chunk(off, piece, pf.crc32(piece))
    return store.commit(sha)


def armed_bytes(store):
    with open(store.path("plan.bin"), "rb") as f:
        return f.read()


def test_upload_arms_and_reads(tmp_path):
    s = PlanStore(str(tmp_path / "plans"), 1)
    assert s.armed_plan_id() == "" and not s.has_plan()
    data = plan()
    assert upload(s, data, "p1") == "p1"
    assert s.armed_plan_id() == "p1" and armed_bytes(s) == data
    assert s.armed_sha256() == hashlib.sha256(data).digest()
    r = s.open_armed()
    assert len(r) == 40
    r.stream.close()
    assert sorted(os.listdir(tmp_path / "plans")) == ["plan.bin", "plan.id"]


def test_truncated_upload_keeps_old_plan(tmp_path):
    s = PlanStore(str(tmp_path), 1)
    old = plan()
    upload(s, old, "old")
    new = plan(n=60)
    sha = hashlib.sha256(new).digest()
    s.begin("new", len(new), sha)
    s.write_chunk(0, new[:500], pf.crc32(new[:500]))
    with pytest.raises(StoreError) as e:
        s.commit(sha)
    assert e.value.code == P.E_SIZE
    assert s.armed_plan_id() == "old" and armed_bytes(s) == old
    assert not os.path.exists(s.path("upload.tmp"))


def test_corrupt_upload_keeps_old_plan(tmp_path):
    s = PlanStore(str(tmp_path), 1)
    old = plan()
    upload(s, old, "old")
    new = bytearray(plan(n=60))
    good_sha = hashlib.sha256(bytes(new)).digest()
    new[300] ^= 0xFF
    # the host's hash of the good file: the robot's hash check refuses
    with pytest.raises(StoreError) as e:
        upload(s, bytes(new), "new", sha=good_sha)
    assert e.value.code == P.E_SHA256
    # a hash that matches the corrupted bytes (corrupted before hashing): the CRCs refuse
    with pytest.raises(StoreError) as e:
        upload(s, bytes(new), "new")
    assert e.value.code == P.E_FORMAT
    assert s.armed_plan_id() == "old" and armed_bytes(s) == old


def test_wrong_robot_and_unknown_version_refused_at_the_header(tmp_path):
    s = PlanStore(str(tmp_path), 1)
    upload(s, plan(), "old")
    other = plan(robot_id=2)
    with pytest.raises(StoreError) as e:
        upload(s, other, "other")
    assert e.value.code == P.E_ROBOT_ID
    v9 = bytearray(plan())
    v9[4] = 9
    with pytest.raises(StoreError) as e:
        upload(s, bytes(v9), "v9")
    assert e.value.code == P.E_VERSION
    assert s.armed_plan_id() == "old"


def test_chunk_errors_and_resume_after_reboot(tmp_path):
    data = plan(n=80)
    sha = hashlib.sha256(data).digest()
    s = PlanStore(str(tmp_path), 1)
    assert s.begin("p", len(data), sha) == 0
    assert s.write_chunk(0, data[:256], pf.crc32(data[:256])) == 256
    assert s.write_chunk(0, data[:256], pf.crc32(data[:256])) == 256  # repeat: acknowledged again
    with pytest.raises(StoreError) as e:
        s.write_chunk(256, data[256:512], 12345)
    assert (e.value.code, e.value.offset) == (P.E_BAD_CRC, 256)
    with pytest.raises(StoreError) as e:
        s.write_chunk(600, data[600:700], pf.crc32(data[600:700]))
    assert (e.value.code, e.value.offset) == (P.E_BAD_OFFSET, 256)
    s._close()
    s2 = PlanStore(str(tmp_path), 1)  # the robot rebooted mid-transfer
    assert s2.begin("p", len(data), sha) == 256
    off = 256
    while off < len(data):
        off = s2.write_chunk(off, data[off:off + 300], pf.crc32(data[off:off + 300]))
    assert s2.commit(sha) == "p" and armed_bytes(s2) == data
    # a different upload starts over
    assert s2.begin("q", len(data), hashlib.sha256(b"x").digest()) == 0
