"""Result files: a full-precision CSV of the recorded frame plus a JSON sidecar describing the run.

Both files are written atomically (`orchestration.files.atomic_write_all`: temporary files in the same folder,
then `os.replace`), so an existing result is never left half-overwritten; a killed write's stale temporary file
is removed by the next write to the same place. Files get the mode the umask gives. `check_outputs` checks every output path of a command
before it starts (writable, not an input, no two outputs the same file); a write that still fails after a run
goes to `fallback_path`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import platform
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from importlib import metadata
from os import PathLike
from pathlib import Path
from typing import Any

import pandas as pd

from .engine.errors import ConfigError
from .engine.master import CosimResult
from .files import atomic_write_all

__all__ = ["write_result", "read_result", "sidecar_path", "package_versions", "check_outputs", "fallback_path"]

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


def _writable_folder(folder: Path, role: str, path: Path) -> None:
    """Refuse `path` unless its folder exists as a writable folder or can be created."""
    probe = folder
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(f"{role} {path}: cannot create its folder: {probe} is a file, not a folder")
    try:  # a real write tells more than os.access (root, read-only mounts, ACLs)
        fd, name = tempfile.mkstemp(dir=probe, prefix=".ssmr-cosim-probe.", suffix=".tmp")
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        what = "folder" if probe == folder else f"folder {folder} (its existing parent {probe})"
        raise ConfigError(f"{role} {path}: the {what} is not writable ({exc.strerror or exc}); "
                          "choose another path") from None


def check_outputs(outputs: Iterable[tuple[str, str | PathLike[str]]],
                  inputs: Iterable[str | PathLike[str]] = ()) -> None:
    """Check, before any work, that every output of a command can be written and harms nothing.

    Parameters
    ----------
    outputs : iterable of (role, path)
        What the command will write, e.g. ``("CSV", "results/x.csv")``, ``("sidecar", "results/x.json")``.
    inputs : iterable of path-like
        The files the command reads (a scenario or system file, a result CSV): none may be overwritten.

    Raises
    ------
    ConfigError
        If an output is a folder, cannot be created (a parent is a file) or written (read-only folder or
        file), is an input of the command, or is the same file as another output.
    """
    seen: dict[Path, str] = {}
    resolved_inputs = {}
    for item in inputs:
        if item is None:
            continue
        try:
            resolved_inputs[Path(item).resolve()] = Path(item)
        except OSError:
            pass
    for role, raw in outputs:
        path = Path(raw)
        if path.is_dir():
            raise ConfigError(f"{role} {path} is a folder; give a file path (e.g. {path / 'result'}"
                              f"{path.suffix or '.csv'})")
        if path.exists() and not os.access(path, os.W_OK):
            raise ConfigError(f"{role} {path}: the file exists and is not writable")
        _writable_folder(path.parent, role, path)
        key = path.resolve()
        if key in resolved_inputs:
            raise ConfigError(f"{role} {path} is an input of this command ({resolved_inputs[key]}); writing it "
                              "would destroy the input: choose another output path")
        if key in seen:
            raise ConfigError(f"{role} {path} is the same file as the {seen[key]}; choose another path "
                              "(a result CSV's sidecar is the same name with .json)")
        seen[key] = f"{role} {path}"


def fallback_path(path: str | PathLike[str]) -> Path:
    """Where a result goes when `path` cannot be written after a run: $TMPDIR/ssmr-cosim-rescued/."""
    path = Path(path)
    folder = Path(tempfile.gettempdir()) / "ssmr-cosim-rescued"
    folder.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return folder / f"{path.stem}-{stamp}-{os.getpid()}{path.suffix or '.csv'}"


def write_result(
    result: CosimResult,
    csv_path: str | PathLike[str],
    sidecar: Mapping[str, Any] | None = None,
    on_fallback: Callable[[Path, str, Path], None] | None = None,
) -> tuple[Path, Path]:
    """Write the recorded frame as CSV and the run's description as a JSON sidecar.

    The sidecar's ``status`` is the run's (`CosimResult.status`: ``ok``, ``ended_by_fmu``, ``discard``,
    ``error``, ``fatal``, ``nan``, ``crashed``, ``timed_out``, ``interrupted``); after a crash or a call timeout
    its ``failure`` says where: ``instance``, ``call`` (the FMI function), ``time`` [s] and ``cause``
    (``SIGSEGV``, ``abort``, ``exit 7``, ``call timeout``).

    Parameters
    ----------
    result : CosimResult
        The run, successful or not (a failed run writes the rows recorded before the failure).
    csv_path : str or path-like
        The CSV file; its folder is created if needed. The sidecar is `sidecar_path` of it.
    sidecar : mapping, optional
        Extra entries for the JSON sidecar, e.g. the scenario and the command line. Keys that clash with the
        entries written here are overridden by them.
    on_fallback : callable, optional
        If given, a write that fails (OSError: the folder vanished or became read-only, the disk is full) is
        written to `fallback_path` instead and ``on_fallback(requested, reason, written)`` is called; without
        it the OSError propagates. Either way an existing result at `csv_path` is left intact.

    Returns
    -------
    tuple of pathlib.Path
        The CSV and JSON paths.
    """
    csv_path = Path(csv_path)
    json_path = sidecar_path(csv_path)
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
        "fmu_seconds": _finite_or_none(result.fmu_seconds),
        "setup_seconds": result.setup_seconds,
        "overhead": _finite_or_none(result.overhead),
        "steps": dict(result.steps),
        "versions": package_versions(),
        "fmus": {name: dict(meta) for name, meta in result.fmus.items()},
    }
    call = getattr(result.error, "call", "")
    if call:   # crashed or timed_out: what the master was doing when its process ended
        ours["failure"] = {"instance": result.error.instance, "call": call, "time": result.error.time,
                           "cause": result.error.cause}
    clashes = sorted(set(info) & set(ours))
    if clashes:
        logger.warning("sidecar entries %s are replaced by the run's own", ", ".join(clashes))
    info.update(ours)
    text = json.dumps(info, indent=2, default=str)

    try:
        return _write_pair(result, csv_path, json_path, text)
    except OSError as exc:
        if on_fallback is None:
            raise
        rescued = fallback_path(csv_path)
        info["csv"] = rescued.name
        info["write_error"] = f"{csv_path}: {exc.strerror or exc}"
        pair = _write_pair(result, rescued, sidecar_path(rescued), json.dumps(info, indent=2, default=str))
        on_fallback(csv_path, str(exc.strerror or exc), pair[0])
        return pair


def _write_pair(result: CosimResult, csv_path: Path, json_path: Path, text: str) -> tuple[Path, Path]:
    """Write the CSV and the sidecar through temporary files, then replace both (`files.atomic_write_all`)."""
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    pair = atomic_write_all([(csv_path, lambda f: _write_frame(result.frame, f), False),
                             (json_path, lambda f: f.write(text + "\n"), False)])
    return pair[0], pair[1]


def _write_frame(frame: pd.DataFrame, file: Any) -> None:
    """The CSV text of a result frame (full precision)."""
    frame.to_csv(file, index=False, float_format="%.17g")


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
