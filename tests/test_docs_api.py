"""Every example of docs/api.md, run in order in one namespace, in an empty folder, as a notebook would."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"

pytestmark = [pytest.mark.fmu, pytest.mark.slow]


def examples() -> list[str]:
    """The ```python blocks of docs/api.md, in order."""
    return re.findall(r"^```python\n(.*?)^```", DOC.read_text(), re.M | re.S)


def test_the_page_has_examples_of_every_function():
    code = "\n".join(examples())
    for name in ("run", "resolve", "analyze", "compare", "sweep"):
        assert f"ssmr_cosim.{name}(" in code, name


def test_every_example_of_the_api_page_runs(ssmr_fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SSMR_COSIM_FMU_DIR", str(ssmr_fmu_dir))
    namespace: dict = {"__name__": "__main__"}
    for k, block in enumerate(examples()):
        try:
            exec(compile(block, f"docs/api.md example {k + 1}", "exec"), namespace)
        except Exception as exc:      # say which example, with its text
            raise AssertionError(f"docs/api.md example {k + 1} failed: {type(exc).__name__}: {exc}\n{block}") from exc
    printed = capsys.readouterr().out
    assert "(4001, 30) ok stable" in printed and "unstable ('growth',)" in printed
