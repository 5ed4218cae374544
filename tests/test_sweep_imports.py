"""orchestration/sweep without import circles: every module imports its siblings at top level (no import
inside a function hides a circle), the graph of those imports has no cycle, and each module imports on its
own in a fresh interpreter. And the sweep is generic: it imports nothing of the rate check or its validation
(a client hooks its metrics in)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import orchestration.sweep

SWEEP = Path(orchestration.sweep.__file__).parent
MODULES = sorted(p.stem for p in SWEEP.glob("*.py"))


def _sibling_imports(path: Path) -> tuple[set[str], list[int]]:
    """The sibling modules `path` imports at top level, and the lines of sibling imports inside functions."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(n) for n in tree.body}
    found, nested = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            names = [node.module.split(".")[0]] if node.module else [a.name for a in node.names]
            names = [n if n in MODULES else "__init__" for n in names]
            if id(node) in top:
                found.update(names)
            else:
                nested.append(node.lineno)
    return found - {path.stem}, nested


def test_sibling_imports_are_top_level_and_acyclic():
    graph = {}
    for name in MODULES:
        graph[name], nested = _sibling_imports(SWEEP / f"{name}.py")
        assert not nested, f"orchestration/sweep/{name}.py imports a sibling inside a function, lines {nested}"
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> None:
        if state.get(node) == 1:
            raise AssertionError(f"import circle: {' -> '.join(path[path.index(node):] + [node])}")
        if state.get(node) == 2:
            return
        state[node] = 1
        for nxt in sorted(graph[node]):
            visit(nxt, path + [node])
        state[node] = 2

    for name in MODULES:
        visit(name, [])


@pytest.mark.parametrize("name", MODULES)
def test_each_module_imports_alone(name):
    module = "orchestration.sweep" + ("" if name == "__init__" else f".{name}")
    subprocess.run([sys.executable, "-c", f"import {module}"], check=True, capture_output=True, text=True)


def _absolute_imports(path: Path) -> list[str]:
    """Every module a file of orchestration/sweep imports, relative imports resolved, top level and lazy."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = "orchestration.sweep".rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(p for p in (base, node.module or "") if p)
            found += [module] + [f"{module}.{alias.name}" for alias in node.names]
    return found


def test_the_sweep_knows_nothing_of_the_check_or_its_validation():
    forbidden = ("orchestration.analysis", "orchestration.check", "orchestration.validation")
    found = [(p.name, m) for p in sorted(SWEEP.glob("*.py")) for m in _absolute_imports(p)
             if m.startswith(forbidden)]
    assert found == []
    assert "orchestration.compiled" in _absolute_imports(SWEEP / "engine.py")     # the resolution works
