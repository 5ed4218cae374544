"""The rate check as one pipeline: its rule table, its cache keys and what they cover.

- every threshold the check compares with lives in `orchestration.check.rules` (an AST scan of the other modules);
- docs/rate-check.md holds the rule table as `rules.table_markdown` writes it;
- the declared sources (`book.SOURCES`) cover every module a verdict imports;
- an edit of any declared source, in a copy of the tree, gives a verdict computed anew; a second working folder
  reads the first one's verdict from the user cache.
"""
from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from orchestration.check import Case, book, rules, verdict
from orchestration.runspec import RunOptions, resolve_run

ROOT = Path(__file__).resolve().parents[1]
CHECK = ROOT / "orchestration" / "check"
STRUCTURAL = {0, 1, -1, 2}
"""Integers a comparison may hold outside the rule table: a count's start or end, a pair (``axis=(1, 2)``, the two
products a squaring costs). Any other literal in a comparison is a threshold and belongs in the table."""


def _literals_in_comparisons(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.Compare):
            continue
        for part in (node.left, *node.comparators):
            for c in ast.walk(part):
                if (isinstance(c, ast.Constant) and isinstance(c.value, (int, float))
                        and not isinstance(c.value, bool)
                        and not (isinstance(c.value, int) and c.value in STRUCTURAL)
                        and c.value not in (0.0, 1.0)):
                    found.append(f"{path.name}:{c.lineno}: {c.value!r} in `{ast.unparse(node)}`")
    return found


def test_no_threshold_outside_the_rule_table():
    found = [hit for f in sorted(CHECK.glob("*.py")) if f.name != "rules.py" for hit in _literals_in_comparisons(f)]
    assert not found, "numbers compared outside check/rules.py:\n" + "\n".join(found)


def test_the_scan_sees_a_threshold(tmp_path):
    """The scan itself finds a literal compared with (a scan that finds nothing anywhere would pass the test above)."""
    f = tmp_path / "x.py"
    f.write_text("def f(g):\n    return g > 7.5 or abs(g) <= 2\n")
    assert _literals_in_comparisons(f) == ["x.py:2: 7.5 in `g > 7.5 or abs(g) <= 2`"] or \
        [h.split(" in ")[0] for h in _literals_in_comparisons(f)] == ["x.py:2: 7.5"]


def test_rules_refuse_unknown_names_and_non_numbers():
    with pytest.raises(KeyError, match="did you mean 'growth.max'"):
        rules.get("growth.maximum")
    with pytest.raises(KeyError, match="no rate-check rule 'nothing'"):
        with rules.override({"nothing": 1.0}):
            pass
    with pytest.raises(TypeError, match="is not a number"):
        with rules.override({"growth.max": "8"}):
            pass
    before = rules.digest()
    with rules.override({"growth.max": 10.0}):
        assert rules.get("growth.max") == 10.0 and rules.digest() != before
    assert rules.get("growth.max") == 7.5 and rules.digest() == before


def test_the_page_holds_the_rule_table():
    page = (ROOT / "docs" / "rate-check.md").read_text()
    assert rules.table_markdown() in page, "docs/rate-check.md: paste rules.table_markdown() between its markers"
    for name in rules.RULES:
        assert f"`{name}`" in page


def _declared(path: Path) -> bool:
    roots = book._roots()
    return any(path.resolve().is_relative_to(roots[r].resolve()) and path.resolve().match(
        str(roots[r].resolve() / pattern)) for r, pattern in book.SOURCES)


def test_the_declared_sources_cover_what_a_verdict_imports(ssmr_fmu_dir):
    """In a fresh process: a verdict at a limited level (its start co-simulates the FMUs), then every module of
    the project it loaded, and every FMU wrapper source, is among the declared sources."""
    code = (
        "import json, sys\n"
        "from orchestration import compiled\n"
        "compiled.use_model_math(\"auto\")\n"
        "from orchestration.runspec import RunOptions, resolve_run\n"
        "from orchestration.check import Case, verdict\n"
        f"r = resolve_run('paper-tracking-2', RunOptions(level='dynamic', stop_time=2.0, fmu_dir={str(ssmr_fmu_dir)!r}))\n"
        "v = verdict(Case.from_run(r), cache=False)\n"
        "print(json.dumps([getattr(m, '__file__', None) for m in list(sys.modules.values())]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    files = [Path(f) for f in json.loads(out.stdout.strip().splitlines()[-1]) if f]
    roots = book._roots()
    ours = [f for f in files if any(f.resolve().is_relative_to(p.resolve()) for p in roots.values())]
    assert any(f.name == "growth.py" for f in ours)         # the scan saw the check itself
    # what a verdict may import without depending on it: how the run was resolved (the case holds its result)
    # and where things are; none of them computes a number of the verdict
    aside = {"__init__.py", "runspec.py", "scenarios.py", "levels.py", "fmus.py", "compiled.py", "components.py",
             "errors.py", "paper.py", "limits.py", "units.py", "build.py", "native.py", "system_files.py"}
    missing = [str(f) for f in ours if not _declared(f) and f.name not in aside]
    assert not missing, "modules a verdict imports but book.SOURCES does not declare:\n" + "\n".join(missing)
    wrappers = sorted((roots["components"]).glob("ssmr_*.py"))
    assert wrappers and all(_declared(w) for w in wrappers)


@pytest.fixture
def resolve(ssmr_fmu_dir):
    """Resolve a shipped scenario against the FMUs built for the tests."""
    def _resolve(source, **options):
        return resolve_run(source, RunOptions(fmu_dir=ssmr_fmu_dir, **options))
    return _resolve


@pytest.fixture
def tree_copy(tmp_path, monkeypatch):
    """The declared sources' roots copied, and the book's digest taken from the copy."""
    copies = {}
    for name, root in book._roots().items():
        copies[name] = tmp_path / "tree" / name
        shutil.copytree(root, copies[name], ignore=shutil.ignore_patterns("__pycache__", "*.so", "build"))
    monkeypatch.setattr(book, "_roots", lambda: dict(copies))
    book.sources_digest.cache_clear()
    yield copies
    book.sources_digest.cache_clear()


def _kinematic_case(resolve):
    resolved = resolve("paper-tracking-2", level="kinematic")
    case = Case.from_run(resolved)
    return replace(case, system=replace(case.system, stop_time=2.0))


@pytest.mark.parametrize("source", [("orchestration", "check/maps.py"), ("orchestration", "engine/schedule.py"),
                                    ("modelmath", "composition.py"), ("components", "ssmr_kinematic_plant.py")])
def test_an_edited_source_gives_a_verdict_computed_anew(resolve, tree_copy, tmp_path, monkeypatch, source):
    """A comment added to one declared source (in the copy) changes every key: the verdict read from the cache
    before is not found after, and is computed again."""
    monkeypatch.setenv("SSMR_COSIM_CACHE_DIR", str(tmp_path / "cache"))
    book.forget()
    case = _kinematic_case(resolve)
    first = verdict(case, {"kinematic": 60.0})
    book.forget()
    assert verdict(case, {"kinematic": 60.0}).cached
    root, rel = source
    f = tree_copy[root] / rel
    assert f.exists(), f
    f.write_text(f.read_text() + "\n# edited\n")
    book.sources_digest.cache_clear()
    book.forget()
    again = verdict(case, {"kinematic": 60.0})
    assert not again.cached and again.status == first.status and again.growth == first.growth


def test_a_second_folder_reuses_the_first_folders_verdict(resolve, tmp_path, monkeypatch):
    monkeypatch.setenv("SSMR_COSIM_CACHE_DIR", str(tmp_path / "cache"))
    case = _kinematic_case(resolve)
    for n, folder in enumerate(("a", "b")):
        (tmp_path / folder).mkdir()
        monkeypatch.chdir(tmp_path / folder)
        book.forget()
        v = verdict(case, {"kinematic": 60.0})
        assert v.cached == (n == 1)
    assert not list((tmp_path / "a").iterdir()) and not list((tmp_path / "b").iterdir())
    assert list((tmp_path / "cache" / "check").glob("verdicts-*.json"))
