"""The verify package's shape: pure check modules under one orchestrating module, no import cycle and
no import hidden inside a function (matplotlib, loaded only to draw, aside)."""

import ast
from pathlib import Path

import ergoplan.verify

PACKAGE = Path(ergoplan.verify.__file__).parent


def _imports(path: Path) -> tuple[set[str], list[str]]:
    """Sibling verify modules a file imports, and the names imported inside functions."""
    tree = ast.parse(path.read_text())
    top, nested = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            names = [node.module] if node.module else [a.name for a in node.names]
            top.update(n.split(".")[0] for n in names)
    for fn in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                nested.extend(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                nested.append(("." * node.level) + (node.module or ""))
    return top, nested


GRAPH = {p.stem: _imports(p) for p in PACKAGE.glob("*.py")}


def test_the_verify_modules_import_each_other_without_a_cycle():
    modules = {m: {d for d in deps if d in GRAPH and d != m} for m, (deps, _) in GRAPH.items()}
    done, on_path = set(), []

    def visit(m):
        assert m not in on_path, f"import cycle: {' -> '.join(on_path[on_path.index(m):] + [m])}"
        if m in done:
            return
        on_path.append(m)
        for d in modules[m]:
            visit(d)
        on_path.pop()
        done.add(m)

    for m in modules:
        visit(m)
    assert "gate" in modules["__init__"] and "asbuilt" in modules["gate"]
    assert "gate" not in modules["asbuilt"] and "asbuilt" not in modules["safety"] | modules["coverage_checks"]


def test_no_import_is_hidden_inside_a_function():
    hidden = {m: [n for n in nested if not n.startswith("matplotlib")] for m, (_, nested) in GRAPH.items()}
    assert {m: n for m, n in hidden.items() if n} == {}
