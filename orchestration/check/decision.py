"""The verdict: `decide` makes it of the findings (the one place a verdict is decided), `judge` evaluates them,
`verdict` reads it from the book or judges it."""
from __future__ import annotations

import enum
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

from .case import rates_text
from .findings import KINDS, Finding, Judging, evaluate

__all__ = ["Status", "Verdict", "decide", "judge", "verdict", "profile"]


class Status(str, enum.Enum):
    """The verdict on some rates: the run is predicted to keep its loops stable, or not."""

    STABLE = "stable"
    UNSTABLE = "unstable"


def decide(found: list[Finding]) -> tuple[Status, float, str]:
    """(status, first time, message) of the findings: unstable if any finding is, the first time the earliest of
    theirs; the message joins the findings that decide (all of them when stable)."""
    bad = [f for f in found if f.unstable]
    if bad:
        return Status.UNSTABLE, min(f.first_time for f in bad), "; ".join(f.text for f in bad)
    return Status.STABLE, math.nan, "; ".join(f.text for f in found)


@dataclass
class Verdict:
    """The check's verdict at some rates."""

    status: Status
    findings: tuple[Finding, ...]
    message: str
    """One line: why."""
    rates: dict = field(default_factory=dict)
    scheme: str = "gauss_seidel"
    first_time: float = math.nan
    """First time [s] the loop is predicted to lose stability (nan if never)."""
    growth: float = 0.0
    """Excess growth [e-folds] (`growth.Growth.growth`)."""
    t_from: float = math.nan
    t_to: float = math.nan
    mode: str = ""
    """Where the growth is: the interval and the sampled loop's leading exponent there ("" unless it decides)."""
    events: int = 0
    cached: bool = False
    seconds: float = 0.0
    """Time this verdict took (read back: the time to read it)."""

    @property
    def stable(self) -> bool:
        return self.status is Status.STABLE

    @property
    def kinds(self) -> list[str]:
        """The kinds of the findings that make it unstable."""
        return [f.kind for f in self.findings if f.unstable]

    @property
    def at_every_rate(self) -> bool:
        """Whether a finding that does not depend on the rates makes it unstable: no rate is stable."""
        return any(f.unstable and not KINDS[f.kind].rate_dependent for f in self.findings)

    @property
    def start(self) -> str:
        """How the start was judged ("" where it was not co-simulated)."""
        return next((f.text for f in self.findings if f.kind == "start"), "")

    def summary(self) -> str:
        return f"rates {rates_text(self.rates)} ({self.scheme}): whole horizon {self.status.value}: {self.message}"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["status"] = self.status.value
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Verdict":
        """A verdict `to_dict` wrote (KeyError or TypeError if it is not one)."""
        names = set(cls.__dataclass_fields__)
        kw = {k: v for k, v in d.items() if k in names}
        kw["status"] = Status(kw["status"])
        kw["findings"] = tuple(Finding(**f) for f in kw["findings"])
        return cls(**kw)


def known_verdict(book, key: str) -> Verdict | None:
    """The verdict `book` keeps under `key`, or None (none kept, or a record this code cannot read)."""
    entry = book.entry(key)
    try:
        return None if entry is None else Verdict.from_dict(entry)
    except (KeyError, TypeError, ValueError):
        return None


def judge(book, case, rates: Mapping[str, float], cosimulate: bool = True, stop_over: float | None = None) -> Verdict:
    """The verdict of `case` at `rates` [Hz by instance, every instance] over the points of `book` (a
    `book.Book`; its case may be another with the same points: the other coupling, another motor rate, so the
    co-simulated start runs `case`). Without `cosimulate` only the kinds that need no co-simulation are
    evaluated (the search's first pass); `stop_over`: the growth may stop composing once it reaches that many
    e-folds (its text then says "at least")."""
    from .start import StartInBackground
    t0 = time.perf_counter()
    needs_start = cosimulate and case.actuation is not None and any(k.cosimulates for k in KINDS.values())
    background = StartInBackground(case, rates) if needs_start else None
    try:
        points = book.points
        g = book.growth(rates, case.scheme, stop_over)
        found = evaluate(Judging(case, points, g, background), cosimulate)
    finally:
        if background is not None:
            background.close()
    status, first, message = decide(found)
    v = Verdict(status, tuple(found), message, dict(rates), case.scheme, first, g.growth, g.t_from, g.t_to,
                events=g.events)
    if not v.stable and "growth" in v.kinds:
        v.mode = (f"growth from t = {g.t_from:.4g} s to {g.t_to:.4g} s over {g.directions} direction(s), "
                  f"peak excess rate {g.peak_rate:.4g} 1/s at t = {g.t_peak:.4g} s")
    v.seconds = time.perf_counter() - t0
    return v


def verdict(case, rates: Mapping[str, float] | None = None, *, cache=True) -> Verdict:
    """The verdict of `case` at its rates, or at `rates` [Hz by instance; the others keep theirs]: read from the
    book when judged before (``cached``), else judged and kept there. `cache`: True for the user cache, a folder,
    or None. Raises ValueError for a rate of an unknown instance or one that is not a finite number > 0."""
    from .book import book_of
    t0 = time.perf_counter()
    rates = case.resolve_rates(rates)
    book = book_of(case, cache)
    key = book.key(rates, case.scheme)
    known = known_verdict(book, key)
    if known is not None:
        known.cached, known.seconds = True, time.perf_counter() - t0
        return known
    v = judge(book, case, rates)
    v.seconds = time.perf_counter() - t0
    book.store(key, v.to_dict())
    return v


def profile(case, rates: Mapping[str, float] | None = None, *, cache=True):
    """The whole growth (`growth.Growth`) of `case` at its rates (or `rates`), for a figure or a table."""
    from .book import book_of
    return book_of(case, cache).growth(case.resolve_rates(rates), case.scheme)
