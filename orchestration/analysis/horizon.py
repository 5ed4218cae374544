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

   * after the start (t > START_WINDOW): `_worst_interval`, the largest growth a perturbation
     of the sampling modes gains over an interval, decay counted (the per-point growth of
     `transient.check` with its sign); LATE_GROWTH_MAX or more is "unstable", and `first_time`
     is where an interval passes it;
   * after the start, at the levels with an actuation limit: `saturation_gain.gain_sweep`, the
     same growth with the actuation's gain scaled by k in (0, 1) (a saturated actuator's
     describing function); LATE_GROWTH_MAX or more at some k is "unstable" (conditionally
     stable: a saturation can lock the loop although every point decays at k = 1);
   * the start: `transient.check` over t <= START_WINDOW (below GROWTH_MAX, 1 e-fold, it is
     linear in frozen time), and at the levels with an actuation limit (dynamic, motor)
     `chatter.start_run` co-simulates the first `chatter.WINDOW` = 16 s at the rates, whatever
     the frozen-time growth: an actuation that locks into chatter is "unstable". The study showed why not only when the
     frozen-time growth is large: a slow kinematic controller at the motor level (31-125 Hz
     beside 1 kHz) feeds the fast loops a staircase of commands that pins the voltage at its
     limit from 1 s on with a start linear in frozen time (0.5-0.7 e-folds);
   * the quasi-steady points (`sampled.default_points`) off the run's path (standstill,
     straight, turn at the end state, within the stop time) are judged and named in the reason
     as a note, not the verdict: in the validation study they called 36 of the 120 kinematic runs
     unstable that settled and caught no divergence the points of the path missed
     (docs/analysis.md 7). The ``reference:T`` points within the stop time lie on the path:
     the points of the horizon judge them, with their duration.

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
from typing import Any, Mapping

import control as ct
import numpy as np

from . import sampled as Sm
from . import transient as Tr
from .chatter import actuation, start_run
from .saturation_gain import gain_sweep

__all__ = ["START_WINDOW", "DT_START", "DT_LATE", "LATE_GROWTH_MAX", "HorizonPoints", "HorizonVerdict", "horizon_points",
           "horizon_verdict", "is_prepared"]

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
    """sha256 (8 hex digits) over the sources of `modules` (modules or paths)."""
    h = hashlib.sha256()
    for m in modules:
        h.update(Path(m if isinstance(m, (str, Path)) else m.__file__).read_bytes())
    return h.hexdigest()[:8]


def _book_sources() -> tuple:
    """What the book's verdicts and slowest rates are computed by: their key's digest covers these."""
    from . import chatter
    from . import saturation_gain
    return (Tr, Sm, chatter, saturation_gain, _self(), Path(__file__).with_name("horizon_rates.py"))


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
        self.book_path = (path.with_name(f"{path.stem}-horizon-{tag}-{_digest(*_book_sources())}{_hints(system)}.json")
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
    gain_growth: float = 0.0
    """Largest growth after the start with the limited actuation's gain scaled by k < 1
    [e-folds] (`saturation_gain`; 0 at the kinematic level)."""
    gain: float = math.nan
    """The gain k that gives it."""
    quasi_steady: str = ""
    """The quasi-steady points off the run's path that sampling destabilizes ("" if none): a note,
    not the verdict (the run does not make these motions; docs/analysis.md 7)."""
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
    """`transient.interval_growth` over the points of `res` (in time order), each standing for its
    spacing in `prep`: (growth, start, end, the time the growth passes LATE_GROWTH_MAX or nan)."""
    prof = res.profile
    points = ((t, rho, gc, prep.dts[k])
              for k, t, rho, gc in zip(prof["index"].astype(int), prof["t"], prof["rho"], prof["growth_c"]))
    return Tr.interval_growth(points, period, LATE_GROWTH_MAX)


def _period(prep: Tr._Prepared, rates, scheme) -> float:
    """The master's hyperperiod at these rates [s]."""
    return Sm.lift(prep.ops[0], rates, scheme, components=prep.comps[0], cache=prep.caches[0]).period


def _judge(hp: HorizonPoints, system, info, rates: dict, co_simulate: bool = True) -> HorizonVerdict:
    """The verdict of `system` at `rates` (`hp` holds its points; `hp.system` may be another
    system with the same points: the other coupling, another motor rate, so the co-simulated
    start uses `system` and `info`, their scheme and parameters)."""
    scheme = system.scheme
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
    act = actuation(system, info)
    sat = gain_sweep(prep, hp.late_index, rates, scheme, act[0]) if act is not None and hp.late_index else None
    if sat is not None:
        v.gain_growth, v.gain = sat.growth, sat.gain
    # the start: co-simulated at the levels with an actuation limit, whatever its frozen-time growth
    run = start_run(system, info, rates) if co_simulate else None      # None at the kinematic level
    if start.linear:
        v.start = f"linear (frozen-time growth {start.growth:.3g} e-folds < {Tr.GROWTH_MAX:g})"
    else:
        v.start = (f"leaves the small-signal regime (growth {start.growth:.3g} e-folds, peak max|z| = "
                   f"{start.peak_rho:.3g} at t = {start.t_peak:.3g} s)")
    if run is not None:
        v.start += f"; {run.summary()}"
    elif not start.linear:
        v.start += "; whether the chatter locks is not judged"
    # the verdict: the growth after the start, then the start
    if late is not None and v.growth >= LATE_GROWTH_MAX:
        k = int(late.profile.loc[late.profile["t"].sub(late.t_peak).abs().idxmin(), "index"])
        mode, _ = _mode_at(prep.ops[k], prep.comps[k], rates, scheme, prep.caches[k])
        v.predicted, v.first_time, v.mode = "unstable", cross, mode
        v.reason = (f"a perturbation of the sampling modes grows {v.growth:.3g} e-folds from t = {t_a:.4g} s to "
                    f"{t_b:.4g} s (frozen-time, decay counted; > {LATE_GROWTH_MAX:g} from t = {cross:.4g} s; peak "
                    f"max|z| = {late.peak_rho:.4g} at t = {late.t_peak:.4g} s)")
    elif sat is not None and sat.growth >= LATE_GROWTH_MAX:    # conditionally stable (saturation_gain)
        v.predicted, v.first_time = "unstable", sat.start
        v.mode = f"|z| = {sat.peak_rho:.4g} at actuation gain k = {sat.gain:g}"
        v.reason = (f"conditionally stable: with the actuation's gain at k = {sat.gain:g} (a saturated actuator's "
                    f"describing function) a perturbation grows {sat.growth:.3g} e-folds from t = {sat.start:.4g} s "
                    f"to {sat.end:.4g} s (> {LATE_GROWTH_MAX:g}; at k = 1 at most {v.growth:.3g}): a saturation "
                    f"can lock it")
    if run is not None and run.outcome != "recovered":
        k = int(start.profile.loc[start.profile["t"].sub(start.t_peak).abs().idxmin(), "index"])
        mode, _ = _mode_at(prep.ops[k], prep.comps[k], rates, scheme, prep.caches[k])
        excess = start.profile.loc[start.profile["excess"] > 1e-9, "t"]
        first = float(excess.min()) if len(excess) else 0.0
        how = (f"the start chatters from t = {first:.4g} s (frozen-time growth {start.growth:.3g} e-folds) and "
               if not start.linear else
               f"the start stays linear in frozen time ({start.growth:.3g} e-folds) but is not small-signal: ")
        v.predicted, v.first_time, v.mode = "unstable", first, mode
        v.reason = how + run.summary() + (f"; then {v.reason}" if v.reason else "")
    if v.predicted == "stable":
        v.reason = (f"after the start a perturbation grows at most {v.growth:.3g} e-folds (< {LATE_GROWTH_MAX:g}"
                    + (f"; {v.gain_growth:.3g} with the actuation's gain scaled down" if sat is not None else "")
                    + "); "
                    + ("the start stays linear" if start.linear else "the start chatters")
                    + (" and, co-simulated, its actuation settles" if run is not None else
                       "" if start.linear else " (not judged: no actuation limit)"))
    if fails:                 # motions the run does not make: a note, not the verdict (docs/analysis.md 7)
        v.reason += (f"; note: off the run's path, the quasi-steady point(s) {v.quasi_steady} would be "
                     f"destabilized by sampling (max|z| = {max(r.rho for _, r in fails):.4g})")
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
    v = _judge(hp, system, info, rates)
    v.seconds = time.perf_counter() - t0
    hp.store(key, v.to_dict())
    return v
