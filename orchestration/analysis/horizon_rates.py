"""The slowest rates stable over the whole horizon: Brent's method on the growth's margin, then bisection on
log(rate) over `horizon.judge`'s verdict
(the same findings and the same decision as `horizon_verdict`; nothing restated here), the result kept in the
verdicts' book (`slowest_cached`). Any rate the master accepts is a candidate: the check composes the master's
step events, so no candidate needs to divide another."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from scipy.optimize import brentq

from ..engine.master import DEFAULT_MAX_TICKS
from . import tangent as Tg
from .horizon import GROWTH_MAX, LINEAR_KINDS, HorizonVerdict, growth_margin, horizon_points, horizon_verdict, judge, rates_of
from .sampled import slowest_passing

__all__ = ["GROWTH_RTOL", "START_RTOL", "STOP_OVER", "slowest_stable_rate", "slowest_cached"]

GROWTH_RTOL = 0.05
"""Relative width [log rate] to which the search resolves the growth's boundary: the rate returned passes, at most
5 % above the slowest that does. The growth falls from hundreds of e-folds to a plateau within a few per cent of
the rate (paper-tracking-2 at the motor level, all instances at one rate: 469 at 755 Hz, 7.8 at 805 Hz, 3.5 at
815 Hz), finer than GROWTH_MAX's own uncertainty (docs/analysis.md 3.5)."""
START_RTOL = 0.1
"""Relative width [log rate] to which the search resolves a boundary that the co-simulated start decides (each
candidate there is 16 s of co-simulation, 2-3 s at the motor level; the growth's own boundary is resolved to
`rtol`): a rate the search returns is one the whole verdict called stable, at most 10 % above the boundary."""


STOP_OVER = 20.0 * GROWTH_MAX
"""[e-folds] The first pass composes a candidate only until a running excess reaches this (`tangent.growth`'s
`stop_over`): it fails then, and the rest of its run is not needed. Twenty times the threshold, so that the margins
Brent's method interpolates stay at least ln 20 = 3 on the failing side (a candidate growing past it fails early
in its run: paper-tracking-2 at the dynamic level, k3 15, 1-4 kHz, from 8.7-12.6 s of 40 s)."""


class _EveryRateFails(Exception):
    """A verdict is unstable by a rate-independent finding (`HorizonVerdict.at_every_rate`): no candidate can
    pass."""


class _Candidate:
    """Verdicts at candidate rates: the book's when it has one, else `horizon.judge`'s; with `co_simulate`
    False only the findings that need no co-simulation (LINEAR_KINDS: the growth, the damping, the trajectory), the cheap first
    pass. Each rate is judged once."""

    def __init__(self, hp, system, info, co_simulate: bool = True):
        self.hp, self.system, self.info, self.co_simulate = hp, system, info, co_simulate
        self.seen: dict[str, HorizonVerdict] = {}

    def verdict(self, rates: dict) -> HorizonVerdict:
        key = self.hp.key(rates, self.system.scheme)
        if key not in self.seen:
            entry = self.hp.known().get(key)
            if entry is not None:
                self.seen[key] = HorizonVerdict.from_dict(entry)
            else:
                self.seen[key] = v = judge(self.hp, self.system, self.info, rates, co_simulate=self.co_simulate,
                                           stop_over=None if self.co_simulate else STOP_OVER)
                if self.co_simulate and self.hp.book_path is not None:   # a whole verdict: `horizon_verdict` reads it back
                    self.hp.store(key, v.to_dict())
        if self.seen[key].at_every_rate:
            raise _EveryRateFails
        return self.seen[key]

    def __call__(self, rates: dict) -> bool:
        """Whether the rates pass: the whole verdict, or with `co_simulate` False the linear findings alone."""
        v = self.verdict(rates)
        return v.stable if self.co_simulate else not LINEAR_KINDS.intersection(v.kinds)


def _typed(f: float) -> float:
    """A rate as a user types it, four significant digits: the master has a base tick for it (141.42... has none)."""
    return float(f"{f:.4g}")


def _bracket_up(passes, lo: float, hi: float, fails_at: float | None) -> tuple[float, float]:
    """(lo, top) to search between: from `fails_at` (when in [lo, hi)) doubling upwards while `passes` fails,
    `lo` the last rate that failed; else (lo, hi). A candidate costs as many step events as it has, so a rate
    far above the answer is never tried."""
    if fails_at is not None and lo <= fails_at < hi:
        top = fails_at
        while top < hi and not passes(top):
            lo, top = top, min(hi, 2.0 * top)
        return lo, top
    return lo, hi


def _growth_boundary(candidate: _Candidate, rates_at, lo: float, hi: float, fails_at: float | None,
                     rtol: float) -> float:
    """The slowest rate in [lo, hi] that passes the linear findings (LINEAR_KINDS; nan if none): bracketed upwards by doubling
    from `fails_at`, then Brent's method (scipy.optimize.brentq) on the growth's margin (`horizon.growth_margin`,
    log of the growth over its threshold) in log(rate), to `rtol`: where the growth changes gradually with the
    rate it interpolates (fewer candidates than the log2(width / rtol) of bisection on pass/fail), at a cliff
    (the growth's usual shape near its boundary, GROWTH_RTOL) it bisects. The answer is the slowest judged rate
    that passes, above every judged rate that fails."""
    judged: dict[float, tuple[bool, float]] = {}

    def at(f: float) -> tuple[bool, float]:
        f = _typed(f)
        if f not in judged:
            v = candidate.verdict(rates_at(f))
            ok = not LINEAR_KINDS.intersection(v.kinds)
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


def slowest_stable_rate(system, info, names: Sequence[str] | None = None, *, lo: float = 20.0, hi: float = 1e5,
                        cache_dir: Path | str | bool | None = True, rtol: float = GROWTH_RTOL,
                        fails_at: float | None = None) -> float:
    """Slowest common rate [Hz] of the instances `names` (default all; the others keep the system's
    rates) with `horizon.judge` "stable" (any rate: the check composes the master's step events). nan if
    even `hi` is not stable or the continuous loop itself saturates (`horizon.trajectory_findings`: at every rate,
    so the search stops at the first verdict that says so), `lo` if it is. First the growth alone (`_growth_boundary`: Brent's method on its
    margin, to `rtol`), bracketed upwards by doubling from `fails_at` (a rate known to be unstable; default:
    the slowest own rate of `names` when the book calls the system's own rates unstable, since every instance
    is then at or below its own rate, else the fastest): a candidate costs as many step events as it has, so
    100 kHz is never tried unless needed. Then, at the levels with an actuation limit, the whole verdict with the co-simulated
    start from there up (bisection on pass/fail to START_RTOL). For some of the instances, the answer is then
    rounded up to a rate the master runs within its default tick budget beside the others (`_runnable`). The
    verdict at the rate returned is kept in the book.

    Raises
    ------
    ValueError
        If `names` has an instance the system does not have.
    """
    all_names = [i.name for i in system.instances]
    names = list(names) if names is not None else all_names
    unknown = [n for n in names if n not in all_names]
    if unknown:
        raise ValueError(f"slowest rate of {', '.join(unknown)}: no such instance (instances: {', '.join(all_names)})")
    hp = horizon_points(system, info, cache_dir=cache_dir)
    try:
        return _slowest(system, info, hp, names, all_names, lo, hi, cache_dir, rtol, fails_at)
    except _EveryRateFails:      # the continuous loop itself saturates (`horizon.trajectory_findings`)
        return math.nan


def _slowest(system, info, hp, names, all_names, lo, hi, cache_dir, rtol, fails_at) -> float:
    base = rates_of(system)

    def rates_at(f: float) -> dict:
        return {**base, **{n: f for n in names}}

    def search(candidate, lo, hi, fails_at, rtol):
        def passes(f: float) -> bool:   # the candidate keeps what it judged: no rate is judged twice
            return candidate(rates_at(_typed(f)))
        found = slowest_passing(passes, *_bracket_up(passes, lo, hi, fails_at), rtol)   # nan if the top fails
        return _typed(found) if math.isfinite(found) else found     # the rate `passes` judged

    if fails_at is None:   # bracket upwards from the instances' own rate: a candidate costs its step events
        own = hp.known().get(hp.key(base, system.scheme))
        slower = own is not None and own.get("predicted") == "unstable"
        fails_at = (min if slower else max)(base[n] for n in names)
    # first the growth alone (no co-simulation), then the whole verdict from there up (a rate that fails
    # the growth fails the verdict: the co-simulated start can only add a failure)
    found = _growth_boundary(_Candidate(hp, system, info, co_simulate=False), rates_at, lo, hi, fails_at, rtol)
    if math.isfinite(found) and hp.after is not None:
        full = _Candidate(hp, system, info)
        if not full(rates_at(found)):
            # upwards from `found`, and no higher than the instances' own rate when the verdict there is stable
            # (read from the book when judged): a rate far above it costs a 16 s co-simulation at that rate
            own = max(base[n] for n in names)
            top = own if found < own and all(base[n] == own for n in names) and full(dict(base)) else hi
            found = search(full, found, top, found, max(rtol, START_RTOL))
    if math.isfinite(found) and len(names) < len(all_names):
        found = _runnable(system, names, found, rtol, _Candidate(hp, system, info), rates_at)
    if math.isfinite(found):
        horizon_verdict(system, info, {n: found for n in names}, cache_dir=cache_dir)
    return found


def _round_up(f: float, digits: int) -> float:
    """`f` rounded up to `digits` significant digits."""
    e = 10.0 ** (math.floor(math.log10(f)) - digits + 1)
    return float(f"{math.ceil(f / e - 1e-9) * e:.{digits}g}")


def _ticks(system, names: Sequence[str], f: float) -> float:
    """The master's base ticks over the run with the instances `names` at `f` Hz, the others at their steps."""
    steps = [1.0 / f if i.name in names else i.step for i in system.instances]
    return (system.stop_time - system.start_time) / Tg.event_steps(steps, [i.name for i in system.instances]).h


def _runnable(system, names: Sequence[str], found: float, rtol: float, candidate: _Candidate, rates_at) -> float:
    """A rate for `names` (the others at theirs) that the master runs within its default tick budget, from the
    search's answer `found`: `found` itself when it is within half of DEFAULT_MAX_TICKS, else rounded up to the
    fewest significant digits (2 to 4) that keeps it within `rtol` of `found`, within that budget and stable.
    Beside rates of other instances a rate of four digits often has no base tick the master accepts (86.66 Hz
    beside 1 kHz: 1.7e8 ticks over 40 s; 87 Hz: 3.5e6).
    `candidate` judges the whole verdict; `rates_at(f)` the system's rates with `names` at f."""
    if _ticks(system, names, found) <= DEFAULT_MAX_TICKS / 2:
        return found                  # runnable as it is: no other verdict
    for digits in (2, 3, 4):
        r = _round_up(found, digits)
        if r > found * (1.0 + rtol) or _ticks(system, names, r) > DEFAULT_MAX_TICKS / 2:
            continue
        if candidate(rates_at(r)):   # the whole verdict (co-simulated start included) at r
            return r
    return found


def _slowest_key(system, names) -> str:
    return "slowest|" + system.scheme + "|" + ",".join(sorted(names)) + "|" + ",".join(
        f"{k}={v!r}" for k, v in sorted(rates_of(system).items()) if k not in names)


def slowest_cached(system, info, names: Sequence[str] | None = None, *,
                   cache_dir: Path | str | bool | None = True, fails_at: float | None = None) -> float:
    """`slowest_stable_rate` with its result kept in the book (same names, scheme and other rates)."""
    names = list(names) if names is not None else [i.name for i in system.instances]
    hp = horizon_points(system, info, cache_dir=cache_dir)
    key = _slowest_key(system, names)
    entry = hp.known().get(key)
    if entry is not None:
        return float(entry["rate"])
    f = slowest_stable_rate(system, info, names, cache_dir=cache_dir, fails_at=fails_at)
    hp.store(key, {"rate": f})
    return f
