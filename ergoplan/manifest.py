"""The plan manifest (manifest.json): its typed model, and the one place it becomes JSON and back.

schemas/plan-manifest.schema.json is the authority on the fields; these frozen dataclasses mirror it.
Values are kept as the JSON holds them (an integer width stays an integer), so a manifest read and
written again gives the same bytes; the typed accessors convert where readers need numbers. Fields a
later writer adds (`parent_plan_id`, `continues_logs`, `continuation`) ride in `extra`, in order.

    Manifest.from_json_dict(d) -> Manifest       read_manifest(folder) -> Manifest
    manifest.to_json_dict() -> dict              manifest.to_json_text() -> str (the file's text)

A manifest before the plan's files exist (what a producer hands the writer) has no plan_id, robots or
target: `with_files` adds them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields, replace
from functools import cached_property
from pathlib import Path

from shapely.geometry import shape
from shapely.geometry.base import BaseGeometry

from ergofw import planfile

from .errors import InputError

FORMAT_NAME = "ergoplan-plan"
FORMAT_VERSION = planfile.FORMAT_VERSION  # 2: the binaries carry the robot model; the folder follows them
CONVENTION = ("F_k = cos(k1 pi x/W) cos(k2 pi y/H)/h_k, h_k = (1/sqrt2)^nnz(k), unit mean square; "
              "phi integrates to 1 (phi_0 = 1); Lambda_k = (1+|k|^2)^-1.5; E = sum Lambda_k (c_k - phi_k)^2")
ORIGIN = "lower-left corner, x right, y up"
UNITS = {"length": "mm", "time_in_files": "ms", "angle": "rad"}
FILE_KINDS = ("binary", "csv", "dimples")
DEFAULT_DIMPLE_DIAMETER_MM = 0.17
PLAN_ID_EXCLUDED = ("format", "format_version", "plan_id", "robots", "target")


def _require(d: Mapping, key: str, where: str):
    if not isinstance(d, Mapping) or key not in d:
        raise InputError(f"manifest: {where}{key} missing")
    return d[key]


class _Record:
    """A JSON object whose keys are the dataclass's fields in order: None left out, tuples as lists.
    Fields without a default are required when reading."""

    PATH = ""                           # where it sits in the manifest, for messages

    def to_json_dict(self) -> dict:
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is not None:
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_json_dict(cls, d: Mapping):
        values = {}
        for f in fields(cls):
            required = f.default is MISSING and f.default_factory is MISSING
            value = _require(d, f.name, cls.PATH) if required else d.get(f.name)
            values[f.name] = tuple(value) if isinstance(value, list) and "tuple" in str(f.type) else value
        return cls(**values)


@dataclass(frozen=True)
class FileEntry(_Record):
    """A file of the folder with its size and SHA-256."""

    name: str
    bytes: int
    sha256: str
    PATH = "robots[].files.*."


@dataclass(frozen=True)
class RobotEntry:
    """One robot's files (kind "binary", "csv", "dimples" -> file) and counts."""

    id: int
    files: dict[str, FileEntry]
    records: int
    duration_ms: int
    dimples: int

    def to_json_dict(self) -> dict:
        return {"id": self.id, "files": {k: f.to_json_dict() for k, f in self.files.items()},
                "records": self.records, "duration_ms": self.duration_ms, "dimples": self.dimples}

    @classmethod
    def from_json_dict(cls, d: Mapping) -> "RobotEntry":
        files = _require(d, "files", "robots[].")
        return cls(_require(d, "id", "robots[]."), {k: FileEntry.from_json_dict(v) for k, v in files.items()},
                   *(_require(d, k, "robots[].") for k in ("records", "duration_ms", "dimples")))


@dataclass(frozen=True)
class TargetEntry(_Record):
    """The target density grid file and its shape (rows, columns)."""

    name: str
    sha256: str
    shape: tuple[int, ...]
    PATH = "target."


@dataclass(frozen=True)
class JobRef(_Record):
    """The job the plan was made from: name, hash of its bytes, the job with defaults filled."""

    name: str
    hash: str
    resolved: dict
    PATH = "job."


@dataclass(frozen=True)
class Domain(_Record):
    """The workpiece [0, width_mm] x [0, height_mm]."""

    width_mm: float
    height_mm: float
    origin: str | None = ORIGIN
    units: dict | None = field(default_factory=lambda: dict(UNITS))
    PATH = "domain."


@dataclass(frozen=True)
class Fourier(_Record):
    """Fourier terms per axis of the pinned metric convention."""

    K: int
    convention: str | None = CONVENTION
    PATH = "fourier."


@dataclass(frozen=True)
class Dimpling(_Record):
    rate_hz: float | None = None
    dimple_diameter_mm: float | None = None


@dataclass(frozen=True)
class RobotModelEntry(_Record):
    """The robot the plan was made for; headroom_fraction and clearance_mm None when not written."""

    diameter_mm: float
    wheel_base_mm: float
    max_wheel_speed_mm_s: float
    max_accel_mm_s2: float
    tool_offset_mm: tuple[float, float]
    headroom_fraction: float | None = None
    clearance_mm: float | None = None
    PATH = "robot_model."

    @property
    def headroom(self) -> float:
        """The fraction of the wheel limits the plan uses (1 when not written)."""
        return 1.0 if self.headroom_fraction is None else float(self.headroom_fraction)

    @property
    def offset_mm(self) -> tuple[float, float]:
        return (float(self.tool_offset_mm[0]), float(self.tool_offset_mm[1]))


# the manifest's fields in the order the file holds them (before `extra`, then robots and target)
_TYPED = {"job": JobRef, "domain": Domain, "fourier": Fourier, "dimpling": Dimpling, "robot_model": RobotModelEntry}
_ORDER = ("ergoplan_version", "casadi_version", "job", "domain", "safe_region", "fourier", "timestep_ms", "method",
          "communication", "seed", "dimpling", "robot_model", "acceptance", "metrics", "solver")
_REQUIRED = ("ergoplan_version", "job", "domain", "safe_region", "fourier", "timestep_ms", "robot_model")


@dataclass(frozen=True)
class Manifest(Mapping):
    """manifest.json, typed. Also a read-only mapping over its JSON form (`m["plan_id"]`), for readers
    that pass the document on as stored (JSON output of the commands); new code reads the attributes."""

    ergoplan_version: str
    job: JobRef
    domain: Domain
    safe_region: dict                   # GeoJSON of the effective tool region, as written
    fourier: Fourier
    timestep_ms: int
    robot_model: RobotModelEntry
    acceptance: dict | None = None      # job.schema.json acceptance, defaults filled
    metrics: dict | None = None         # the planner's own figures
    casadi_version: str | None = None
    method: str | None = None
    communication: str | None = None
    seed: int | None = None
    dimpling: Dimpling | None = None
    solver: dict | None = None
    extra: dict = field(default_factory=dict)        # fields later writers add, in order
    plan_id: str | None = None                       # plan_id, robots and target: added by the writer
    robots: tuple[RobotEntry, ...] = ()
    target: TargetEntry | None = None
    format_version: int = FORMAT_VERSION

    # ------------------------------------------------------------ JSON

    def content_json_dict(self) -> dict:
        """Every field but format, format_version, plan_id, robots and target: what plan_id digests."""
        out = {}
        for name in _ORDER:
            value = getattr(self, name)
            if value is not None:
                out[name] = value.to_json_dict() if hasattr(value, "to_json_dict") else value
        out.update(self.extra)
        return out

    def to_json_dict(self) -> dict:
        out = {"format": FORMAT_NAME, "format_version": self.format_version}
        if self.plan_id is not None:
            out["plan_id"] = self.plan_id
        out.update(self.content_json_dict())
        if self.plan_id is not None:
            out["robots"] = [r.to_json_dict() for r in self.robots]
        if self.target is not None:
            out["target"] = self.target.to_json_dict()
        return out

    def to_json_text(self) -> str:
        """manifest.json's text."""
        return json.dumps(self.to_json_dict(), indent=2) + "\n"

    @classmethod
    def from_json_dict(cls, d: Mapping) -> "Manifest":
        """A manifest from its JSON form (format and version as this reader knows; InputError if a field
        readers rely on is missing). Schema checks with named problems are verify's (integrity.py)."""
        if not isinstance(d, Mapping) or d.get("format") != FORMAT_NAME:
            raise InputError("not an ergoplan plan manifest")
        if d.get("format_version") != FORMAT_VERSION:
            raise InputError(f"format_version {d.get('format_version')!r} is not known "
                             f"(this ergoplan reads {FORMAT_VERSION})")
        for key in _REQUIRED:
            _require(d, key, "")
        values = {name: (_TYPED[name].from_json_dict(d[name]) if name in _TYPED else d[name])
                  for name in _ORDER if d.get(name) is not None}
        extra = {k: v for k, v in d.items() if k not in _ORDER and k not in PLAN_ID_EXCLUDED}
        robots = tuple(RobotEntry.from_json_dict(r) for r in d.get("robots") or ())
        target = TargetEntry.from_json_dict(d["target"]) if d.get("target") is not None else None
        return cls(**values, extra=extra, plan_id=d.get("plan_id"), robots=robots, target=target,
                   format_version=d["format_version"])

    def with_files(self, plan_id: str, robots, target: TargetEntry) -> "Manifest":
        """The finished manifest: this content with the plan id and the files' entries."""
        return replace(self, plan_id=plan_id, robots=tuple(robots), target=target)

    def with_fields(self, **changes) -> "Manifest":
        """This manifest with some fields replaced; names that are not fields go to `extra` (in order)."""
        names = {f.name for f in fields(self)}
        extra = {**self.extra, **{k: v for k, v in changes.items() if k not in names}}
        return replace(self, **{k: v for k, v in changes.items() if k in names}, extra=extra)

    # ------------------------------------------------------------ typed accessors

    @property
    def width_mm(self) -> float:
        return float(self.domain.width_mm)

    @property
    def height_mm(self) -> float:
        return float(self.domain.height_mm)

    @property
    def fourier_terms(self) -> int:
        return int(self.fourier.K)

    @property
    def step_ms(self) -> int:
        return int(self.timestep_ms)

    @cached_property
    def region(self) -> BaseGeometry:
        """The effective tool region as shapely geometry (parsed once)."""
        return shape(self.safe_region)

    @property
    def robot_ids(self) -> list[int]:
        return [int(r.id) for r in self.robots]

    def robot(self, robot_id: int) -> RobotEntry:
        for r in self.robots:
            if r.id == robot_id:
                return r
        raise InputError(f"robot {robot_id}: not in the plan (it has robots {', '.join(map(str, self.robot_ids))})")

    @property
    def planned_dimples(self) -> int:
        return sum(int(r.dimples) for r in self.robots)

    @property
    def dimple_diameter_mm(self) -> float:
        given = None if self.dimpling is None else self.dimpling.dimple_diameter_mm
        return DEFAULT_DIMPLE_DIAMETER_MM if given is None else float(given)

    @property
    def rate_hz(self) -> float:
        if self.dimpling is None or self.dimpling.rate_hz is None:
            raise InputError("manifest: dimpling.rate_hz missing")
        return float(self.dimpling.rate_hz)

    def model_values(self) -> tuple[float, ...]:
        """The robot model in `ergofw.contract.MODEL_FIELDS` order (what every robot binary's header carries)."""
        m = self.robot_model
        try:
            values = (m.diameter_mm, m.wheel_base_mm, m.max_wheel_speed_mm_s, m.max_accel_mm_s2,
                      m.tool_offset_mm[0], m.tool_offset_mm[1], self.rate_hz)
            return tuple(float(v) for v in values)
        except (IndexError, TypeError, ValueError) as exc:
            raise InputError(f"manifest: robot_model / dimpling.rate_hz incomplete or not numbers ({exc!r})") from None

    # ------------------------------------------------------------ the JSON form as a read-only mapping

    @cached_property
    def _json(self) -> dict:
        return self.to_json_dict()

    def __getitem__(self, key: str):
        return self._json[key]

    def __iter__(self):
        return iter(self._json)

    def __len__(self) -> int:
        return len(self._json)


def parse_manifest(text: str, where: str) -> Manifest:
    """manifest.json's text as a Manifest; InputError naming `where` if it is not one."""
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{where}: not valid JSON: {exc}") from None
    try:
        return Manifest.from_json_dict(document)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def read_manifest(folder: Path) -> Manifest:
    """The manifest of a plan folder, or an InputError (exit 2) if the folder is not a plan at all."""
    folder = Path(folder)
    path = folder / "manifest.json"
    if not folder.is_dir():
        raise InputError(f"{folder}: not a plan folder (no such directory)")
    if not path.is_file():
        raise InputError(f"{folder}: not a plan folder (no manifest.json)")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON: {exc}") from None
    return parse_manifest(text, str(path))
