"""House rules checked on the source: one way to write a file (`orchestration.files.atomic_write`) and one
figure idiom (`orchestration.plots.new_figure`, no pyplot, no switch of the global backend)."""

from __future__ import annotations

import re
from pathlib import Path

import orchestration

ROOT = Path(orchestration.__file__).parent
SOURCES = sorted(p for p in ROOT.rglob("*.py"))


def _offenders(pattern: str, allowed: set[str]) -> list[str]:
    rx = re.compile(pattern)
    return [f"{p.relative_to(ROOT)}:{n}" for p in SOURCES if p.relative_to(ROOT).as_posix() not in allowed
            for n, line in enumerate(p.read_text().splitlines(), 1) if rx.search(line)]


def test_no_hand_written_temporary_and_rename():
    # a rename onto the target (Path.replace / os.replace / os.rename) is atomic_write's alone
    assert not _offenders(r"os\.replace\(|os\.rename\(|\btmp\w*\.replace\(|\.with_suffix\([^)]*\.tmp", {"files.py"})


def test_one_figure_idiom():
    assert not _offenders(r"matplotlib\.use\(|import matplotlib\.pyplot|from matplotlib import pyplot", set())
