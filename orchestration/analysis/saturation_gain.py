"""Conditional stability under a saturating actuator: the sampled loop along the path with the
limited actuation's gain scaled by k in (0, 1).

Why. A saturation's describing function is a gain N(A) in (0, 1] that falls as the amplitude A
of the signal grows past the limit. A sampled loop stable at k = 1 (small signals) but unstable
at some k < 1 is *conditionally stable*: a large excursion that drives the actuator into
saturation lowers its effective gain into the unstable range and can lock there, although every
frozen-time linearization at k = 1 decays. The validation study found one (docs/analysis.md 7:
the dynamic level, tracking-2, Jacobi, kinematic controller at 131.6 Hz: max|z| 1.13 at k = 1,
2.05/2.40/1.78 at k = 0.8/0.6/0.4, the torque pinned from 23 s).

Method. At every GAIN_STRIDE-th frozen-time point after the start (`horizon.HorizonPoints`), for
each k in GAINS: the inputs that read the limited actuation (the plant's tau_L, tau_R at the
dynamic level; the drive's u_L, u_R at the motor level) get their B and D columns scaled by k,
the master's hyperperiod map is lifted (`sampled.lift`), and the growth of the sampling modes
over the continuous loop's own (`transient.check`'s excess, decay counted, each point standing
for the time since the last one visited) is summed over intervals as `horizon._worst_interval`
does. The continuous loop's growth rate is computed only where a sampling mode grows (max|z| > 1):
where they all decay it could only add decay, so leaving it out there errs on the unstable side
and saves the continuous closed loop at most points (its `ct.interconnect` costs twice the lift).
The largest interval growth over the gains is the result; the verdict calls it unstable
from `horizon.LATE_GROWTH_MAX` e-folds, the threshold of the unscaled check (no new threshold).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import control as ct
import numpy as np

from . import sampled as Sm
from . import transient as Tr
from .systems import connection_pairs

__all__ = ["GAINS", "GAIN_STRIDE", "GainSweep", "scaled_actuation", "gain_sweep"]

GAINS = (0.8, 0.6, 0.4, 0.2, 0.1)
"""The actuation gains k tried (the describing function of a saturation spans (0, 1))."""
GAIN_STRIDE = 4
"""Every how many frozen-time points after the start the gains are tried (4 x 50 ms = 0.2 s)."""


@dataclass
class GainSweep:
    """The largest interval growth of the sampling modes over the gains."""

    growth: float
    """Largest growth [e-folds] over an interval, over the gains."""
    gain: float
    """The gain k that gives it (nan if no growth)."""
    start: float
    end: float
    """The interval [s]."""
    peak_rho: float
    """max|z| of the sampling modes at that gain, largest over the points."""


def scaled_actuation(op, components: Mapping[str, ct.StateSpace], actuation: Sequence[str],
                     k: float) -> dict[str, ct.StateSpace]:
    """`components` with the B and D columns of every input connected from an `actuation` port
    (``"instance.variable"``) scaled by `k`."""
    comps = dict(components)
    sources = set(actuation)
    for src, dst in connection_pairs(op.connections):
        if src not in sources:
            continue
        inst, var = dst.split(".", 1)
        L = comps[inst]
        cols = [n for n, lab in enumerate(L.input_labels) if lab in (var, dst)]
        if not cols:
            raise ValueError(f"{dst} is not an input of the linearized {inst} (inputs {list(L.input_labels)})")
        B, D = np.array(L.B, float), np.array(L.D, float)
        B[:, cols] *= k
        D[:, cols] *= k
        comps[inst] = ct.ss(L.A, B, L.C, D, states=list(L.state_labels), inputs=list(L.input_labels),
                            outputs=list(L.output_labels), name=L.name)
    return comps


def _excess(op, comps, cache, actuation, k, rates: Mapping[str, float], scheme: str) -> tuple[float, float, float]:
    """(max|z| of the sampling modes, the continuous loop's largest growth rate, the period) at
    actuation gain `k` (the gain on the connections in the lifted map; on the inputs in the
    continuous loop)."""
    lifted = Sm.lift(op, rates, scheme, components=comps, cache=cache, gains={a: k for a in actuation})
    z = lifted.poles()
    z = z[np.abs(np.angle(z)) > Sm.ARG_MIN]
    rho = float(np.max(np.abs(z))) if z.size else 0.0
    g_c = 0.0
    if rho > 1.0:          # where it decays, the continuous loop's growth would only add decay
        s_c = Sm.continuous_poles(op, scaled_actuation(op, comps, actuation, k))
        g_c = max(0.0, float(np.max(s_c.real))) if s_c.size else 0.0
    return rho, g_c, lifted.period


def gain_sweep(prep, index: Sequence[int], rates: Mapping[str, float], scheme: str,
               actuation: Sequence[str], gains: Sequence[float] = GAINS,
               stride: int = GAIN_STRIDE) -> GainSweep:
    """The gain sweep over the points `index` (of `transient._Prepared` `prep`, in time order;
    module docstring): `transient.interval_growth` at each gain, the largest over the gains."""
    visit = list(index)[::max(1, int(stride))]
    best = GainSweep(0.0, math.nan, math.nan, math.nan, 0.0)
    for k in gains:
        points, t_prev, period = [], None, 1.0
        for j in visit:
            op = prep.ops[j]
            rho, g_c, period = _excess(op, prep.comps[j], prep.caches[j], actuation, k, rates, scheme)
            points.append((op.t, rho, g_c, op.t - t_prev if t_prev is not None else prep.dts[j]))
            t_prev = op.t
        growth, start, end, _ = Tr.interval_growth(points, period)
        if growth > best.growth:
            best = GainSweep(growth, float(k), start, end, max(p[1] for p in points))
    return best
