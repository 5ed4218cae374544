"""Result files: a full-precision CSV of the recorded frame plus a JSON sidecar describing the run.

Both files are written atomically (a temporary file in the same folder, then `os.replace`), so an existing
result is never left half-overwritten.
"""

from __future__ import annotations

import json
import logging
import math
import os
import platform
import tempfile
from collections.abc import Mapping
from importlib import metadata
from os import PathLike
from pathlib import Path
from typing import Any

import pandas as pd

from .errors import ConfigError
from .master import CosimResult

__all__ = ["write_result", "read_result", "sidecar_path", "package_versions"]

logger = logging.getLogger(__name__)

_PACKAGES = ("numpy", "pandas", "fmpy", "pythonfmu")
_EXACT_FLOATS = {} if int(pd.__version__.split(".")[0]) >= 3 else {"float_precision": "round_trip"}
"""read_csv options that parse ``%.17g`` floats exactly (the default parser does from pandas 3 on)."""


def sidecar_path(csv_path: str | PathLike[str]) -> Path:
    """Return the JSON sidecar path of a result CSV: same folder and name, suffix ``.json``."""
    return Path(csv_path).with_suffix(".json")


def package_versions() -> dict[str, str | None]:
    """Return the installed versions of Python and of the numerical and FMI packages (None if absent)."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _atomic_write(path: Path, write: Any) -> Path:
    """Write through `write(file)` into a temporary file next to `path`; return the temporary path."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def write_result(
    result: CosimResult,
    csv_path: str | PathLike[str],
    sidecar: Mapping[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write the recorded frame as CSV and the run's description as a JSON sidecar.

    Parameters
    ----------
    result : CosimResult
        The run, successful or not (a failed run writes the rows recorded before the failure).
    csv_path : str or path-like
        The CSV file; its folder is created if needed. The sidecar is `sidecar_path` of it.
    sidecar : mapping, optional
        Extra entries for the JSON sidecar, e.g. the scenario and the command line. Keys that clash with the
        entries written here are overridden by them.

    Returns
    -------
    tuple of pathlib.Path
        The CSV and JSON paths.
    """
    csv_path = Path(csv_path)
    json_path = sidecar_path(csv_path)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    info: dict[str, Any] = dict(sidecar or {})
    ours = {
        "csv": csv_path.name,
        "success": result.success,
        "status": result.status,
        "message": result.message,
        "messages": [list(m) for m in result.messages],
        "rows": int(len(result.frame)),
        "columns": [str(c) for c in result.frame.columns],
        "base_step": result.base_step,
        "wall_seconds": result.wall_seconds,
        "fmu_seconds": result.fmu_seconds,
        "setup_seconds": result.setup_seconds,
        "overhead": _finite_or_none(result.overhead),
        "steps": dict(result.steps),
        "versions": package_versions(),
        "fmus": {name: dict(meta) for name, meta in result.fmus.items()},
    }
    clashes = sorted(set(info) & set(ours))
    if clashes:
        logger.warning("sidecar entries %s are replaced by the run's own", ", ".join(clashes))
    info.update(ours)
    text = json.dumps(info, indent=2, default=str)

    tmp_csv = _atomic_write(csv_path, lambda f: result.frame.to_csv(f, index=False, float_format="%.17g"))
    try:
        tmp_json = _atomic_write(json_path, lambda f: f.write(text + "\n"))
    except BaseException:
        tmp_csv.unlink(missing_ok=True)
        raise
    os.replace(tmp_csv, csv_path)
    os.replace(tmp_json, json_path)
    return csv_path, json_path


def read_result(csv_path: str | PathLike[str]) -> pd.DataFrame:
    """Read a result CSV written by `write_result`, with floats exactly as written.

    Parameters
    ----------
    csv_path : str or path-like
        The CSV file.

    Returns
    -------
    pandas.DataFrame
        Columns ``time`` then ``<instance>.<variable>``.

    Raises
    ------
    ConfigError
        If the file cannot be read or has no leading ``time`` column.
    """
    path = Path(csv_path)
    try:
        frame = pd.read_csv(path, **_EXACT_FLOATS)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ConfigError(f"cannot read result {path}: {exc}") from exc
    if len(frame.columns) == 0 or frame.columns[0] != "time":
        raise ConfigError(f"result {path} has no leading 'time' column (columns: {', '.join(frame.columns)})")
    return frame
