"""docs/interfaces.md against the code: every module is named in it, and every dotted name it quotes exists.

A cheap staleness check: a module added without its contract, or a name renamed or moved without the
doc, fails here. Names are resolved by importing the longest module prefix and following attributes;
a firmware module that needs the board (`machine`) is read as source instead.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "interfaces.md"

DOTTED = re.compile(r"`((?:ergoplan|ergofw)(?:\.[A-Za-z_][A-Za-z0-9_]*)+)(?:\(\))?`")


def doc_text() -> str:
    return DOC.read_text()


def module_names() -> list[str]:
    """Every module of the host package and the firmware, less __init__ and __main__."""
    names = []
    for path in sorted((ROOT / "ergoplan").rglob("*.py")) + sorted((ROOT / "firmware" / "ergofw").glob("*.py")):
        if path.stem in ("__init__", "__main__"):
            continue
        parts = path.relative_to(ROOT).with_suffix("").parts
        names.append(".".join(parts[1:] if parts[0] == "firmware" else parts))
    return names


def named(name: str, text: str) -> bool:
    """`name` appears as a whole dotted name (or the prefix of a longer one: `ergoplan.job.load_job`)."""
    return re.search(rf"(?<![\w.]){re.escape(name)}(?![\w])", text) is not None


def source_defines(module: str, attrs: list[str]) -> bool:
    """Whether the module's source binds attrs[0] at top level (and attrs[1] in that class's body)."""
    path = source_path(module)
    if not path.is_file():
        return False
    body = ast.parse(path.read_text()).body
    for attr in attrs:
        found = None
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and node.name == attr:
                found = node
            elif isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == attr for t in node.targets):
                found = node
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == attr:
                found = node
            elif isinstance(node, (ast.Import, ast.ImportFrom)) and any(
                    (a.asname or a.name.split(".")[0]) == attr for a in node.names):
                found = node
        if found is None:
            return False
        body = getattr(found, "body", [])
    return True


def source_path(module: str) -> Path:
    parts = module.split(".")
    return (ROOT / "firmware" if parts[0] == "ergofw" else ROOT).joinpath(*parts).with_suffix(".py")


def from_source(prefix: list[str], attrs: list[str]) -> bool:
    """The longest prefix that is a source file, and the rest looked up in it."""
    for j in range(len(prefix), 0, -1):
        if source_path(".".join(prefix[:j])).is_file():
            return source_defines(".".join(prefix[:j]), prefix[j:] + attrs)
    return False


def has_attribute(obj, attr: str) -> bool:
    if hasattr(obj, attr):
        return True
    if dataclasses.is_dataclass(obj) and attr in {f.name for f in dataclasses.fields(obj)}:
        return True
    return attr in getattr(obj, "__annotations__", {})


def resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        module_name = ".".join(parts[:i])
        try:
            obj = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name and (exc.name == module_name or module_name.startswith(exc.name + ".")):
                continue                      # not a module: try a shorter prefix
            return from_source(parts[:i], parts[i:])   # needs the board (machine, network)
        for attr in parts[i:]:
            if not has_attribute(obj, attr):
                return False
            obj = getattr(obj, attr, None)
        return True
    return False


def test_every_module_is_named():
    text = doc_text()
    missing = sorted(m for m in module_names() if not named(m, text))
    assert not missing, f"docs/interfaces.md does not name: {', '.join(missing)}"


def test_no_placeholder_sections():
    """Every section documents its modules: none is left as a to-do marker."""
    assert "<!--" not in doc_text()


def test_module_list_is_complete():
    """The walk itself finds the modules it must (so the test above cannot pass on an empty list)."""
    names = module_names()
    assert {"ergoplan.job", "ergoplan.link.fleet", "ergoplan.hub.calibration", "ergoplan.sim.runner",
            "ergofw.planfile", "ergofw.hardware"} <= set(names)
    assert not any(n.endswith(("__init__", "__main__")) for n in names)


def test_quoted_names_exist():
    quoted = sorted(set(DOTTED.findall(doc_text())))
    assert len(quoted) > 50
    stale = [name for name in quoted if not resolves(name)]
    assert not stale, f"docs/interfaces.md names what the code does not have: {', '.join(stale)}"


@pytest.mark.parametrize("name, exists", [
    ("ergoplan.link.fleet.MIN_BATTERY_MV", True),
    ("ergoplan.job_model.Robots.count", True),    # a dataclass field without a default
    ("ergofw.hardware.Hardware.battery_mv", True),  # needs `machine`: read from the source
    ("ergoplan.link.fleet.NO_SUCH_NAME", False),
    ("ergoplan.no_such_module", False),
    ("ergofw.hardware.NoSuchClass", False),
])
def test_resolves(name, exists):
    assert resolves(name) is exists


def test_named_matches_whole_names():
    assert named("ergoplan.sim.robot", "see `ergoplan.sim.robot.Body`")
    assert not named("ergoplan.sim.robot", "see `ergoplan.sim.robot_config`")
    assert not named("ergoplan.plan", "see `xergoplan.plan`")
