"""The slowest rates the check calls stable: Brent's method on the growth's margin, then bisection on log(rate)
over the whole verdict (`decision.judge`), the answer kept in the case's book."""
from __future__ import annotations

import math
from typing import Callable, Sequence

from . import rules
from .book import book_of
from .decision import Verdict, judge, known_verdict, verdict
from .findings import KINDS

__all__ = ["growth_margin", "passes_linear", "slowest_passing", "slowest_rate"]


def growth_margin(growth: float) -> float:
    """ln(growth / ``growth.max``), negative where the growth finding passes, with the growth clipped to
    [``search.margin_floor``, ``search.margin_ceiling``] (an unbounded growth still gives a number)."""
    g, floor, ceiling = float(growth), rules.get("search.margin_floor"), rules.get("search.margin_ceiling")
    return math.log((max(g, floor) if g <= ceiling else ceiling) / rules.get("growth.max"))   # inf and nan: unbounded


def passes_linear(v: Verdict) -> bool:
    """Whether no finding of a kind that needs no co-simulation makes `v` unstable (the first pass's test)."""
    return not any(f.unstable and not KINDS[f.kind].cosimulates for f in v.findings)


class _EveryRateFails(Exception):
    """A verdict is unstable by a finding that does not depend on the rates: no candidate can pass."""


class _Candidate:
    """Verdicts at candidate rates: the book's when it has one, else `decision.judge`'s; with `cosimulate` False
    only the kinds that need no co-simulation (the cheap first pass). Each rate is judged once."""

    def __init__(self, book, case, cosimulate: bool = True):
        self.book, self.case, self.cosimulate = book, case, cosimulate
        self.seen: dict[str, Verdict] = {}

    def verdict(self, rates: dict) -> Verdict:
        key = self.book.key(rates, self.case.scheme)
        if key not in self.seen:
            known = known_verdict(self.book, key)
            if known is not None:
                self.seen[key] = known
            else:
                stop = None if self.cosimulate else rules.get("search.stop_over") * rules.get("growth.max")
                self.seen[key] = v = judge(self.book, self.case, rates, cosimulate=self.cosimulate, stop_over=stop)
                if self.cosimulate:             # a whole verdict: `decision.verdict` reads it back
                    self.book.store(key, v.to_dict())
        if self.seen[key].at_every_rate:
            raise _EveryRateFails
        return self.seen[key]

    def __call__(self, rates: dict) -> bool:
        """Whether the rates pass: the whole verdict, or with `cosimulate` False the first pass's test."""
        v = self.verdict(rates)
        return v.stable if self.cosimulate else passes_linear(v)


def _typed(f: float) -> float:
    """A rate as a user types it (``search.digits`` significant digits): the master has a base tick for it."""
    return float(f"{f:.{int(rules.get('search.digits'))}g}")


def slowest_passing(passes: Callable[[float], bool], lo: float, hi: float, rtol: float = 0.01) -> float:
    """Slowest rate in [lo, hi] for which `passes(rate)` holds, by bisection on log(rate) (assumes it holds from
    some rate up): nan if `hi` fails, `lo` if `lo` passes."""
    if not passes(hi):
        return math.nan
    if passes(lo):
        return lo
    a, b = math.log(lo), math.log(hi)
    while b - a > rtol:
        mid = 0.5 * (a + b)
        if passes(math.exp(mid)):
            b = mid
        else:
            a = mid
    return math.exp(b)


def _bracket_up(passes, lo: float, hi: float, fails_at: float | None) -> tuple[float, float]:
    """(lo, top) to search between: from `fails_at` (when in [lo, hi)) doubling upwards while `passes` fails,
    `lo` the last rate that failed; else (lo, hi)."""
    if fails_at is not None and lo <= fails_at < hi:
        top = fails_at
        while top < hi and not passes(top):
            lo, top = top, min(hi, 2.0 * top)
        return lo, top
    return lo, hi


def _growth_boundary(candidate: _Candidate, rates_at, lo: float, hi: float, fails_at: float | None,
                     rtol: float) -> float:
    """The slowest rate in [lo, hi] that passes the first pass (nan if none): bracketed upwards by doubling from
    `fails_at`, then Brent's method on the growth's margin in log(rate), to `rtol`: the slowest judged rate that
    passes, above every judged rate that fails."""
    from scipy.optimize import brentq
    judged: dict[float, tuple[bool, float]] = {}

    def at(f: float) -> tuple[bool, float]:
        f = _typed(f)
        if f not in judged:
            v = candidate.verdict(rates_at(f))
            ok = passes_linear(v)
            m = growth_margin(v.growth)
            judged[f] = (ok, m if (m < 0) == ok else (-1e-9 if ok else 1e-9))   # the finding decides the sign
        return judged[f]

    lo, top = _bracket_up(lambda f: at(f)[0], lo, hi, fails_at)
    if not at(top)[0]:
        return math.nan
    if at(lo)[0]:
        return _typed(lo)
    brentq(lambda x: at(math.exp(x))[1], math.log(_typed(lo)), math.log(_typed(top)), xtol=rtol)
    fails = [f for f, (ok, _) in judged.items() if not ok and f <= _typed(top)]
    return min(f for f, (ok, _) in judged.items() if ok and f > max(fails))


def slowest_rate(case, names: Sequence[str] | None = None, *, lo: float | None = None, hi: float | None = None,
                 cache=True, rtol: float | None = None, fails_at: float | None = None) -> float:
    """Slowest common rate [Hz] of the instances `names` (default all; the others keep the case's rates) that the
    check calls stable, kept in the case's book. nan if even `hi` is not stable or a finding holds at every rate,
    `lo` if `lo` is stable. First the first pass (`_growth_boundary`, to `rtol`, default ``search.growth_rtol``),
    bracketed upwards by doubling from `fails_at` (a rate known to be unstable; default: the slowest own rate of
    `names` when the book calls the case's own rates unstable, else the fastest). Then, where the start is
    co-simulated, the whole verdict from there up (bisection to ``search.start_rtol``). For some of the instances
    the answer is rounded up to a rate the master runs within its tick budget beside the others (`_runnable`).
    Raises ValueError if `names` has an instance the case does not have."""
    all_names = list(case.instances)
    names = list(names) if names is not None else all_names
    unknown = [n for n in names if n not in all_names]
    if unknown:
        raise ValueError(f"slowest rate of {', '.join(unknown)}: no such instance (instances: {', '.join(all_names)})")
    book = book_of(case, cache)
    lo = rules.get("search.low") if lo is None else lo
    hi = rules.get("search.high") if hi is None else hi
    rtol = rules.get("search.growth_rtol") if rtol is None else rtol
    key = "slowest|" + case.scheme + "|" + ",".join(sorted(names)) + "|" + ",".join(
        f"{k}={v!r}" for k, v in sorted(case.rates.items()) if k not in names) + f"|{lo!r},{hi!r},{rtol!r}"
    entry = book.known().get(key)
    if isinstance(entry, dict) and isinstance(entry.get("rate"), (int, float)):
        return float(entry["rate"])
    try:
        found = _slowest(case, book, names, lo, hi, rtol, fails_at, cache)
    except _EveryRateFails:      # the continuous loop itself saturates
        found = math.nan
    book.store(key, {"rate": found})
    return found


def _slowest(case, book, names, lo, hi, rtol, fails_at, cache) -> float:
    base = case.rates

    def rates_at(f: float) -> dict:
        return {**base, **{n: f for n in names}}

    if fails_at is None:   # bracket upwards from the instances' own rate: a candidate costs its step events
        own = known_verdict(book, book.key(base, case.scheme))
        fails_at = (min if own is not None and not own.stable else max)(base[n] for n in names)
    # first the growth alone (no co-simulation), then the whole verdict from there up
    found = _growth_boundary(_Candidate(book, case, cosimulate=False), rates_at, lo, hi, fails_at, rtol)
    if math.isfinite(found) and book.after is not None:
        full = _Candidate(book, case)
        if not full(rates_at(found)):
            # upwards from `found`, no higher than the instances' own rate when the verdict there is stable
            own = max(base[n] for n in names)
            top = own if found < own and all(base[n] == own for n in names) and full(dict(base)) else hi
            found = _typed_search(full, rates_at, found, top, max(rtol, rules.get("search.start_rtol")))
    if math.isfinite(found) and len(names) < len(case.instances):
        found = _runnable(case, names, found, rtol, _Candidate(book, case), rates_at)
    if math.isfinite(found):
        verdict(case, {n: found for n in names}, cache=cache)
    return found


def _typed_search(candidate: _Candidate, rates_at, lo: float, hi: float, rtol: float) -> float:
    """`slowest_passing` over typed rates from the failing `lo` up (nan if `hi` fails)."""
    def passes(f: float) -> bool:   # the candidate keeps what it judged: no rate is judged twice
        return candidate(rates_at(_typed(f)))
    found = slowest_passing(passes, *_bracket_up(passes, lo, hi, lo), rtol)
    return _typed(found) if math.isfinite(found) else found


def _round_up(f: float, digits: int) -> float:
    """`f` rounded up to `digits` significant digits."""
    e = 10.0 ** (math.floor(math.log10(f)) - digits + 1)
    return float(f"{math.ceil(f / e - 1e-9) * e:.{digits}g}")


def _ticks(case, names: Sequence[str], f: float) -> float:
    """The master's base ticks over the run with the instances `names` at `f` Hz, the others at their steps."""
    from orchestration.engine.ticks import base_tick
    steps = [1.0 / f if i.name in names else i.step for i in case.system.instances]
    return (case.system.stop_time - case.system.start_time) / base_tick(steps, names=list(case.instances)).h


def _runnable(case, names: Sequence[str], found: float, rtol: float, candidate: _Candidate, rates_at) -> float:
    """A rate for `names` (the others at theirs) that the master runs within its default tick budget, from the
    search's answer `found`: `found` itself when it needs at most ``search.tick_share`` of the budget, else rounded
    up to the fewest significant digits (2 to 4) within `rtol` of `found`, within that share and stable."""
    from orchestration.engine.master import DEFAULT_MAX_TICKS
    budget = rules.get("search.tick_share") * DEFAULT_MAX_TICKS
    if _ticks(case, names, found) <= budget:
        return found                  # runnable as it is: no other verdict
    for digits in (2, 3, 4):
        r = _round_up(found, digits)
        if r > found * (1.0 + rtol) or _ticks(case, names, r) > budget:
            continue
        if candidate(rates_at(r)):   # the whole verdict (co-simulated start included) at r
            return r
    return found
