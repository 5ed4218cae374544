"""The start of a run: frozen-time sampled-data checks along the continuous-time transient.

Why. `sampled.default_points` are quasi-steady: the loops once the errors are small. A run
with large initial errors first passes through states where the velocity loop is much faster
(||Y_d|| up to 45 and a robust gain rho^2 Y_d Y_d^T / eps2 up to 2900 in paper-tracking-1,
against 190 later; docs/analysis.md 3.2). If the rates cannot follow it there, the torque
chatters between the voltage limits; whether that chattering dies out is a large-signal
question (paper-tracking-1 and -regulation-1 recover at 1 kHz and lock into permanent
saturation at 700-800 Hz) that no linearization settles. What a linearization can say is
whether the start stays in the small-signal regime at all, i.e. whether the sampled loop
follows the continuous-time transient or departs from it at the limits.

Method.

1. `trajectory`: the level's nonlinear closed loop (`systems.closed_loop`, limits on, the
   continuous-time stand-ins of systems.py) simulated with `ct.input_output_response` (LSODA)
   from the FMUs' initial state over [0, window], states every `dt`. It takes 10-25 s for the
   motor level, so it is cached on disk (`CACHE_DIR`) under a key of the level's models,
   parameters, connections, window, dt and the sources of modelmath and systems.py.
2. `points`: an `OperatingPoint` at every sample, linearized with the limits (a saturated
   channel has zero slope there: that loop is open, as in the run).
3. `check`: at every point the largest |z| among the discrete poles of the master's hyperperiod
   map (`sampled.lift`, the scheme and rates of the run) that ring at more than 1/8 of the
   sampling rate (|arg z| > ARG_MIN = pi/4): the sampling modes, which make the voltage chatter.
   Slow poles near z = 1 are left out: they are the continuous dynamics, slightly moved (close
   to standstill the friction's smooth sign makes the continuous loop itself unstable,
   docs/analysis.md 2.4; counting them, paper-regulation-2 would need 6.9 kHz because of poles
   with |z| = 1.01-1.02 while it creeps to rest at 6 s). The growth beyond what the continuous
   loop itself has there, e_k = max(0, ln rho_k - T max(0, max Re s_c)) per period T, is summed
   as if each frozen-time map applied for its dt: G = sum_k e_k dt / T, the e-folds a
   perturbation would gain along the start. Verdict: ``linear`` if G < GROWTH_MAX (= 1
   e-fold), else the start is predicted to leave the small-signal regime and chatter at the
   limits.
4. `rate_limit`: the slowest common rate with G < GROWTH_MAX, by bisection on log(rate).

The frozen-time sum is conservative: a point that is unstable for a few milliseconds counts
with all its growth, although the saturation caps it in a run. What the runs show against it
is in docs/analysis.md 3.2 and tests/test_analysis_fmu.py.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import control as ct
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ..files import atomic_write
from . import systems as S
from .operating import OperatingPoint, with_states, linear_components
from .sampled import ARG_MIN, continuous_poles, lift, slowest_passing

__all__ = ["GROWTH_MAX", "DEFAULT_WINDOW", "DEFAULT_DT", "CACHE_DIR", "Trajectory", "trajectory",
           "is_cached", "points", "prepare", "TransientCheck", "check", "interval_growth", "rate_limit", "StartVerdicts",
           "start_check", "start_messages"]

GROWTH_MAX = 1.0
"""Largest accumulated frozen-time growth (e-folds) for which the start counts as linear."""
DEFAULT_WINDOW = 8.0
"""Length of the start analysed by default [s] (the shipped scenarios leave the limits before
3 s, paper-tracking-2's second turn-in is at 5 s)."""
DEFAULT_DT = 0.01
"""Spacing of the frozen-time points along the start [s]."""
CACHE_DIR = Path("results") / "analysis" / ".cache"
"""Where `trajectory` keeps its simulations, beside the reports of ``ssmr-cosim analyze``
(relative to the working directory, like them; run output, not committed)."""


@dataclass
class Trajectory:
    """The continuous-time closed loop from the FMUs' initial state."""

    t: NDArray[np.float64]
    states: NDArray[np.float64]
    """Closed-loop states (interconnect order), one column per time."""
    models: list
    connections: tuple
    cached: bool = False


def _sources_digest() -> str:
    """Digest of the code the trajectory depends on: modelmath and the analysis systems."""
    import modelmath
    files = sorted(Path(modelmath.__file__).resolve().parent.glob("*.py")) + [Path(S.__file__).resolve()]
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


_RATE_ONLY = {"MotorController": ("step_hint",)}
"""Parameters the continuous closed loop does not read (the motor controller's zoh gain uses its
step_hint only when sampled, `sampled.lift`): left out of the trajectory's key, so a study of many
motor rates computes one trajectory, not one per rate."""


def _key(models, pairs, window: float, dt: float, rtol: float) -> str:
    def params(m):
        skip = _RATE_ONLY.get(m.model, ())
        return sorted((k, repr(v)) for k, v in m.params.items() if k not in skip)
    spec = {"models": [(m.name, m.model, params(m)) for m in models],
            "pairs": [list(p) for p in pairs], "window": window, "dt": dt, "rtol": rtol,
            "sources": _sources_digest()}
    return hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:20]


def _cache_path(system, info, window: float, dt: float, rtol: float, cache_dir) -> tuple[list, tuple, float, Path | None]:
    if cache_dir is True:
        cache_dir = CACHE_DIR          # looked up at call time (tests point it elsewhere)
    elif cache_dir is False:
        cache_dir = None
    window = min(float(window), float(system.stop_time))
    models = S.level_models(system, info, limits=True)
    pairs = tuple(S.connection_pairs(system.connections))
    path = (Path(cache_dir) / f"transient-{_key(models, pairs, window, dt, rtol)}.npz"
            if cache_dir is not None else None)
    return models, pairs, window, path


def is_cached(system, info, window: float = DEFAULT_WINDOW, dt: float = DEFAULT_DT, *, rtol: float = 1e-6,
              cache_dir: Path | str | bool | None = True) -> bool:
    """Whether `trajectory` would read its result from the cache."""
    path = _cache_path(system, info, window, dt, rtol, cache_dir)[3]
    return path is not None and path.exists()


def trajectory(system, info, window: float = DEFAULT_WINDOW, dt: float = DEFAULT_DT, *, rtol: float = 1e-6,
               cache_dir: Path | str | bool | None = True) -> Trajectory:
    """The level's continuous-time nonlinear closed loop over [0, min(window, stop time)].

    Parameters
    ----------
    system, info
        `orchestration.scenarios.build_system`'s result (the rates do not matter here).
    window : float
        Length of the start to simulate [s].
    dt : float
        Spacing of the stored states [s].
    rtol : float
        LSODA's relative tolerance (atol = 1e-2 rtol).
    cache_dir : path, True or None
        Cache directory (True: CACHE_DIR; None or False: no cache).
    """
    if not (window > 0 and dt > 0):
        raise ValueError(f"the transient window ({window}) and its spacing dt ({dt}) must be > 0 s")
    models, pairs, window, path = _cache_path(system, info, window, dt, rtol, cache_dir)
    n = max(1, int(round(window / dt)))
    tgrid = np.linspace(0.0, n * dt, n + 1)
    if path is not None and path.exists():
        data = np.load(path)
        return Trajectory(data["t"], data["states"], models, pairs, cached=True)
    loop = S.closed_loop(models, pairs)
    x0 = S.stack_states(models, {m.name: S.initial_state(m.model, m.params, 0.0) for m in models})
    u = S.closed_loop_inputs(models, loop)
    resp = ct.input_output_response(loop, tgrid, np.tile(u[:, None], (1, tgrid.size)), x0,
                                    solve_ivp_method="LSODA",
                                    solve_ivp_kwargs={"rtol": rtol, "atol": 1e-2 * rtol})
    states = np.asarray(resp.states, float)
    if states.shape[1] != tgrid.size or not np.all(np.isfinite(states)):
        raise RuntimeError("the continuous-time transient could not be integrated "
                           f"(LSODA stopped at t = {float(resp.time[-1]):.4g} s)")
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda f: np.savez_compressed(f, t=tgrid, states=states), binary=True, mkdir=True)
    return Trajectory(tgrid, states, models, pairs)


def points(traj: Trajectory, skip_first: bool = True) -> list[OperatingPoint]:
    """An operating point (named ``transient:T``) at every stored time of `traj`, t = 0 left
    out by default (the initial state is the FMUs' rest, where the friction's smooth sign has
    its steepest slope)."""
    out = []
    for k, t in enumerate(traj.t):
        if skip_first and k == 0:
            continue
        st = S.split_states(traj.models, traj.states[:, k])
        out.append(with_states(traj.models, traj.connections, float(t), st, f"transient:{t:g}", "transient"))
    return out


@dataclass
class TransientCheck:
    """Frozen-time growth along the start at the given rates (see the module docstring)."""

    rates: dict
    growth: float
    """Accumulated excess growth [e-folds]."""
    peak_rho: float
    t_peak: float
    unstable_time: float
    """Total time [s] of the points where sampling adds growth."""
    window: float
    profile: pd.DataFrame | None = None
    """Per point: t, rho (max|z| of the sampling modes over the hyperperiod, 0 if none), excess
    (growth per period), growth_c (the continuous loop's own growth rate max(0, max Re s) [1/s])."""

    @property
    def linear(self) -> bool:
        return self.growth < GROWTH_MAX

    def summary(self) -> str:
        verdict = "stays linear" if self.linear else "leaves the small-signal regime (the actuation chatters)"
        return (f"start over {self.window:g} s: {verdict}; frozen-time growth {self.growth:.3g} e-folds "
                f"over {self.unstable_time:.3g} s, peak max|z| = {self.peak_rho:.3f} at t = {self.t_peak:.3g} s")


class _Prepared:
    """Linearizations and continuous poles of the points, computed once per point."""

    def __init__(self, ops: Sequence[OperatingPoint], comps: Sequence[Mapping] | None = None,
                 growth_c: Sequence[float] | None = None):
        self.ops = list(ops)
        self.comps = list(comps) if comps is not None else [linear_components(op) for op in self.ops]
        self.growth_c = list(growth_c) if growth_c is not None else []
        for op, c in zip(self.ops, self.comps) if growth_c is None else ():
            s_c = continuous_poles(op, c)
            self.growth_c.append(max(0.0, float(np.max(s_c.real))) if s_c.size else 0.0)
        self.caches = [dict() for _ in self.ops]
        ts = np.array([op.t for op in self.ops])
        self.dts = np.diff(np.concatenate([[0.0], ts])) if ts.size else ts


def prepare(ops: Sequence[OperatingPoint], comps: Sequence[Mapping] | None = None,
            growth_c: Sequence[float] | None = None) -> _Prepared:
    """Linearize the points once, for repeated `check` / `rate_limit` calls (`comps`, `growth_c`:
    linearizations and continuous growth rates already computed for them, e.g. read from a cache)."""
    return ops if isinstance(ops, _Prepared) else _Prepared(ops, comps, growth_c)


def interval_growth(points, period: float, threshold: float = math.inf) -> tuple[float, float, float, float]:
    """The largest growth a perturbation of the sampling modes gains over an interval of consecutive
    points, decay counted: per point (t, rho, growth_c, dt), in time order, the frozen-time growth
    (ln rho - T growth_c) dt / T (0 where rho is 0: no sampling mode), summed and maximised over
    intervals. Returns
    (growth, interval start, interval end, the time the running sum passes `threshold` or nan)."""
    best, cur, a = 0.0, 0.0, math.nan
    span = (math.nan, math.nan)
    cross = math.nan
    for t, rho, gc, dt in points:
        e = (math.log(rho) - gc * period) * dt / period if rho > 0 else 0.0
        if cur <= 0.0:
            cur, a = 0.0, float(t)
        cur += e
        if cur > best:
            best, span = cur, (a, float(t))
        if cur >= threshold and not math.isfinite(cross):
            cross = float(t)
    return best, span[0], span[1], cross


def check(ops, rates: Mapping[str, float], scheme: str = "gauss_seidel", *,
          stop_above: float | None = None, order: Sequence[int] | None = None) -> TransientCheck:
    """Growth along the points `ops` (a list of points or `prepare(points)`) at `rates` (Hz).

    `stop_above`: stop summing once the growth exceeds it (the verdict is then known; the
    profile holds the points visited), visiting the points in `order` (indices; default in time).
    """
    prep = prepare(ops)
    growth, peak, t_peak, t_unstable = 0.0, 0.0, math.nan, 0.0
    rows = []
    for k in (order if order is not None else range(len(prep.ops))):
        op, comps, gc, cache, dt = prep.ops[k], prep.comps[k], prep.growth_c[k], prep.caches[k], prep.dts[k]
        lifted = lift(op, {m.name: float(rates.get(m.name, 1.0 / m.step)) for m in op.models}, scheme,
                      components=comps, cache=cache)
        z = lifted.poles()
        z = z[np.abs(np.angle(z)) > ARG_MIN]      # the sampling (chatter) modes, module docstring
        rho = float(np.max(np.abs(z))) if z.size else 0.0
        if rho > peak:
            peak, t_peak = rho, op.t
        excess = max(0.0, math.log(rho) - gc * lifted.period) if rho > 0 else 0.0
        if excess > 1e-9:
            growth += excess * dt / lifted.period
            t_unstable += dt
        rows.append((k, op.t, rho, excess, gc))
        if stop_above is not None and growth > stop_above:
            break
    window = prep.ops[-1].t if prep.ops else 0.0
    profile = pd.DataFrame(rows, columns=["index", "t", "rho", "excess", "growth_c"]).sort_values("t")
    return TransientCheck(dict(rates), growth, peak, t_peak, t_unstable, window, profile.reset_index(drop=True))


def rate_limit(ops, names: Sequence[str] | None = None, lo: float = 20.0, hi: float = 1e5,
               scheme: str = "gauss_seidel", rtol: float = 0.01) -> float:
    """Slowest common rate (every instance in `names`, default all, at it) for which the start
    stays linear (`check(...).linear`); nan if even `hi` does not, `lo` if `lo` does.

    Bisection on log(rate). A failing candidate is known as soon as its growth passes
    GROWTH_MAX, so the points are visited in the order of the last failure's excess growth."""
    prep = prepare(ops)
    names = list(names) if names is not None else [m.name for m in prep.ops[0].models]
    order = list(range(len(prep.ops)))

    def passes(f):
        nonlocal order
        res = check(prep, {n: f for n in names}, scheme, stop_above=GROWTH_MAX, order=order)
        if not res.linear:
            hot = res.profile.sort_values("excess", ascending=False)["index"].astype(int).tolist()
            seen = set(hot)
            order = hot + [k for k in order if k not in seen]
        return res.linear

    return slowest_passing(passes, lo, hi, rtol)


class StartVerdicts:
    """Verdicts (`check`) along the start of one resolved scenario, for any rates.

    With a cache, each verdict (without its profile) is kept beside the trajectory, by scheme
    and rates, so `ssmr-cosim run` reads what `ssmr-cosim analyze` computed; the points are
    linearized at most once per object (10-25 s at the motor level), whatever the number of
    verdicts asked for.
    """

    def __init__(self, system, info, *, window: float = DEFAULT_WINDOW, dt: float = DEFAULT_DT,
                 cache_dir: Path | str | bool | None = True):
        self.system, self.info, self.window, self.dt, self.cache_dir = system, info, window, dt, cache_dir
        self._prepared: _Prepared | None = None
        path = _cache_path(system, info, window, dt, 1e-6, cache_dir)[3]
        self.book = None
        if path is not None:     # verdicts also depend on this module and sampled.py
            from . import sampled
            h = hashlib.sha256(Path(__file__).read_bytes() + Path(sampled.__file__).read_bytes()).hexdigest()[:8]
            self.book = path.with_name(f"{path.stem}-{h}.checks.json")

    @property
    def prepared(self) -> _Prepared:
        """The linearized points of the start (computed on first use)."""
        if self._prepared is None:
            traj = trajectory(self.system, self.info, self.window, self.dt, cache_dir=self.cache_dir)
            self._prepared = prepare(points(traj))
        return self._prepared

    def _key(self, rates: Mapping[str, float]) -> str:
        return self.system.scheme + "|" + ",".join(f"{k}={rates[k]!r}" for k in sorted(rates))

    def _known(self) -> dict:
        return json.loads(self.book.read_text()) if self.book is not None and self.book.exists() else {}

    def verdict(self, rates: Mapping[str, float] | None = None) -> TransientCheck:
        """`check` at `rates` (default the system's), from the cache when it has it (then
        without the profile)."""
        from .sampled import rates_of
        rates = dict(rates) if rates is not None else rates_of(self.system)
        entry = self._known().get(self._key(rates))
        if entry is not None:
            return TransientCheck(rates, **entry)
        return self.store(check(self.prepared, rates, self.system.scheme))

    def store(self, res: TransientCheck) -> TransientCheck:
        """Keep the verdict of a full `check` (not one stopped early) in the cache; returns it."""
        if self.book is not None:
            known = self._known()
            known[self._key(res.rates)] = {"growth": res.growth, "peak_rho": res.peak_rho, "t_peak": res.t_peak,
                                           "unstable_time": res.unstable_time, "window": res.window}
            atomic_write(self.book, lambda f: f.write(json.dumps(known, indent=1)))
        return res


def start_check(system, info, rates: Mapping[str, float] | None = None, *, window: float = DEFAULT_WINDOW,
                dt: float = DEFAULT_DT, cache_dir: Path | str | bool | None = True) -> TransientCheck:
    """`check` along the start of the resolved scenario at its rates (or `rates`), through the
    verdict cache of `StartVerdicts`."""
    return StartVerdicts(system, info, window=window, dt=dt, cache_dir=cache_dir).verdict(rates)


def start_messages(system, info, compute: bool | None = None, *, window: float = DEFAULT_WINDOW,
                   dt: float = DEFAULT_DT, cache_dir: Path | str | bool | None = True) -> list[str]:
    """The start's part of `ssmr-cosim run`'s warnings.

    `compute`: True computes the continuous-time start if it is not cached (10-30 s at the motor
    level), False never checks, None (default) checks only when it is cached (a run of
    ``ssmr-cosim analyze`` caches it) and otherwise says how to get it checked.
    """
    from .sampled import RATE_MARGIN, rates_text
    if compute is False:
        return []
    if compute is None and not is_cached(system, info, window, dt, cache_dir=cache_dir):
        return ["note: the start of the run is not checked for these parameters yet: `ssmr-cosim analyze` "
                "checks it (and caches it for later runs)"]
    verdicts = StartVerdicts(system, info, window=window, dt=dt, cache_dir=cache_dir)
    res = verdicts.verdict()
    if res.linear:
        slow = verdicts.verdict({k: v / RATE_MARGIN for k, v in res.rates.items()})
        if slow.linear:
            return []
        return [f"rates {rates_text(res.rates)}: the start stays linear, but not with every rate divided by "
                f"{RATE_MARGIN:g} (growth {slow.growth:.3g} e-folds then); the frozen-time boundary is "
                "optimistic by 5-30 % in the runs (docs/analysis.md 3.2)"]
    return [f"rates {rates_text(res.rates)}: the start leaves the small-signal regime (frozen-time growth "
            f"{res.growth:.3g} e-folds along the continuous-time start, peak max|z| = {res.peak_rho:.3g} at "
            f"t = {res.t_peak:.3g} s). The voltage chatters step to step there; the run may recover or lock "
            "into the chattering (docs/analysis.md 3.2); `ssmr-cosim analyze` gives the rate from which the "
            "start stays linear"]


def plot_start(res: TransientCheck, other: TransientCheck | None = None, title: str = ""):
    """max|z| of the sampling modes along the start at the rates of `res` (and of `other`), the
    unit circle marked; a matplotlib Figure."""
    from ..plots import new_figure
    fig, ax = new_figure(size=(8, 4), layout=None, squeeze=True)
    for r, style in ((res, "-"), (other, "--")):
        if r is None:
            continue
        f = sorted(set(r.rates.values()))
        label = f"{f[0]:g} Hz" if len(f) == 1 else "scenario rates"
        rho = r.profile["rho"].to_numpy(float).copy()
        rho[rho <= 0.0] = np.nan       # no sampling mode there (e.g. the loop open at a limit)
        ax.plot(r.profile["t"], rho, style, label=f"{label}: growth {r.growth:.3g} e-folds")
    ax.axhline(1.0, color="k", lw=0.8)
    top = max([1.2] + [float(np.nanmax(r.profile["rho"])) for r in (res, other) if r is not None and len(r.profile)])
    ax.set_ylim(0.0, 1.05 * top)
    ax.set_xlabel("t [s] (frozen-time points on the continuous-time start; gaps: no sampling mode)")
    ax.set_ylabel("max |z| of the sampling modes (|arg z| > pi/4)")
    ax.set_title(title or "sampled-data check along the start")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig
