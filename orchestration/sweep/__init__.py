"""Sweep studies: parameter, rate and coupling studies of resolved runs on Dask (`ssmr-cosim sweep`).

`study` parses and expands a study file, `metrics` holds the built-in metrics (pure functions of a result
frame), `engine` runs the study on a local or an existing Dask cluster and writes ``runs.csv``, and `figures`
draws the study. The shipped studies are ``orchestration/sweep/studies/<name>.toml``. docs/sweep.md is the
user's guide.
"""
from __future__ import annotations

from pathlib import Path

__all__ = ["STUDY_DIR", "list_studies", "load_study", "expand_study", "run_sweep"]

STUDY_DIR = Path(__file__).resolve().parent / "studies"
"""Folder of the shipped studies."""


def list_studies() -> list[str]:
    """Names of the shipped studies."""
    return sorted(p.stem for p in STUDY_DIR.glob("*.toml"))


def __getattr__(name: str):
    if name in ("load_study", "expand_study"):
        from . import study
        return getattr(study, name)
    if name == "run_sweep":
        from .engine import run_sweep
        return run_sweep
    raise AttributeError(name)
