"""What the whole-horizon check says: ``ssmr-cosim run``'s lines (`horizon_messages`), the
profile of max|z| over the run (`horizon_profile`) and its figure (`plot_horizon`)."""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Mapping

import numpy as np

from . import sampled as Sm
from . import transient as Tr
from .horizon import DT_LATE, DT_START, START_WINDOW, HorizonVerdict, _rates, horizon_points, horizon_verdict
from .chatter import WINDOW, actuation
from .horizon_rates import slowest_cached

__all__ = ["horizon_messages", "horizon_profile", "plot_horizon"]


def horizon_messages(system, info, compute: bool = True, *, cache_dir: Path | str | bool | None = True):
    """``ssmr-cosim run``'s lines of the whole-horizon check, one at a time: a ``note:`` of what a
    first-time computation does (before it) and how long it took, then the verdict: a warning
    naming the first time, the mode and the slowest safe common rate when predicted unstable, a
    ``note:`` otherwise. With `compute` false, only a cached verdict is given (else a note saying
    how to get one)."""
    rates = Sm.rates_of(system)
    hp = horizon_points(system, info, cache_dir=cache_dir)
    known = hp.known().get(hp.key(rates, system.scheme))
    if known is None and not compute:
        yield ("note: the whole run is not checked for these parameters and rates yet: `ssmr-cosim analyze` "
               "checks it (or run with SSMR_COSIM_HORIZON=on)")
        return
    t0 = time.perf_counter()
    if known is None and not hp.cached:
        yield (f"note: whole-horizon rate check, once for these parameters: the continuous closed loop over "
               f"{hp.window:g} s, linearized every {DT_START * 1e3:g} ms over the first {START_WINDOW:g} s and "
               f"every {DT_LATE * 1e3:g} ms after"
               + (f", the first {WINDOW:g} s co-simulated at the rates and the actuation's gain swept"
                  if actuation(system, info) is not None else "")
               + " (cached for later runs; SSMR_COSIM_HORIZON=cached skips it)")
    v = horizon_verdict(system, info, cache_dir=cache_dir)
    if v.stable:
        msg = f"note: {v.summary()}"
    else:
        common = len(set(rates.values())) == 1
        try:
            slow = slowest_cached(system, info, cache_dir=cache_dir, fails_at=max(rates.values()) if common else None)
            safe = (f"the slowest common rate stable over the whole run is {slow:.4g} Hz" if math.isfinite(slow)
                    else "no common rate up to 100 kHz is stable over the whole run")
        except Exception as exc:          # the verdict stands without the search (it must never stop a run)
            safe = f"the slowest safe common rate was not found ({type(exc).__name__}: {exc})"
        msg = (f"rates {Sm.rates_text(v.rates)} ({v.scheme}): predicted UNSTABLE over the whole run from "
               f"t = {v.first_time:.4g} s ({v.reason}; mode {v.mode}); {safe} (`ssmr-cosim analyze` gives it per "
               "instance)")
    took = time.perf_counter() - t0
    if not v.cached and took > 1.0:
        yield f"note: whole-horizon check took {took:.0f} s (cached now)"
    yield msg


def horizon_profile(system, info, rates: Mapping[str, float] | None = None, *,
                    cache_dir: Path | str | bool | None = True) -> Tr.TransientCheck:
    """`transient.check` over every point of the horizon at `rates` (default the system's): the
    profile (t, rho = max|z| of the sampling modes, excess, growth_c) for a figure or a table."""
    hp = horizon_points(system, info, cache_dir=cache_dir)
    return Tr.check(hp.prepared, _rates(system, rates), system.scheme)


def plot_horizon(res: Tr.TransientCheck, verdict: HorizonVerdict | None = None, title: str = ""):
    """max|z| of the sampling modes over the whole horizon at the rates of `res`, the unit circle
    and the end of the start marked (and the verdict's first time); a matplotlib Figure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9, 4))
    rho = res.profile["rho"].to_numpy(float).copy()
    rho[rho <= 0.0] = np.nan         # no sampling mode there (the loop open at a limit)
    ax.plot(res.profile["t"], rho, "-", lw=1.0, label=f"rates {Sm.rates_text(res.rates)}")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axvline(START_WINDOW, color="0.5", ls=":", lw=1.0, label=f"end of the start ({START_WINDOW:g} s)")
    if verdict is not None and math.isfinite(verdict.first_time):
        ax.axvline(verdict.first_time, color="r", ls="--", lw=1.0,
                   label=f"first time predicted unstable ({verdict.first_time:.3g} s)")
    top = float(np.nanmax(rho)) if np.isfinite(rho).any() else 1.2
    if top > 10.0:            # a start far outside the unit circle would flatten the rest of the run
        ax.set_yscale("log")
        ax.set_ylim(max(1e-3, 0.5 * float(np.nanmin(rho))), 2.0 * top)
    else:
        ax.set_ylim(0.0, 1.35 * max(1.2, top))
    ax.set_xlim(0.0, float(res.profile["t"].max()) if len(res.profile) else 1.0)
    ax.set_xlabel("t [s] (frozen-time points on the continuous closed loop; gaps: no sampling mode)")
    ax.set_ylabel("max |z| of the sampling modes" + (" (log)" if top > 10.0 else ""))
    ax.set_title((title or "sampled-data check over the whole horizon")
                 + (f" (verdict: {verdict.predicted})" if verdict is not None else ""), fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    fig.tight_layout()
    return fig
