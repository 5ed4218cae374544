"""Every number the rate check decides or computes with, in one enumerable table.

Each rule has a value, a unit, what it means and what supports it (a held-out sample of docs/validation.md, a
measurement, or the numerics). The check reads its rules only here; `override` changes them for a study or a test;
a verdict's cache key includes the whole table (`digest`).

>>> from orchestration.check import rules
>>> rules.get("growth.max")
7.5
>>> with rules.override({"growth.max": 10.0}):
...     rules.get("growth.max")
10.0
"""
from __future__ import annotations

import contextlib
import hashlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

__all__ = ["Rule", "RULES", "get", "values", "override", "digest", "table_markdown"]


@dataclass(frozen=True)
class Rule:
    """One number of the check: `value` [`unit`], what it `means`, and what `supports` it."""

    value: float
    unit: str
    means: str
    supports: str


_S = "held-out sample"
RULES: dict[str, Rule] = {
    # the verdict's thresholds
    "growth.max": Rule(7.5, "e-folds", "excess growth of a perturbation from which a run is unstable (e^7.5 = 1800: "
                       "a perturbation at the sampling error's size reaches a fifth of the signals)",
                       f"{_S} 1 (changed from 10 after it: two runs at 8.2 and 9.0 locked), judged on 2, 3 and 4"),
    "damping.max": Rule(-8.0, "1/s", "least-damped mean rate, over damping.window, of a direction the continuous "
                        "loop damps at damping.damped or faster, from which a run is unstable (sampling has taken "
                        "nearly all of that direction's damping: bursts of oscillation)",
                        f"{_S} 2 (its two predicted-stable locks at -5.1 and -5.4 1/s; settled runs at -10.1 or "
                        "below), judged on 3 and 4"),
    "damping.window": Rule(2.0, "s", "window of the least-damped mean rate", f"{_S} 2"),
    "damping.damped": Rule(50.0, "1/s", "continuous decay rate from which a direction counts for the damping "
                           "finding (a time constant under 20 ms: on the scale of the steps)", f"{_S} 2"),
    "trajectory.saturated": Rule(0.99, "", "share of its limit from which the limited actuation counts as at the "
                                 "limit where the continuous loop's integration stopped (the loop itself saturates)",
                                 f"{_S} 3 (2 stops at the limit diverged, 7 at 4 % or less settled), judged on 4"),
    "start.window": Rule(16.0, "s", "length of the co-simulated start at the levels with an actuation limit",
                         "validation study (3 runs chattered at 8 s and settled later), judged on 1-4"),
    "start.last": Rule(1.0, "s", "end of the co-simulated start whose actuation is classified", "validation study"),
    "start.band": Rule(0.04, "", "share of the limit both steps of a reversal exceed to count as chatter",
                       "validation study (the standstill limit cycle is far below it)"),
    "start.chatter_max": Rule(0.10, "", "share of reversing actuation steps above which a channel chatters",
                              "validation study"),
    "start.pinned_max": Rule(0.50, "", "share of rows at the limit above which a channel is pinned",
                             "validation study"),
    "start.at_limit": Rule(0.99, "", "share of the limit from which a row counts as at the limit", "validation study"),
    # where the check looks
    "points.start_window": Rule(8.0, "s", "end of the start: points every points.dt_start up to it, and the growth "
                                "judged after it at the levels whose start is co-simulated", "validation study"),
    "points.dt_start": Rule(0.01, "s", "spacing of the points over the start", "numerics (the saturated start "
                            "changes within tens of milliseconds)"),
    "points.dt_late": Rule(0.05, "s", "spacing of the points after the start", "numerics"),
    "points.rtol": Rule(1e-4, "", "relative tolerance of the continuous trajectory (scipy BDF)",
                        "numerics (the linearizations change by under 1e-3 between 1e-4 and 1e-8)"),
    "points.atol": Rule(1e-6, "", "absolute tolerance of the continuous trajectory", "numerics"),
    "points.max_evaluations": Rule(30_000, "", "right-hand sides the trajectory may cost; where it slides along a "
                                   "limit it stops there (4-5 thousand for a 40 s paper run)", "numerics"),
    "points.rel_step": Rule(1e-6, "", "finite-difference step of the linearizations, relative to max(1, |v|)",
                            "numerics"),
    # how the growth is composed
    "growth.directions": Rule(6, "", "perturbation directions pushed along the run (leading finite-time exponents)",
                              "numerics"),
    "growth.abscissa_max": Rule(0.01, "1/s", "an interval where the continuous loop has a pole right of this is "
                                "not judged (its linearization describes a motion the run cannot stay at)",
                                "numerics (the standstill friction pair, docs/analysis.md)"),
    "growth.stretch_max": Rule(1e4, "", "largest entry of the perturbations before they are orthonormalized again",
                               "numerics (past e^150 in one interval the directions after the first lost their "
                               "digits)"),
    "growth.check_every": Rule(8, "events", "events pushed between two looks at the perturbations' largest entry",
                               "numerics"),
    "maps.chunk": Rule(64, "intervals", "consecutive intervals whose event maps are built together", "numerics"),
    "maps.call_cost": Rule(15_000.0, "flops", "what one matrix product called from Python costs beyond its "
                           "arithmetic (the cost model that chooses between pushing and composing)",
                           "measurement (about 1.5 us at 10 Gflop/s)"),
    "maps.live_share": Rule(0.75, "", "a map whose non-zero columns are fewer than this share of them is multiplied "
                            "on those columns only", "measurement (below it the cut products are faster)"),
    "maps.rescale_above": Rule(1e100, "", "a frozen point's hyperperiod product is rescaled once an entry passes "
                               "this", "numerics"),
    "maps.max_frozen_events": Rule(2 ** 18, "events", "most step events in the hyperperiod a frozen point's "
                                   "check composes (`ssmr-cosim analyze`'s per-point table; not the verdict)",
                                   "numerics (about a second of products)"),
    # the slowest-rate search
    "search.low": Rule(20.0, "Hz", "slowest rate the search considers", "the scenarios' slowest useful rates"),
    "search.high": Rule(1e5, "Hz", "fastest rate the search considers", "the master's practical range"),
    "search.growth_rtol": Rule(0.05, "", "relative width in log rate to which the growth's boundary is resolved",
                               "the growth falls from hundreds of e-folds to a plateau within a few per cent"),
    "search.start_rtol": Rule(0.1, "", "relative width to which a boundary the co-simulated start decides is "
                              "resolved (each candidate is a co-simulation)", "measurement"),
    "search.stop_over": Rule(20.0, "x growth.max", "the first pass stops composing a candidate once a running "
                             "excess reaches this multiple of growth.max", "numerics (margins of ln 20 left to "
                             "Brent's method)"),
    "search.digits": Rule(4, "", "significant digits of a rate the search tries (a rate a user types)", "numerics"),
    "search.margin_floor": Rule(1e-6, "e-folds", "growth below which the search's margin is clipped", "numerics"),
    "search.margin_ceiling": Rule(1e12, "e-folds", "growth above which the search's margin is clipped", "numerics"),
    "search.tick_share": Rule(0.5, "", "share of the master's default tick budget an answer may use beside the "
                              "others' rates", "numerics"),
    "messages.slow": Rule(1.0, "s", "a first-time verdict that took longer than this says how long", "usability"),
    # tolerances of comparisons on times and ticks
    "time.tol": Rule(1e-9, "s", "tolerance of comparisons of times (a point at the stop time, a window's end)",
                     "numerics"),
}

_values: dict[str, float] = {k: r.value for k, r in RULES.items()}


def _known(name: str) -> None:
    if name not in RULES:
        import difflib
        near = difflib.get_close_matches(name, RULES, n=1)
        raise KeyError(f"no rate-check rule {name!r}" + (f" (did you mean {near[0]!r}?)" if near else "")
                       + f"; rules: {', '.join(RULES)}")


def get(name: str) -> float:
    """The value of rule `name` now (KeyError for a name not in `RULES`, naming the nearest)."""
    _known(name)
    return _values[name]


def values() -> dict[str, float]:
    """Every rule's value now, by name."""
    return dict(_values)


@contextlib.contextmanager
def override(changes: Mapping[str, float]) -> Iterator[None]:
    """Rules set to `changes` inside the block, back as they were after it. Raises KeyError for a name not in
    `RULES`, TypeError for a value that is not a real number."""
    for name, value in changes.items():
        _known(name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"rule {name!r}: {value!r} is not a number")
    before = dict(_values)
    _values.update({k: float(v) if isinstance(RULES[k].value, float) else v for k, v in changes.items()})
    try:
        yield
    finally:
        _values.clear()
        _values.update(before)


def digest() -> str:
    """A digest of every rule's value now (part of every cache key of the check)."""
    return hashlib.sha256(repr(sorted(_values.items())).encode()).hexdigest()[:12]


def table_markdown() -> str:
    """The rule table as markdown (docs/rate-check.md holds it; a test compares the two)."""
    lines = ["| rule | value | unit | what it means | what supports it |", "|---|---|---|---|---|"]
    for name, r in RULES.items():
        lines.append(f"| `{name}` | {r.value:g} | {r.unit} | {r.means} | {r.supports} |")
    return "\n".join(lines)
