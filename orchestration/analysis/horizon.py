"""The whole horizon: frozen-time sampled-data checks along the continuous closed loop of a run,
from t = 0 to the stop time, and the verdict ``ssmr-cosim run`` prints before it starts.

Why. `sampled.default_points` are a few quasi-steady points, frozen in time. A loop can lose stability
later: at the kinematic level the oscillator's gains 1/delta_d^2 grow as delta_d approaches eps1, late in a
tracking run (issue 12). This module
looks at every part of the run.

Method (docs/analysis.md 3.4, 3.5).

1. The points (rate-independent, `tangent.points`, cached on disk): the level's continuous closed loop
   with its limits over the whole stop time (`composition.Composition`, integrated by scipy), every
   instance linearized at a point every DT_START over the start (t <= START_WINDOW) and every DT_LATE
   after it.
2. The findings at some rates (`findings`; `decide` makes the verdict of them, the one rule set that
   `horizon_verdict`, the slowest-rate search and the messages share):

   * ``growth``: what sampling adds to the growth of a perturbation, composed step event by step event
     with the master's schedule (`tangent.growth`, decay counted), over the intervals after the start
     at the levels with an actuation limit and over the whole run at the kinematic level (no limit: a
     linear start is the run's start). GROWTH_MAX or more is unstable;
   * ``damping``: a direction that the continuous loop damps at `tangent.DAMPED_MIN` or faster and that the
     sampled loop leaves almost undamped (`tangent.Growth.damping`, its mean rate over `tangent.DAMPING_WINDOW`,
     at DAMPING_MAX or above) is unstable: the run's own excitation drives it into bursts of oscillation
     that the growth, which counts only what grows, does not see (docs/analysis.md 3.5, 7.4);
   * ``start`` (levels with an actuation limit): `chatter.start_run` co-simulates the first
     `chatter.WINDOW` = 16 s at the rates; an actuation locked into chatter (or a failed start) is
     unstable. The linearization cannot tell whether a saturated start's chatter dies out: at the
     default 1 kHz every motor-level start chatters briefly, its linear growth is hundreds of e-folds
     over 0.5 s, and the runs recover (docs/analysis.md 3.2).

   * ``trajectory`` (rate-independent, `trajectory_findings`): where the continuous closed loop slides along a
     limit, its integration stops (`tangent.MAX_EVALUATIONS`) and the growth after it is not judged. After the
     start with the limited actuation at its limit (SATURATED) the loop itself saturates there: unstable at every
     rate (docs/analysis.md 3.5, 7.5). Otherwise the verdict says so (not a failure).

   Each verdict is kept in a JSON book beside the points, by scheme and rates.
3. `horizon_rates.slowest_stable_rate`: the slowest rate of some instances with verdict "stable".
"""
from __future__ import annotations

import functools
import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..files import atomic_write
from . import tangent as Tg
from .chatter import StartInBackground, actuation
from .sampled import rates_of, rates_text

__all__ = ["START_WINDOW", "DT_START", "DT_LATE", "GROWTH_MAX", "DAMPING_MAX", "SATURATED", "RATE_INDEPENDENT_KINDS", "LINEAR_KINDS", "HorizonPoints", "HorizonVerdict", "Finding",
           "findings", "trajectory_findings", "decide", "growth_margin", "forget", "horizon_points", "horizon_verdict", "is_prepared",
           "rates_of", "rates_text", "resolve_rates"]

START_WINDOW = Tg.START_WINDOW
"""End of the start [s]: points every DT_START up to it, every DT_LATE after it."""
DT_START = Tg.DT_START
DT_LATE = Tg.DT_LATE

GROWTH_MAX = 7.5
"""Excess growth [e-folds] from which a run is predicted unstable. A perturbation seeded at the size of
the co-simulation's own sampling error (about 1e-4 of the signals) is amplified e^7.5 = 1800 times: to
a fifth of the signals, where the commands' increments reverse from step to step (the sweep's
chatter-locked class) before the run diverges. Was 10 (ln 1e4 = 9.2: the perturbation reaches the
signals' size) until the held-out study of docs/analysis.md 7.1 was judged: two of its kinematic
runs predicted stable at 8.2 and 9.0 e-folds ran to the end chatter-locked, the largest settled one
predicted stable grew 6.9. Changed after that judgement, so judged again on a new sample (7.2).
Runs beside it (docs/analysis.md 3.5): paper-tracking-2, kinematic level, Gauss-Seidel, the kinematic
controller alone at 76.92-83.33 Hz: 11-119 e-folds, the runs diverge or end near the bounds; Jacobi at
200 Hz: 8.0, the run settles (now on the safe side)."""

DAMPING_MAX = -8.0
"""[1/s] From this least-damped rate (`tangent.Growth.damping`: the sampled loop's mean rate over 2 s in a direction
the continuous loop damps at 50 1/s or faster) a run is predicted unstable: sampling has left that direction
almost undamped, and the run's own excitation (the reference's motion, the time-varying gains) drives it into
bursts of oscillation that the growth, which counts only what grows, does not see. Added after the second
held-out sample (docs/analysis.md 7.2): its two predicted-stable locks (paper-tracking-2, kinematic, Jacobi, the
plant alone at 176.5 Hz and the kinematic controller alone at 179.4 Hz) have -5.1 and -5.4 1/s from 35.7 s, where
their commands oscillate in bursts (up to 0.6 m/s per step at 36.5-37.6 s); the settled runs predicted stable of
the two held-out samples' kinematic level are at -10.1 1/s or below. Set at the middle of that gap, so judged on
a third sample (docs/analysis.md 7.4)."""


SATURATED = 0.99
"""Share of its limit from which the limited actuation counts as at the limit where the continuous closed loop's
integration stopped (`trajectory_findings`). Where the stop came after the start in the held-out samples of
docs/analysis.md 7.1, 7.2 and 7.4, the two runs that diverged had their actuation at the limit (demands 90 and 7300 times
it) and the seven that settled at 4 % of it or less (the robot at rest, the solver crawling on the friction's
switch at zero speed); the five other stops came within the start (dynamic level, before 4.5 s, at the limit in
the start's transient, which the co-simulated start judges) and settled. Added after the third sample, so judged
on a fourth (docs/analysis.md 7.5)."""

RATE_INDEPENDENT_KINDS = frozenset({"trajectory"})
"""The findings of the continuous closed loop alone: one of them unstable is unstable at every rate
(`HorizonVerdict.at_every_rate`)."""

LINEAR_KINDS = frozenset({"growth", "damping"}) | RATE_INDEPENDENT_KINDS
"""The findings computed without co-simulation (the linearization, the trajectory): the slowest-rate search's
cheap first pass judges these."""


def growth_margin(growth: float) -> float:
    """ln(growth / GROWTH_MAX): negative where the growth finding passes, the quantity whose root the
    slowest-rate search finds (`horizon_rates`). Bounded (growth clipped to [1e-6, 1e12] e-folds) so that an
    unbounded growth still gives a number to interpolate."""
    g = float(growth)
    return math.log((max(g, 1e-6) if g <= 1e12 else 1e12) / GROWTH_MAX)     # inf and nan: unbounded


CACHE_DIR = Path("results") / "analysis" / ".cache"
"""Where the points and the book of verdicts are kept, beside the reports of ``ssmr-cosim analyze``
(relative to the working directory; run output, not committed)."""

GROWTHS_KEPT = 32
"""Growths a `HorizonPoints` keeps in memory (a search judges about ten rates)."""

_MEMO: dict[str, "HorizonPoints"] = {}
"""Points already read in this process, by cache file (a study asks for many rates)."""


@functools.cache
def _book_digest() -> str:
    """The sources the book's entries depend on: the verdicts' and the slowest-rate search's (its answers are kept
    there too)."""
    from . import chatter, composition, horizon_rates
    h = hashlib.sha256()
    for path in (Tg.__file__, chatter.__file__, composition.__file__, horizon_rates.__file__, __file__):
        h.update(Path(path).read_bytes())
    return h.hexdigest()[:8]


def _cache_dir(cache_dir):
    if cache_dir is True:
        return CACHE_DIR            # looked up at call time (tests point it elsewhere)
    return None if cache_dir in (False, None) else Path(cache_dir)


class HorizonPoints:
    """The rate-independent part of the check of one resolved run (`tangent.Points`, computed or
    read on first use) and the book of verdicts."""

    def __init__(self, system, info, *, cache_dir: Path | str | bool | None = True):
        self.system, self.info = system, info
        self.cache_dir = _cache_dir(cache_dir)
        self.window = float(system.stop_time)
        self.after = START_WINDOW if actuation(system, info) is not None else None
        """Where the growth is judged from (the levels with an actuation limit: after the co-simulated start)."""
        _, times = Tg.point_times(float(system.start_time), float(system.stop_time), self.after)
        key = Tg.cache_key(system, info, times) if self.cache_dir is not None else None
        self.lin_path = self.cache_dir / f"tangent-{key}.npz" if key else None
        self.book_path = self.cache_dir / f"tangent-{key}-{_book_digest()}.json" if key else None
        self._points: Tg.Points | None = None
        self._growths: dict[str, Tg.Growth] = {}
        self.seconds = 0.0
        """Time spent computing (not reading) the points [s]."""

    @property
    def cached(self) -> bool:
        """Whether the points are on disk already."""
        return self.lin_path is not None and self.lin_path.exists()

    @property
    def points(self) -> Tg.Points:
        if self._points is None:
            self._points = Tg.points(self.system, self.info, self.cache_dir, self.after,
                                     actuation(self.system, self.info))
            if not self._points.cached:
                self.seconds = self._points.seconds
        return self._points

    def growth(self, rates: Mapping[str, float], scheme: str, stop_over: float | None = None) -> Tg.Growth:
        """`tangent.growth` along the points at `rates` with `scheme` (thresholds GROWTH_MAX), computed once per
        rates and scheme in this process (the slowest-rate search judges its answer's growth in its first pass and
        again in the whole verdict). `stop_over`: the composition may stop once a running excess reaches it
        (`tangent.Growth.stopped`); a growth that did not stop is the whole one and serves every later call."""
        key = self.key(rates, scheme)
        if key in self._growths:
            return self._growths[key]
        part = f"{key}|{stop_over!r}"
        if stop_over is not None and part in self._growths:
            return self._growths[part]
        g = Tg.growth(self.points, rates, scheme, thresholds=(GROWTH_MAX,), stop_over=stop_over)
        if len(self._growths) >= GROWTHS_KEPT:
            self._growths.pop(next(iter(self._growths)))
        self._growths[part if math.isfinite(g.stopped) else key] = g
        return g

    def key(self, rates: Mapping[str, float], scheme: str) -> str:
        return scheme + "|" + ",".join(f"{k}={float(rates[k])!r}" for k in sorted(rates))

    def known(self) -> dict:
        if self.book_path is None or not self.book_path.exists():
            return {}
        try:
            data = json.loads(self.book_path.read_text())
        except (OSError, ValueError):
            return {}
        if not isinstance(data, dict):       # not a book (damaged or written by something else): none
            return {}
        fields = set(HorizonVerdict.__dataclass_fields__)
        return {k: v for k, v in data.items() if isinstance(v, dict) and (
            ("predicted" in v and {"predicted", "reason", "first_time"} <= set(v) and set(v) <= fields)
            or (set(v) == {"rate"} and isinstance(v["rate"], (int, float))))}

    def store(self, key: str, entry: dict) -> None:
        if self.book_path is None:
            return
        known = self.known()
        known[key] = entry
        atomic_write(self.book_path, lambda f: f.write(json.dumps(known, indent=1)), mkdir=True)


def horizon_points(system, info, *, cache_dir: Path | str | bool | None = True) -> HorizonPoints:
    """The `HorizonPoints` of a resolved run, shared within the process by cache file."""
    hp = HorizonPoints(system, info, cache_dir=cache_dir)
    if hp.book_path is None:
        return hp
    key = str(hp.book_path)
    if key not in _MEMO:
        _MEMO.clear()            # one resolved run at a time is enough to keep in memory
        _MEMO[key] = hp
    return _MEMO[key]


def forget() -> None:
    """Drop the points this process holds (a later verdict reads them from the cache, or computes them)."""
    _MEMO.clear()


def is_prepared(system, info, *, cache_dir: Path | str | bool | None = True) -> bool:
    """Whether the points of this run are cached (a new verdict then takes seconds)."""
    return HorizonPoints(system, info, cache_dir=cache_dir).cached


# ---------------------------------------------------------------------------------------------
# findings and the one decision

@dataclass(frozen=True)
class Finding:
    """One check's result at some rates: ``kind`` ("growth" or "start"), whether it makes the run
    unstable, the first time it does [s] (nan if not), and one line of why."""

    kind: str
    unstable: bool
    first_time: float
    text: str


def findings(hp: HorizonPoints, system, info, rates: Mapping[str, float],
             co_simulate: bool = True, stop_over: float | None = None) -> tuple[list[Finding], Tg.Growth]:
    """The checks of the module docstring at `rates`. The co-simulated start decides only when the growth has
    not already: it runs in a forked process on the other core while this one computes the points and the
    growth (`chatter.StartInBackground`), and is stopped unread when the growth decides. `stop_over`: the growth
    may stop composing once it reaches that many e-folds (`HorizonPoints.growth`; its text then says "at least")."""
    limited = actuation(system, info) is not None
    background = StartInBackground(system, info, rates) if limited and co_simulate else None
    try:
        return _findings(hp, system, rates, limited, background, stop_over)
    finally:
        if background is not None:
            background.close()


def _findings(hp: HorizonPoints, system, rates: Mapping[str, float], limited: bool, background,
              stop_over: float | None = None):
    pts = hp.points
    g = hp.growth(rates, system.scheme, stop_over)
    where = "after the start" if limited else "over the run"
    if g.growth >= GROWTH_MAX:
        least = "at least " if math.isfinite(g.stopped) else ""
        text = (f"{where} a perturbation grows {least}{g.growth:.3g} e-folds more than in the continuous loop from "
                f"t = {g.t_from:.4g} s to {g.t_to:.4g} s (composed step event by step event, decay counted; "
                f">= {GROWTH_MAX:g} from t = {g.first_time(GROWTH_MAX):.4g} s)")
        out = [Finding("growth", True, g.first_time(GROWTH_MAX), text)]
    else:
        out = [Finding("growth", False, math.nan,
                       f"{where} a perturbation grows at most {g.growth:.3g} e-folds more than in the continuous "
                       f"loop (< {GROWTH_MAX:g})")]
    if g.damping >= DAMPING_MAX:
        out.append(Finding("damping", True, g.damping_from,
                           f"{where} sampling leaves a direction almost undamped: from t = {g.damping_from:.4g} s to "
                           f"{g.damping_to:.4g} s it decays at {-g.damping:.3g} 1/s in the sampled loop against "
                           f"{-g.damping_continuous:.3g} 1/s in the continuous one (undamped from "
                           f"{-DAMPING_MAX:g} 1/s: bursts of oscillation)"))
    out.extend(trajectory_findings(hp))
    if background is not None and not any(f.unstable for f in out):
        run = background.result()
        locked = run is not None and run.outcome != "recovered"
        out.append(Finding("start", locked, float(system.start_time) if locked else math.nan,
                           ("the co-simulated start " if locked else "co-simulated, the start ") + run.summary()
                           if run is not None else "start not co-simulated"))
    return out, g


def trajectory_findings(hp: HorizonPoints) -> list[Finding]:
    """The rate-independent finding of the continuous closed loop (none if it was integrated to the stop time):
    where its integration stopped (`tangent.MAX_EVALUATIONS`), unstable when that is after the start
    (`HorizonPoints.after`) with the limited actuation at its limit (`tangent.Points.stop_share` >= SATURATED):
    the loop itself runs into its limit there, whatever the rates. Else (at rest on the friction's switch, or in
    the start, which is co-simulated) the growth after it is not judged, and the verdict says so."""
    pts, stop = hp.points, float(hp.system.stop_time)
    if pts.reached >= stop - 1e-9:
        return []
    where = (f"the continuous closed loop slides along a limit from t = {pts.reached:.4g} s (its integration stopped "
             f"after {Tg.MAX_EVALUATIONS} evaluations)")
    if hp.after is not None and pts.reached > hp.after and pts.stop_share >= SATURATED:
        return [Finding("trajectory", True, pts.reached,
                        f"{where} with its actuation at {100 * pts.stop_share:.0f}% of its limit after the start: "
                        "the loop itself saturates there, whatever the rates (no rate is stable; change the gains or "
                        "the limit)")]
    return [Finding("trajectory", False, math.nan, f"{where}: the growth after it is not judged")]


def decide(found: list[Finding]) -> tuple[str, float, str]:
    """(predicted, first_time, reason) from the findings: unstable if any finding is, first time the
    earliest of theirs; the reason joins the findings that decide (all of them when stable)."""
    bad = [f for f in found if f.unstable]
    if bad:
        first = min(f.first_time for f in bad)
        return "unstable", first, "; ".join(f.text for f in bad)
    return "stable", math.nan, "; ".join(f.text for f in found)


@dataclass
class HorizonVerdict:
    """The whole-horizon verdict at some rates (see the module docstring)."""

    predicted: str
    """"stable" or "unstable"."""
    reason: str
    """One line: why."""
    first_time: float
    """First time [s] the loop is predicted to lose stability (nan if never)."""
    mode: str = ""
    """Where the growth is: the interval and the sampled loop's leading exponent there ("" if stable)."""
    start: str = ""
    """How the start was judged ("" at the kinematic level)."""
    rates: dict = field(default_factory=dict)
    scheme: str = "gauss_seidel"
    growth: float = 0.0
    """Excess growth [e-folds] (`tangent.Growth.growth`)."""
    t_from: float = math.nan
    t_to: float = math.nan
    kinds: list = field(default_factory=list)
    """The kinds of the findings that make it unstable."""
    events: int = 0
    cached: bool = False
    seconds: float = 0.0
    """Time this verdict took (read back: the time to read it)."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "HorizonVerdict":
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in names})

    @property
    def stable(self) -> bool:
        return self.predicted == "stable"

    @property
    def at_every_rate(self) -> bool:
        """Whether a rate-independent finding makes it unstable (RATE_INDEPENDENT_KINDS): no rate is stable."""
        return bool(RATE_INDEPENDENT_KINDS.intersection(self.kinds))

    def summary(self) -> str:
        head = f"rates {rates_text(self.rates)} ({self.scheme}): whole horizon {self.predicted}"
        return f"{head}: {self.reason}"


def resolve_rates(system, rates: Mapping[str, float] | None) -> dict[str, float]:
    """The system's rates with `rates` [Hz by instance] applied.

    Raises
    ------
    ValueError
        If `rates` names an instance the system does not have, or a rate is not a finite number > 0.
    """
    full = rates_of(system)
    for k, v in (rates or {}).items():
        if k not in full:
            raise ValueError(f"rate of {k!r}: no such instance (instances: {', '.join(full)})")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)) or float(v) <= 0:
            raise ValueError(f"rate of {k!r}: {v!r} is not a rate; give a finite number of Hz > 0")
        full[k] = float(v)
    return full


def judge(hp: HorizonPoints, system, info, rates: Mapping[str, float], co_simulate: bool = True,
          stop_over: float | None = None) -> HorizonVerdict:
    """The verdict of `system` at `rates` (`hp` holds its points; `hp.system` may be another system with
    the same points: the other coupling, another motor rate, so the co-simulated start uses `system`).
    `stop_over`: see `findings` (the slowest-rate search's first pass; such a verdict is not kept in the book)."""
    t0 = time.perf_counter()
    found, g = findings(hp, system, info, rates, co_simulate, stop_over)
    predicted, first, reason = decide(found)
    v = HorizonVerdict(predicted, reason, first, rates=dict(rates), scheme=system.scheme, growth=g.growth,
                       t_from=g.t_from, t_to=g.t_to, kinds=[f.kind for f in found if f.unstable], events=g.events)
    v.start = next((f.text for f in found if f.kind == "start"), "")
    if not v.stable and "growth" in v.kinds:
        v.mode = (f"growth from t = {g.t_from:.4g} s to {g.t_to:.4g} s over {g.directions} direction(s), "
                  f"peak excess rate {g.peak_rate:.4g} 1/s at t = {g.t_peak:.4g} s")
    v.seconds = time.perf_counter() - t0
    return v


def horizon_verdict(system, info, rates: Mapping[str, float] | None = None, *,
                    cache_dir: Path | str | bool | None = True) -> HorizonVerdict:
    """The whole-horizon verdict of a resolved run at its rates (or `rates`, Hz by instance; the
    instances not named keep the system's).

    Parameters
    ----------
    system, info
        `orchestration.scenarios.build_system`'s (or `runspec.resolve_run`'s) result; its scheme
        and stop time are used.
    rates : mapping, optional
        Rates [Hz] by instance name.
    cache_dir : path, True or None
        Cache directory of the points and the verdicts (True: CACHE_DIR; None or False: no cache).

    Returns
    -------
    HorizonVerdict
        Read back from the book when these rates and scheme were judged before (``cached``).

    Raises
    ------
    ValueError
        If `rates` names an instance the system does not have, or a rate is not a rate.
    """
    t0 = time.perf_counter()
    rates = resolve_rates(system, rates)
    hp = horizon_points(system, info, cache_dir=cache_dir)
    key = hp.key(rates, system.scheme)
    entry = hp.known().get(key)
    if entry is not None:
        v = HorizonVerdict.from_dict(entry)
        v.cached, v.seconds = True, time.perf_counter() - t0
        return v
    v = judge(hp, system, info, rates)
    v.seconds = time.perf_counter() - t0
    hp.store(key, v.to_dict())
    return v
