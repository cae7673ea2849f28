"""The plan folder: its model and its reader (the writer is plan_writer.py).

    <name>.plan/
      manifest.json            what, from which job, per-robot files with sizes and SHA-256, metrics
      robot-<id>.bin           the firmware's binary (layout in firmware/ergofw/planfile.py, shared with the robot)
      robot-<id>.csv           the same records for people and spreadsheets
      robot-<id>-dimples.csv   the planned dimples
      target-density.npy       the target density grid (float32, row 0 at y = 0)
      build.json               when and how long: kept out of the hashed, byte-identical content

The manifest's type, and the one place it becomes JSON and back, is manifest.py. What both the writer
and verify need to agree on (the record layout, the file names, how plan_id and build.json's checksum
are derived) is here.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry.base import BaseGeometry

from ergofw import contract, planfile

from .errors import InputError
from .manifest import PLAN_ID_EXCLUDED, Manifest, read_manifest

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


def build_info_checksum(build_info: dict) -> str:
    """SHA-256 of build.json's fields but the checksum itself (sorted keys, no spaces): a flipped byte
    in build.json shows, though its content differs from compile to compile and so is not in the plan id."""
    rest = {k: v for k, v in build_info.items() if k != "checksum_sha256"}
    return hashlib.sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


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
