"""The job spec: load YAML, validate it against `schemas/job.schema.json` and what a schema cannot say,
fill defaults, and hand the rest of the code frozen dataclasses.

Every problem is reported at once, each as `file:line:col: field.path: what is wrong`. The stages:
job_yaml (YAML with positions), the overrides (CLI flags) here, job_schema (the schema's problems and
defaults), job_build (the checks across fields, and the Job of job_model).
"""

from __future__ import annotations

import os
from pathlib import Path

from . import safeyaml
from .errors import JobError
from .job_build import build_job
from .job_model import Job
from .job_schema import fill_defaults, job_schema, schema_problems
from .job_yaml import load_yaml, value_at
from .safeyaml import dotted


def load_job(path: str | os.PathLike, overrides: dict | None = None, drop_start: bool = False) -> Job:
    """Load, validate and resolve a job file. `overrides` maps dotted fields to values (CLI flags);
    `drop_start` forgets the job's start poses (when the robot count is overridden) for the default spread."""
    path = Path(path)
    filename = path.name
    if not path.is_file():
        raise JobError([f"{path}: no such job file"])
    try:
        raw_bytes = path.read_bytes()
        text = raw_bytes.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise JobError([f"{path}: cannot read the job file: {exc}"]) from None
    if (large := safeyaml.too_large(len(raw_bytes))) is not None:
        raise JobError([f"{path}: {large}"])
    data, located, problems = load_yaml(text, filename)
    if not isinstance(data, dict):
        raise JobError([f"{filename}:1:1: a job is a mapping of fields (version, name, workpiece, ...)"])
    apply_overrides(data, overrides or {}, drop_start)
    for bad in safeyaml.nonfinite_paths(data):
        line, col = located.at(bad)
        problems.append(f"{filename}:{line}:{col}: {dotted(bad)}: expected a finite number, found {value_at(data, bad)}")
    problems += schema_problems(data, located, filename)
    if problems:
        raise JobError(problems)
    resolved = fill_defaults(data, job_schema())
    job, problems = build_job(resolved, located, path, raw_bytes)
    if problems:
        raise JobError(problems)
    return job


def apply_overrides(data: dict, overrides: dict, drop_start: bool) -> None:
    """The command line's fields over the file's, before validation (so they are checked alike): each
    dotted field set (None: not given); a duration replaces an asked coverage; `drop_start` forgets
    robots.start (the count was overridden, so the default spread applies)."""
    if drop_start and isinstance(data.get("robots"), dict):
        data["robots"].pop("start", None)
    for field_path, value in overrides.items():
        if value is None:
            continue
        *parents, leaf = field_path.split(".")
        node = data
        for part in parents:
            node = node.setdefault(part, {}) if isinstance(node, dict) else node
        if isinstance(node, dict):
            node[leaf] = value
            if field_path == "dimpling.duration_s":
                node.pop("area_coverage", None)
