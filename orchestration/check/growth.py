"""What sampling adds to the growth of a perturbation along the run, composed step event by step event.

Each point stands for the interval that ends at it. ``growth.directions`` orthonormal perturbations are pushed
through an interval's event maps (`maps`) and orthonormalized (QR): the logs of R's diagonal are the sampled
loop's finite-time exponents ls_k(j); the continuous loop's lc_k(j) from expm of its Jacobian. The excess is
E_k(j) = ls_k(j) - max(0, lc_k(j)), 0 where the continuous loop is unstable (``growth.abscissa_max``); the
*growth* is the largest sum of E_k over consecutive intervals, decay counted (max over k).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray
from scipy.linalg.lapack import dgeqrf, dorgqr

from . import rules
from .maps import Compiler, Item, Layout, event_runs, interval_maps, iter_chunks

__all__ = ["Growth", "growth", "continuous_exponents", "least_damped", "qr"]


@dataclass
class Growth:
    """What sampling adds to the growth of a perturbation along the run (module docstring)."""

    rates: dict
    scheme: str
    growth: float
    """Largest excess growth over consecutive intervals [e-folds], decay counted."""
    t_from: float
    t_to: float
    directions: int
    """The number of leading directions k that give it."""
    first_over: dict = field(default_factory=dict)
    """By threshold [e-folds] asked for: the first time the running excess passes it (nan if never)."""
    t: NDArray | None = None
    dt: NDArray | None = None
    """Per interval: its length [s]."""
    excess: NDArray | None = None
    """Per interval: the excess rate [1/s] of the direction whose growth decides (the leading one when none
    grows): the figure's curve, whose running sum, decay counted, peaks at `growth`."""
    sampled_rate: NDArray | None = None
    """Per interval: the sampled loop's exponent [1/s] of that direction (and the continuous loop's below)."""
    continuous_rate: NDArray | None = None
    judged: NDArray | None = None
    """Per interval: whether it was judged (the continuous loop stable there)."""
    peak_rate: float = math.nan
    """The largest excess rate of that direction [1/s] over the counted intervals, and where."""
    t_peak: float = math.nan
    damping: float = -math.inf
    """The least damped direction [1/s] (`least_damped`; -inf if no window has one)."""
    damping_from: float = math.nan
    damping_to: float = math.nan
    damping_continuous: float = math.nan
    """The continuous loop's mean rate [1/s] of that direction over that window."""
    events: int = 0
    reached: float = math.nan
    """How far the continuous closed loop was integrated [s] (`Points.reached`), and the run's stop time."""
    stop_time: float = math.nan
    stopped: float = math.nan
    """Where the composition stopped because a running excess reached `stop_over` [s] (nan: the whole run)."""
    seconds: float = 0.0

    def first_time(self, threshold: float) -> float:
        return self.first_over.get(threshold, math.nan)


def qr(Z: NDArray) -> tuple[NDArray, NDArray]:
    """(Q, |diag R|) of the reduced QR of Z (rows >= columns) by LAPACK's dgeqrf and dorgqr, called directly."""
    packed, tau, _, info = dgeqrf(Z)
    if info != 0:
        raise np.linalg.LinAlgError(f"dgeqrf: info {info}")
    k = Z.shape[1]
    d = np.abs(np.diagonal(packed)[:k]).copy()
    q, _, info = dorgqr(packed[:, :k], tau)
    if info != 0:
        raise np.linalg.LinAlgError(f"dorgqr: info {info}")
    return q, d


def continuous_exponents(pts) -> tuple[NDArray, NDArray]:
    """(lc, judged) of the points `pts`, computed once: the continuous closed loop's exponents over each interval
    for its leading directions (QR of the product of expm(A dt)), and whether the interval is judged (no pole of
    the continuous loop right of ``growth.abscissa_max``)."""
    key = ("continuous", pts.directions, rules.get("growth.abscissa_max"))
    if key not in pts.memo:
        Acl = pts.continuous_jacobians()
        Phi = sla.expm(Acl * pts.dts[:, None, None])
        P, n = pts.directions, pts.n_states
        Pc = min(P, n)
        Qc = np.eye(n)[:, :Pc]
        lc = np.zeros((pts.t.size, P))
        for j in range(pts.t.size):
            Qc, d = qr(Phi[j] @ Qc)
            lc[j, :Pc] = np.log(np.maximum(d, 1e-300))
        abscissa = np.max(np.linalg.eigvals(Acl).real, axis=-1) if n else np.zeros(pts.t.size)
        pts.memo[key] = (lc, abscissa <= rules.get("growth.abscissa_max"))
    return pts.memo[key]


def _push(Q: NDArray, seq: Sequence[Item], stretch_max: float, every: int):
    """The perturbations `Q` through an interval's events `seq` in time order, orthonormalized again whenever an
    entry passes `stretch_max` (looked at every `every` events and at the end of each run): (Z, the sum of the
    logs of the R diagonals taken on the way), or None once Z is not finite."""
    Z, logs, mask = Q, 0.0, every - 1
    for m, count, cols in seq:         # the map cut to the columns its events use (`maps.live_columns`)
        for e in range(count):
            Z = m @ (Z if cols is None else Z[cols])
            if (e & mask == mask or e == count - 1) and not np.abs(Z).max() <= stretch_max:
                if not np.all(np.isfinite(Z)):
                    return None
                Z, d = qr(Z)       # orthonormal again: the directions past the first keep their digits
                logs = logs + np.log(np.maximum(d, 1e-300))
    return Z, logs


def _kadane(e: NDArray, t_end: NDArray, t_start: NDArray, thresholds: Sequence[float]):
    best, cur, a, span = 0.0, 0.0, math.nan, (math.nan, math.nan)
    cross = {th: math.nan for th in thresholds}
    for j in range(e.size):
        if cur <= 0.0:
            cur, a = 0.0, float(t_start[j])
        cur += float(e[j])
        if cur > best:
            best, span = cur, (a, float(t_end[j]))
        for th in thresholds:
            if cur >= th and not math.isfinite(cross[th]):
                cross[th] = float(t_end[j])
    return best, span, cross


def least_damped(ls: NDArray, lc: NDArray, judged: NDArray, t_end: NDArray, dts: NDArray,
                 window: float | None = None, damped_min: float | None = None) -> tuple[float, float, float, float]:
    """(rate, window start, window end, continuous rate) of `Growth.damping`: over every window of judged intervals
    ending at an interval and covering at least `window` (``damping.window``) seconds of them, the mean rates
    sum(ls) / sum(dt) and sum(lc) / sum(dt) of each direction (ls, lc: (K, P) logs per interval); the largest
    sampled mean among the directions whose continuous mean is -`damped_min` (``damping.damped``) or below.
    (-inf, nan, nan, nan) if none."""
    window = rules.get("damping.window") if window is None else window
    damped_min = rules.get("damping.damped") if damped_min is None else damped_min
    ok = judged & np.isfinite(ls).all(axis=1)
    if not ok.any():
        return -math.inf, math.nan, math.nan, math.nan
    zero = np.zeros((1, ls.shape[1]))
    cls = np.concatenate([zero, np.cumsum(np.where(ok[:, None], ls, 0.0), axis=0)])
    clc = np.concatenate([zero, np.cumsum(np.where(ok[:, None], lc, 0.0), axis=0)])
    ct = np.concatenate([[0.0], np.cumsum(np.where(ok, dts, 0.0))])
    # the window ending at interval j starts at the last interval a with ct[j+1] - ct[a] >= window
    ends = np.arange(1, ls.shape[0] + 1)
    starts = np.searchsorted(ct, ct[ends] - window * (1.0 - rules.get("time.tol")), side="right") - 1
    full = starts >= 0
    if not full.any():
        return -math.inf, math.nan, math.nan, math.nan
    e, a = ends[full], starts[full]
    span = (ct[e] - ct[a])[:, None]
    rs, rc = (cls[e] - cls[a]) / span, (clc[e] - clc[a]) / span
    cand = np.where(rc <= -damped_min, rs, -np.inf)
    w, k = np.unravel_index(int(np.argmax(cand)), cand.shape)
    if not np.isfinite(cand[w, k]):
        return -math.inf, math.nan, math.nan, math.nan
    t_start = np.concatenate([[t_end[0] - dts[0]], t_end[:-1]])
    return float(cand[w, k]), float(t_start[a[w]]), float(t_end[e[w] - 1]), float(rc[w, k])


def _steps(pts, rates: Mapping[str, float]) -> list[float]:
    return [1.0 / float(rates[p.name]) if p.name in rates else
            next(s.step for s in pts.case.system.instances if s.name == p.name) for p in pts.parts]


def _compose_run(pts, rates: Mapping[str, float], scheme: str, stop_over: float | None):
    """(ls, stopped, events): the sampled loop's logs per interval and direction along the run at `rates`."""
    from orchestration.engine.schedule import build_schedule
    from orchestration.engine.ticks import base_tick
    parts = pts.parts
    names = [p.name for p in parts]
    grid = base_tick(_steps(pts, rates), names=names)
    h, ticks = grid.h, grid.counts
    schedule = build_schedule(names, ticks, [p.feedthrough for p in parts], pts.pairs, scheme)
    layout = Layout(parts, pts.pairs)
    compiler = Compiler(parts, layout, {p.name: pts.discrete(p, nt * h) for p, nt in zip(parts, ticks)}, schedule)
    start = pts.case.system.start_time
    K, P, N = pts.t.size, pts.directions, layout.N
    K_end = np.rint((pts.t - start) / h).astype(np.int64)
    K_start = np.concatenate([[int(round((pts.t0 - start) / h))], K_end[:-1]])
    # the perturbations start in the states, the table and the inputs as the master initializes them
    nx = layout.n_states
    G0 = np.random.default_rng(0).standard_normal((nx, P)) if nx > P else np.eye(max(nx, 1))[:, :P]
    Q, _ = np.linalg.qr(compiler.initial()[:, :nx] @ G0[:nx])
    ls = np.zeros((K, P))
    runs = event_runs(K_start, K_end, ticks)
    lc, judged = continuous_exponents(pts)
    floor = np.maximum(lc, 0.0)
    cur = np.zeros(P)                       # the running excess of each direction, decay counted (`_kadane`)
    stretch, every = rules.get("growth.stretch_max"), int(rules.get("growth.check_every"))
    intervals = ((j, seq) for j0, j1 in iter_chunks(K)
                 for j, seq in enumerate(interval_maps(runs, j0, j1, N, P, compiler.pattern_map, stretch), start=j0))
    for j, seq in intervals:
        pushed = _push(Q, seq, stretch, every)
        if pushed is None:                 # over 700 e-folds within a few events: unbounded
            ls[j] = math.inf
        else:
            Z, logs = pushed
            Q, d = qr(Z)
            ls[j] = logs + np.log(np.maximum(d, 1e-300))
        if stop_over is not None and judged[j]:
            cur = np.maximum(cur, 0.0) + (ls[j] - floor[j])
            if not cur.max() < stop_over:  # decided: the rest of the run is not composed
                return ls, float(pts.t[j]), runs.events
    return ls, math.nan, runs.events


def _growth(pts, rates: Mapping[str, float], scheme: str, thresholds: Sequence[float],
            stop_over: float | None) -> Growth:
    started = time.perf_counter()
    names = [p.name for p in pts.parts]
    if not pts.t.size:                     # no interval to judge
        rates_all = {p.name: float(rates.get(p.name, 1.0 / s.step)) for p, s in zip(pts.parts, pts.case.system.instances)}
        return Growth(rates_all, scheme, 0.0, math.nan, math.nan, 0, {th: math.nan for th in thresholds},
                      t=pts.t, dt=np.zeros(0), excess=np.zeros(0), sampled_rate=np.zeros(0),
                      continuous_rate=np.zeros(0), judged=np.zeros(0, bool))
    steps = _steps(pts, rates)
    ls, stopped, n_events = _compose_run(pts, rates, scheme, stop_over)
    lc, judged = continuous_exponents(pts)
    if math.isfinite(stopped):
        judged = judged & (pts.t <= stopped)   # the intervals after the stop count for nothing
    dts, t_end = pts.dts, pts.t
    t_start = np.concatenate([[pts.t0], t_end[:-1]])
    excess = ls - np.maximum(lc, 0.0)       # direction by direction, rank for rank
    excess[~judged] = 0.0                   # the continuous loop itself unstable there: not judged
    best = Growth(dict(zip(names, (1.0 / s for s in steps))), scheme, 0.0, math.nan, math.nan, 0,
                  {th: math.nan for th in thresholds})
    for kdir in range(pts.directions):
        g, span, cross = _kadane(excess[:, kdir], t_end, t_start, thresholds)
        if g > best.growth:
            best.growth, (best.t_from, best.t_to), best.directions = g, span, kdir + 1
        for th, tc in cross.items():        # the earliest over the directions
            best.first_over[th] = float(np.fmin(best.first_over[th], tc))
    best.t, best.dt = t_end, dts
    k = max(best.directions - 1, 0)       # the direction whose growth decides (the leading one if none grows)
    best.excess = excess[:, k] / dts
    if np.isfinite(best.excess).any():
        jp = int(np.argmax(best.excess))
        best.peak_rate, best.t_peak = float(best.excess[jp]), float(t_end[jp])
    best.sampled_rate, best.continuous_rate, best.judged = ls[:, k] / dts, lc[:, k] / dts, judged
    best.damping, best.damping_from, best.damping_to, best.damping_continuous = least_damped(
        ls, lc, judged, t_end, dts)
    best.events, best.stopped = int(n_events), stopped
    best.reached, best.stop_time = pts.reached, float(pts.case.system.stop_time)
    best.seconds = time.perf_counter() - started
    return best


def one_thread():
    """BLAS on one thread (the check multiplies thousands of small matrices, where BLAS threads only contend)."""
    from threadpoolctl import threadpool_limits
    return threadpool_limits(limits=1, user_api="blas")


def growth(pts, rates: Mapping[str, float], scheme: str = "gauss_seidel", thresholds: Sequence[float] = (),
           stop_over: float | None = None) -> Growth:
    """The excess growth of the sampled loop along the points `pts` (`trajectory.Points`) at `rates` [Hz by
    instance; the others keep their step] with `scheme` (module docstring). `thresholds`: e-folds whose first
    passing time to report. `stop_over` [e-folds]: stop composing once a running excess reaches it
    (`Growth.stopped`); None: the whole run."""
    with one_thread():
        return _growth(pts, rates, scheme, thresholds, stop_over)
