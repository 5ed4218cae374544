"""The sampled-data loop frozen at an operating point: its hyperperiod map, discrete poles, loop responses.

Information for `ssmr-cosim analyze`, not a verdict (docs/analysis.md). The map is the rate check's own
(`orchestration.check.linearization`, `orchestration.check.maps`) over one hyperperiod; its nonzero eigenvalues
are the discrete closed-loop poles. `check`: stable when sampling adds no pole outside the unit circle to the
continuous loop's right-half-plane poles, ok when still so with every rate divided by RATE_MARGIN.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ..check.case import record
from ..check.linearization import Linear, Part, linearize_block
from ..check.maps import Compiler, Layout, hyperperiod
from ..check.search import slowest_passing
from . import systems as S
from .operating import OperatingPoint, linear_closed_loop

__all__ = ["RATE_MARGIN", "ARG_MIN", "DEFAULT_POINTS", "Lifted", "lift", "lift_parts", "SampledCheck", "check", "continuous_poles",
           "uniform_rate_limit", "default_points", "reference_extremes", "sampled_loop_response"]

RATE_MARGIN = 1.25
"""The rates must keep every loop stable when all are divided by this factor (the margin of `check`)."""
ARG_MIN = math.pi / 4
"""|arg z| above which a discrete pole counts as a sampling oscillation (ringing)."""
POLE_MAX = 1e300
"""Largest |z| `Lifted.poles` reports (a mode growing more than 690 e-folds per hyperperiod keeps its angle)."""
INJECT = "_inject"
"""The injector instance of a loop response: y = u + d, d held (its state), listed last."""


@dataclass
class Lifted:
    """The master's map over one hyperperiod at an operating point: exp(log_scale) Phi."""

    Phi: NDArray
    log_scale: float
    period: float
    """Hyperperiod [s]."""
    base_step: float
    ticks: dict[str, int]
    layout: Layout
    schedule: object = None
    """The master's coupling schedule the map was composed from (`orchestration.engine.schedule`)."""

    def poles(self, tol: float = 1e-10) -> NDArray[np.complex128]:
        """Nonzero eigenvalues of the map (magnitudes above POLE_MAX given as POLE_MAX, with their angle)."""
        lam = np.linalg.eigvals(self.Phi).astype(complex)
        if self.log_scale == 0.0:
            return lam[np.abs(lam) > tol]
        lam = lam[np.abs(lam) > 0.0]
        log_mag = np.log(np.abs(lam)) + self.log_scale
        lam = np.exp(np.minimum(log_mag, math.log(POLE_MAX))) * np.exp(1j * np.angle(lam))
        return lam[np.abs(lam) > tol]


def _parts(op: OperatingPoint, pairs) -> list[Part]:
    return [Part.of(m.name, m.model, m.nx, S.interface(m.model), pairs) for m in op.models]


def _linear(op: OperatingPoint, part: Part, step: float) -> Linear:
    """`part` linearized at the point over its connected inputs and outputs (the MotorController with the
    wrapper's ZOH gain for `step`)."""
    from modelmath import blocks
    m = op.model(part.name)
    blk = m.block
    if m.model == "MotorController":
        p = record(m.model, m.params)
        blk = blocks.block(m.model, p, gain_L=blocks.motor_gain_L(p, step), limits=m.limits)
    mats = linearize_block(blk.rhs, blk.outputs, op.t, op.states[m.name], op.inputs[m.name], part.inputs,
                           part.outputs, central=True)
    return Linear(*(a[None] for a in mats))


def lift(op: OperatingPoint, rates: Mapping[str, float] | None = None, scheme: str = "gauss_seidel", *,
         inject: tuple[str, str | tuple[str, ...]] | None = None) -> Lifted:
    """The master's hyperperiod map at `op` at `rates` [Hz by instance; default: each one's step] with `scheme`;
    `inject` (source, target(s)): an injector y = u + d at that connection (single rate), d its last state."""
    from orchestration.engine.ticks import base_tick
    rates = dict(rates or {})
    pairs = list(op.connections)
    parts = _parts(op, pairs)
    grid = base_tick([1.0 / rates.get(p.name, 1.0 / op.model(p.name).step) for p in parts], names=[p.name for p in parts])
    mats = {p.name: _linear(op, p, nt * grid.h).zoh(nt * grid.h) for p, nt in zip(parts, grid.counts)}
    ticks = list(grid.counts)
    if inject is not None:
        if len(set(ticks)) != 1:
            raise ValueError("loop responses of the lifted model need a single rate")
        src, targets = inject[0], tuple(inject[1]) if isinstance(inject[1], (tuple, list)) else (inject[1],)
        pairs = [p for p in pairs if tuple(p) not in {(src, t) for t in targets}] + [(src, f"{INJECT}.u")] + \
            [(f"{INJECT}.y", t) for t in targets]
        parts = _parts(op, pairs) + [Part(INJECT, INJECT, 1, (0,), (0,), frozenset({"u"}), ("u",), ("y",))]
        mats[INJECT] = (np.ones((1, 1, 1)), np.zeros((1, 1, 1)), np.ones((1, 1, 1)), np.ones((1, 1, 1)))
        ticks.append(ticks[0])
    return lift_parts(parts, pairs, mats, ticks, grid.h, scheme)


def lift_parts(parts: Sequence[Part], pairs, mats: Mapping, ticks: Sequence[int], h: float,
               scheme: str = "gauss_seidel") -> Lifted:
    """The hyperperiod map of `parts` connected by `pairs`, with their discretized linearizations `mats` (by instance:
    (Ad, Bd, C, D) over one point), stepping every `ticks[i]` base ticks of `h` s, along the master's schedule.
    Raises `orchestration.engine.schedule.AlgebraicLoopError` for an algebraic loop."""
    from orchestration.engine.schedule import build_schedule
    names = [p.name for p in parts]
    schedule = build_schedule(names, list(ticks), [p.feedthrough for p in parts], list(pairs), scheme)
    layout = Layout(parts, pairs)
    Phi, log_scale = hyperperiod(Compiler(parts, layout, mats, schedule), ticks)
    return Lifted(Phi, log_scale, math.lcm(*ticks) * h, h, dict(zip(names, ticks)), layout, schedule)


def continuous_poles(op: OperatingPoint, components=None) -> NDArray:
    """Poles of the continuous closed loop linearized at `op` (`components`: its linearized instances)."""
    lin = linear_closed_loop(op, components=components)
    return np.linalg.eigvals(np.asarray(lin.A)) if lin.nstates else np.zeros(0, complex)


@dataclass
class SampledCheck:
    """Discrete closed-loop poles at some rates, and what they say (information, not the verdict)."""

    ok: bool
    stable: bool
    margin_ok: bool
    rho: float
    unstable_discrete: int
    unstable_continuous: int
    worst_zeta: float
    poles: pd.DataFrame
    period: float
    rates: dict[str, float]
    reason: str = ""

    def summary(self) -> str:
        verdict = "ok" if self.ok else ("UNSTABLE" if not self.stable else f"stable, but not at rates / {RATE_MARGIN:g}")
        return (f"{verdict}: max|z| = {self.rho:.4f} over T = {self.period * 1e3:.3g} ms, "
                f"{self.unstable_discrete} discrete / {self.unstable_continuous} continuous unstable modes, "
                f"least zeta_d of ringing poles {self.worst_zeta:.3f}" + (f" ({self.reason})" if self.reason else ""))


def _pole_rows(z: NDArray, s_c: NDArray, T: float) -> tuple[pd.DataFrame, float]:
    """The discrete poles `z` beside the continuous ones `s_c` they pair with (an assignment minimising
    |z - exp(s T)|), and the least zeta_d = -ln|z| / |ln z| of the ringing ones inside the unit circle."""
    from scipy.optimize import linear_sum_assignment
    match = {}
    if z.size and s_c.size:
        rr, cc = linear_sum_assignment(np.abs(z[:, None] - np.exp(s_c * T)[None, :]))
        match = dict(zip(rr.tolist(), cc.tolist()))
    rows, worst = [], math.inf
    for i, zi in enumerate(z):
        sd = np.log(zi) / T
        zeta_d = -sd.real / abs(sd) if abs(sd) > 0 else 1.0
        j = match.get(i, -1)
        sc = s_c[j] if j >= 0 else np.nan
        zeta_c = (-sc.real / abs(sc)) if j >= 0 and abs(sc) > 0 else np.nan
        ringing = abs(np.angle(zi)) > ARG_MIN
        if ringing and abs(zi) <= 1.0 + 1e-9:
            worst = min(worst, zeta_d)
        rows.append({"z_real": zi.real, "z_imag": zi.imag, "abs_z": abs(zi), "s_d_real": sd.real, "s_d_imag": sd.imag,
                     "zeta_d": zeta_d, "s_c_real": np.real(sc), "s_c_imag": np.imag(sc), "zeta_c": zeta_c,
                     "zeta_lost": zeta_c - zeta_d, "ringing": ringing})
    columns = ["z_real", "z_imag", "abs_z", "s_d_real", "s_d_imag", "zeta_d", "s_c_real", "s_c_imag", "zeta_c",
               "zeta_lost", "ringing"]
    return pd.DataFrame(rows, columns=columns).sort_values("abs_z", ascending=False).reset_index(drop=True), worst


def _unstable(z: NDArray) -> int:
    return int(np.sum(np.abs(z) > 1.0 + 1e-9))


def check(op: OperatingPoint, rates: Mapping[str, float] | None = None, scheme: str = "gauss_seidel", *,
          continuous: NDArray | None = None, margin: float = RATE_MARGIN) -> SampledCheck:
    """The discrete poles at `op` at the rates and what they say (module docstring)."""
    rates = {m.name: float((rates or {}).get(m.name, 1.0 / m.step)) for m in op.models}
    lifted = lift(op, rates, scheme)
    z = lifted.poles()
    s_c = continuous_poles(op) if continuous is None else continuous
    n_c = int(np.sum(s_c.real > 1e-9 * np.maximum(1.0, np.abs(s_c))))
    n_d = _unstable(z)
    poles, worst = _pole_rows(z, s_c, lifted.period)
    stable = n_d <= n_c
    margin_ok = stable and (margin <= 1.0 or _unstable(lift(op, {k: v / margin for k, v in rates.items()},
                                                             scheme).poles()) <= n_c)
    reason = (f"{n_d - n_c} mode(s) destabilized by sampling" if not stable else
              f"unstable with the rates divided by {margin:g}" if not margin_ok else "")
    return SampledCheck(stable and margin_ok, stable, margin_ok, float(np.max(np.abs(z))) if z.size else 0.0, n_d, n_c,
                        worst if math.isfinite(worst) else 1.0, poles, lifted.period, rates, reason)


def uniform_rate_limit(ops: Sequence[OperatingPoint], lo: float = 20.0, hi: float = 1e5, scheme: str = "gauss_seidel",
                       criterion: str = "ok", rtol: float = 0.01) -> float:
    """Slowest common rate that passes `criterion` ("ok" or "stable") at every point, by bisection on log(rate)
    (nan if even `hi` fails; `lo` if `lo` passes)."""
    conts = [continuous_poles(op) for op in ops]

    def passes(f):
        return all(getattr(check(op, {m.name: f for m in op.models}, scheme, continuous=sc,
                                 margin=1.0 if criterion == "stable" else RATE_MARGIN), criterion)
                   for op, sc in zip(ops, conts))
    return slowest_passing(passes, lo, hi, rtol)


DEFAULT_POINTS = ("reference:1", "auto", "straight:0.2", "turn:0.5")
"""The quasi-steady points of `default_points`."""


def default_points(case, points: Sequence[str] = DEFAULT_POINTS, extremes: bool = True) -> list[OperatingPoint]:
    """The quasi-steady points `points` of a case (docs/analysis.md), linearized without the limits, at
    T = max(stop time, settling time); with `extremes`, also where the reference's |omega_r| and |v_r| peak
    (`reference_extremes`). A point that does not apply at the level is left out."""
    from .operating import operating_point
    t_end = max(float(case.system.stop_time), float(case.paper.get("settling_time", 0.0)))
    ref = next((i for i in case.system.instances if case.models[i.name] == "Reference"), None)
    tracking = ref is not None and int(ref.parameters.get("kind", 1)) != 0
    texts = []
    for at in points:
        if "@" not in at and at.split(":")[0] in ("straight", "turn", "standstill"):
            at = f"{at}@{t_end:g}"      # the end state, whatever the run's stop time
        if at == "auto":
            at = f"reference:{case.paper.get('settling_time', t_end):g}" if tracking else f"standstill@{t_end:g}"
        texts.append(at)
    if tracking and extremes:
        texts += [f"reference:{t:g}" for t in reference_extremes(ref.parameters, float(case.paper.get(
            "settling_time", 0.0)), t_end)]
    ops = []
    for at in texts:
        try:
            ops.append(operating_point(case, at, limits=False))
        except (ValueError, StopIteration):    # a point that does not apply at this level
            pass
    return ops


def reference_extremes(params: Mapping[str, float], t0: float, t1: float, dt: float = 0.05) -> list[float]:
    """Times in [t0, t1] where the reference's |omega_r| and |v_r| peak ((64) integrated from t = 0 as the FMU)."""
    from modelmath import reference as rf
    from modelmath.integrate import rk4, substeps_for
    from modelmath.interfaces import INTERFACES
    p = {**INTERFACES["Reference"].parameter_starts, **params}
    kind, x0 = int(p["kind"]), float(p["x0"])
    if kind == 0 or t1 <= t0:
        return []
    th = [rf.initial_heading(kind, 0.0)]
    best = {"omega": (0.0, None), "v": (0.0, None)}
    for k in range(int(round(t1 / dt)) + 1):
        t = k * dt
        if k:
            th = rk4(rf.theta_r_rate, t - dt, th, kind, dt, x0, substeps_for(dt, 1e-3))
        if t < t0 - 1e-9:
            continue
        _, _, xd, yd, _, _ = rf.path(kind, t)
        v, om = rf.velocities(th[0], xd, yd, x0)
        best["omega"] = max(best["omega"], (abs(om), t), key=lambda b: b[0])
        best["v"] = max(best["v"], (abs(v), t), key=lambda b: b[0])
    return sorted({round(b[1], 3) for b in best.values() if b[1] is not None})


def sampled_loop_response(op: OperatingPoint, channel: tuple, omega: NDArray, rates: Mapping[str, float] | None = None,
                          scheme: str = "gauss_seidel") -> tuple[NDArray, NDArray[np.complex128]]:
    """(omega below Nyquist, L(e^{j omega h}) = -U/Y) of the sampled loop broken at `channel` with an injector."""
    import control as ct
    lifted = lift(op, rates, scheme, inject=channel)
    lay, h = lifted.layout, lifted.period
    d = lay.x[INJECT].start
    keep = [i for i in range(lay.N) if i != d]
    Phi, E = lifted.Phi[np.ix_(keep, keep)], lifted.Phi[keep, d:d + 1]
    Q = np.zeros((2, lay.N))
    Q[0, lay.u[INJECT].start] = 1.0                   # u: the returned signal
    Q[1, lay.table[f"{INJECT}.y"]] = 1.0              # y = u + d: what the target gets
    Q = Q[:, keep]
    w = omega[omega < math.pi / h]
    resp = np.asarray(ct.frequency_response(ct.ss(Phi, E, Q @ Phi, Q @ E, dt=h), w).complex)   # (2, 1, nw)
    return w, -resp[0, 0] / resp[1, 0]
