"""Every firmware file compiles with mpy-cross, and the firmware keeps to what MicroPython has."""
import ast
import builtins
import os
import subprocess
import sys

import pytest

FIRMWARE = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "firmware", "ergofw")
SOURCES = sorted(f for f in os.listdir(FIRMWARE) if f.endswith(".py"))

# what the device has (MicroPython builtin modules) plus the firmware's own package
ALLOWED_IMPORTS = {"micropython", "machine", "network", "time", "math", "struct", "os", "sys", "json",
                   "hashlib", "binascii", "array", "asyncio", "ergofw", "gc", "select", "io"}


def test_there_are_sources():
    assert "planfile.py" in SOURCES and "main.py" in SOURCES and "__init__.py" in SOURCES


@pytest.mark.parametrize("name", SOURCES)
def test_mpy_cross_compiles(name, tmp_path):
    import mpy_cross  # a missing mpy-cross is a failure, not a skip
    out = tmp_path / (name[:-3] + ".mpy")
    proc = mpy_cross.run("-o", str(out), os.path.join(FIRMWARE, name),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr.decode() + stdout.decode()
    assert out.stat().st_size > 0


@pytest.mark.parametrize("name", SOURCES)
def test_micropython_subset(name):
    tree = ast.parse(open(os.path.join(FIRMWARE, name)).read(), name)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods = [a.name.split(".")[0] for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mods = [(node.module or "").split(".")[0]]
        else:
            mods = []
        for m in mods:
            assert m in ALLOWED_IMPORTS, "%s imports %s, which MicroPython lacks" % (name, m)
            if m == "machine":
                assert name == "hardware.py", "%s imports machine: only hardware.py may" % name
        if isinstance(node, ast.FormattedValue) and sys.version_info >= (3, 8):
            # f"{x=}" self-documenting expressions are not in MicroPython
            assert node.conversion in (-1,), "%s: f-string conversion" % name
        assert not isinstance(node, ast.NamedExpr), "%s: walrus" % name
        if isinstance(node, ast.ClassDef):
            assert not node.decorator_list, "%s: decorated class (dataclass?)" % name


BUILTIN_EXCEPTIONS = {name for name, obj in vars(builtins).items()
                      if isinstance(obj, type) and issubclass(obj, BaseException)}


def _base_init_calls(tree):
    """`<builtin exception>.__init__(...)` calls: MicroPython's exception types have no __init__."""
    found = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "__init__"
                and isinstance(node.func.value, ast.Name) and node.func.value.id in BUILTIN_EXCEPTIONS):
            found.append("%s.__init__ at line %d" % (node.func.value.id, node.lineno))
    return found


def test_the_exception_init_rule_catches_the_old_code():
    old = "class StoreError(Exception):\n    def __init__(self, m):\n        Exception.__init__(self, m)\n"
    assert _base_init_calls(ast.parse(old)) == ["Exception.__init__ at line 3"]
    assert _base_init_calls(ast.parse("class E(ValueError):\n    def __init__(self, m):\n"
                                      "        super().__init__(m)\n")) == []


@pytest.mark.parametrize("name", SOURCES)
def test_no_builtin_exception_init_calls(name):
    tree = ast.parse(open(os.path.join(FIRMWARE, name)).read(), name)
    assert _base_init_calls(tree) == [], "%s: use super().__init__(message)" % name


def test_the_device_bench_compiles_and_keeps_to_the_subset(tmp_path):
    import mpy_cross
    path = os.path.join(os.path.dirname(FIRMWARE), "tools", "bench_device.py")
    proc = mpy_cross.run("-o", str(tmp_path / "bench_device.mpy"), path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr.decode() + stdout.decode()
    tree = ast.parse(open(path).read(), path)
    mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {(n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert mods <= ALLOWED_IMPORTS - {"machine"} and _base_init_calls(tree) == []
