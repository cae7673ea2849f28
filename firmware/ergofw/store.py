"""The plan store: receives a plan into a temporary file and arms it only after every check.

Files in the store folder: plan.bin (the armed plan), plan.id ("plan_id\\nsha256 hex\\n" of it),
upload.tmp and upload.meta (an upload in progress; kept so that a dropped link resumes).
Arming is `os.rename(upload.tmp, plan.bin)` after the SHA-256, the header (format version, robot
id), all CRCs and the robot model (the plan's against the robot's own, `ergofw.contract`) pass;
anything that fails leaves plan.bin as it was. plan.id is removed before
the rename and rewritten after it, so a power cut in between leaves no id (the host re-uploads)
rather than a stale one.
"""
import os
import hashlib
import binascii

from ergofw import contract
from ergofw import planfile
from ergofw import protocol

PLAN_FILE = "plan.bin"
ID_FILE = "plan.id"
TMP_FILE = "upload.tmp"
META_FILE = "upload.meta"


class StoreError(Exception):
    """A refused upload step; `code` is a protocol.E_* reason, `offset` the bytes held."""

    def __init__(self, code, message, offset=0):
        super().__init__(message)
        self.code = code
        self.offset = offset


def _exists(path):
    try:
        os.stat(path)
        return True
    except OSError:
        return False


def _size(path):
    try:
        return os.stat(path)[6]
    except OSError:
        return -1


def _remove(path):
    try:
        os.remove(path)
    except OSError:
        pass


def _replace(src, dst):
    # littlefs (the ESP32 default) renames over an existing file atomically; FAT refuses, and
    # there the remove-then-rename fallback is the best the filesystem offers.
    try:
        os.rename(src, dst)
    except OSError:
        _remove(dst)
        os.rename(src, dst)


def _write_text(path, text):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    _replace(tmp, path)


def _hex(b):
    return binascii.hexlify(b).decode()


def file_sha256(path, bufsize=512):
    h = hashlib.sha256()
    buf = bytearray(bufsize)
    mv = memoryview(buf)
    with open(path, "rb") as f:
        while True:
            n = f.readinto(buf)
            if not n:
                break
            h.update(mv[:n])
    return h.digest()


def check_model(header, robot_model):
    """StoreError(E_MODEL) naming every field where the plan's model is not robot_model (None: no check)."""
    if robot_model is None:
        return
    problem = contract.mismatch(header.model, robot_model)
    if problem is not None:
        raise StoreError(protocol.E_MODEL, "plan made for another robot: " + problem)


class PlanStore:
    """Plan storage for one robot in folder `root` (created if missing).

    robot_model: the robot's own model (`contract.from_config(cfg)`); a plan whose model differs is
    refused at COMMIT (the executive checks the armed plan again when it loads it). None skips the
    check (store tests of the transfer alone)."""

    def __init__(self, root, robot_id, robot_model=None):
        self.root = root.rstrip("/") if len(root) > 1 else root
        self.robot_id = robot_id
        self.robot_model = robot_model
        if not _exists(self.root):
            os.mkdir(self.root)
        self._fh = None
        self._upload = None  # (plan_id, total_size, sha256) of the upload in progress
        self._received = 0
        self._resume_meta()

    def path(self, name):
        if self.root.endswith("/"):
            return self.root + name
        return self.root + "/" + name

    # --- the armed plan
    def armed_plan_id(self):
        """Id of the armed plan, "" if none (or if its id was lost)."""
        return self._read_id()[0]

    def armed_sha256(self):
        """SHA-256 (bytes) of the armed plan, b"" if none."""
        sha = self._read_id()[1]
        return binascii.unhexlify(sha) if sha else b""

    def _read_id(self):
        if not _exists(self.path(PLAN_FILE)):
            return "", ""
        try:
            with open(self.path(ID_FILE)) as f:
                lines = f.read().split("\n")
            return lines[0], (lines[1] if len(lines) > 1 else "")
        except OSError:
            return "", ""

    def has_plan(self):
        return _exists(self.path(PLAN_FILE))

    def open_armed(self):
        """A PlanReader over the armed plan (its stream stays open: close reader.stream)."""
        if not self.has_plan():
            raise StoreError(protocol.E_NO_PLAN, "no plan armed")
        f = open(self.path(PLAN_FILE), "rb")
        try:
            return planfile.PlanReader(f, self.robot_id)
        except Exception:
            f.close()
            raise

    # --- upload
    def _resume_meta(self):
        try:
            with open(self.path(META_FILE)) as f:
                plan_id, size, sha = f.read().split("\n")[:3]
            self._upload = (plan_id, int(size), binascii.unhexlify(sha))
            self._received = max(0, _size(self.path(TMP_FILE)))
        except (OSError, ValueError):
            self._upload = None
            self._received = 0

    def uploading(self):
        return self._upload is not None

    def begin(self, plan_id, total_size, sha256):
        """Start (or resume) receiving a plan; returns the offset to send from."""
        if total_size < planfile.HEADER_SIZE:
            raise StoreError(protocol.E_SIZE, "a plan has at least %d bytes, got size %d"
                             % (planfile.HEADER_SIZE, total_size))
        sha256 = bytes(sha256)
        if self._upload == (plan_id, total_size, sha256) and 0 <= self._received <= total_size:
            return self._received  # same upload: resume
        self.abort()
        with open(self.path(TMP_FILE), "wb"):
            pass
        _write_text(self.path(META_FILE), "%s\n%d\n%s\n" % (plan_id, total_size, _hex(sha256)))
        self._upload = (plan_id, total_size, sha256)
        self._received = 0
        return 0

    def write_chunk(self, offset, data, crc):
        """Append data at offset; returns the next offset. A repeated chunk is acknowledged again."""
        if self._upload is None:
            raise StoreError(protocol.E_NO_UPLOAD, "CHUNK without BEGIN")
        if planfile.crc32(data) != crc:
            raise StoreError(protocol.E_BAD_CRC, "chunk CRC mismatch", self._received)
        end = offset + len(data)
        if offset != self._received:
            if end <= self._received:
                return self._received  # a retransmission of data we hold (its ACK was lost)
            raise StoreError(protocol.E_BAD_OFFSET, "chunk at %d, expected %d" % (offset, self._received),
                             self._received)
        if end > self._upload[1]:
            raise StoreError(protocol.E_SIZE, "chunk ends at %d past size %d" % (end, self._upload[1]),
                             self._received)
        if self._fh is None:
            self._fh = open(self.path(TMP_FILE), "ab")
        self._fh.write(data)
        self._fh.flush()
        before = self._received
        self._received = end
        if before < planfile.HEADER_SIZE <= end:
            self._check_header()
        return end

    def _check_header(self):
        with open(self.path(TMP_FILE), "rb") as f:
            head = f.read(planfile.HEADER_SIZE)
        try:
            h = planfile.decode_header(head)
        except planfile.PlanFormatError as e:
            self.abort()
            code = protocol.E_VERSION if e.code == planfile.E_VERSION else protocol.E_FORMAT
            raise StoreError(code, str(e))
        if h.robot_id != self.robot_id:
            self.abort()
            raise StoreError(protocol.E_ROBOT_ID, "plan is for robot %d, this is robot %d"
                             % (h.robot_id, self.robot_id))
        return h

    def commit(self, sha256):
        """Check the received file and arm it; returns its plan id. On failure the old plan stays."""
        if self._upload is None:
            raise StoreError(protocol.E_NO_UPLOAD, "COMMIT without BEGIN")
        plan_id, size, expected = self._upload
        self._close()
        tmp = self.path(TMP_FILE)
        try:
            if bytes(sha256) != expected:
                raise StoreError(protocol.E_SHA256, "COMMIT sha256 differs from BEGIN's")
            if self._received != size or _size(tmp) != size:
                raise StoreError(protocol.E_SIZE, "received %d of %d bytes" % (_size(tmp), size))
            if file_sha256(tmp) != expected:
                raise StoreError(protocol.E_SHA256, "sha256 of the received plan does not match")
            h = self._check_header()
            if h.file_size != size:
                raise StoreError(protocol.E_FORMAT, "header describes %d bytes, file has %d" % (h.file_size, size))
            with open(tmp, "rb") as f:
                if not planfile.verify_stream(f):
                    raise StoreError(protocol.E_FORMAT, "plan CRC check failed")
            check_model(h, self.robot_model)
        except StoreError:
            self.abort()
            raise
        _remove(self.path(ID_FILE))
        _replace(tmp, self.path(PLAN_FILE))
        _write_text(self.path(ID_FILE), "%s\n%s\n" % (plan_id, _hex(expected)))
        _remove(self.path(META_FILE))
        self._upload = None
        self._received = 0
        return plan_id

    def _close(self):
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def abort(self):
        """Drop any upload in progress (the armed plan is untouched)."""
        self._close()
        _remove(self.path(TMP_FILE))
        _remove(self.path(META_FILE))
        self._upload = None
        self._received = 0
