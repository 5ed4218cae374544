"""The whole horizon: frozen-time sampled-data checks along the continuous closed loop of a run,
from t = 0 to the stop time, and the verdict ``ssmr-cosim run`` prints before it starts.

Why. `sampled.default_points` are a few quasi-steady points and `transient.py` looks at the
first 8 s. A loop can lose stability later: at the kinematic level the oscillator's gains
1/delta_d^2 grow as delta_d approaches eps1, late in a tracking run (issue 12). This module
looks at every part of the run.

Method (docs/analysis.md 3.4).

1. The points (rate-independent, `HorizonPoints`): the level's continuous nonlinear closed loop
   over the whole stop time (`transient.trajectory` with window = stop time, cached there), a
   frozen-time point every DT_START = 10 ms over the start (t <= START_WINDOW = 8 s) and every
   DT_LATE = 50 ms after it, each linearized once (`transient.prepare`). The linearizations
   are kept on disk beside the trajectory (CACHE_DIR), so a verdict for new rates only lifts
   the master's hyperperiod map at each point (`sampled.lift`).
2. The check at some rates (`horizon_verdict`):

   * the quasi-steady points (`sampled.default_points`) off the run's path (standstill,
     straight, turn at the end state): one destabilized by sampling (`sampled.check(...).stable`
     false) makes the verdict "unstable". The ``reference:T`` points within the stop time lie
     on the path: the points of the horizon judge them, with their duration;
   * after the start (t > START_WINDOW): `_worst_interval`, the largest growth a perturbation
     of the sampling modes gains over an interval, decay counted (the per-point growth of
     `transient.check` with its sign); LATE_GROWTH_MAX or more is "unstable", and `first_time`
     is where an interval passes it;
   * the start: `transient.check` over t <= START_WINDOW. Below GROWTH_MAX (1 e-fold) the start
     is linear. Above it the start leaves the small-signal regime (the actuation chatters), and
     `chatter.start_run` co-simulates it at the rates: a chatter that locks is "unstable".

   Each verdict is kept in a JSON book beside the linearizations, by scheme and rates.
3. `slowest_stable_rate`: the slowest rate of some instances (default all, common rate) with
   verdict "stable", by bisection on log(rate).
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import control as ct
import numpy as np

from . import sampled as Sm
from . import transient as Tr
from .chatter import start_run

__all__ = ["START_WINDOW", "DT_START", "DT_LATE", "LATE_GROWTH_MAX", "HorizonPoints", "HorizonVerdict", "horizon_points",
           "horizon_verdict", "slowest_stable_rate", "is_prepared"]

START_WINDOW = Tr.DEFAULT_WINDOW
"""End of the start [s]: points every DT_START up to it, every DT_LATE after it."""
DT_START = Tr.DEFAULT_DT
"""Spacing of the frozen-time points over the start [s] (that of the stored trajectory)."""
DT_LATE = 0.05
"""Spacing of the frozen-time points after the start [s] (a whole multiple of DT_START)."""

LATE_GROWTH_MAX = 20.0
"""Largest growth [e-folds] a perturbation of the sampling modes may gain over an interval after
the start (docs/analysis.md 3.4: the kinematic level's Jacobi runs diverge from 63 e-folds and
settle at 30; the frozen-time estimate is pessimistic by far, as at the start)."""

_MEMO: dict[str, "HorizonPoints"] = {}
"""Points already read in this process, by cache file (a study asks for many rates)."""


def _digest(*modules) -> str:
    h = hashlib.sha256()
    for m in modules:
        h.update(Path(m.__file__).read_bytes())
    return h.hexdigest()[:8]


def _cache_dir(cache_dir):
    if cache_dir is True:
        return Tr.CACHE_DIR            # looked up at call time (tests point it elsewhere)
    return None if cache_dir in (False, None) else Path(cache_dir)


def _hints(system) -> str:
    """The motor controllers' step_hint where it is not the default 1/rate (the trajectory's key
    leaves step_hint out, `transient._RATE_ONLY`; the book of verdicts at some rates must not)."""
    own = sorted((i.name, float(i.parameters["step_hint"])) for i in system.instances
                 if "step_hint" in i.parameters and abs(float(i.parameters["step_hint"]) - i.step) >= 1e-15)
    if not own:
        return ""
    return "-hint" + hashlib.sha256(repr(own).encode()).hexdigest()[:8]


def _selection(t: np.ndarray) -> list[int]:
    """Indices of the stored times used as points: t = 0 left out (the FMUs' rest, see
    `transient.points`), every sample over the start, every DT_LATE after it, the last one."""
    stride = max(1, int(round(DT_LATE / DT_START)))
    late = [k for k in range(1, t.size) if t[k] > START_WINDOW + 1e-9 and (k % stride == 0 or k == t.size - 1)]
    return [k for k in range(1, t.size) if t[k] <= START_WINDOW + 1e-9] + late


class HorizonPoints:
    """The rate-independent part of the whole-horizon check of one resolved run: the trajectory
    over the stop time, the selected points linearized (`transient._Prepared`), the quasi-steady
    points, and the book of verdicts.

    Built by `horizon_points`; the linearizations are read from the cache when it has them.
    """

    def __init__(self, system, info, *, cache_dir: Path | str | bool | None = True):
        from . import operating
        self.system, self.info = system, info
        self.cache_dir = _cache_dir(cache_dir)
        self.window = float(system.stop_time)
        path = Tr._cache_path(system, info, self.window, DT_START, 1e-6, self.cache_dir)[3]
        tag = f"{START_WINDOW:g}-{DT_LATE:g}-{_digest(operating)}"
        self.lin_path = path.with_name(f"{path.stem}-horizon-{tag}.lin.npz") if path is not None else None
        self.book_path = (path.with_name(f"{path.stem}-horizon-{tag}-{_digest(Tr, Sm, _self())}{_hints(system)}.json")
                          if path is not None else None)
        self._prepared: Tr._Prepared | None = None
        self._quasi: list | None = None
        self.seconds = 0.0
        """Time spent computing (not reading) the trajectory and the linearizations [s]."""

    # -- the points -------------------------------------------------------------------------
    @property
    def cached(self) -> bool:
        """Whether the linearized points are on disk already."""
        return self.lin_path is not None and self.lin_path.exists()

    @property
    def prepared(self) -> Tr._Prepared:
        """The linearized points along the whole horizon (computed or read on first use)."""
        if self._prepared is None:
            t0 = time.perf_counter()
            traj = Tr.trajectory(self.system, self.info, self.window, DT_START, cache_dir=self.cache_dir or False)
            sel = _selection(traj.t)
            sub = Tr.Trajectory(traj.t[sel], traj.states[:, sel], traj.models, traj.connections)
            ops = Tr.points(sub, skip_first=False)
            comps = growth_c = None
            if self.cached:
                comps, growth_c = _read_components(self.lin_path)
                if len(comps) != len(ops):
                    comps = growth_c = None
            self._prepared = Tr.prepare(ops, comps, growth_c)
            if comps is None:
                if self.lin_path is not None:
                    _write_components(self.lin_path, self._prepared)
                self.seconds = time.perf_counter() - t0
        return self._prepared

    @property
    def start_index(self) -> list[int]:
        return [k for k, op in enumerate(self.prepared.ops) if op.t <= START_WINDOW + 1e-9]

    @property
    def late_index(self) -> list[int]:
        return [k for k, op in enumerate(self.prepared.ops) if op.t > START_WINDOW + 1e-9]

    @property
    def quasi(self) -> list:
        """(point, linearized components, continuous poles, discretization cache) of each
        quasi-steady point (`sampled.default_points`)."""
        if self._quasi is None:
            from .operating import linear_components
            self._quasi = []
            for op in Sm.default_points(self.system, self.info):
                comps = linear_components(op)
                self._quasi.append((op, comps, Sm.continuous_poles(op, comps), {}))
        return self._quasi

    # -- the book of verdicts ---------------------------------------------------------------
    def key(self, rates: Mapping[str, float], scheme: str) -> str:
        return scheme + "|" + ",".join(f"{k}={float(rates[k])!r}" for k in sorted(rates))

    def known(self) -> dict:
        if self.book_path is None or not self.book_path.exists():
            return {}
        try:
            return json.loads(self.book_path.read_text())
        except (OSError, ValueError):
            return {}

    def store(self, key: str, entry: dict) -> None:
        if self.book_path is None:
            return
        known = self.known()
        known[key] = entry
        self.book_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.book_path.with_name(self.book_path.name + f".{id(self)}.tmp")
        tmp.write_text(json.dumps(known, indent=1))
        tmp.replace(self.book_path)


def _self():
    import sys
    return sys.modules[__name__]


def _write_components(path: Path, prep: Tr._Prepared) -> None:
    """The linearizations of the points, as arrays (one set per instance, stacked over points)."""
    arrays: dict[str, Any] = {"growth_c": np.asarray(prep.growth_c, float)}
    labels = {name: dict(states=list(c.state_labels), inputs=list(c.input_labels), outputs=list(c.output_labels),
                         name=c.name) for name, c in prep.comps[0].items()}
    arrays["labels"] = np.array(json.dumps(labels))
    for name in prep.comps[0]:
        for part in ("A", "B", "C", "D"):
            arrays[f"{name}:{part}"] = np.stack([np.asarray(getattr(c[name], part), float) for c in prep.comps])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + f".{id(prep)}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)


def _read_components(path: Path) -> tuple[list[dict], list[float]]:
    """`_write_components`'s arrays back as the StateSpace objects `linearize` gave."""
    data = np.load(path)
    growth_c = data["growth_c"].tolist()
    comps: list[dict] = [dict() for _ in growth_c]
    for name, labels in json.loads(str(data["labels"])).items():
        A, B, C, D = (data[f"{name}:{p}"] for p in "ABCD")
        for k in range(len(growth_c)):
            comps[k][name] = ct.ss(A[k], B[k], C[k], D[k], **labels)
    return comps, growth_c


def horizon_points(system, info, *, cache_dir: Path | str | bool | None = True) -> HorizonPoints:
    """The `HorizonPoints` of a resolved run, shared within the process by cache file."""
    hp = HorizonPoints(system, info, cache_dir=cache_dir)
    if hp.lin_path is None:
        return hp
    key = str(hp.book_path)
    if key not in _MEMO:
        _MEMO.clear()            # one resolved run at a time is enough to keep in memory
        _MEMO[key] = hp
    return _MEMO[key]


def is_prepared(system, info, *, cache_dir: Path | str | bool | None = True) -> bool:
    """Whether the whole-horizon points of this run are cached (a new verdict then takes seconds)."""
    return HorizonPoints(system, info, cache_dir=cache_dir).cached


# ---------------------------------------------------------------------------------------------

@dataclass
class HorizonVerdict:
    """The whole-horizon verdict at some rates (see the module docstring)."""

    predicted: str
    """"stable" or "unstable"."""
    reason: str
    """One line: why."""
    first_time: float
    """First time [s] the loop is predicted to lose stability (nan if never)."""
    mode: str
    """The mode that does (its continuous pole as `sampled.check`'s pole table pairs it, and the
    instance whose rate alone, doubled, restores it), "" if none."""
    start: str
    """How the start was judged: "linear", or how its chattering was judged."""
    rates: dict = field(default_factory=dict)
    scheme: str = "gauss_seidel"
    growth: float = 0.0
    """Frozen-time growth after the start [e-folds]."""
    start_growth: float = 0.0
    """Frozen-time growth over the start [e-folds]."""
    peak_rho: float = 0.0
    """Largest max|z| of the sampling modes after the start."""
    t_peak: float = math.nan
    quasi_steady: str = ""
    """The quasi-steady points that fail ("" if none)."""
    on_path: str = ""
    """The verdict of the run's own path alone: the start and the growth after it, without the
    quasi-steady points off the path (docs/analysis.md 7 compares the two on the study)."""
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

    def summary(self) -> str:
        head = f"rates {Sm.rates_text(self.rates)} ({self.scheme}): whole horizon {self.predicted}"
        return f"{head}: {self.reason}"


def _rates(system, rates: Mapping[str, float] | None) -> dict[str, float]:
    full = Sm.rates_of(system)
    for k, v in (rates or {}).items():
        if k not in full:
            raise ValueError(f"rate of {k!r}: no such instance (instances: {', '.join(full)})")
        full[k] = float(v)
    return full


def _quasi_failures(hp: HorizonPoints, rates, scheme) -> list:
    out = []
    for op, comps, s_c, cache in hp.quasi:
        if op.kind == "reference" and op.t <= hp.window:
            continue            # on the run's path: the horizon's points judge it, with its duration
        if op.t > hp.window:
            continue            # a motion at a time the run does not reach
        res = Sm.check(op, rates, scheme, components=comps, continuous=s_c, margin=1.0, cache=cache)
        if not res.stable:
            out.append((op, res))
    return out


def _mode_at(op, comps, rates, scheme, cache) -> tuple[str, float]:
    """Name the sampling mode with the largest |z| at `op` (its continuous pairing) and the
    instance whose rate alone, doubled, brings it inside the unit circle; and the period."""
    res = Sm.check(op, rates, scheme, components=comps, margin=1.0, cache=cache)
    ring = res.poles[res.poles["ringing"]]
    row = (ring if len(ring) else res.poles).iloc[0]
    if np.isfinite(row.s_c_real):
        text = f"|z| = {row.abs_z:.4g}, pairs with s = {row.s_c_real:.4g}{row.s_c_imag:+.4g}j 1/s"
    else:
        text = f"|z| = {row.abs_z:.4g}, unpaired (a delay of the coupling)"
    fixes = []
    for name in rates:
        faster = dict(rates)
        faster[name] = 2.0 * rates[name]
        try:
            z = Sm.lift(op, faster, scheme, components=comps).poles()
        except ValueError:
            continue
        z = z[np.abs(np.angle(z)) > Sm.ARG_MIN]
        if not z.size or float(np.max(np.abs(z))) < 1.0:
            fixes.append(name)
    if fixes:
        text += f"; doubling the rate of {' or '.join(fixes)} alone restores it"
    return text, res.period


def _worst_interval(res: Tr.TransientCheck, prep: Tr._Prepared, period: float) -> tuple[float, float, float, float]:
    """The largest growth a perturbation of the sampling modes gains over any interval of the
    points of `res` (in time order): the frozen-time growth ln max|z| - T max(0, max Re s_c)
    per period, decay counted, summed over the time each point stands for, maximised over
    intervals. Returns (growth, start, end, the time the growth passes LATE_GROWTH_MAX or nan)."""
    prof = res.profile
    best, cur, a = 0.0, 0.0, math.nan
    span = (math.nan, math.nan)
    cross = math.nan
    for k, t, rho, gc in zip(prof["index"].astype(int), prof["t"], prof["rho"], prof["growth_c"]):
        e = (math.log(rho) - gc * period) * prep.dts[k] / period if rho > 0 else 0.0
        if cur <= 0.0:
            cur, a = 0.0, float(t)
        cur += e
        if cur > best:
            best, span = cur, (a, float(t))
        if cur >= LATE_GROWTH_MAX and not math.isfinite(cross):
            cross = float(t)
    return best, span[0], span[1], cross


def _period(prep: Tr._Prepared, rates, scheme) -> float:
    """The master's hyperperiod at these rates [s]."""
    return Sm.lift(prep.ops[0], rates, scheme, components=prep.comps[0], cache=prep.caches[0]).period


def _judge(hp: HorizonPoints, rates: dict, scheme: str, co_simulate: bool = True) -> HorizonVerdict:
    t0 = time.perf_counter()
    prep = hp.prepared
    fails = _quasi_failures(hp, rates, scheme)
    late = Tr.check(prep, rates, scheme, order=hp.late_index) if hp.late_index else None
    start = Tr.check(prep, rates, scheme, order=hp.start_index)
    period = _period(prep, rates, scheme)
    worst, t_a, t_b, cross = _worst_interval(late, prep, period) if late else (0.0, math.nan, math.nan, math.nan)
    v = HorizonVerdict("stable", "", math.nan, "", "", dict(rates), scheme,
                       growth=worst, start_growth=start.growth,
                       peak_rho=late.peak_rho if late else 0.0, t_peak=late.t_peak if late else math.nan)
    if fails:
        v.quasi_steady = ", ".join(op.name for op, _ in fails)
    # the start
    run = None
    if start.linear:
        v.start = f"linear (frozen-time growth {start.growth:.3g} e-folds < {Tr.GROWTH_MAX:g})"
    else:
        v.start = (f"leaves the small-signal regime (growth {start.growth:.3g} e-folds, peak max|z| = "
                   f"{start.peak_rho:.3g} at t = {start.t_peak:.3g} s)")
        run = start_run(hp.system, hp.info, rates) if co_simulate else None
        v.start += f"; {run.summary()}" if run is not None else "; whether the chatter locks is not judged"
    # the verdict: a quasi-steady failure, then the growth after the start
    if late is not None and v.growth >= LATE_GROWTH_MAX:
        k = int(late.profile.loc[late.profile["t"].sub(late.t_peak).abs().idxmin(), "index"])
        mode, _ = _mode_at(prep.ops[k], prep.comps[k], rates, scheme, prep.caches[k])
        v.predicted, v.first_time, v.mode = "unstable", cross, mode
        v.reason = (f"a perturbation of the sampling modes grows {v.growth:.3g} e-folds from t = {t_a:.4g} s to "
                    f"{t_b:.4g} s (frozen-time, decay counted; > {LATE_GROWTH_MAX:g} from t = {cross:.4g} s; peak "
                    f"max|z| = {late.peak_rho:.4g} at t = {late.t_peak:.4g} s)")
    if run is not None and run.outcome != "recovered":
        k = int(start.profile.loc[start.profile["t"].sub(start.t_peak).abs().idxmin(), "index"])
        mode, _ = _mode_at(prep.ops[k], prep.comps[k], rates, scheme, prep.caches[k])
        first = float(start.profile.loc[start.profile["excess"] > 1e-9, "t"].min())
        v.predicted, v.first_time, v.mode = "unstable", first, mode
        v.reason = (f"the start chatters from t = {first:.4g} s (frozen-time growth {start.growth:.3g} e-folds) and "
                    f"{run.summary()}" + (f"; then {v.reason}" if v.reason else ""))
    v.on_path = v.predicted
    if fails:
        op, res = min(fails, key=lambda f: f[0].t)
        mode, _ = _mode_at(op, hp.quasi[[q[0] for q in hp.quasi].index(op)][1], rates, scheme, {})
        if v.predicted == "stable" or op.t < v.first_time:
            v.first_time, v.mode = op.t, mode
        v.predicted = "unstable"
        v.reason = (f"quasi-steady point(s) {v.quasi_steady} destabilized by sampling ({res.reason}, "
                    f"max|z| = {res.rho:.4g})" + (f"; {v.reason}" if v.reason else ""))
    if v.predicted == "stable":
        v.reason = (f"no quasi-steady point destabilized; after the start a perturbation grows at most "
                    f"{v.growth:.3g} e-folds (< {LATE_GROWTH_MAX:g}); the start " + ("stays linear" if run is None and start.linear else
                                                                  "chatters, and the chatter dies out (co-simulated)"
                                                                  if run is not None else "chatters (not judged)"))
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
        Cache directory of the trajectory, the linearizations and the verdicts (True:
        transient.CACHE_DIR; None or False: no cache).

    Returns
    -------
    HorizonVerdict
        Read back from the book when these rates and scheme were judged before (``cached``).

    Raises
    ------
    ValueError
        If `rates` names an instance the system does not have, or the rates are not commensurate.
    """
    t0 = time.perf_counter()
    rates = _rates(system, rates)
    hp = horizon_points(system, info, cache_dir=cache_dir)
    key = hp.key(rates, system.scheme)
    entry = hp.known().get(key)
    if entry is not None:
        v = HorizonVerdict.from_dict(entry)
        v.cached, v.seconds = True, time.perf_counter() - t0
        return v
    v = _judge(hp, rates, system.scheme)
    v.seconds = time.perf_counter() - t0
    hp.store(key, v.to_dict())
    return v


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
    """Pass or fail of a candidate rate, stopping at the first evidence of failure: the
    quasi-steady points, the interval after the start where the last candidate failed, the
    rest after the start, the start (its co-simulation only when it is not linear). A verdict
    already in the book is read instead."""

    def __init__(self, hp: HorizonPoints, scheme: str):
        self.hp, self.scheme = hp, scheme
        self.hot: list[int] = []

    def __call__(self, rates: dict) -> bool:
        hp, prep = self.hp, self.hp.prepared
        entry = hp.known().get(hp.key(rates, self.scheme))
        if entry is not None:
            return entry["predicted"] == "stable"
        if _quasi_failures(hp, rates, self.scheme):
            return False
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
        start = Tr.check(prep, rates, self.scheme, stop_above=Tr.GROWTH_MAX, order=hp.start_index)
        if start.linear:
            return True
        run = start_run(hp.system, hp.info, rates)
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
    quick = _Quick(hp, system.scheme)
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
               f"every {DT_LATE * 1e3:g} ms after (cached for later runs; SSMR_COSIM_HORIZON=cached skips it)")
    v = horizon_verdict(system, info, cache_dir=cache_dir)
    if v.stable:
        msg = f"note: {v.summary()}"
    else:
        common = len(set(rates.values())) == 1
        slow = slowest_cached(system, info, cache_dir=cache_dir, fails_at=max(rates.values()) if common else None)
        safe = (f"the slowest common rate stable over the whole run is {slow:.4g} Hz" if math.isfinite(slow)
                else "no common rate up to 100 kHz is stable over the whole run")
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
    ax.set_ylim(0.0, 1.35 * max(1.2, float(np.nanmax(rho)) if np.isfinite(rho).any() else 1.2))
    ax.set_xlim(0.0, float(res.profile["t"].max()) if len(res.profile) else 1.0)
    ax.set_xlabel("t [s] (frozen-time points on the continuous closed loop; gaps: no sampling mode)")
    ax.set_ylabel("max |z| of the sampling modes")
    ax.set_title((title or "sampled-data check over the whole horizon")
                 + (f" (verdict: {verdict.predicted})" if verdict is not None else ""), fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    fig.tight_layout()
    return fig
