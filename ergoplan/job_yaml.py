"""A job file's YAML with positions: the data, and where each field stands in the file (line, column),
so that every problem can name its place. Duplicate keys are problems, not silently dropped."""

from __future__ import annotations

from typing import Any

import yaml

from . import safeyaml
from .errors import JobError
from .safeyaml import dotted


class Located:
    """Maps a field path to the (line, column) where it appears in the YAML file."""

    def __init__(self):
        self.marks: dict[tuple, tuple[int, int]] = {}

    def at(self, path: tuple) -> tuple[int, int]:
        path = tuple(path)
        while path and path not in self.marks:
            path = path[:-1]
        return self.marks.get(path, (1, 1))


def load_yaml(text: str, filename: str) -> tuple[Any, Located, list[str]]:
    """(data, where each field stands, the duplicate-key problems); bad YAML is a JobError at once."""
    located = Located()
    problems: list[str] = []
    loader = safeyaml.BoundedLoader(text)
    try:
        node = loader.get_single_node()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{filename}:{mark.line + 1}:{mark.column + 1}" if mark else filename
        reason = getattr(exc, "problem", None) or str(exc)
        raise JobError([f"{where}: not valid YAML: {reason}"]) from None
    finally:
        loader.dispose()
    if node is None:
        raise JobError([f"{filename}:1:1: the job file is empty"])

    def walk(n, path):
        located.marks[path] = (n.start_mark.line + 1, n.start_mark.column + 1)
        if isinstance(n, yaml.MappingNode):
            out = {}
            for key_node, value_node in n.value:
                key = loader.construct_object(key_node, deep=True)
                if key in out:
                    line, col = key_node.start_mark.line + 1, key_node.start_mark.column + 1
                    problems.append(f"{filename}:{line}:{col}: {dotted(path + (key,))}: duplicate key")
                    continue
                located.marks[path + (key,)] = (key_node.start_mark.line + 1,
                                                key_node.start_mark.column + 1)
                out[key] = walk(value_node, path + (key,))
                located.marks[path + (key,)] = (key_node.start_mark.line + 1,
                                                key_node.start_mark.column + 1)
            return out
        if isinstance(n, yaml.SequenceNode):
            return [walk(item, path + (i,)) for i, item in enumerate(n.value)]
        return loader.construct_object(n, deep=True)

    try:
        data = walk(node, ())
    except yaml.YAMLError as exc:
        raise JobError([f"{filename}: not valid YAML: {exc}"]) from None
    return data, located, problems


def value_at(data, path):
    """The value at a field path (keys and indices) of the loaded data."""
    for part in path:
        data = data[part]
    return data
