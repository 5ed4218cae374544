"""The engine is generic: nothing under orchestration/engine/ imports the robot's model math, the scenarios,
the analysis, the sweep, or any other part of orchestration (its imports, top level and lazy, stay inside it)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import orchestration.engine

ENGINE = Path(orchestration.engine.__file__).parent
FORBIDDEN = ("modelmath", "ssmr_components", "orchestration.scenarios", "orchestration.analysis",
             "orchestration.check",
             "orchestration.sweep", "orchestration.runspec", "orchestration.bench")


def _imports(path: Path) -> list[str]:
    """Every module a file imports (relative imports resolved), top level and inside functions."""
    package = "orchestration.engine"
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                module = f"{base}.{node.module}" if node.module else base
                found += [module] if node.module else [f"{base}.{alias.name}" for alias in node.names]
            else:
                found.append(node.module or "")
    return found


def test_engine_imports_stay_inside_it():
    modules = sorted(ENGINE.glob("*.py"))
    assert len(modules) >= 12
    outside = {(p.name, m) for p in modules for m in _imports(p)
               if (m == "orchestration" or m.startswith("orchestration.")) and not m.startswith("orchestration.engine")
               or m.split(".")[0] in ("modelmath", "ssmr_components", "control", "dask", "distributed")}
    assert not outside, f"the engine imports outside itself: {sorted(outside)}"


def test_importing_the_engine_loads_nothing_of_the_robot():
    code = ("import sys, orchestration.engine as e; e.run_system; "
            "print('\\n'.join(sorted(sys.modules)))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    bad = [m for m in loaded if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)]
    assert not bad, bad
    assert not [m for m in loaded if m.startswith("orchestration.") and not m.startswith("orchestration.engine")]
