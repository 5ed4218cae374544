"""A sweep's ``runs.csv``: one row per run (its study values, status and metrics), read and rewritten whole."""
from __future__ import annotations

import csv
from pathlib import Path

from ..engine.errors import ConfigError
from ..files import atomic_write

__all__ = ["RUNS_CSV", "read_runs", "write_runs"]

RUNS_CSV = "runs.csv"
"""The file name of a sweep's table of runs, in its output folder."""


def read_runs(path: Path) -> list[dict[str, str]]:
    """The rows of a ``runs.csv`` as dicts of strings (empty if the file does not exist).

    Raises
    ------
    ConfigError
        If the file has no ``run_id`` column (not a sweep's runs.csv).
    """
    if not path.exists():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None:
            return []
        if "run_id" not in reader.fieldnames:
            raise ConfigError(f"{path} has no run_id column: not the runs.csv of a sweep "
                              "(choose another --out, or remove the file)")
        return [row for row in reader if row.get("run_id")]


def write_runs(path: Path, columns: list[str], rows: list[dict[str, str]]) -> None:
    """Write `rows` (the `columns`, in order; other keys ignored) as the ``runs.csv`` at `path`, atomically."""
    def write(fh) -> None:
        writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    atomic_write(path, write)
