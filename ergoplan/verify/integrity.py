"""Integrity: is this folder the plan its manifest says it is, made from the job given?

Every problem is a named failed check (exit 1): a manifest that does not validate, a file whose size
or SHA-256 differs, a binary that does not decode (header, region or records CRC), a CSV twin that
differs from the binary, robot ids that repeat or disagree, a plan_id that does not match the
content, a job hash that differs from `--job`, a format version this reader does not know.
A folder that is not a plan at all (no directory, no manifest.json, a manifest of another format)
is an InputError (exit 2).
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import jsonschema
import numpy as np

from ergofw import planfile

from .. import plan as plan_mod
from ..errors import InputError
from ..files import schema_text
from ..manifest import FORMAT_NAME, FORMAT_VERSION, Manifest
from ..plan import RobotPlan, content_plan_id, decode_binary, decode_csv, decode_dimples, sha256
from ..plan_writer import ring_list
from .model import Check, Where, failed, gate, skip

KNOWN_FORMAT_VERSIONS = (FORMAT_VERSION,)


@lru_cache(maxsize=None)
def manifest_schema() -> dict:
    """The plan-manifest schema shipped with the package (draft-07)."""
    return json.loads(schema_text("plan-manifest.schema.json"))


@dataclass(frozen=True)
class OpenedPlan:
    """What could be read from the folder, and the integrity checks that reading produced."""

    folder: Path
    document: dict | None                 # manifest.json as parsed (None: not JSON)
    manifest: Manifest | None             # typed, once the document validates against the schema
    robots: tuple[RobotPlan, ...]        # those whose binary decoded, in manifest order
    target: np.ndarray | None
    step_ms: int
    checks: tuple[Check, ...]
    usable: bool                          # enough is readable for the safety and coverage checks


def looks_like_plan(folder: Path) -> dict | None:
    """The manifest's raw text parsed, or None if it is damaged; InputError if the folder is no plan."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a plan folder (no such directory)")
    links = sorted(p.relative_to(folder) for p in folder.rglob("*") if p.is_symlink())
    if links:
        raise InputError(f"{folder / links[0]}: a symbolic link; a plan folder holds only its own files "
                         f"({len(links)} link{'s' if len(links) > 1 else ''} in all)")
    path = folder / "manifest.json"
    if not path.is_file():
        raise InputError(f"{folder}: not a plan folder (no manifest.json)")
    try:
        manifest = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        if not any(folder.glob("robot-*.bin")):
            raise InputError(f"{path}: not valid JSON, and no robot files beside it: not a plan folder") from None
        return None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise InputError(f"{path}: not an ergoplan plan manifest (format is not {FORMAT_NAME!r})")
    return manifest


def open_plan(folder: Path, job=None) -> OpenedPlan:
    """Read everything verifiable from a plan folder; every problem becomes a failed check."""
    folder = Path(folder)
    manifest = looks_like_plan(folder)
    checks: list[Check] = []
    if manifest is None:
        checks.append(failed("integrity.manifest", "manifest.json is not valid JSON (damaged?)",
                             (Where(file="manifest.json"),)))
        return OpenedPlan(folder, None, None, (), None, 0, tuple(checks), False)

    version = manifest.get("format_version")
    if version not in KNOWN_FORMAT_VERSIONS:
        checks.append(failed("integrity.format-version",
                             f"format_version {version!r} is not one this ergoplan reads "
                             f"({', '.join(map(str, KNOWN_FORMAT_VERSIONS))})", (Where(file="manifest.json"),)))
        return OpenedPlan(folder, manifest, None, (), None, 0, tuple(checks), False)

    validator = jsonschema.Draft7Validator(manifest_schema())
    errors = sorted(validator.iter_errors(manifest), key=lambda e: [str(p) for p in e.absolute_path])
    problems = [f"{'.'.join(map(str, e.absolute_path)) or '(top level)'}: {e.message}" for e in errors]
    checks.append(_count_check("integrity.manifest", problems, "manifest validates against "
                               "plan-manifest.schema.json", [Where(file="manifest.json", note=p) for p in problems]))
    if problems:
        return OpenedPlan(folder, manifest, None, (), None, 0, tuple(checks), False)

    document, manifest = manifest, Manifest.from_json_dict(manifest)
    step_ms = manifest.step_ms
    entries = manifest.robots
    file_problems: list[Where] = []
    blobs: dict[str, bytes] = {}
    listed = [(f.name, f.bytes, f.sha256) for e in entries for f in e.files.values()] + [
        (manifest.target.name, None, manifest.target.sha256)]
    for name, size, digest in listed:
        path = folder / name
        if not path.is_file():
            file_problems.append(Where(file=name, note="missing"))
            continue
        data = path.read_bytes()
        blobs[name] = data
        if size is not None and len(data) != size:
            file_problems.append(Where(file=name, note=f"{len(data)} bytes, the manifest says {size}"))
        elif sha256(data) != digest:
            file_problems.append(Where(file=name, note="SHA-256 differs from the manifest"))
    if file_problems and _content_matches_plan_id(document, manifest, blobs):
        # the files are the ones compiled (the plan id says so): the manifest's record of them is damaged
        file_problems = [Where(file="manifest.json", note=f"its entry for {w.file}: {w.note}") for w in file_problems]
    checks.append(_count_check("integrity.files", [w.note for w in file_problems],
                               f"{len(listed)} files: sizes and SHA-256 match the manifest", file_problems))
    build_check = build_info_check(folder)
    if build_check is not None:
        checks.append(build_check)

    # ids: unique, and the file names carry them
    ids = [e.id for e in entries]
    id_problems = [Where(robots=(i,), note="id appears more than once") for i in sorted(set(ids)) if ids.count(i) > 1]
    for e in entries:
        for kind, name in plan_mod.robot_files(e.id).items():
            if e.files[kind].name != name:
                id_problems.append(Where(robots=(e.id,), file=e.files[kind].name,
                                         note=f"{kind} file should be named {name}"))

    # binaries: decode with every CRC, header agrees with the manifest entry
    robots: list[RobotPlan] = []
    bin_problems: list[Where] = []
    csv_problems: list[Where] = []
    dimple_problems: list[Where] = []
    region_rings = ring_list(manifest.region)
    for e in entries:
        rid = e.id
        name = e.files["binary"].name
        if name not in blobs:
            bin_problems.append(Where(robots=(rid,), file=name, note="missing"))
            continue
        data = blobs[name]
        try:
            header = planfile.decode_header(data[:planfile.HEADER_SIZE])
            head_id, head_step, rings, records = decode_binary(data)
        except planfile.PlanFormatError as exc:
            bin_problems.append(Where(robots=(rid,), file=name, note=f"does not decode: {exc}"))
            continue
        notes = []
        if header.file_size != len(data):
            notes.append(f"{len(data) - header.file_size} bytes after the records")
        if head_id != rid:
            id_problems.append(Where(robots=(rid,), file=name, note=f"header says robot {head_id}"))
        if head_step != step_ms:
            notes.append(f"step {head_step} ms, the manifest says {step_ms} ms")
        if len(records) != e.records:
            notes.append(f"{len(records)} records, the manifest says {e.records}")
        t = records["t_ms"].astype(np.int64)
        if len(t) > 1 and np.any(np.diff(t) <= 0):
            notes.append("record times are not increasing")
        # the writer reports last minus first record time (older plans: plus the last record's step)
        spans = (int(t[-1] - t[0]), int(t[-1] + step_ms - t[0])) if len(t) else (0, 0)
        if e.duration_ms not in spans:
            notes.append(f"records span {spans[0]} ms, the manifest says {e.duration_ms} ms")
        if not _same_rings(rings, region_rings):
            notes.append("its safe region differs from the manifest's")
        values = np.stack([records[k] for k in ("x_mm", "y_mm", "heading_rad", "speed_mm_s", "turn_rad_s")])
        if not np.all(np.isfinite(values)):
            notes.append("records hold NaN or infinite values")
        bin_problems.extend(Where(robots=(rid,), file=name, note=n) for n in notes)

        csv_name = e.files["csv"].name
        if csv_name in blobs:
            try:
                twin = decode_csv(blobs[csv_name])
                if len(twin) != len(records):
                    csv_problems.append(Where(robots=(rid,), file=csv_name,
                                              note=f"{len(twin)} rows, the binary has {len(records)} records"))
                else:
                    bad = _record_mismatch(twin, records)
                    if len(bad):
                        csv_problems.append(Where(robots=(rid,), file=csv_name, t_s=float(records["t_ms"][bad[0]]) / 1000,
                                                  note=f"{len(bad)} rows differ from the binary (first: row {bad[0] + 1})"))
            except (ValueError, UnicodeDecodeError) as exc:
                csv_problems.append(Where(robots=(rid,), file=csv_name, note=f"does not decode: {exc}"))
        else:
            csv_problems.append(Where(robots=(rid,), file=csv_name, note="missing"))

        dim_name = e.files["dimples"].name
        dimples = np.zeros((0, 3))
        if dim_name in blobs:
            try:
                dimples = decode_dimples(blobs[dim_name])
                if dimples.shape[1:] != (3,) or not np.all(np.isfinite(dimples)):
                    raise ValueError("rows are not t_ms,x_mm,y_mm numbers")
                if len(dimples) != e.dimples:
                    dimple_problems.append(Where(robots=(rid,), file=dim_name,
                                                 note=f"{len(dimples)} dimples, the manifest says {e.dimples}"))
                if len(dimples) > 1 and np.any(np.diff(dimples[:, 0]) < 0):
                    dimple_problems.append(Where(robots=(rid,), file=dim_name, note="dimple times go backwards"))
            except (ValueError, UnicodeDecodeError) as exc:
                dimple_problems.append(Where(robots=(rid,), file=dim_name, note=f"does not decode: {exc}"))
                dimples = np.zeros((0, 3))
        else:
            dimple_problems.append(Where(robots=(rid,), file=dim_name, note="missing"))
        robots.append(RobotPlan(rid, records, dimples))

    checks.append(_count_check("integrity.robot-ids", [w.note for w in id_problems],
                               f"{len(ids)} robots: ids unique, in their file names and binary headers", id_problems))
    checks.append(_count_check("integrity.binary", [w.note for w in bin_problems],
                               "every binary decodes (header, region and records CRC) and agrees with the manifest",
                               bin_problems))
    checks.append(_count_check("integrity.csv-twin", [w.note for w in csv_problems],
                               "every CSV twin holds exactly the binary's records", csv_problems))
    checks.append(_count_check("integrity.dimple-files", [w.note for w in dimple_problems],
                               "every dimple file decodes, with the count the manifest gives", dimple_problems))

    # target grid
    target, target_notes = None, []
    tname = manifest.target.name
    if tname in blobs:
        try:
            target = np.load(io.BytesIO(blobs[tname]), allow_pickle=False).astype(np.float64)
            if list(target.shape) != list(manifest.target.shape):
                target_notes.append(f"shape {list(target.shape)}, the manifest says {list(manifest.target.shape)}")
            if target.ndim != 2 or not np.all(np.isfinite(target)) or target.min() < 0 or target.sum() <= 0:
                target_notes.append("not a finite, non-negative 2-D density with positive mass")
                target = None
        except (ValueError, OSError, EOFError) as exc:
            target_notes.append(f"does not load: {exc}")
            target = None
    else:
        target_notes.append("missing")
    checks.append(_count_check("integrity.target", target_notes, "target density grid loads and matches the manifest",
                               [Where(file=tname, note=n) for n in target_notes]))

    # plan_id: the manifest's own content, the binaries and the target, as the writer derived it
    if all(e.files["binary"].name in blobs for e in entries) and tname in blobs:
        # the document as stored is what the plan id digests (whatever fields it holds)
        expected = content_plan_id(document, _plan_id_parts(manifest, blobs))
        ok = expected == manifest.plan_id
        checks.append(Check("integrity.plan-id", 0.0 if ok else 1.0, 0.0, "problems", ok,
                            f"plan_id {manifest.plan_id} matches the content" if ok else
                            f"plan_id {manifest.plan_id} does not match the content ({expected}): the manifest "
                            "or a binary was changed after compile", None, "<=",
                            () if ok else (Where(file="manifest.json", note=f"content gives {expected}"),)))
    else:
        checks.append(failed("integrity.plan-id", "cannot recompute the plan_id: files are missing", figure=1,
                             threshold=0, unit="problems"))

    checks.append(job_hash_check(manifest, job))
    usable = target is not None and len(robots) > 0
    return OpenedPlan(folder, document, manifest, tuple(robots), target, step_ms, tuple(checks), usable)


def _plan_id_parts(manifest: Manifest, blobs: dict[str, bytes]) -> list[bytes]:
    """What plan_id digests beside the manifest: each robot's binary and dimple file by id, the target."""
    parts = [blobs.get(e.files[kind].name, b"") for e in sorted(manifest.robots, key=lambda e: e.id)
             for kind in ("binary", "dimples")]
    return parts + [blobs[manifest.target.name]]


def _content_matches_plan_id(document: dict, manifest: Manifest, blobs: dict[str, bytes]) -> bool:
    """The plan_id recomputed from the files on disk equals the manifest's (every binary and the target read)."""
    if manifest.target.name not in blobs or any(e.files["binary"].name not in blobs for e in manifest.robots):
        return False
    return content_plan_id(document, _plan_id_parts(manifest, blobs)) == manifest.plan_id


def build_info_check(folder: Path) -> Check | None:
    """build.json (not hashed by the manifest: it differs between compiles) against its own checksum."""
    path = folder / "build.json"
    if not path.is_file():
        return None
    try:
        info = json.loads(path.read_bytes().decode("utf-8"))
        ok = isinstance(info, dict) and info.get("checksum_sha256") == plan_mod.build_info_checksum(info)
    except (UnicodeDecodeError, json.JSONDecodeError):
        ok = False
    detail = "build.json matches its checksum" if ok else "build.json does not match its checksum (damaged?)"
    where = None if ok else Where(file="build.json")
    return Check("integrity.build-info", 0.0 if ok else 1.0, 0.0, "problems", ok, detail, where=where,
                 items=() if ok else (where,))


def job_hash_check(manifest: Manifest, job) -> Check:
    if job is None:
        return skip("integrity.job-hash", f"job {manifest.job.name!r}: not compared (give --job JOB.yaml)")
    ok = job.job_hash == manifest.job.hash
    detail = (f"made from {job.source.name} ({job.job_hash[:12]})" if ok else
              f"made from a different job: {job.source.name} hashes to {job.job_hash[:12]}, "
              f"the plan says {manifest.job.hash[:12]} (job {manifest.job.name!r})")
    return Check("integrity.job-hash", 0.0 if ok else 1.0, 0.0, "problems", ok, detail, None, "<=",
                 () if ok else (Where(file=str(job.source), note="job hash differs"),))


def _count_check(name: str, problems: list[str], ok_detail: str, items) -> Check:
    n = len(problems)
    detail = ok_detail if n == 0 else f"{n} problem{'s' * (n != 1)}: " + "; ".join(
        (w.describe() if isinstance(w, Where) else str(w)) for w in list(items)[:4]) + (" ..." if n > 4 else "")
    return gate(name, float(n), "<=", 0.0, "problems", detail, None, tuple(items))


def _same_rings(rings, expected) -> bool:
    if len(rings) != len(expected):
        return False
    for (kind_a, pts_a), (kind_b, pts_b) in zip(rings, expected):
        a, b = np.asarray(pts_a, np.float32), np.asarray(pts_b, dtype=np.float64).astype(np.float32)
        if kind_a != kind_b or a.shape != b.shape or not np.array_equal(a, b):
            return False
    return True


def _record_mismatch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    bad = a["t_ms"] != b["t_ms"]
    for name in ("x_mm", "y_mm", "heading_rad", "speed_mm_s", "turn_rad_s"):
        bad |= a[name].view(np.uint32) != b[name].view(np.uint32)
    bad |= (a["flags"] & 1) != (b["flags"] & 1)
    return np.flatnonzero(bad)
