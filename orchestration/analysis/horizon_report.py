"""What the whole-horizon check says: ``ssmr-cosim run``'s lines (`horizon_lines`, `horizon_messages`), the
growth along the run (`horizon_profile`) and its figure (`plot_horizon`)."""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Iterator, Mapping, NamedTuple

import numpy as np

from . import tangent as Tg
from .chatter import WINDOW, actuation
from .horizon import (DT_LATE, DT_START, GROWTH_MAX, START_WINDOW, HorizonVerdict, horizon_points, horizon_verdict,
                      rates_of, rates_text, resolve_rates)
from .horizon_rates import slowest_cached

__all__ = ["Line", "horizon_lines", "horizon_messages", "horizon_profile", "plot_horizon"]


class Line(NamedTuple):
    """One line for the user: its text, and whether it carries the verdict (typed: no caller reads the text)."""

    text: str
    verdict: bool


def horizon_lines(system, info, compute: bool = True, *,
                  cache_dir: Path | str | bool | None = True) -> Iterator[Line]:
    """``ssmr-cosim run``'s lines of the whole-horizon check, one at a time: a ``note:`` of what a
    first-time computation does (before it) and how long it took, then the verdict: a warning naming
    the first time, where the growth is and the slowest safe common rate when predicted unstable, a
    ``note:`` otherwise. With `compute` false, only a cached verdict is given (else a note saying how to
    get one)."""
    rates = rates_of(system)
    hp = horizon_points(system, info, cache_dir=cache_dir)
    known = hp.known().get(hp.key(rates, system.scheme))
    if known is None and not compute:
        yield Line("note: the whole run is not checked for these parameters and rates yet: `ssmr-cosim analyze` "
                   "checks it (or run with SSMR_COSIM_HORIZON=on)", False)
        return
    t0 = time.perf_counter()
    if known is None and not hp.cached:
        yield Line(f"note: whole-horizon rate check, once for these parameters: the continuous closed loop over "
                   f"{hp.window:g} s, linearized every {DT_START * 1e3:g} ms over the first {START_WINDOW:g} s and "
                   f"every {DT_LATE * 1e3:g} ms after, composed at the master's step events"
                   + (f"; the first {WINDOW:g} s co-simulated at the rates" if actuation(system, info) is not None
                      else "")
                   + " (cached for later runs; SSMR_COSIM_HORIZON=cached skips it)", False)
    v = horizon_verdict(system, info, cache_dir=cache_dir)
    if v.stable:
        msg = f"note: {v.summary()}"
    else:
        head = (f"rates {rates_text(v.rates)} ({v.scheme}): predicted UNSTABLE over the whole run from "
                f"t = {v.first_time:.4g} s ({v.reason}" + (f"; {v.mode}" if v.mode else "") + ")")
        if v.at_every_rate:               # the finding's text says that no rate helps: no search
            msg = head
        else:
            common = len(set(rates.values())) == 1
            try:
                slow = slowest_cached(system, info, cache_dir=cache_dir,
                                      fails_at=max(rates.values()) if common else None)
                safe = (f"the slowest common rate stable over the whole run is {slow:.4g} Hz" if math.isfinite(slow)
                        else "no common rate up to 100 kHz is stable over the whole run")
            except Exception as exc:          # the verdict stands without the search (it must never stop a run)
                safe = f"the slowest safe common rate was not found ({type(exc).__name__}: {exc})"
            msg = f"{head}; {safe} (`ssmr-cosim analyze` gives it per instance)"
    took = time.perf_counter() - t0
    if not v.cached and took > 1.0:
        yield Line(f"note: whole-horizon check took {took:.1f} s (cached now)", False)
    yield Line(msg, True)


def horizon_messages(system, info, compute: bool = True, *, cache_dir: Path | str | bool | None = True):
    """`horizon_lines`' texts."""
    for line in horizon_lines(system, info, compute, cache_dir=cache_dir):
        yield line.text


def horizon_profile(system, info, rates: Mapping[str, float] | None = None, *,
                    cache_dir: Path | str | bool | None = True) -> Tg.Growth:
    """`tangent.growth` over the whole run at `rates` (default the system's), for a figure or a table."""
    hp = horizon_points(system, info, cache_dir=cache_dir)
    return hp.growth(resolve_rates(system, rates), system.scheme)


def plot_horizon(res: Tg.Growth, verdict: HorizonVerdict | None = None, title: str = ""):
    """The excess growth rate of a perturbation over the run at the rates of `res` (top) and its running
    growth, decay counted (bottom), with the end of the start and the verdict's first time; a Figure."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(9, 5.5))
    top, bot = fig.subplots(2, 1, sharex=True)
    t = np.asarray(res.t, float)
    which = "leading exponent" if res.directions <= 1 else f"exponent {res.directions}, the one whose growth decides"
    top.plot(t, res.sampled_rate, "-", lw=0.9, label=f"sampled loop ({which})")
    top.plot(t, res.continuous_rate, "-", lw=0.9, label="continuous loop")
    top.axhline(0.0, color="k", lw=0.6)
    top.set_ylabel("growth rate [1/s]")
    lo = float(np.nanpercentile(np.r_[res.sampled_rate, res.continuous_rate], 1))
    hi = float(np.nanmax(np.r_[res.sampled_rate, res.continuous_rate, [1.0]]))
    top.set_ylim(max(lo, -5 * max(hi, 1.0)) * 1.1, hi * 1.1 + 1.0)
    run, cur = np.zeros_like(t), 0.0
    for k, e in enumerate(np.asarray(res.excess, float) * res.dt):   # back to e-folds per interval
        cur = max(0.0, cur) + e
        run[k] = cur
    bot.plot(t, np.maximum(run, 0.0), "-", lw=1.0, color="C3", label="excess growth since it last fell to 0")
    bot.axhline(GROWTH_MAX, color="r", ls=":", lw=0.9, label=f"unstable from {GROWTH_MAX:g} e-folds")
    skipped = ~np.asarray(res.judged, bool) if res.judged is not None else np.zeros(t.size, bool)
    for ax in (top, bot):
        if skipped.any():               # the continuous loop itself unstable there (ABSCISSA_MAX): not judged
            ax.fill_between(t, 0, 1, where=skipped, step="pre", transform=ax.get_xaxis_transform(), color="0.88",
                            lw=0, label="not judged: the continuous loop itself unstable")
        if math.isfinite(res.reached) and res.reached < res.stop_time - 1e-9:   # the trajectory's integration stopped
            ax.axvspan(res.reached, res.stop_time, color="tan", alpha=0.35, lw=0, hatch="//",
                       label=f"not computed: the continuous loop's integration stopped at {res.reached:.4g} s "
                             "(it slides along a limit)")
        ax.axvline(START_WINDOW, color="0.5", ls=":", lw=1.0)
        if verdict is not None and math.isfinite(verdict.first_time):
            ax.axvline(verdict.first_time, color="r", ls="--", lw=1.0)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    if np.nanmax(run, initial=0.0) > 10 * GROWTH_MAX:
        bot.set_yscale("symlog", linthresh=GROWTH_MAX)
    bot.set_ylim(bottom=0.0)             # the running growth is never below 0
    bot.set_ylabel("excess growth [e-folds]")
    limited = bool(t.size) and t[0] - float(res.dt[0]) >= START_WINDOW - 1e-9   # judged after the start only
    started = verdict is not None and bool(verdict.start)                   # the start was co-simulated
    bot.set_xlabel(f"t [s] (dotted: {START_WINDOW:g} s, "
                   + ("the growth judged from here" + (f", the first {WINDOW:g} s co-simulated" if started else "")
                      if limited else "end of the start") + "; dashed: first time predicted unstable)")
    top.set_title((title or f"rate check over the whole run, rates {rates_text(res.rates)} ({res.scheme})")
                  + (f" (verdict: {verdict.predicted})" if verdict is not None else ""), fontsize=10)
    end = res.stop_time if math.isfinite(res.stop_time) else (float(t.max()) if t.size else 1.0)
    bot.set_xlim(0.0, end)
    fig.tight_layout()
    return fig
