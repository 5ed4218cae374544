"""The check's cache: a case's points and its book of verdicts in the user cache (`orchestration.usercache`, kind
``check``), keyed by a digest of the case, the rule table and every source in `SOURCES` (hashed once per process).

Files: ``points-<key>.npz`` (`trajectory.Points.arrays`) and ``verdicts-<key>.json`` (`decision.Verdict.to_dict`
by rates and scheme; and the slowest rates found).
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import zipfile
from pathlib import Path
from typing import Mapping

import numpy as np

from . import rules

__all__ = ["SOURCES", "sources_digest", "case_key", "Book", "book_of", "forget"]

SOURCES: tuple[tuple[str, str], ...] = (
    ("orchestration", "check/*.py"),
    ("orchestration", "engine/*.py"),
    ("orchestration", "usercache.py"),
    ("orchestration", "files.py"),
    ("modelmath", "*.py"),
    ("components", "ssmr_*.py"),
    ("components", "fmukit/*.py"),
)
"""Every source a verdict depends on, as (root, glob): ``orchestration`` and ``modelmath`` are those packages'
folders, ``components`` the FMU sources' (components/ in a checkout, ``ssmr_components`` installed). A test
compares the list with the modules a verdict imports and the wrappers its co-simulated start runs."""

GROWTHS_KEPT = 32
"""Growths a `Book` keeps in memory (a search judges about ten rates)."""


def _roots() -> dict[str, Path]:
    import modelmath
    import orchestration
    from orchestration.fmus import COMPONENTS_DIR
    return {"orchestration": Path(orchestration.__file__).parent, "modelmath": Path(modelmath.__file__).parent,
            "components": COMPONENTS_DIR}


@functools.cache
def sources_digest() -> str:
    """A digest of every file of `SOURCES` (names relative to their root, and bytes), read once per process."""
    roots = _roots()
    h = hashlib.sha256()
    for root, pattern in SOURCES:
        for f in sorted(roots[root].glob(pattern)):
            h.update(f"{root}/{f.relative_to(roots[root]).as_posix()}".encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def case_key(case) -> str:
    """The key of a case's points and book: models, parameters (step_hint aside: one set for every motor rate),
    connections, start and stop time, the rules and the sources."""
    h = hashlib.sha256()
    for inst in case.system.instances:
        params = {k: v for k, v in sorted(inst.parameters.items()) if k != "step_hint"}
        h.update(repr((inst.name, case.models[inst.name], params)).encode())
    h.update(repr(sorted((c.source, c.target) for c in case.system.connections)).encode())
    h.update(repr((float(case.system.start_time), float(case.system.stop_time))).encode())
    h.update(rules.digest().encode())
    h.update(sources_digest().encode())
    return h.hexdigest()[:20]


def _folder(cache: bool | Path | str | None) -> Path | None:
    if cache is True:
        from orchestration import usercache
        return usercache.folder("check")
    return None if cache in (False, None) else Path(cache)


class Book:
    """A case's points (read from the cache, or computed and kept there on first use), the growths computed in
    this process, and its book of verdicts. `cache`: True for the user cache, a folder, or None for none."""

    def __init__(self, case, cache: bool | Path | str | None = True):
        self.case = case
        self.after = rules.get("points.start_window") if case.actuation is not None else None
        """Where the growth is judged from (the levels with an actuation limit: after the co-simulated start)."""
        folder = _folder(cache)
        key = case_key(case) if folder is not None else None
        self.points_path = folder / f"points-{key}.npz" if key else None
        self.book_path = folder / f"verdicts-{key}.json" if key else None
        self._points = None
        self._growths: dict[str, object] = {}
        self.seconds = 0.0
        """Time spent computing (not reading) the points [s]."""

    @property
    def cached(self) -> bool:
        """Whether the points are in the cache already."""
        return self.points_path is not None and self.points_path.exists()

    @property
    def points(self):
        """The case's `trajectory.Points`."""
        if self._points is None:
            self._points = self._read_points()
            if self._points is None:
                from .growth import one_thread
                from .trajectory import compute_points
                with one_thread():
                    self._points = compute_points(self.case, self.after)
                self.seconds = self._points.seconds
                self._write(self.points_path, lambda f: np.savez_compressed(f, **self._points.arrays()), True)
        return self._points

    def _read_points(self):
        if not self.cached:
            return None
        from .trajectory import Points, point_times
        try:
            with np.load(self.points_path) as data:
                t0, _ = point_times(float(self.case.system.start_time), float(self.case.system.stop_time), self.after)
                pts = Points.from_arrays(self.case, {k: data[k] for k in data.files}, t0)
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
            return None                     # unreadable: computed again
        self._touch(self.points_path)
        return pts

    def growth(self, rates: Mapping[str, float], scheme: str, stop_over: float | None = None):
        """`growth.growth` along the points at `rates` with `scheme` (thresholds ``growth.max``), computed once per
        rates and scheme in this process. `stop_over`: the composition may stop once a running excess reaches it; a
        growth that did not stop is the whole one and serves every later call."""
        from .growth import growth
        key = self.key(rates, scheme)
        if key in self._growths:
            return self._growths[key]
        part = f"{key}|{stop_over!r}"
        if stop_over is not None and part in self._growths:
            return self._growths[part]
        g = growth(self.points, rates, scheme, thresholds=(rules.get("growth.max"),), stop_over=stop_over)
        if len(self._growths) >= GROWTHS_KEPT:
            self._growths.pop(next(iter(self._growths)))
        self._growths[part if math.isfinite(g.stopped) else key] = g
        return g

    @staticmethod
    def key(rates: Mapping[str, float], scheme: str) -> str:
        return scheme + "|" + ",".join(f"{k}={float(rates[k])!r}" for k in sorted(rates))

    def known(self) -> dict:
        """The book's entries by key (an unreadable or foreign book is empty)."""
        if self.book_path is None or not self.book_path.exists():
            return {}
        try:
            data = json.loads(self.book_path.read_text())
        except (OSError, ValueError):
            return {}
        self._touch(self.book_path)
        return data if isinstance(data, dict) else {}

    def entry(self, key: str) -> dict | None:
        """The record kept under `key` (a `decision.Verdict.to_dict`), or None."""
        entry = self.known().get(key)
        return entry if isinstance(entry, dict) else None

    def store(self, key: str, entry: dict) -> None:
        if self.book_path is None:
            return
        known = self.known()
        known[key] = entry
        self._write(self.book_path, lambda f: f.write(json.dumps(known, indent=1)), False)

    def _write(self, path: Path | None, writer, binary: bool) -> None:
        if path is None:
            return
        from orchestration import usercache
        from orchestration.files import atomic_write
        atomic_write(path, writer, binary=binary, mkdir=True)
        if path.parent == usercache.folder("check"):
            usercache.evict(keep=path)

    @staticmethod
    def _touch(path: Path) -> None:
        from orchestration import usercache
        usercache.touch(path)


_MEMO: dict[str, Book] = {}
"""The book in use in this process, by its file (a study asks for many rates of one case)."""


def book_of(case, cache: bool | Path | str | None = True) -> Book:
    """The `Book` of a case, shared within the process by file."""
    book = Book(case, cache)
    if book.book_path is None:
        return book
    key = str(book.book_path)
    if key not in _MEMO:
        _MEMO.clear()            # one case at a time is enough to keep in memory
        _MEMO[key] = book
    return _MEMO[key]


def forget() -> None:
    """Drop the points this process holds (a later verdict reads them from the cache, or computes them)."""
    _MEMO.clear()
