"""docs/validation.md against the data it records: each judged sample's matrix, recomputed from the committed
predictions (the verdicts written before any run was read) and outcomes (the classes of the runs, by hash)."""
from __future__ import annotations

import re
from pathlib import Path

import pandas as pd
import pytest

from orchestration.validation import VALIDATION_DIR as STUDY_DIR

DOC = Path(__file__).resolve().parents[1] / "docs" / "validation.md"
SAMPLES = ("rate-events-holdout", "rate-events-holdout-2", "rate-events-holdout-3", "rate-events-holdout-4")
CLASSES = ("diverged", "chatter-locked", "settled")


def _section(name: str) -> str:
    text = DOC.read_text()
    head = re.search(rf"^## .*`{re.escape(name)}`$", text, re.M)
    assert head, f"docs/validation.md has no entry for {name}"
    rest = text[head.end():]
    end = re.search(r"^## ", rest, re.M)
    return rest[:end.start()] if end else rest


def _documented(section: str) -> dict[str, tuple[int, ...]]:
    rows = {}
    for m in re.finditer(r"^\| (kinematic|motor|dynamic|total) \((\d+)\) \| (.+?) \| (.+?) \|$", section, re.M):
        numbers = [int(x) for x in re.findall(r"\d+", re.sub(r"\(.*?\)", "", m.group(3) + " / " + m.group(4)))]
        rows[m.group(1)] = (int(m.group(2)), *numbers)
    return rows


@pytest.mark.parametrize("name", SAMPLES)
def test_each_judged_sample_is_recorded_as_its_data_says(name):
    section = _section(name)
    seed = re.search(r"--seed (\d+)", (STUDY_DIR / f"{name}.toml").read_text()).group(1)
    assert f"| seed | {seed} |" in section
    predictions = pd.read_csv(STUDY_DIR / f"{name}.predictions.csv", dtype={"check_commit": str})
    outcomes = pd.read_csv(STUDY_DIR / f"{name}.outcomes.csv")
    joined = predictions.merge(outcomes[["run_id", "outcome"]], left_on="run_hash", right_on="run_id")
    assert len(joined) == len(predictions) == 216
    commit = predictions["check_commit"].str.removesuffix("+dirty").unique()
    assert len(commit) == 1 and f"by the check of {commit[0]}" in section
    found = {}
    for level in ("kinematic", "motor", "dynamic", "total"):
        d = joined if level == "total" else joined[joined["level"] == level]
        found[level] = (len(d), *(int(((d["predicted"] == p) & (d["outcome"] == o)).sum())
                                  for p in ("stable", "unstable") for o in CLASSES))
    assert _documented(section) == found
