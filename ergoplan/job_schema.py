"""The job schema (`schemas/job.schema.json`): its problems with a job, each placed and worded for the
user (an unknown key gets the nearest known one), and its defaults filled in."""

from __future__ import annotations

import difflib
import json
from functools import lru_cache

import jsonschema

from .files import schema_text
from .job_yaml import Located
from .safeyaml import dotted


@lru_cache(maxsize=None)
def job_schema() -> dict:
    """The job schema shipped with the package."""
    return json.loads(schema_text("job.schema.json"))


def schema_at(schema: dict, path) -> dict:
    """The schema node that describes the field at `path` (definitions followed)."""
    node = schema
    for part in path:
        if isinstance(part, int):
            node = node.get("items", {})
        else:
            node = node.get("properties", {}).get(part, {})
        if "$ref" in node:
            node = schema["definitions"][node["$ref"].split("/")[-1]]
    return node


def schema_problems(data, located: Located, filename: str) -> list[str]:
    """Every schema violation as `file:line:col: field: what`, worded for the user."""
    schema = job_schema()
    validator = jsonschema.Draft7Validator(schema)
    problems = []
    for error in sorted(validator.iter_errors(data), key=lambda e: [str(p) for p in e.absolute_path]):
        path = tuple(error.absolute_path)
        if error.validator == "additionalProperties":
            known = sorted(schema_at(schema, path).get("properties", {}))
            extras = sorted(set(error.instance) - set(known)) if isinstance(error.instance, dict) else []
            for extra in extras:
                line, col = located.at(path + (extra,))
                hint = difflib.get_close_matches(extra, known, n=1)
                suggestion = f"; did you mean '{hint[0]}'?" if hint else f"; expected one of: {', '.join(known)}"
                problems.append(f"{filename}:{line}:{col}: {dotted(path + (extra,))}: unknown key{suggestion}")
            continue
        line, col = located.at(path)
        if error.validator == "oneOf" and path == ("target",):
            message = "give exactly one of image, gradient or uniform"
        elif error.validator == "required":
            message = error.message.replace("'", "") if "is a required property" in error.message else error.message
        elif error.validator == "enum":
            message = f"{error.instance!r} is not one of {', '.join(map(str, error.validator_value))}"
        elif error.validator == "const" and path == ("version",):
            message = f"{error.instance!r} is not a known job format version (expected 1)"
        else:
            message = error.message
        problems.append(f"{filename}:{line}:{col}: {dotted(path)}: {message}")
    return problems


def fill_defaults(data: dict, schema: dict, node: dict | None = None) -> dict:
    """`data` with the schema's defaults filled in where a field is missing (nested objects too)."""
    node = node or schema
    props = node.get("properties", {})
    out = dict(data)
    for key, sub in props.items():
        if "$ref" in sub:
            sub = schema["definitions"][sub["$ref"].split("/")[-1]]
        if key not in out and "default" in sub:
            out[key] = json.loads(json.dumps(sub["default"]))
        if key in out and isinstance(out[key], dict) and sub.get("type") == "object":
            out[key] = fill_defaults(out[key], schema, sub)
    return out
