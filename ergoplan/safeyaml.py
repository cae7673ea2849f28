"""YAML for the files people type (jobs, twin conditions, fleets): bounded, YAML 1.2 numbers, finite.

PyYAML's SafeLoader follows YAML 1.1: `1e6` and `1.0e12` are strings there, and aliases expand
without bound (a few hundred bytes of nested aliases fill the memory). `BoundedLoader` refuses
aliases, reads floats by the YAML 1.2 core schema, and the callers refuse files over `MAX_BYTES`
and any NaN or infinity (`nonfinite_paths`), naming the field.
"""

from __future__ import annotations

import math
import re

import yaml

MAX_BYTES = 1 << 20  # a job, a conditions file or a fleet file is a few kB; 1 MiB is generous

_FLOAT_1_2 = re.compile(r"""^(?:
    [-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?
  | [-+]?[0-9]+[eE][-+]?[0-9]+
  | [-+]?\.(?:inf|Inf|INF)
  | \.(?:nan|NaN|NAN)
)$""", re.X)


class BoundedLoader(yaml.SafeLoader):
    """SafeLoader without aliases and with YAML 1.2 floats."""

    yaml_implicit_resolvers = {
        first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:float"]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, f"YAML aliases (*{event.anchor}) are not allowed: write the value out",
                event.start_mark)
        return super().compose_node(parent, index)


BoundedLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_1_2, list("-+0123456789."))


def load(text: str):
    """One document, read with `BoundedLoader`."""
    return yaml.load(text, Loader=BoundedLoader)


def too_large(size_bytes: int) -> str | None:
    """The problem with a file of this size, or None."""
    if size_bytes > MAX_BYTES:
        return f"the file is {size_bytes} bytes, more than the {MAX_BYTES} bytes such a file may have"
    return None


def nonfinite_paths(data, path: tuple = ()) -> list[tuple]:
    """The paths (keys and indices) of every NaN or infinite number in nested dicts and lists."""
    if isinstance(data, float):
        return [] if math.isfinite(data) else [path]
    found: list[tuple] = []
    if isinstance(data, dict):
        for key, value in data.items():
            if isinstance(key, float) and not math.isfinite(key):
                found.append(path + (key,))
            found += nonfinite_paths(value, path + (key,))
    elif isinstance(data, (list, tuple)):
        for i, value in enumerate(data):
            found += nonfinite_paths(value, path + (i,))
    return found


def dotted(path) -> str:
    """`robots.start[0].x_mm` for ("robots", "start", 0, "x_mm")."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"
