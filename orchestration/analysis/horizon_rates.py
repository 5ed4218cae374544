"""The slowest rates stable over the whole horizon: bisection over `horizon.horizon_verdict`'s
checks, each candidate stopped at its first failing check (`_Quick`), the result kept in the
verdicts' book (`slowest_cached`)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from . import sampled as Sm
from . import transient as Tr
from .chatter import actuation, start_run
from .horizon import LATE_GROWTH_MAX, HorizonPoints, _period, _worst_interval, horizon_points, horizon_verdict
from .saturation_gain import gain_sweep

__all__ = ["slowest_stable_rate", "slowest_cached"]


def _candidates(system, names: Sequence[str], lo: float, hi: float) -> tuple[list[float], bool]:
    """Rates to bisect over, ascending: any rate when every instance takes it (`common`), else
    the whole divisors of the others' fastest rate in [lo, hi] (the master needs commensurate
    steps; as `sampled.slowest_rates`, an instance is not made faster than the fastest other)."""
    others = [1.0 / i.step for i in system.instances if i.name not in names]
    if not others:
        return [], True
    top = max(others)
    return sorted({top / n for n in range(1, int(top / lo) + 2) if lo <= top / n <= hi}), False


class _Quick:
    """Pass or fail of a candidate rate, stopping at the first evidence of failure: the interval
    after the start where the last candidate failed, the rest after the start, and at the levels
    with an actuation limit the gain sweep after the start and the co-simulated start: the checks
    of `horizon._judge`, in that order. A verdict already in the book is read instead."""

    def __init__(self, hp: HorizonPoints, system, info):
        self.hp, self.system, self.info, self.scheme = hp, system, info, system.scheme
        self.hot: list[int] = []

    def __call__(self, rates: dict) -> bool:
        hp, prep = self.hp, self.hp.prepared
        entry = hp.known().get(hp.key(rates, self.scheme))
        if entry is not None:
            return entry["predicted"] == "stable"
        period = _period(prep, rates, self.scheme)
        if self.hot:
            hot = Tr.check(prep, rates, self.scheme, order=self.hot)
            if _worst_interval(hot, prep, period)[0] >= LATE_GROWTH_MAX:
                return False
        if hp.late_index:
            late = Tr.check(prep, rates, self.scheme, order=hp.late_index)
            worst, t_a, t_b, _ = _worst_interval(late, prep, period)
            if worst >= LATE_GROWTH_MAX:
                self.hot = [k for k in hp.late_index if t_a <= prep.ops[k].t <= t_b]
                return False
        act = actuation(self.system, self.info)              # None at the kinematic level
        if act is not None and hp.late_index and \
                gain_sweep(prep, hp.late_index, rates, self.scheme, act[0]).growth >= LATE_GROWTH_MAX:
            return False
        run = start_run(self.system, self.info, rates)
        return run is None or run.outcome == "recovered"


def slowest_stable_rate(system, info, names: Sequence[str] | None = None, *, lo: float = 20.0, hi: float = 1e5,
                        cache_dir: Path | str | bool | None = True, rtol: float = 0.01,
                        fails_at: float | None = None) -> float:
    """Slowest common rate [Hz] of the instances `names` (default all; the others keep the
    system's rates) with `horizon_verdict` "stable".

    Bisection on log(rate) to `rtol` when every instance takes the rate; else over the whole
    divisors of the others' fastest rate (the master needs commensurate steps), none faster than
    it. nan if even the fastest candidate is not stable, the slowest if it is. `fails_at`: a
    common rate known to be unstable, from which the search brackets upwards (doubling) before
    bisecting, fewer verdicts than over [lo, hi]. The verdict at the
    rate returned is computed in full (and kept in the book); the candidates on the way are
    stopped at their first failing point.
    """
    all_names = [i.name for i in system.instances]
    names = list(names) if names is not None else all_names
    unknown = [n for n in names if n not in all_names]
    if unknown:
        raise ValueError(f"slowest rate of {', '.join(unknown)}: no such instance (instances: {', '.join(all_names)})")
    hp = horizon_points(system, info, cache_dir=cache_dir)
    quick = _Quick(hp, system, info)
    base = Sm.rates_of(system)

    seen: dict[float, bool] = {}

    def passes(f: float) -> bool:
        if f not in seen:
            seen[f] = quick({**base, **{n: float(f) for n in names}})
        return seen[f]

    cands, common = _candidates(system, names, lo, hi)
    if common and fails_at is not None and lo < fails_at < hi:
        top = fails_at          # bracket upwards from a rate known to fail: fewer candidates
        while top < hi and not passes(top):
            lo, top = top, min(hi, 2.0 * top)
        found = Sm.slowest_passing(passes, lo, top, rtol) if passes(top) else math.nan
    elif common:
        found = Sm.slowest_passing(passes, lo, hi, rtol)
    elif not cands or not passes(cands[-1]):
        found = math.nan
    elif passes(cands[0]):
        found = cands[0]
    else:
        a, b = 0, len(cands) - 1          # cands[a] fails, cands[b] passes
        while b - a > 1:
            mid = (a + b) // 2
            if passes(cands[mid]):
                b = mid
            else:
                a = mid
        found = cands[b]
    if math.isfinite(found):
        horizon_verdict(system, info, {n: found for n in names}, cache_dir=cache_dir)
    return found


def _slowest_key(system, names) -> str:
    return "slowest|" + system.scheme + "|" + ",".join(sorted(names)) + "|" + ",".join(
        f"{k}={v!r}" for k, v in sorted(Sm.rates_of(system).items()) if k not in names)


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
