"""The plan folder's writer: records and files from the planner's arrays, in memory
(`build_plan_files`) or streamed while the planner runs (`StreamingPlanWriter`), both finished by
`_finish_plan`; then the folder written to a temporary sibling and renamed into place, so an interrupted
compile leaves nothing half-written. Same job and seed: byte-identical files (build.json aside).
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

from ergofw import planfile

from .errors import InputError
from .manifest import FILE_KINDS, FORMAT_VERSION, FileEntry, Manifest, RobotEntry, TargetEntry
from .plan import (CSV_HEADER, DIMPLE_HEADER, RECORD_DTYPE, RobotPlan, build_info_checksum, content_plan_id,
                   robot_files, robot_model, sha256)
from .region import region_rings


def make_records(t_s, pose, speed_mm_s, turn_rad_s, tool_on) -> np.ndarray:
    """Records from planner arrays: times rounded to integer ms, values stored as float32."""
    records = np.zeros(len(t_s), RECORD_DTYPE)
    records["t_ms"] = np.round(np.asarray(t_s) * 1000.0).astype(np.uint32)
    records["x_mm"], records["y_mm"] = pose[:, 0], pose[:, 1]
    records["heading_rad"] = np.mod(pose[:, 2] + np.pi, 2 * np.pi) - np.pi
    records["speed_mm_s"], records["turn_rad_s"] = speed_mm_s, turn_rad_s
    records["flags"] = np.where(tool_on, planfile.REC_TOOL_ON, 0)
    return records


def ring_list(region: BaseGeometry):
    """The region's rings as the binary stores them: (kind, [(x_mm, y_mm), ...]) each."""
    return [(kind, [(float(x), float(y)) for x, y in points]) for kind, points in region_rings(region)]


def encode_binary(robot: RobotPlan, step_ms: int, region: BaseGeometry, model) -> bytes:
    """The firmware's binary, through the module the robot itself reads it with; model: `robot_model`."""
    body = robot.records.tobytes()
    region_bytes = planfile.encode_region(ring_list(region))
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
        self.region_bytes = planfile.encode_region(ring_list(region))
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


def region_geojson(region: BaseGeometry) -> dict:
    return json.loads(json.dumps(mapping(region)))
