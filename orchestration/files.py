"""Atomic file writes: every result, sidecar, table, figure, export and cache of this project goes through
`atomic_write` (or `atomic_write_all` for files that must appear together).

A write goes to a temporary file beside the target (``.<name>.<pid>.<random>.tmp``), is flushed and fsynced,
then replaces the target with `os.replace`: an existing file is never left half-overwritten, even by a
SIGKILL. A killed write's stale temporary file is removed by the next write to the same place
(`clean_stale_temporaries`). Files get the mode the umask gives, not mkstemp's 0600.
"""

from __future__ import annotations

import glob
import os
import tempfile
from collections.abc import Callable, Sequence
from os import PathLike
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_write", "atomic_write_all", "clean_stale_temporaries"]

Writer = Callable[[IO[Any]], Any]
"""``write(file)``: writes the content into an open file (text, or binary with ``binary=True``)."""


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def clean_stale_temporaries(path: str | PathLike[str]) -> list[Path]:
    """Remove the temporary files a killed write to `path` left behind; return them.

    A temporary file of `atomic_write` is ``.<name>.<pid>.<random>.tmp`` beside `path`; it is stale when
    process ``<pid>`` no longer exists (a live writer's files are left alone).
    """
    path = Path(path)
    removed = []
    try:
        candidates = list(path.parent.glob(f".{glob.escape(path.name)}.*.tmp"))
    except OSError:
        return removed
    for tmp in candidates:
        middle = tmp.name[len(path.name) + 2:-len(".tmp")]
        pid = middle.split(".", 1)[0]
        if pid.isdigit() and not _pid_alive(int(pid)):
            try:
                tmp.unlink()
                removed.append(tmp)
            except OSError:
                pass
    return removed


def atomic_write(path: str | PathLike[str], write: Writer, binary: bool = False, *, mkdir: bool = False) -> Path:
    """Write `path` atomically through ``write(file)``: a temporary file beside it, fsync, then `os.replace`.

    The file gets the mode of a file created under the current umask (``0o666 & ~umask``), not mkstemp's
    0600. Stale temporary files of an earlier killed write to `path` are removed first
    (`clean_stale_temporaries`). If anything fails, `path` is untouched and the temporary file is removed.

    Parameters
    ----------
    path : path-like
        The file to write.
    write : callable
        ``write(file)`` writes the content into the open temporary file.
    binary : bool
        Open the temporary file in binary mode (else text, UTF-8, no newline translation).
    mkdir : bool
        Create the parent folders first.

    Returns
    -------
    pathlib.Path
        `path`.
    """
    return atomic_write_all([(path, write, binary)], mkdir=mkdir)[0]


def atomic_write_all(files: Sequence[tuple[str | PathLike[str], Writer, bool]], *, mkdir: bool = False) -> list[Path]:
    """Write several files as `atomic_write` does, all temporary files first, then replace them in order.

    Parameters
    ----------
    files : sequence of (path, write, binary)
        As `atomic_write`'s arguments.
    mkdir : bool
        Create the parent folders first.

    Returns
    -------
    list of pathlib.Path
        The paths, in order.
    """
    paths = [Path(p) for p, _, _ in files]
    temporaries: list[Path] = []
    try:
        for path, (_, write, binary) in zip(paths, files):
            if mkdir:
                path.parent.mkdir(parents=True, exist_ok=True)
            temporaries.append(_write_temporary(path, write, binary))
        for tmp, path in zip(temporaries, paths):
            os.replace(tmp, path)
    finally:
        for tmp in temporaries:
            tmp.unlink(missing_ok=True)
    return paths


def _write_temporary(path: Path, write: Writer, binary: bool = False) -> Path:
    """Write through `write(file)` into a temporary file next to `path`; return the temporary path."""
    clean_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with (os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8", newline="")) as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)
