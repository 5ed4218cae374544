"""The figure of the rate check over the whole run (`ssmr-cosim analyze`'s ``<level>_horizon.png``)."""
from __future__ import annotations

import math

import numpy as np

from ..check import rules
from ..check.case import rates_text

__all__ = ["plot_horizon"]


def plot_horizon(res, verdict=None, title: str = ""):
    """A Figure: the growth rates along the run of `res` (a `orchestration.check.growth.Growth`, top) and its
    running excess growth, decay counted (bottom), with the first time of `verdict` (a `Verdict`)."""
    from matplotlib.figure import Figure
    limit, window = rules.get("growth.max"), rules.get("points.start_window")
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
    bot.axhline(limit, color="r", ls=":", lw=0.9, label=f"unstable from {limit:g} e-folds")
    skipped = ~np.asarray(res.judged, bool) if res.judged is not None else np.zeros(t.size, bool)
    for ax in (top, bot):
        if skipped.any():               # the continuous loop itself unstable there (ABSCISSA_MAX): not judged
            ax.fill_between(t, 0, 1, where=skipped, step="pre", transform=ax.get_xaxis_transform(), color="0.88",
                            lw=0, label="not judged: the continuous loop itself unstable")
        if math.isfinite(res.reached) and res.reached < res.stop_time - 1e-9:   # the trajectory's integration stopped
            ax.axvspan(res.reached, res.stop_time, color="tan", alpha=0.35, lw=0, hatch="//",
                       label=f"not computed: the continuous loop's integration stopped at {res.reached:.4g} s "
                             "(it slides along a limit)")
        ax.axvline(window, color="0.5", ls=":", lw=1.0)
        if verdict is not None and math.isfinite(verdict.first_time):
            ax.axvline(verdict.first_time, color="r", ls="--", lw=1.0)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    if np.nanmax(run, initial=0.0) > 10 * limit:
        bot.set_yscale("symlog", linthresh=limit)
    bot.set_ylim(bottom=0.0)             # the running growth is never below 0
    bot.set_ylabel("excess growth [e-folds]")
    limited = bool(t.size) and t[0] - float(res.dt[0]) >= window - 1e-9   # judged after the start only
    started = verdict is not None and bool(verdict.start)                   # the start was co-simulated
    bot.set_xlabel(f"t [s] (dotted: {window:g} s, "
                   + ("the growth judged from here" + (f", the first {rules.get('start.window'):g} s co-simulated" if started else "")
                      if limited else "end of the start") + "; dashed: first time predicted unstable)")
    top.set_title((title or f"rate check over the whole run, rates {rates_text(res.rates)} ({res.scheme})")
                  + (f" (verdict: {verdict.status.value})" if verdict is not None else ""), fontsize=10)
    end = res.stop_time if math.isfinite(res.stop_time) else (float(t.max()) if t.size else 1.0)
    bot.set_xlim(0.0, end)
    fig.tight_layout()
    return fig
