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

   * the quasi-steady points (`sampled.default_points`): a point destabilized by sampling
     (`sampled.check(...).stable` false) makes the verdict "unstable";
   * after the start: `transient.check` over the points with t > START_WINDOW, i.e. the
     frozen-time growth of the sampling modes beyond the continuous loop's own, summed over the
     time each point stands for; GROWTH_MAX = 1 e-fold or more is "unstable", and
     `first_time` is the first point from which the sampling adds growth;
   * the start (t <= START_WINDOW): the same sum. Below GROWTH_MAX the start is ``linear``.
     Above it the start leaves the small-signal regime (the actuation chatters); whether the
     chattering dies out is judged by `start.py`'s short co-simulation when it is available
     (see `HorizonVerdict.start`).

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

__all__ = ["START_WINDOW", "DT_START", "DT_LATE", "HorizonPoints", "HorizonVerdict", "horizon_points",
           "horizon_verdict", "slowest_stable_rate", "is_prepared"]

START_WINDOW = Tr.DEFAULT_WINDOW
"""End of the start [s]: points every DT_START up to it, every DT_LATE after it."""
DT_START = Tr.DEFAULT_DT
"""Spacing of the frozen-time points over the start [s] (that of the stored trajectory)."""
DT_LATE = 0.05
"""Spacing of the frozen-time points after the start [s] (a whole multiple of DT_START)."""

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
        self.book_path = (path.with_name(f"{path.stem}-horizon-{tag}-{_digest(Tr, Sm, _self())}.json")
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
        text = f"|z| = {row.abs_z:.3f}, pairs with s = {row.s_c_real:.4g}{row.s_c_imag:+.4g}j 1/s"
    else:
        text = f"|z| = {row.abs_z:.3f}, unpaired (a delay of the coupling)"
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


def _growth_crossing(res: Tr.TransientCheck, period: float, dts: Mapping[int, float]) -> tuple[float, float]:
    """(first time with excess growth, time the summed growth passes GROWTH_MAX) of a check."""
    prof = res.profile
    bad = prof[prof["excess"] > 1e-9]
    if not len(bad):
        return math.nan, math.nan
    total, cross = 0.0, math.nan
    for k, t, ex in zip(bad["index"].astype(int), bad["t"], bad["excess"]):
        total += ex * dts[k] / period
        if total >= Tr.GROWTH_MAX:
            cross = float(t)
            break
    return float(bad["t"].iloc[0]), cross


def _judge(hp: HorizonPoints, rates: dict, scheme: str) -> HorizonVerdict:
    t0 = time.perf_counter()
    prep = hp.prepared
    fails = _quasi_failures(hp, rates, scheme)
    late = Tr.check(prep, rates, scheme, order=hp.late_index) if hp.late_index else None
    start = Tr.check(prep, rates, scheme, order=hp.start_index)
    v = HorizonVerdict("stable", "", math.nan, "", "", dict(rates), scheme,
                       growth=late.growth if late else 0.0, start_growth=start.growth,
                       peak_rho=late.peak_rho if late else 0.0, t_peak=late.t_peak if late else math.nan)
    if fails:
        v.quasi_steady = ", ".join(op.name for op, _ in fails)
    # the start
    if start.linear:
        v.start = f"linear (frozen-time growth {start.growth:.3g} e-folds < {Tr.GROWTH_MAX:g})"
    else:
        v.start = (f"leaves the small-signal regime (growth {start.growth:.3g} e-folds, peak max|z| = "
                   f"{start.peak_rho:.3g} at t = {start.t_peak:.3g} s): the actuation chatters; "
                   "whether it locks is not judged")
    # the verdict: a quasi-steady failure, then the growth after the start
    if late is not None and not late.linear:
        k = int(late.profile.loc[late.profile["t"].sub(late.t_peak).abs().idxmin(), "index"])
        op = prep.ops[k]
        mode, period = _mode_at(op, prep.comps[k], rates, scheme, prep.caches[k])
        first, cross = _growth_crossing(late, period, dict(enumerate(prep.dts)))
        v.predicted, v.first_time, v.mode = "unstable", first, mode
        v.reason = (f"the sampling modes grow along the run from t = {first:.4g} s (frozen-time growth "
                    f"{late.growth:.3g} e-folds after the start, > {Tr.GROWTH_MAX:g} from t = {cross:.4g} s; "
                    f"peak max|z| = {late.peak_rho:.4g} at t = {late.t_peak:.4g} s)")
    if fails:
        op, res = min(fails, key=lambda f: f[0].t)
        mode, _ = _mode_at(op, hp.quasi[[q[0] for q in hp.quasi].index(op)][1], rates, scheme, {})
        if v.predicted == "stable" or op.t < v.first_time:
            v.first_time, v.mode = op.t, mode
        v.predicted = "unstable"
        v.reason = (f"quasi-steady point(s) {v.quasi_steady} destabilized by sampling ({res.reason}, "
                    f"max|z| = {res.rho:.4g})" + (f"; {v.reason}" if v.reason else ""))
    if v.predicted == "stable":
        v.reason = (f"no quasi-steady point destabilized; frozen-time growth after the start {v.growth:.3g} "
                    f"e-folds < {Tr.GROWTH_MAX:g}; start {v.start.split(' (')[0]}")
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
    quasi-steady points, then the points after the start, the most unstable of the last failure
    first (as `transient.rate_limit`). A verdict already in the book is read instead."""

    def __init__(self, hp: HorizonPoints, scheme: str):
        self.hp, self.scheme = hp, scheme
        self.order = hp.late_index

    def __call__(self, rates: dict) -> bool:
        entry = self.hp.known().get(self.hp.key(rates, self.scheme))
        if entry is not None:
            return entry["predicted"] == "stable"
        if _quasi_failures(self.hp, rates, self.scheme):
            return False
        if not self.order:
            return True
        res = Tr.check(self.hp.prepared, rates, self.scheme, stop_above=Tr.GROWTH_MAX, order=self.order)
        if not res.linear:
            hot = res.profile.sort_values("excess", ascending=False)["index"].astype(int).tolist()
            seen = set(hot)
            self.order = hot + [k for k in self.order if k not in seen]
        return res.linear


def slowest_stable_rate(system, info, names: Sequence[str] | None = None, *, lo: float = 20.0, hi: float = 1e5,
                        cache_dir: Path | str | bool | None = True, rtol: float = 0.01) -> float:
    """Slowest common rate [Hz] of the instances `names` (default all; the others keep the
    system's rates) with `horizon_verdict` "stable".

    Bisection on log(rate) to `rtol` when every instance takes the rate; else over the whole
    divisors of the others' fastest rate (the master needs commensurate steps), none faster than
    it. nan if even the fastest candidate is not stable, the slowest if it is. The verdict at the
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

    def passes(f: float) -> bool:
        return quick({**base, **{n: float(f) for n in names}})

    cands, common = _candidates(system, names, lo, hi)
    if common:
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
