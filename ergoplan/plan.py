"""The plan folder: its model, its writer and its reader.

    <name>.plan/
      manifest.json            what, from which job, per-robot files with sizes and SHA-256, metrics
      robot-<id>.bin           the firmware's binary (layout in firmware/planfile.py, shared with the robot)
      robot-<id>.csv           the same records for people and spreadsheets
      robot-<id>-dimples.csv   the planned dimples
      target-density.npy       the target density grid (float32, row 0 at y = 0)
      build.json               when and how long: kept out of the hashed, byte-identical content

The folder is written to a temporary sibling and renamed at the end, so an interrupted compile leaves
nothing half-written. Same job and seed: byte-identical files (build.json aside).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from shapely.geometry import mapping, shape
from shapely.geometry.base import BaseGeometry

from ergofw import planfile

from .errors import InputError

FORMAT_NAME = "ergoplan-plan"
FORMAT_VERSION = 1
CSV_HEADER = "t_ms,x_mm,y_mm,heading_rad,speed_mm_s,turn_rad_s,tool"
DIMPLE_HEADER = "t_ms,x_mm,y_mm"
CONVENTION = ("F_k = cos(k1 pi x/W) cos(k2 pi y/H)/h_k, h_k = (1/sqrt2)^nnz(k), unit mean square; "
              "phi integrates to 1 (phi_0 = 1); Lambda_k = (1+|k|^2)^-1.5; E = sum Lambda_k (c_k - phi_k)^2")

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
    """A plan folder in memory: the manifest (a dict, as stored), the robots and the target grid."""

    manifest: dict
    robots: tuple[RobotPlan, ...]
    target: np.ndarray
    folder: Path | None = None

    @property
    def plan_id(self) -> str:
        return self.manifest["plan_id"]

    @property
    def region(self) -> BaseGeometry:
        return shape(self.manifest["safe_region"])

    @property
    def width_mm(self) -> float:
        return float(self.manifest["domain"]["width_mm"])

    @property
    def height_mm(self) -> float:
        return float(self.manifest["domain"]["height_mm"])

    @property
    def fourier_terms(self) -> int:
        return int(self.manifest["fourier"]["K"])

    def robot_setting(self, name: str):
        return self.manifest["job"]["resolved"]["robots"][name]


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
    from .region import region_rings

    return [(kind, [(float(x), float(y)) for x, y in points]) for kind, points in region_rings(region)]


def encode_binary(robot: RobotPlan, step_ms: int, region: BaseGeometry) -> bytes:
    """The firmware's binary, through the module the robot itself reads it with."""
    body = robot.records.tobytes()
    region_bytes = planfile.encode_region(_ring_list(region))
    head = planfile.encode_header(robot.robot_id, step_ms, len(robot.records), len(region_bytes),
                                  planfile.crc32(region_bytes), planfile.crc32(body))
    return head + region_bytes + body


def _f32(values) -> list[str]:
    return [np.format_float_positional(v, unique=True, trim="-") for v in np.asarray(values, np.float32)]


def encode_csv(robot: RobotPlan, plan_id: str, step_ms: int) -> bytes:
    """The CSV twin: a self-describing `#` line, the header, one record per row (exact float32 values)."""
    r = robot.records
    columns = [[str(v) for v in r["t_ms"]], _f32(r["x_mm"]), _f32(r["y_mm"]), _f32(r["heading_rad"]),
               _f32(r["speed_mm_s"]), _f32(r["turn_rad_s"]), [str(int(v & 1)) for v in r["flags"]]]
    lines = [f"# ergoplan plan {plan_id} robot {robot.robot_id} format {FORMAT_VERSION} step_ms {step_ms}: "
             "robot-centre pose in mm and rad, speed and turn rate held until the next row, tool 1 = on",
             CSV_HEADER]
    lines += [",".join(row) for row in zip(*columns)]
    return ("\n".join(lines) + "\n").encode()


def encode_dimples(robot: RobotPlan) -> bytes:
    lines = [DIMPLE_HEADER] + [f"{int(t)},{x:.3f},{y:.3f}" for t, x, y in robot.dimples]
    return ("\n".join(lines) + "\n").encode()


def robot_files(robot_id: int) -> dict[str, str]:
    return {"binary": f"robot-{robot_id}.bin", "csv": f"robot-{robot_id}.csv",
            "dimples": f"robot-{robot_id}-dimples.csv"}


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


PLAN_ID_EXCLUDED = ("format", "format_version", "plan_id", "robots", "target")


def content_plan_id(manifest: dict, binaries: dict[int, bytes], dimple_files: dict[int, bytes],
                    target_bytes: bytes) -> str:
    """plan_id: a digest of the manifest's own content (less the per-file entries) and of every file the
    robots and verify read (binaries, planned dimples, target), so editing any of them changes it."""
    base = {k: v for k, v in manifest.items() if k not in PLAN_ID_EXCLUDED}
    digest = hashlib.sha256(json.dumps(base, sort_keys=True).encode())
    for rid in sorted(binaries):
        digest.update(binaries[rid])
        digest.update(dimple_files[rid])
    digest.update(target_bytes)
    return digest.hexdigest()[:16]


def build_plan_files(manifest_base: dict, robots: list[RobotPlan], target: np.ndarray, step_ms: int,
                     region: BaseGeometry) -> tuple[dict, dict[str, bytes]]:
    """Every file of the folder as bytes, and the final manifest with sizes, hashes and plan_id."""
    files: dict[str, bytes] = {}
    target_buf = io.BytesIO()
    np.save(target_buf, target.astype(np.float32), allow_pickle=False)
    files["target-density.npy"] = target_buf.getvalue()
    binaries = {r.robot_id: encode_binary(r, step_ms, region) for r in robots}
    dimple_files = {r.robot_id: encode_dimples(r) for r in robots}
    plan_id = content_plan_id(manifest_base, binaries, dimple_files, files["target-density.npy"])
    entries = []
    for robot in robots:
        names = robot_files(robot.robot_id)
        files[names["binary"]] = binaries[robot.robot_id]
        files[names["csv"]] = encode_csv(robot, plan_id, step_ms)
        files[names["dimples"]] = dimple_files[robot.robot_id]
        t = robot.records["t_ms"]
        entries.append({
            "id": robot.robot_id,
            "files": {kind: {"name": name, "bytes": len(files[name]), "sha256": sha256(files[name])}
                      for kind, name in names.items()},
            "records": int(len(robot.records)),
            "duration_ms": int(t[-1] - t[0]) if len(t) else 0,
            "dimples": int(len(robot.dimples)),
        })
    manifest = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "plan_id": plan_id,
                **manifest_base, "robots": entries,
                "target": {"name": "target-density.npy", "sha256": sha256(files["target-density.npy"]),
                           "shape": list(target.shape)}}
    files["manifest.json"] = (json.dumps(manifest, indent=2) + "\n").encode()
    return manifest, files


def write_plan_folder(folder: Path, files: dict[str, bytes], build_info: dict, overwrite: bool) -> None:
    """Write every file into a temporary sibling folder, then rename it into place."""
    folder = Path(folder)
    if folder.exists() and not overwrite:
        raise InputError(f"{folder}: already exists (use --overwrite to replace it)")
    if not folder.parent.exists():
        raise InputError(f"{folder}: the folder {folder.parent} does not exist")
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        (tmp / "build.json").write_text(json.dumps(build_info, indent=2) + "\n")
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old-{os.getpid()}")
            os.replace(folder, old)
            os.replace(tmp, folder)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# ---------------------------------------------------------------- reading

def read_manifest(folder: Path) -> dict:
    """The manifest, or an InputError (exit 2) if the folder is not a plan at all."""
    folder = Path(folder)
    path = folder / "manifest.json"
    if not folder.is_dir():
        raise InputError(f"{folder}: not a plan folder (no such directory)")
    if not path.is_file():
        raise InputError(f"{folder}: not a plan folder (no manifest.json)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise InputError(f"{path}: not an ergoplan plan manifest")
    if manifest.get("format_version") != FORMAT_VERSION:
        raise InputError(f"{path}: format_version {manifest.get('format_version')!r} is not known "
                         f"(this ergoplan reads {FORMAT_VERSION})")
    return manifest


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
    robots = []
    for entry in manifest["robots"]:
        files = entry["files"]
        try:
            binary = (folder / files["binary"]["name"]).read_bytes()
            dimples = decode_dimples((folder / files["dimples"]["name"]).read_bytes())
            robot_id, _, _, records = decode_binary(binary)
        except (OSError, ValueError) as exc:
            raise InputError(f"{folder}: robot {entry['id']}: {exc}") from None
        if sha256(binary) != files["binary"]["sha256"]:
            raise InputError(f"{folder / files['binary']['name']}: SHA-256 does not match the manifest")
        robots.append(RobotPlan(robot_id, records, dimples))
    try:
        target = np.load(folder / manifest["target"]["name"], allow_pickle=False).astype(np.float64)
    except (OSError, ValueError) as exc:
        raise InputError(f"{folder}: target density: {exc}") from None
    return Plan(manifest, tuple(robots), target, folder)


def region_geojson(region: BaseGeometry) -> dict:
    return json.loads(json.dumps(mapping(region)))
