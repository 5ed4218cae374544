"""The user cache: one folder per user for what the project computes once and reuses, shared by every checkout
and working folder, bounded in size.

Where: ``$SSMR_COSIM_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/ssmr-cosim`` (``~/.cache/ssmr-cosim`` when
XDG_CACHE_HOME is unset or not absolute, as the XDG base directory specification says). Read at each call.

What: one sub-folder per kind (`KINDS`): ``check`` (the rate check's trajectories and verdicts, keyed by
everything a verdict depends on), ``compiled`` (the model math compiled by mypyc, keyed by its sources) and
``fmus`` (FMUs built for an installed copy). An entry is a direct child of a kind's folder, a file or a folder.

Bound: ``$SSMR_COSIM_CACHE_MAX`` bytes (a number with an optional K, M or G suffix, powers of 1000; default `DEFAULT_MAX`).
`evict` removes whole entries, the least recently used first (by modification time: `touch` marks a reuse),
until the cache is within it; the writers of entries call it after each write. Entries are keyed by content,
so a removed entry is computed again when next needed, never read stale.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

__all__ = ["HOME_ENV", "MAX_ENV", "DEFAULT_MAX", "KINDS", "Entry", "home", "folder", "max_bytes", "entries",
           "usage", "touch", "evict", "clear", "parse_size"]

HOME_ENV = "SSMR_COSIM_CACHE_DIR"
MAX_ENV = "SSMR_COSIM_CACHE_MAX"
DEFAULT_MAX = 2 * 10 ** 9
"""Default bound of the whole cache [bytes]: 2 GB (a compiled model math is about 10 MB, a rate check's
trajectory of a 40 s motor-level run about 5 MB)."""
KINDS = ("check", "compiled", "fmus")
"""The kinds of entries, each a sub-folder of `home`."""

_UNITS = {"": 1, "K": 10 ** 3, "M": 10 ** 6, "G": 10 ** 9}


def home() -> Path:
    """The cache's folder (see the module docstring); not created here."""
    env = os.environ.get(HOME_ENV, "").strip()
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    return (Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache") / "ssmr-cosim"


def folder(kind: str) -> Path:
    """The folder of one kind of entries (`KINDS`); not created here.

    Raises
    ------
    ValueError
        For a kind not in `KINDS`.
    """
    if kind not in KINDS:
        raise ValueError(f"cache kind {kind!r}: expected one of {', '.join(KINDS)}")
    return home() / kind


def parse_size(text: str) -> int:
    """Bytes of a size such as ``500M``, ``2G`` or ``1048576``.

    Raises
    ------
    ValueError
        Naming the text and the form expected.
    """
    raw = str(text).strip().upper().removesuffix("B")
    unit = raw[-1:] if raw[-1:] in _UNITS and raw[-1:] else ""
    number = raw[:-1] if unit else raw
    try:
        value = float(number)
    except ValueError:
        raise ValueError(f"cache size {text!r}: expected a number of bytes with an optional K, M or G suffix "
                         "(for example 500M or 2G)") from None
    if not value >= 0 or value == float("inf"):
        raise ValueError(f"cache size {text!r}: expected a finite size >= 0")
    return int(value * _UNITS[unit])


def max_bytes() -> int:
    """The bound of the cache [bytes]: ``$SSMR_COSIM_CACHE_MAX`` or `DEFAULT_MAX`.

    Raises
    ------
    ValueError
        When the variable is set to something that is not a size.
    """
    env = os.environ.get(MAX_ENV, "").strip()
    if not env:
        return DEFAULT_MAX
    try:
        return parse_size(env)
    except ValueError as exc:
        raise ValueError(f"{MAX_ENV}: {exc}") from None


@dataclass(frozen=True)
class Entry:
    """One entry of the cache: its kind, path, size [bytes] and last use (modification time [s])."""

    kind: str
    path: Path
    size: int
    used: float


def _size(path: Path) -> int:
    try:
        if path.is_dir() and not path.is_symlink():
            return sum(f.stat().st_size for f in path.rglob("*") if f.is_file() and not f.is_symlink())
        return path.lstat().st_size
    except OSError:          # removed meanwhile (another process evicted it)
        return 0


def entries(kinds: tuple[str, ...] = KINDS) -> list[Entry]:
    """Every entry of `kinds`, least recently used first."""
    out = []
    for kind in kinds:
        try:
            children = list(folder(kind).iterdir())
        except OSError:
            continue
        for child in children:
            try:
                used = child.lstat().st_mtime
            except OSError:
                continue
            out.append(Entry(kind, child, _size(child), used))
    return sorted(out, key=lambda e: e.used)


def usage() -> dict[str, tuple[int, int]]:
    """By kind: (entries, bytes)."""
    out = {kind: (0, 0) for kind in KINDS}
    for e in entries():
        n, size = out[e.kind]
        out[e.kind] = (n + 1, size + e.size)
    return out


def touch(path: Path) -> None:
    """Mark the entry `path` (or the entry holding it) as used now, so `evict` keeps it longer."""
    try:
        os.utime(path)
    except OSError:
        pass


def _remove(path: Path) -> bool:
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
        return True
    except FileNotFoundError:
        return True
    except OSError:
        return False


def evict(limit: int | None = None, keep: Path | None = None) -> list[Path]:
    """Remove entries, least recently used first, until the cache holds at most `limit` bytes (default
    `max_bytes`); `keep`, the entry just written, goes last. Returns the paths removed."""
    limit = max_bytes() if limit is None else int(limit)
    found = entries()
    if keep is not None:
        keep = Path(keep)
        found.sort(key=lambda e: e.path == keep)   # stable: the rest stay oldest first
    total = sum(e.size for e in found)
    removed = []
    for e in found:
        if total <= limit:
            break
        if _remove(e.path):
            total -= e.size
            removed.append(e.path)
    return removed


def clear(kinds: tuple[str, ...] = KINDS) -> tuple[int, int]:
    """Remove every entry of `kinds`; returns (entries, bytes) removed."""
    n = size = 0
    for e in entries(kinds):
        if _remove(e.path):
            n, size = n + 1, size + e.size
    return n, size
