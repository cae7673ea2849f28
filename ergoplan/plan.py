"""The plan folder: its model, its writer and its reader.

    <name>.plan/
      manifest.json            what, from which job, per-robot files with sizes and SHA-256, metrics
      robot-<id>.bin           the firmware's binary (layout in firmware/ergofw/planfile.py, shared with the robot)
      robot-<id>.csv           the same records for people and spreadsheets
      robot-<id>-dimples.csv   the planned dimples
      target-density.npy       the target density grid (float32, row 0 at y = 0)
      build.json               when and how long: kept out of the hashed, byte-identical content

The folder is written to a temporary sibling and renamed at the end, so an interrupted compile leaves
nothing half-written. Same job and seed: byte-identical files (build.json aside). The manifest's type,
and the one place it becomes JSON and back, is manifest.py; both writers here (in memory and
streamed) finish a plan through `_finish_plan`.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from itertools import chain
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from shapely.geometry import mapping
from shapely.geometry.base import BaseGeometry

from ergofw import contract, planfile

from .errors import InputError
from .manifest import FILE_KINDS, FORMAT_VERSION, PLAN_ID_EXCLUDED, FileEntry, Manifest, RobotEntry, TargetEntry, read_manifest
from .region import region_rings

CSV_HEADER = "t_ms,x_mm,y_mm,heading_rad,speed_mm_s,turn_rad_s,tool"
DIMPLE_HEADER = "t_ms,x_mm,y_mm"

RECORD_DTYPE = np.dtype([("t_ms", "<u4"), ("x_mm", "<f4"), ("y_mm", "<f4"), ("heading_rad", "<f4"),
                         ("speed_mm_s", "<f4"), ("turn_rad_s", "<f4"), ("flags", "u1"), ("pad", "V3")])
assert RECORD_DTYPE.itemsize == planfile.RECORD_SIZE


@dataclass(frozen=True)
class RobotPlan:
    """One robot's timed waypoints (as stored: float32) and its planned dimples."""

    robot_id: int
    records: np.ndarray           # RECORD_DTYPE
    dimples: np.ndarray           # (D, 3): t_ms, x_mm, y_mm (float64, t_ms integral)

    @property
    def t_s(self) -> np.ndarray:
        return self.records["t_ms"].astype(np.float64) / 1000.0

    @property
    def xy(self) -> np.ndarray:
        return np.stack([self.records["x_mm"], self.records["y_mm"]], 1).astype(np.float64)

    @property
    def tool_on(self) -> np.ndarray:
        return (self.records["flags"] & planfile.REC_TOOL_ON) != 0


@dataclass(frozen=True)
class Plan:
    """A plan folder in memory: the manifest, the robots and the target grid."""

    manifest: Manifest
    robots: tuple[RobotPlan, ...]
    target: np.ndarray
    folder: Path | None = None

    @property
    def plan_id(self) -> str:
        return self.manifest.plan_id

    @property
    def region(self) -> BaseGeometry:
        return self.manifest.region

    @property
    def width_mm(self) -> float:
        return self.manifest.width_mm

    @property
    def height_mm(self) -> float:
        return self.manifest.height_mm

    @property
    def fourier_terms(self) -> int:
        return self.manifest.fourier_terms

    def robot_setting(self, name: str):
        return self.manifest.job.resolved["robots"][name]


def robot_model(manifest: Manifest) -> tuple[float, ...]:
    """The robot model the plan was made for, in `ergofw.contract.MODEL_FIELDS` order, from the manifest's
    robot_model and dimpling (what every robot binary's header carries)."""
    return manifest.model_values()


def make_records(t_s, pose, speed_mm_s, turn_rad_s, tool_on) -> np.ndarray:
    """Records from planner arrays: times rounded to integer ms, values stored as float32."""
    records = np.zeros(len(t_s), RECORD_DTYPE)
    records["t_ms"] = np.round(np.asarray(t_s) * 1000.0).astype(np.uint32)
    records["x_mm"], records["y_mm"] = pose[:, 0], pose[:, 1]
    records["heading_rad"] = np.mod(pose[:, 2] + np.pi, 2 * np.pi) - np.pi
    records["speed_mm_s"], records["turn_rad_s"] = speed_mm_s, turn_rad_s
    records["flags"] = np.where(tool_on, planfile.REC_TOOL_ON, 0)
    return records


def _ring_list(region: BaseGeometry):
    return [(kind, [(float(x), float(y)) for x, y in points]) for kind, points in region_rings(region)]


def encode_binary(robot: RobotPlan, step_ms: int, region: BaseGeometry, model) -> bytes:
    """The firmware's binary, through the module the robot itself reads it with; model: `robot_model`."""
    body = robot.records.tobytes()
    region_bytes = planfile.encode_region(_ring_list(region))
    head = planfile.encode_header(robot.robot_id, step_ms, len(robot.records), len(region_bytes),
                                  planfile.crc32(region_bytes), planfile.crc32(body), model)
    return head + region_bytes + body


def _f32(values) -> list[str]:
    return [np.format_float_positional(v, unique=True, trim="-") for v in np.asarray(values, np.float32)]


def csv_head(robot_id: int, plan_id: str, step_ms: int) -> bytes:
    """The CSV's self-describing `#` line and its header."""
    return (f"# ergoplan plan {plan_id} robot {robot_id} format {FORMAT_VERSION} step_ms {step_ms}: "
            "robot-centre pose in mm and rad, speed and turn rate held until the next row, tool 1 = on\n"
            f"{CSV_HEADER}\n").encode()


def csv_rows(records: np.ndarray) -> bytes:
    """One line per record, exact float32 values."""
    r = records
    columns = [[str(v) for v in r["t_ms"]], _f32(r["x_mm"]), _f32(r["y_mm"]), _f32(r["heading_rad"]),
               _f32(r["speed_mm_s"]), _f32(r["turn_rad_s"]), [str(int(v & 1)) for v in r["flags"]]]
    return "".join(",".join(row) + "\n" for row in zip(*columns)).encode()


def encode_csv(robot: RobotPlan, plan_id: str, step_ms: int) -> bytes:
    """The CSV twin of the binary."""
    return csv_head(robot.robot_id, plan_id, step_ms) + csv_rows(robot.records)


def dimple_rows(dimples: np.ndarray) -> bytes:
    """One line per planned dimple (D, 3): t_ms, x_mm, y_mm."""
    return "".join(f"{int(t)},{x:.3f},{y:.3f}\n" for t, x, y in dimples).encode()


def encode_dimples(robot: RobotPlan) -> bytes:
    return f"{DIMPLE_HEADER}\n".encode() + dimple_rows(robot.dimples)


def dimples_ms(dimples_s: np.ndarray) -> np.ndarray:
    """Planner dimples (D, 3) with t in s as stored: t in integer ms."""
    d = np.asarray(dimples_s, float).reshape(-1, 3)
    return np.column_stack([np.round(d[:, 0] * 1000.0), d[:, 1], d[:, 2]])


def robot_files(robot_id: int) -> dict[str, str]:
    return {"binary": f"robot-{robot_id}.bin", "csv": f"robot-{robot_id}.csv",
            "dimples": f"robot-{robot_id}-dimples.csv"}


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def content_plan_id(manifest: dict, parts) -> str:
    """plan_id: a digest of the manifest's own content (less the per-file entries) and of every file the
    robots and verify read, in `parts` order (binary and planned dimples of each robot by id, then the
    target), so editing any of them changes it. manifest: its JSON form; parts: byte chunks."""
    base = {k: v for k, v in manifest.items() if k not in PLAN_ID_EXCLUDED}
    digest = hashlib.sha256(json.dumps(base, sort_keys=True).encode())
    for chunk in parts:
        digest.update(chunk)
    return digest.hexdigest()[:16]


def _target_bytes(target: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, target.astype(np.float32), allow_pickle=False)
    return buf.getvalue()


CHUNK_BYTES = 1 << 20
CSV_CHUNK_RECORDS = 20000


@dataclass(frozen=True)
class _Robot:
    """A robot whose binary (header included) and dimple file are complete, as finishing needs it:
    its counts and, each time they are called, its files' bytes and its records, chunk by chunk."""

    robot_id: int
    records: int
    duration_ms: int
    dimples: int
    binary: Callable[[], Iterable[bytes]]
    dimple_file: Callable[[], Iterable[bytes]]
    record_chunks: Callable[[], Iterable[np.ndarray]]


def _hashed(name: str, pieces: Iterable[bytes], entries: dict, key) -> Iterable[bytes]:
    """The pieces passed through; when they are done, entries[key] is the file's entry (size, SHA-256)."""
    digest, size = hashlib.sha256(), 0
    for piece in pieces:
        digest.update(piece)
        size += len(piece)
        yield piece
    entries[key] = FileEntry(name, size, digest.hexdigest())


def _finish_plan(content: Manifest, robots: list[_Robot], target: np.ndarray, step_ms: int,
                 put: Callable[[str, bytes], None]) -> Manifest:
    """The one way a plan is finished, in memory or streamed: plan_id from the content, every binary
    and dimple file (by robot id) and the target; then each CSV (its head names the plan id), the
    target and manifest.json through put(name, piece), pieces of a file in order. -> the manifest."""
    robots = sorted(robots, key=lambda r: r.robot_id)
    target_bytes = _target_bytes(target)
    hashed: dict[tuple[int, str], FileEntry] = {}

    def parts():
        """Every binary and dimple file in plan_id order, each hashed on the way through."""
        for r in robots:
            names = robot_files(r.robot_id)
            yield from _hashed(names["binary"], r.binary(), hashed, (r.robot_id, "binary"))
            yield from _hashed(names["dimples"], r.dimple_file(), hashed, (r.robot_id, "dimples"))
        yield target_bytes

    plan_id = content_plan_id(content.content_json_dict(), parts())
    entries = []
    for r in robots:
        name = robot_files(r.robot_id)["csv"]
        csv = chain([csv_head(r.robot_id, plan_id, step_ms)], (csv_rows(rec) for rec in r.record_chunks()))
        for piece in _hashed(name, csv, hashed, (r.robot_id, "csv")):
            put(name, piece)
        files = {kind: hashed[r.robot_id, kind] for kind in FILE_KINDS}
        entries.append(RobotEntry(r.robot_id, files, r.records, r.duration_ms, r.dimples))
    put("target-density.npy", target_bytes)
    target_entry = TargetEntry("target-density.npy", sha256(target_bytes), tuple(target.shape))
    manifest = content.with_files(plan_id, entries, target_entry)
    put("manifest.json", manifest.to_json_text().encode())
    return manifest


def build_plan_files(content: Manifest, robots: list[RobotPlan], target: np.ndarray, step_ms: int,
                     region: BaseGeometry) -> tuple[Manifest, dict[str, bytes]]:
    """Every file of the folder as bytes, and the final manifest with sizes, hashes and plan_id: the
    robots encoded whole, then finished as the streaming writer finishes (`_finish_plan`)."""
    model = robot_model(content)
    files: dict[str, bytes] = {}

    def put(name, piece):
        files[name] = files.get(name, b"") + piece

    finished = []
    for r in robots:
        names = robot_files(r.robot_id)
        files[names["binary"]] = encode_binary(r, step_ms, region, model)
        files[names["dimples"]] = encode_dimples(r)
        t = r.records["t_ms"]
        finished.append(_Robot(r.robot_id, int(len(r.records)),
                               int(t[-1] - t[0]) if len(t) else 0, int(len(r.dimples)),
                               lambda n=names["binary"]: [files[n]], lambda n=names["dimples"]: [files[n]],
                               lambda rec=r.records: [rec]))
    manifest = _finish_plan(content, finished, np.asarray(target), step_ms, put)
    return manifest, files


def _file_chunks(path: Path):
    with open(path, "rb") as fh:
        while chunk := fh.read(CHUNK_BYTES):
            yield chunk


def _record_chunks(binary: Path, body_start: int):
    """The records of a binary plan file, in chunks."""
    with open(binary, "rb") as fh:
        fh.seek(body_start)
        while chunk := fh.read(CSV_CHUNK_RECORDS * RECORD_DTYPE.itemsize):
            yield np.frombuffer(chunk, RECORD_DTYPE)


class StreamingPlanWriter:
    """A plan folder written while the planner runs (a store for planners.output.PlanOutput).

    Each robot's binary gets its region and then its records as they come (the header, which holds the
    count and the CRC-32 of the records, is written last); its planned dimples are appended as lines.
    `snapshot` flushes and says where every file ends, `restore` truncates the files back to such a
    point (resuming a checkpoint), and `finish` adds the CSVs (from the binaries), the target and the
    manifest through the same code as `build_plan_files` (`_finish_plan`). Memory holds one segment."""

    def __init__(self, folder: Path, robot_ids, step_ms: int, region: BaseGeometry, fresh: bool = True):
        """fresh: start the files (else they are opened by `restore`)."""
        self.folder = Path(folder)
        self.ids = list(robot_ids)
        self.step_ms = step_ms
        self.region_bytes = planfile.encode_region(_ring_list(region))
        self.records = [0] * len(self.ids)
        self.crc = [0] * len(self.ids)
        self.dimples = [0] * len(self.ids)
        self.t_first = [None] * len(self.ids)
        self.t_last = [None] * len(self.ids)
        self.binaries, self.dimple_files = [], []
        if not fresh:
            return
        self._open("wb")
        for binary, dimples in zip(self.binaries, self.dimple_files):
            binary.write(bytes(planfile.HEADER_SIZE) + self.region_bytes)
            dimples.write(f"{DIMPLE_HEADER}\n".encode())

    def _path(self, i: int, kind: str) -> Path:
        return self.folder / robot_files(self.ids[i])[kind]

    def _open(self, mode: str) -> None:
        self.binaries = [open(self._path(i, "binary"), mode) for i in range(len(self.ids))]
        self.dimple_files = [open(self._path(i, "dimples"), mode) for i in range(len(self.ids))]

    def append(self, i: int, t_s, pose, speed_mm_s, turn_rad_s, tool_on, dimples) -> None:
        records = make_records(t_s, pose, speed_mm_s, turn_rad_s, tool_on)
        body = records.tobytes()
        self.binaries[i].write(body)
        self.crc[i] = planfile.crc32(body, self.crc[i])
        self.records[i] += len(records)
        if len(records):
            self.t_first[i] = int(records["t_ms"][0]) if self.t_first[i] is None else self.t_first[i]
            self.t_last[i] = int(records["t_ms"][-1])
        self.dimple_files[i].write(dimple_rows(dimples_ms(dimples)))
        self.dimples[i] += len(dimples)

    def snapshot(self) -> dict:
        """Everything written so far is on disk; where each file ends and the running counters."""
        for fh in self.binaries + self.dimple_files:
            fh.flush()
            os.fsync(fh.fileno())
        return {"ends": [(b.tell(), d.tell()) for b, d in zip(self.binaries, self.dimple_files)],
                "records": list(self.records), "crc": list(self.crc), "dimples": list(self.dimples),
                "t_first": list(self.t_first), "t_last": list(self.t_last)}

    def restore(self, snapshot: dict) -> None:
        """Back to a snapshot: files cut to where they ended then (what came after is written again)."""
        self.close_files()
        for i, (b_end, d_end) in enumerate(snapshot["ends"]):
            for kind, end in (("binary", b_end), ("dimples", d_end)):
                path = self._path(i, kind)
                if not path.is_file() or path.stat().st_size < end:
                    raise InputError(f"{path}: shorter than its checkpoint says (the partial plan was altered)")
                os.truncate(path, end)
        self._open("ab")
        self.records, self.crc, self.dimples = (list(snapshot[k]) for k in ("records", "crc", "dimples"))
        self.t_first, self.t_last = list(snapshot["t_first"]), list(snapshot["t_last"])

    def close_files(self) -> None:
        for fh in self.binaries + self.dimple_files:
            fh.close()

    def finish(self, content: Manifest, target: np.ndarray) -> Manifest:
        """Headers, CSVs, target and manifest; returns the manifest."""
        self.close_files()
        region_crc = planfile.crc32(self.region_bytes)
        model = robot_model(content)
        body_start = planfile.HEADER_SIZE + len(self.region_bytes)
        robots = []
        for i, rid in enumerate(self.ids):
            head = planfile.encode_header(rid, self.step_ms, self.records[i], len(self.region_bytes),
                                          region_crc, self.crc[i], model)
            with open(self._path(i, "binary"), "r+b") as fh:
                fh.write(head)
            duration = self.t_last[i] - self.t_first[i] if self.records[i] else 0
            robots.append(_Robot(rid, self.records[i], duration, self.dimples[i], lambda i=i: _file_chunks(self._path(i, "binary")),
                                 lambda i=i: _file_chunks(self._path(i, "dimples")),
                                 lambda i=i: _record_chunks(self._path(i, "binary"), body_start)))
        opened: dict[str, object] = {}

        def put(name, piece):
            if name not in opened:
                opened[name] = open(self.folder / name, "wb")
            opened[name].write(piece)

        try:
            return _finish_plan(content, robots, np.asarray(target), self.step_ms, put)
        finally:
            for fh in opened.values():
                fh.close()


def write_plan_folder(folder: Path, files: dict[str, bytes], build_info: dict, overwrite: bool) -> None:
    """Write every file into a temporary sibling folder, then rename it into place."""
    folder = Path(folder)
    check_plan_destination(folder, overwrite)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        move_into_place(tmp, folder, build_info, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def check_plan_destination(folder: Path, overwrite: bool) -> None:
    """A one-line error if a plan cannot be written to `folder`."""
    if folder.exists() and not overwrite:
        raise InputError(f"{folder}: already exists (use --overwrite to replace it)")
    if not folder.parent.exists():
        raise InputError(f"{folder}: the folder {folder.parent} does not exist")


def build_info_checksum(build_info: dict) -> str:
    """SHA-256 of build.json's fields but the checksum itself (sorted keys, no spaces): a flipped byte
    in build.json shows, though its content differs from compile to compile and so is not in the plan id."""
    rest = {k: v for k, v in build_info.items() if k != "checksum_sha256"}
    return hashlib.sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def build_json_text(build_info: dict) -> str:
    """build.json's text: the build fields and their checksum."""
    return json.dumps({**build_info, "checksum_sha256": build_info_checksum(build_info)}, indent=2) + "\n"


def move_into_place(done: Path, folder: Path, build_info: dict, overwrite: bool) -> None:
    """Add build.json to the complete folder `done` and rename it to `folder` (an old one replaced)."""
    check_plan_destination(folder, overwrite)
    (done / "build.json").write_text(build_json_text(build_info))
    if folder.exists():
        old = folder.with_name(f".{folder.name}.old-{os.getpid()}")
        os.replace(folder, old)
        os.replace(done, folder)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(done, folder)


# ---------------------------------------------------------------- reading

def decode_binary(data: bytes) -> tuple[int, int, list, np.ndarray]:
    """robot id, step_ms, region rings and records of a binary plan file; planfile errors propagate."""
    header = planfile.decode_header(data[:planfile.HEADER_SIZE])
    start = header.header_len
    region = data[start:start + header.region_len]
    if planfile.crc32(region) != header.region_crc32:
        raise planfile.PlanFormatError(planfile.E_REGION_CRC, "region CRC mismatch")
    body = data[header.records_offset:header.records_offset + header.record_count * header.record_len]
    if len(body) != header.record_count * header.record_len:
        raise planfile.PlanFormatError(planfile.E_TRUNCATED, "file ends inside the records")
    if planfile.crc32(body) != header.records_crc32:
        raise planfile.PlanFormatError(planfile.E_RECORDS_CRC, "records CRC mismatch")
    records = np.frombuffer(body, RECORD_DTYPE).copy()
    return header.robot_id, header.step_ms, planfile.decode_region(region), records


def decode_csv(data: bytes) -> np.ndarray:
    lines = data.decode().splitlines()
    if len(lines) < 2 or not lines[0].startswith("#") or lines[1] != CSV_HEADER:
        raise ValueError("not an ergoplan plan CSV")
    rows = [line.split(",") for line in lines[2:]]
    records = np.zeros(len(rows), RECORD_DTYPE)
    if rows:
        cols = list(zip(*rows))
        records["t_ms"] = np.array(cols[0], dtype=np.int64)
        for name, col in zip(("x_mm", "y_mm", "heading_rad", "speed_mm_s", "turn_rad_s"), cols[1:6]):
            records[name] = np.array(col, dtype=np.float32)
        records["flags"] = np.array(cols[6], dtype=np.uint8)
    return records


def decode_dimples(data: bytes) -> np.ndarray:
    lines = data.decode().splitlines()
    if not lines or lines[0] != DIMPLE_HEADER:
        raise ValueError("not an ergoplan dimple CSV")
    if len(lines) == 1:
        return np.zeros((0, 3))
    return np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2)


def load_plan(folder: Path) -> Plan:
    """Read a plan folder for use (compile's own output, simulate, upload). Integrity problems are errors
    here; `ergoplan verify` reports them as named checks instead."""
    folder = Path(folder)
    manifest = read_manifest(folder)
    model = robot_model(manifest)
    robots = []
    for entry in manifest.robots:
        binary_name = entry.files["binary"].name
        try:
            binary = (folder / binary_name).read_bytes()
            dimples = decode_dimples((folder / entry.files["dimples"].name).read_bytes())
            robot_id, _, _, records = decode_binary(binary)
        except (OSError, ValueError) as exc:
            raise InputError(f"{folder}: robot {entry.id}: {exc}") from None
        if sha256(binary) != entry.files["binary"].sha256:
            raise InputError(f"{folder / binary_name}: SHA-256 does not match the manifest")
        problem = contract.mismatch(planfile.decode_header(binary).model, model, ("binary", "manifest"))
        if problem is not None:
            raise InputError(f"{folder / binary_name}: its robot model is not the manifest's ({problem})")
        robots.append(RobotPlan(robot_id, records, dimples))
    if manifest.target is None:
        raise InputError(f"{folder / 'manifest.json'}: no target entry")
    try:
        target = np.load(folder / manifest.target.name, allow_pickle=False).astype(np.float64)
    except (OSError, ValueError) as exc:
        raise InputError(f"{folder}: target density: {exc}") from None
    return Plan(manifest, tuple(robots), target, folder)


def region_geojson(region: BaseGeometry) -> dict:
    return json.loads(json.dumps(mapping(region)))
