"""What the rate check tells the user before a run: typed lines, one at a time (a note on a first-time computation
comes before it)."""
from __future__ import annotations

import enum
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from . import rules
from .book import book_of
from .case import rates_text
from .decision import Verdict, known_verdict, verdict

__all__ = ["Level", "Message", "Mode", "messages"]


class Level(str, enum.Enum):
    """A warning is always shown; a note only when the user asked for informational lines."""

    WARNING = "warning"
    NOTE = "note"


class Mode(str, enum.Enum):
    """When the check runs: ``on`` computes a verdict that is not cached, ``cached`` gives only a cached one,
    ``off`` none."""

    ON = "on"
    CACHED = "cached"
    OFF = "off"


@dataclass(frozen=True)
class Message:
    """One line for the user: its level, its text, and the verdict it carries (None for the other lines)."""

    level: Level
    text: str
    verdict: Verdict | None = None


def _note(text: str) -> Message:
    return Message(Level.NOTE, text)


def messages(case, mode: Mode | str = Mode.ON, *, cache: bool | Path | str | None = True) -> Iterator[Message]:
    """The rate check's lines for a run of `case` at its rates (`Mode`); a failure of the check is one warning, never
    an exception (a stop signal stops it: `orchestration.engine.errors.Interrupted` and KeyboardInterrupt pass)."""
    from orchestration.engine.errors import Interrupted, StepFailed
    mode = Mode(mode)
    if mode is Mode.OFF:
        yield _note("no rate check (SSMR_COSIM_HORIZON=off): these rates are not judged")
        return
    try:
        yield from _lines(case, mode is Mode.ON, cache)
    except Interrupted:
        raise
    except StepFailed as exc:          # its co-simulated start crashed or hung (the FMU's doing): the run will say too
        yield _note(f"whole-horizon check stopped: {exc.message}; these rates are not judged")
    except Exception as exc:           # the check must never stop a run
        yield Message(Level.WARNING, f"the rate check failed ({type(exc).__name__}: {' '.join(str(exc).split())}): "
                                     "these rates are not judged")


def _first_time(case) -> str:
    start = (f"; the first {rules.get('start.window'):g} s co-simulated at the rates" if case.actuation is not None
             else "")
    return (f"whole-horizon rate check, once for these parameters: the continuous closed loop over "
            f"{case.system.stop_time:g} s, linearized every {rules.get('points.dt_start') * 1e3:g} ms over the first "
            f"{rules.get('points.start_window'):g} s and every {rules.get('points.dt_late') * 1e3:g} ms after, "
            f"composed at the master's step events{start} (cached for later runs; SSMR_COSIM_HORIZON=cached skips it)")


def _unstable_text(case, v: Verdict, cache) -> str:
    from .search import slowest_rate
    rates = case.rates
    head = (f"rates {rates_text(v.rates)} ({v.scheme}): predicted UNSTABLE over the whole run from "
            f"t = {v.first_time:.4g} s ({v.message}" + (f"; {v.mode}" if v.mode else "") + ")")
    if v.at_every_rate:               # the finding's text says that no rate helps: no search
        return head
    common = len(set(rates.values())) == 1
    try:
        slow = slowest_rate(case, cache=cache, fails_at=max(rates.values()) if common else None)
        safe = (f"the slowest common rate stable over the whole run is {slow:.4g} Hz" if math.isfinite(slow)
                else f"no common rate up to {rules.get('search.high'):g} Hz is stable over the whole run")
    except Exception as exc:          # the verdict stands without the search
        safe = f"the slowest safe common rate was not found ({type(exc).__name__}: {exc})"
    return f"{head}; {safe} (`ssmr-cosim analyze` gives it per instance)"


def _lines(case, compute: bool, cache) -> Iterator[Message]:
    book = book_of(case, cache)
    known = known_verdict(book, book.key(case.rates, case.scheme))
    if known is None and not compute:
        yield _note("the whole run is not checked for these parameters and rates yet: `ssmr-cosim analyze` checks it "
                    "(or run with SSMR_COSIM_HORIZON=on)")
        return
    t0 = time.perf_counter()
    if known is None and not book.cached:
        yield _note(_first_time(case))
    v = verdict(case, cache=cache)
    if v.stable:
        line = Message(Level.NOTE, v.summary(), v)
    else:
        line = Message(Level.WARNING, _unstable_text(case, v, cache), v)
    took = time.perf_counter() - t0
    if not v.cached and took > rules.get("messages.slow"):
        yield _note(f"whole-horizon check took {took:.1f} s (cached now)")
    yield line
