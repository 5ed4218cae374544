"""The slowest rates stable over the whole horizon: bisection on log(rate) over `horizon.judge`'s verdict
(the same findings and the same decision as `horizon_verdict`; nothing restated here), the result kept in the
verdicts' book (`slowest_cached`). Any rate the master accepts is a candidate: the check composes the master's
step events, so no candidate needs to divide another."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from .horizon import horizon_points, horizon_verdict, judge, rates_of
from .sampled import slowest_passing

__all__ = ["START_RTOL", "slowest_stable_rate", "slowest_cached"]

START_RTOL = 0.1
"""Relative width [log rate] to which the search resolves a boundary that the co-simulated start decides (each
candidate there is 16 s of co-simulation, 2-3 s at the motor level; the growth's own boundary is resolved to
`rtol`): a rate the search returns is one the whole verdict called stable, at most 10 % above the boundary."""


class _Candidate:
    """Pass or fail of candidate rates: the book's verdict when it has one, else `horizon.judge`'s; with
    `co_simulate` False only the findings that need no co-simulation (the growth), the cheap first pass."""

    def __init__(self, hp, system, info, co_simulate: bool = True):
        self.hp, self.system, self.info, self.co_simulate = hp, system, info, co_simulate
        self.seen: dict[str, bool] = {}

    def __call__(self, rates: dict) -> bool:
        key = self.hp.key(rates, self.system.scheme)
        if key not in self.seen:
            entry = self.hp.known().get(key)
            self.seen[key] = (entry["predicted"] == "stable" if entry is not None else
                              judge(self.hp, self.system, self.info, rates, co_simulate=self.co_simulate).stable)
        return self.seen[key]


def slowest_stable_rate(system, info, names: Sequence[str] | None = None, *, lo: float = 20.0, hi: float = 1e5,
                        cache_dir: Path | str | bool | None = True, rtol: float = 0.01,
                        fails_at: float | None = None) -> float:
    """Slowest common rate [Hz] of the instances `names` (default all; the others keep the system's
    rates) with `horizon.judge` "stable", by bisection on log(rate) to `rtol` (any rate: the check
    composes the master's step events). nan if even `hi` is not stable, `lo` if it is. `fails_at`: a
    rate known to be unstable, from which the search brackets upwards (doubling) before bisecting. The
    verdict at the rate returned is kept in the book. The search brackets upwards by doubling from `fails_at`
    (default the instances' fastest own rate), then bisects: a candidate costs as many step events as it has, so
    100 kHz is never tried unless needed.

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
    base = rates_of(system)

    def search(candidate, lo, hi, fails_at, rtol=rtol):
        def passes(f: float) -> bool:   # the candidate keeps what it judged: no rate is judged twice
            f = float(f"{f:.4g}")     # as a user types a rate: the master has a base tick for it (141.42... has none)
            return candidate({**base, **{n: f for n in names}})
        if fails_at is not None and lo <= fails_at < hi:
            top = fails_at          # bracket upwards from a rate known to fail: fewer candidates
            while top < hi and not passes(top):
                lo, top = top, min(hi, 2.0 * top)
            found = slowest_passing(passes, lo, top, rtol) if passes(top) else math.nan
        else:
            found = slowest_passing(passes, lo, hi, rtol)
        return float(f"{found:.4g}") if math.isfinite(found) else found     # the rate `passes` judged

    if fails_at is None:   # bracket upwards from the instances' own rate: a candidate costs its step events
        fails_at = max(base[n] for n in names)
    # first the growth alone (no co-simulation: seconds a candidate), then the whole verdict from there up
    # (a rate that fails the growth fails the verdict: the co-simulated start can only add a failure)
    found = search(_Candidate(hp, system, info, co_simulate=False), lo, hi, fails_at)
    if math.isfinite(found) and hp.after is not None:
        full = _Candidate(hp, system, info)
        if not full({**base, **{n: found for n in names}}):
            # upwards from `found`, and no higher than the instances' own rate when the verdict there is stable
            # (read from the book when judged): a rate far above it costs a 16 s co-simulation at that rate
            own = max(base[n] for n in names)
            top = own if found < own and all(base[n] == own for n in names) and full(dict(base)) else hi
            found = search(full, found, top, found, max(rtol, START_RTOL))
    if math.isfinite(found):
        horizon_verdict(system, info, {n: found for n in names}, cache_dir=cache_dir)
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
