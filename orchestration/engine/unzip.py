"""FMU archives extracted once per process: the same archive file gives the same unzip folder.

A pythonfmu library is never unloaded (`orchestration.engine.lifecycle`, PythonFMU #228), so extracting every run's
FMUs afresh left one more copy of each library mapped per run (about 1 MB and 24 mappings per FMU): a sweep
of hundreds of runs in one worker process grew without bound. `extracted` keys the folder on the archive's
resolved path and its `os.stat` identity (device, inode, size, modification and change times in ns), so
every later run loads the library already mapped (``dlopen`` of the same path returns the same handle) and
instantiates it afresh, while a rebuilt or replaced archive (a new inode, size or time) is extracted into a
new folder, never served stale. The folders live under one temporary root removed at interpreter exit.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import threading
from pathlib import Path

import fmpy

__all__ = ["extracted", "archive_key", "cached_folders", "root", "remove_root"]

_LOCK = threading.Lock()
_ROOT: list[str] = []
_FOLDERS: dict[tuple[str, int, int, int, int, int], str] = {}


def archive_key(path: Path | str) -> tuple[str, int, int, int, int, int]:
    """The cache key of an FMU archive: resolved path, device, inode, size, mtime_ns and ctime_ns."""
    resolved = Path(path).resolve()
    st = resolved.stat()
    return (str(resolved), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def root() -> str | None:
    """The temporary folder this process extracts FMUs under (None before the first extraction). A forked
    process that extracts into a folder of its own removes it itself: it ends without the exit handlers."""
    return _ROOT[0] if _ROOT else None


def remove_root() -> None:
    """Remove the extraction folder now (what the exit handler does; for a process that leaves with `os._exit`,
    which runs no exit handler: the console script, a forked child). The mapped libraries stay loaded."""
    with _LOCK:
        if _ROOT:
            shutil.rmtree(_ROOT[0], ignore_errors=True)
            _ROOT.clear()
            _FOLDERS.clear()


def _root() -> str:
    if not _ROOT:
        _ROOT.append(tempfile.mkdtemp(prefix="ssmr-cosim-fmus-"))
        atexit.register(shutil.rmtree, _ROOT[0], True)
    return _ROOT[0]


def extracted(path: Path | str) -> str:
    """The folder the FMU archive `path` is extracted into, extracting it the first time it is asked for.

    Parameters
    ----------
    path : pathlib.Path or str
        An FMU archive.

    Returns
    -------
    str
        The unzip folder (shared by every instance and run of this archive in this process; do not remove it).
    """
    key = archive_key(path)
    with _LOCK:
        folder = _FOLDERS.get(key)
        if folder is not None and os.path.isdir(folder):
            return folder
        folder = os.path.join(_root(), f"{len(_FOLDERS)}_{Path(key[0]).stem}")
        shutil.rmtree(folder, ignore_errors=True)
        fmpy.extract(key[0], unzipdir=folder)
        _FOLDERS[key] = folder
        return folder


def cached_folders() -> dict[tuple[str, int, int, int, int, int], str]:
    """A copy of the cache: archive key -> unzip folder."""
    with _LOCK:
        return dict(_FOLDERS)
