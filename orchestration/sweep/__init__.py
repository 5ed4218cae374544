"""Sweep studies: parameter, rate and coupling studies of resolved runs on Dask (`ssmr-cosim sweep`).

`study` parses and expands a study file (`study.load_study`, `study.expand_study`), `metrics` holds the
built-in metrics (pure functions of a result frame) and the `metrics.Metric` hook through which a client adds
its own, `engine` runs the study on a local or an existing Dask cluster (`engine.run_sweep`), `runs` reads and
writes its ``runs.csv``, and `figures` draws the study. The sweep knows nothing of the rate check or of its
validation (`orchestration.validation` hooks its metrics in). This package module imports none of them (they
import it for `STUDY_DIR`); every module imports its siblings at top level, without a circle
(tests/test_sweep_imports.py). The shipped studies are ``orchestration/sweep/studies/<name>.toml``. docs/sweep.md
is the user's guide.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["STUDY_DIR", "list_studies"]

STUDY_DIR = Path(__file__).resolve().parent / "studies"
"""Folder of the shipped studies."""


def list_studies() -> list[str]:
    """Names of the shipped studies."""
    return sorted(p.stem for p in STUDY_DIR.glob("*.toml"))
