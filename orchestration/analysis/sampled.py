"""Sampled-data check: the closed loop as the master runs it, at the chosen rates.

Each instance's linearization is discretized at its communication step with zero-order hold
(`ct.sample_system(..., "zoh")`): the wrappers hold their inputs over a step (the drive and the
motor's filter integrate exactly; the plant's ROS2 and the oscillator's RK4 are accurate to the
linear order here). The MotorController uses the wrapper's own gain (zoh_gain(h) of the step h the FMU
takes, for discretization 0), not the continuous L_a: a step_hint other than the step changes the FMU's
gain only until its first step.

The master's ordering is modelled exactly: the lifted map is composed along the master's own
coupling schedule (`orchestration.engine.schedule`, the one description of it, which the master compiles
into its FMI calls). A lifted linear map over one base tick is the product of the schedule's
operations acting on the vector [instance states, instance inputs as set in the FMU, value table
of connected outputs]:

- Read(i): table <- C_i x_i + D_i u_i (controllers have direct feedthrough: D_i != 0);
- Set(i): u_i <- table (its sources);
- Step(i, n_i): x_i <- Ad_i x_i + Bd_i u_i over its own step n_i h.

Gauss-Seidel, tick k (due instances only): Read of the non-feedthrough instances not read
right after their previous step; Set + Read of the feedthrough instances in topological order
(controllers evaluated at t_k from the newest plant outputs: no extra delay); then Step of the
feedthrough instances, then of the others (longer steps first), in instance order, each Set
just before its step, and a one-tick instance without feedthrough Read right after its step,
so later ones see its newest outputs (the Drive is listed before the Plant: the plant steps with
the drive torque at t_k + h). Jacobi: Read of every due instance, then Set of every due instance
from that table, then Step: a feedthrough instance's output at t_k comes from its inputs of the
previous tick, one tick of delay per feedthrough connection (an instance without feedthrough
passes its output at t_k on without extra delay).

The map over the hyperperiod (lcm of the instances' ticks) has the discrete closed-loop poles
as its nonzero eigenvalues (table and input entries are overwritten every period and add
zeros; Jacobi delays add genuine poles).

Verdict (`check`), with a stated margin:
  * stable: no more discrete poles outside the unit circle than the continuous-time loop has
    in the right half plane (sampling must not destabilize; at standstill the continuous loop
    itself has unstable modes, see docs/analysis.md);
  * margin: still stable with every rate divided by RATE_MARGIN = 1.25 (20 % slower). The runs
    show why a margin is needed: the frozen-time linearization places the boundary within
    5-30 % of where the nonlinear co-simulation starts to chatter (docs/analysis.md).
  * information only: the least equivalent damping ratio zeta_d = -ln|z| / |ln z| of the
    discrete poles that ring at more than 1/8 of the sampling rate (|arg z| > pi/4).
"Damping lost" compares each discrete pole's zeta_d with that of the continuous pole it is
paired with (an assignment minimising |z - exp(s T)|; extra discrete poles, e.g. Jacobi delays,
stay unpaired).
"""
from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import control as ct
import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ..engine.master import due_ticks
from ..engine.schedule import Read, Schedule, Set, Step, build_schedule
from ..engine.ticks import MAX_PERIOD, base_tick
from . import systems as S
from .operating import OperatingPoint, linear_closed_loop, linear_components, linearize

__all__ = ["RATE_MARGIN", "ZETA_MIN", "ARG_MIN", "DEFAULT_POINTS", "default_points", "reference_extremes", "Lifted", "lift", "check", "SampledCheck", "rates_of",
           "with_rates", "slowest_rates", "uniform_rate_limit", "slowest_passing", "predict_unstable",
           "sampled_loop_response", "continuous_poles", "rates_text"]

RATE_MARGIN = 1.25
"""The rates must keep every loop stable when all are divided by this factor."""
ZETA_MIN = 0.1
"""Damping ratio below which a ringing discrete pole is flagged in the pole table."""
ARG_MIN = math.pi / 4
"""|arg z| above which a discrete pole counts as a sampling oscillation."""


_RESCALE_ABOVE = 1e100
"""`lift` divides the product of tick maps by its largest entry once that passes this."""


MAX_EVENTS = 1 << 18
"""Most step events (base ticks at which some instance is due) in a hyperperiod that `lift` composes. The
ticks between events change nothing (identity maps), so rates whose steps repeat only after many base ticks
cost their events, not their ticks: 79 Hz beside 1 kHz repeats after 79000 ticks of 1/79000 s and has 1078
events. About a second of products at this limit."""


def hyperperiod_events(ticks: Sequence[int]) -> int:
    """Step events in one hyperperiod of instances stepping every `ticks[i]` base ticks (inclusion-exclusion
    over the instances' common multiples; counted, not enumerated)."""
    period = math.lcm(*ticks)
    total = 0
    for r in range(1, len(ticks) + 1):
        for combo in itertools.combinations(ticks, r):
            total += (-1) ** (r + 1) * (period // math.lcm(*combo))
    return total


@functools.lru_cache(maxsize=256)
def _due_runs(ticks: tuple[int, ...]) -> tuple[tuple[tuple[bool, ...], int], ...]:
    """The hyperperiod of `Schedule.due` (instances due at each tick) as runs of equal due
    sets: ((due, number of consecutive ticks), ...), in tick order; the idle ticks between step events
    as runs with nobody due. Built from the events (`master.due_ticks`), never tick by tick.

    Raises
    ------
    ValueError
        If the hyperperiod has more than MAX_EVENTS step events.
    """
    period = math.lcm(*ticks)
    n_events = hyperperiod_events(ticks)
    if n_events > MAX_EVENTS:
        raise ValueError(f"the steps {', '.join(map(str, ticks))} (base ticks) repeat only after {n_events} step "
                         f"events, more than the {MAX_EVENTS} the hyperperiod lift composes")
    events = due_ticks(0, period, ticks)
    due = np.stack([events % nt == 0 for nt in ticks], axis=1)
    gaps = np.diff(np.append(events, period)) - 1
    idle = tuple(False for _ in ticks)
    runs: list[list] = []
    for k in range(len(events)):
        d = tuple(bool(b) for b in due[k])
        if runs and runs[-1][0] == d and gaps[k - 1] == 0:    # the same instances due on the next tick
            runs[-1][1] += 1
        else:
            runs.append([d, 1])
        if gaps[k]:
            runs.append([idle, int(gaps[k])])
    return tuple((d, n) for d, n in runs)


_RENORM_EVERY = 8
"""Products of single tick maps between two checks of the largest entry (a check costs as much
as a product; overflowing 1e308 from 1e100 in 8 ticks needs a growth of 1e26 per tick)."""


def _renormed(A: NDArray, log_scale: float) -> tuple[NDArray, float]:
    """(A, log_scale) with A divided by its largest entry when that passes _RESCALE_ABOVE
    (the map stays exp(log_scale) A)."""
    big = float(np.max(np.abs(A)))
    if big > _RESCALE_ABOVE and math.isfinite(big):
        return A / big, log_scale + math.log(big)
    return A, log_scale


def _power(M: NDArray, n: int) -> tuple[NDArray, float]:
    """M**n as (P, log_scale), M**n = exp(log_scale) P, by repeated squaring, renormed on the way:
    the ticks of a run where the same instances step (a slow instance's k - 1 ticks between its
    steps) cost log2(k) products instead of k."""
    if n <= _RENORM_EVERY:
        return np.linalg.matrix_power(M, n), 0.0
    result, log_r = None, 0.0
    base, log_b = M, 0.0
    while n:
        if n & 1:
            result, log_r = (base, log_b) if result is None else _renormed(base @ result, log_r + log_b)
        n >>= 1
        if n:
            base, log_b = _renormed(base @ base, 2.0 * log_b)
    return result, log_r


@dataclass
class Lifted:
    """The linear map of one hyperperiod of the master at an operating point."""

    Phi: NDArray[np.float64]
    period: float
    """Hyperperiod [s]."""
    base_step: float
    ticks: dict[str, int]
    layout: dict[str, slice]
    tick_maps: list[NDArray[np.float64]] = field(default_factory=list)
    """The map of every base tick of the hyperperiod, in order (empty when it is over MAX_PERIOD ticks)."""
    inputs: NDArray[np.float64] | None = None
    """Per tick (single-rate only): the map of the external injection d."""
    probe: NDArray[np.float64] | None = None
    schedule: Schedule | None = None
    """The master's coupling schedule the map was composed from (`orchestration.engine.schedule`)."""
    log_scale: float = 0.0
    """The hyperperiod map is exp(log_scale) * Phi: a product of many ticks of a strongly unstable
    frozen-time loop overflows float64 (the dynamic level with a 41 ms kinematic step beside
    5 kHz: 206 ticks), so `lift` rescales the product as it composes it."""

    POLE_MAX = 1e300
    """Largest |z| `poles` reports: a mode growing more than 690 e-folds per hyperperiod is given
    as this magnitude with its angle (every verdict calls it unstable either way)."""

    def poles(self, tol: float = 1e-10) -> NDArray[np.complex128]:
        """Nonzero eigenvalues of the hyperperiod map (magnitudes above POLE_MAX given as
        POLE_MAX, with their angle)."""
        lam = np.linalg.eigvals(self.Phi).astype(complex)
        if self.log_scale == 0.0:
            return lam[np.abs(lam) > tol]
        mag = np.abs(lam)
        keep = mag > 0.0
        lam, mag = lam[keep], mag[keep]
        log_mag = np.log(mag) + self.log_scale
        lam = np.exp(np.minimum(log_mag, math.log(self.POLE_MAX))) * np.exp(1j * np.angle(lam))
        return lam[np.abs(lam) > tol]


def rates_of(system) -> dict[str, float]:
    """Communication rates [Hz] of a System's instances."""
    return {i.name: 1.0 / i.step for i in system.instances}


def with_rates(system, rates: Mapping[str, float], span: float | None = None):
    """A copy of `system` with instance rates replaced (the motor's step_hint follows its rate
    when it was the default 1/rate).

    `span` [s]: the copy stops after it, shortened to a whole number of the new base tick when it
    is not one (any rates a search tries can be co-simulated: 16 s at 11892.07 Hz is 190272 ticks,
    15.99996 s); None keeps the system's stop time, which must then be commensurate with them."""
    from dataclasses import replace
    from ..engine.errors import ConfigError
    from ..engine.ticks import base_tick, tick_count
    insts = []
    for inst in system.instances:
        if inst.name in rates:
            params = dict(inst.parameters)
            if "step_hint" in params and abs(params["step_hint"] - inst.step) < 1e-15:
                params["step_hint"] = 1.0 / rates[inst.name]
            inst = replace(inst, step=1.0 / rates[inst.name], parameters=params)
        insts.append(inst)
    stop = system.stop_time
    if span is not None:
        stop = system.start_time + float(span)
        h = base_tick([i.step for i in insts], names=[i.name for i in insts]).h
        try:
            tick_count(float(span), h, "span")
        except ConfigError:
            stop = system.start_time + max(1, math.floor(float(span) / h)) * h
    return replace(system, instances=tuple(insts), base_step=None, output_interval=None, stop_time=stop)


@dataclass
class _Part:
    name: str
    Ad: NDArray
    Bd: NDArray
    C: NDArray
    D: NDArray
    inputs: list[str]
    outputs: list[str]
    ft_inputs: frozenset[str]
    ticks: int


def _discretize(lin: ct.StateSpace, h: float) -> tuple[NDArray, NDArray]:
    if lin.nstates == 0:
        return np.zeros((0, 0)), np.zeros((0, lin.ninputs))
    d = ct.sample_system(lin, h, method="zoh")
    return np.asarray(d.A), np.asarray(d.B)


def lift(op: OperatingPoint, rates: Mapping[str, float] | None = None, scheme: str = "gauss_seidel",
         *, components: Mapping[str, ct.StateSpace] | None = None, method: str = "central",
         inject: tuple[str, str] | None = None, cache: dict | None = None,
         gains: Mapping[str, float] | None = None) -> Lifted:
    """The master's hyperperiod map at `op` for the given rates (Hz; default: each model's step).

    Parameters
    ----------
    inject : (source, target) or (source, (target, ...)), optional
        Insert a feedthrough injector instance ``_inject`` (y = u + d, listed last, as the
        test FMU of tests/test_analysis_fmu.py) at that connection; `Lifted.inputs` then maps
        d and `Lifted.probe` reads [u, y] of the injector after each tick (single rate only).
    cache : dict, optional
        Discretizations by (instance, step), reused between calls at the same point.
    gains : mapping, optional
        A gain on the connections from these source ports (``"instance.variable"``): the master
        sets the target input to gain x the source's output (a saturated
        actuator's describing function). Default 1 on every connection.
    """
    rates = dict(rates or {})
    gains = dict(gains or {})
    steps = [1.0 / rates.get(m.name, 1.0 / m.step) for m in op.models]
    grid = base_tick(steps, names=[m.name for m in op.models])  # the master's rule; `_due_runs` bounds the events
    base, ticks = grid.h, grid.counts
    lin = dict(components) if components is not None else linear_components(op, method)
    parts: list[_Part] = []
    for m, nt in zip(op.models, ticks):
        L = lin[m.name]
        if m.model == "MotorController":   # the wrapper's own (sampled) gain
            params = dict(m.params)
            # the gain of the step the FMU takes: the wrapper computes it from step_hint only until its first
            # step, then from the step the master gives it (ssmr_motor_controller.advance)
            params["step_hint"] = nt * base
            sysm = S.component_system(m.model, m.name, params, continuous_motor=False, limits=m.limits)
            L = linearize(sysm, op.states[m.name], op.inputs[m.name], op.t, method)
        key = (m.name, round(nt * base, 15), m.model == "MotorController" and float(L.D[0, 0]))
        if cache is not None and key in cache:
            Ad, Bd = cache[key]
        else:
            Ad, Bd = _discretize(L, nt * base)
            if cache is not None:
                cache[key] = (Ad, Bd)
        ins = [i for i in L.input_labels]
        parts.append(_Part(m.name, Ad, Bd, np.asarray(L.C), np.asarray(L.D), ins, list(L.output_labels),
                           m.spec.feedthrough_inputs, nt))
    pairs = list(op.connections)
    if inject is not None:
        src = inject[0]
        targets = tuple(inject[1]) if isinstance(inject[1], (tuple, list)) else (inject[1],)
        cut = {(src, t) for t in targets}
        pairs = [p for p in pairs if tuple(p) not in cut] + [(src, "_inject.u")] + [("_inject.y", t) for t in targets]
        parts.append(_Part("_inject", np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                           np.ones((1, 1)), ["u"], ["y"], frozenset({"u"}), 1))
        if len(set(p.ticks for p in parts)) != 1:
            raise ValueError("loop responses of the lifted model need a single rate")
    names = [p.name for p in parts]
    schedule = build_schedule(names, [p.ticks for p in parts], [p.ft_inputs for p in parts], pairs, scheme)
    # layout: states, connected inputs, table of connected source outputs
    layout: dict[str, slice] = {}
    k = 0
    for p in parts:
        layout[f"x:{p.name}"] = slice(k, k + p.Ad.shape[0])
        k += p.Ad.shape[0]
    conn_in = {p.name: [i for i in p.inputs if f"{p.name}.{i}" in {t for _, t in pairs}] for p in parts}
    for p in parts:
        layout[f"u:{p.name}"] = slice(k, k + len(conn_in[p.name]))
        k += len(conn_in[p.name])
    sources = sorted({s for s, _ in pairs}, key=lambda s: (names.index(s.split(".")[0]), s))
    if set(gains) - set(sources):
        raise ValueError(f"gains on {sorted(set(gains) - set(sources))}: not the source of a connection "
                         f"(sources: {', '.join(sources)})")
    tpos = {}
    for s in sources:
        tpos[s] = k
        k += 1
    N = k
    src_of = {t: s for s, t in pairs}
    has_d = inject is not None

    def op_read(i):
        p = parts[i]
        M = np.eye(N)
        E = np.zeros((N, 1))
        xs, us = layout[f"x:{p.name}"], layout[f"u:{p.name}"]
        for o_idx, o in enumerate(p.outputs):
            port = f"{p.name}.{o}"
            if port not in tpos:
                continue
            r = tpos[port]
            M[r, :] = 0.0
            M[r, xs] = p.C[o_idx]
            for j, inp in enumerate(conn_in[p.name]):
                M[r, us.start + j] = p.D[o_idx, p.inputs.index(inp)]
            if p.name == "_inject":
                E[r, 0] = 1.0
        return M, E

    def op_set(i):
        p = parts[i]
        M = np.eye(N)
        us = layout[f"u:{p.name}"]
        for j, inp in enumerate(conn_in[p.name]):
            r = us.start + j
            M[r, :] = 0.0
            src = src_of[f"{p.name}.{inp}"]
            M[r, tpos[src]] = gains.get(src, 1.0)
        return M, np.zeros((N, 1))

    def op_step(i):
        p = parts[i]
        M = np.eye(N)
        xs, us = layout[f"x:{p.name}"], layout[f"u:{p.name}"]
        if p.Ad.shape[0]:
            M[xs, :] = 0.0
            M[xs, xs] = p.Ad
            for j, inp in enumerate(conn_in[p.name]):
                M[xs, us.start + j] = p.Bd[:, p.inputs.index(inp)]
        return M, np.zeros((N, 1))

    funcs = {Read: op_read, Set: op_set, Step: op_step}
    cache: dict[tuple, tuple[NDArray, NDArray]] = {}
    period = schedule.period
    tick_maps = []
    keep_ticks = has_d or period <= MAX_PERIOD
    Phi = np.eye(N)
    Ein = np.zeros((N, 1))
    log_scale, unnormed = 0.0, 0
    powers: dict[tuple, tuple[NDArray, float]] = {}
    for due, run_len in _due_runs(tuple(schedule.ticks)):
        if due not in cache:
            M, E = np.eye(N), np.zeros((N, 1))
            for op in schedule.tick(due).ops:
                Mi, Ei = funcs[type(op)](op.instance)
                M, E = Mi @ M, Mi @ E + Ei
            cache[due] = (M, E)
        M, E = cache[due]
        if keep_ticks:
            tick_maps.extend([M] * run_len)
        if not any(due):                   # idle ticks: identity
            continue
        if has_d:                          # single rate: the injection's map tick by tick
            for _ in range(run_len):
                Phi, Ein = M @ Phi, M @ Ein + E
            continue
        if run_len == 1:
            Phi = M @ Phi
            unnormed += 1
        else:
            if (due, run_len) not in powers:
                powers[due, run_len] = _power(M, run_len)
            P, log_p = powers[due, run_len]
            Phi, log_scale, unnormed = P @ Phi, log_scale + log_p, _RENORM_EVERY
        if unnormed >= _RENORM_EVERY:
            Phi, log_scale = _renormed(Phi, log_scale)
            unnormed = 0
    if not has_d:
        Phi, log_scale = _renormed(Phi, log_scale)
    lifted = Lifted(Phi, period * base, base, {p.name: p.ticks for p in parts}, layout, tick_maps,
                    schedule=schedule, log_scale=log_scale)
    if has_d:
        lifted.inputs = Ein
        probe = np.zeros((2, N))
        probe[0, layout["u:_inject"].start] = 1.0          # u: the returned signal
        probe[1, tpos["_inject.y"]] = 1.0                   # y = u + d: what the target gets
        lifted.probe = probe
    return lifted


def sampled_loop_response(op: OperatingPoint, channel: tuple[str, str], omega: NDArray,
                          rates: Mapping[str, float] | None = None, scheme: str = "gauss_seidel",
                          components=None) -> tuple[NDArray, NDArray[np.complex128]]:
    """L(e^{j omega h}) = -U/Y of the sampled loop broken at `channel` with an injector, as an
    injection experiment through the master measures it. Frequencies above Nyquist are dropped."""
    lifted = lift(op, rates, scheme, components=components, inject=channel)
    h = lifted.period
    Phi, E, Q = lifted.Phi, lifted.inputs, lifted.probe
    sysd = ct.ss(Phi, E, Q @ Phi, Q @ E, dt=h)
    w = omega[omega < math.pi / h]
    resp = np.asarray(ct.frequency_response(sysd, w).complex)   # (2, 1, nw)
    u, y = resp[0, 0], resp[1, 0]
    return w, -u / y


# ---------------------------------------------------------------------------------------------

@dataclass
class SampledCheck:
    """Discrete closed-loop poles at some rates, and the verdict."""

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
        verdict = "ok" if self.ok else ("UNSTABLE" if not self.stable else
                                        f"stable, but not at rates / {RATE_MARGIN:g}")
        return (f"{verdict}: max|z| = {self.rho:.4f} over T = {self.period * 1e3:.3g} ms, "
                f"{self.unstable_discrete} discrete / {self.unstable_continuous} continuous unstable modes, "
                f"least zeta_d of ringing poles {self.worst_zeta:.3f}" + (f" ({self.reason})" if self.reason else ""))


def continuous_poles(op, components):
    """Poles of the continuous-time closed loop linearized at `op` (`components`: linearized instances)."""
    lin = linear_closed_loop(op, components=components)
    return np.linalg.eigvals(np.asarray(lin.A)) if lin.nstates else np.zeros(0, complex)


def check(op: OperatingPoint, rates: Mapping[str, float] | None = None, scheme: str = "gauss_seidel",
          *, components=None, method: str = "central", continuous: NDArray | None = None,
          margin: float = RATE_MARGIN, cache: dict | None = None) -> SampledCheck:
    """Sampled-data verdict at `op` for the rates (see the module docstring for the margin)."""
    comps = dict(components) if components is not None else linear_components(op, method)
    rates = {m.name: float((rates or {}).get(m.name, 1.0 / m.step)) for m in op.models}
    lifted = lift(op, rates, scheme, components=comps, method=method, cache=cache)
    z = lifted.poles()
    T = lifted.period
    s_c = continuous_poles(op, comps) if continuous is None else continuous
    n_c = int(np.sum(s_c.real > 1e-9 * np.maximum(1.0, np.abs(s_c))))
    n_d = int(np.sum(np.abs(z) > 1.0 + 1e-9))
    # pair discrete poles with the continuous ones mapped to exp(s T) (assignment on |z - exp(sT)|)
    from scipy.optimize import linear_sum_assignment
    mapped = np.exp(s_c * T)
    match = {}
    if z.size and s_c.size:
        rr, cc = linear_sum_assignment(np.abs(z[:, None] - mapped[None, :]))
        match = dict(zip(rr.tolist(), cc.tolist()))
    rows = []
    worst = math.inf
    for i, zi in enumerate(z):
        sd = np.log(zi) / T
        zeta_d = -sd.real / abs(sd) if abs(sd) > 0 else 1.0
        j = match.get(i, -1)
        sc = s_c[j] if j >= 0 else np.nan
        zeta_c = (-sc.real / abs(sc)) if j >= 0 and abs(sc) > 0 else np.nan
        ringing = abs(np.angle(zi)) > ARG_MIN
        if ringing and abs(zi) <= 1.0 + 1e-9:
            worst = min(worst, zeta_d)
        rows.append({"z_real": zi.real, "z_imag": zi.imag, "abs_z": abs(zi), "s_d_real": sd.real,
                     "s_d_imag": sd.imag, "zeta_d": zeta_d, "s_c_real": np.real(sc), "s_c_imag": np.imag(sc),
                     "zeta_c": zeta_c, "zeta_lost": zeta_c - zeta_d, "ringing": ringing})
    columns = ["z_real", "z_imag", "abs_z", "s_d_real", "s_d_imag", "zeta_d", "s_c_real", "s_c_imag", "zeta_c",
               "zeta_lost", "ringing"]   # no row when every mode decays below `poles`' tol over a long hyperperiod
    poles = pd.DataFrame(rows, columns=columns).sort_values("abs_z", ascending=False).reset_index(drop=True)
    stable = n_d <= n_c
    margin_ok = stable
    if stable and margin > 1.0:
        slow = lift(op, {k: v / margin for k, v in rates.items()}, scheme, components=comps, method=method,
                    cache=cache)
        zs = slow.poles()
        margin_ok = int(np.sum(np.abs(zs) > 1.0 + 1e-9)) <= n_c
    ok = stable and margin_ok
    reason = ""
    if not stable:
        reason = f"{n_d - n_c} mode(s) destabilized by sampling"
    elif not margin_ok:
        reason = f"unstable with the rates divided by {margin:g}"
    return SampledCheck(ok, stable, margin_ok, float(np.max(np.abs(z))) if z.size else 0.0, n_d, n_c,
                        worst if math.isfinite(worst) else 1.0, poles, T, dict(rates), reason)


def uniform_rate_limit(ops: Sequence[OperatingPoint], lo: float = 20.0, hi: float = 1e5,
                       scheme: str = "gauss_seidel", criterion: str = "ok", rtol: float = 0.01,
                       components: Sequence[Mapping] | None = None) -> float:
    """Slowest common rate (all instances equal) that passes `criterion` ("ok" or "stable") at
    every point, by bisection on log(rate) (nan if even `hi` fails; `lo` if `lo` passes)."""
    comps = list(components) if components is not None else [linear_components(op) for op in ops]
    conts = [continuous_poles(op, c) for op, c in zip(ops, comps)]
    caches = [dict() for _ in ops]

    def passes(f):
        for op, c, sc, cache in zip(ops, comps, conts, caches):
            res = check(op, {m.name: f for m in op.models}, scheme, components=c, continuous=sc,
                        margin=1.0 if criterion == "stable" else RATE_MARGIN, cache=cache)
            if not getattr(res, criterion):
                return False
        return True

    return slowest_passing(passes, lo, hi, rtol)


def slowest_passing(passes, lo: float, hi: float, rtol: float = 0.01) -> float:
    """Slowest rate in [lo, hi] for which `passes(rate)` holds, by bisection on log(rate)
    (assumes it holds from some rate up): nan if `hi` fails, `lo` if `lo` passes."""
    if not passes(hi):
        return math.nan
    if passes(lo):
        return lo
    a, b = math.log(lo), math.log(hi)
    while b - a > rtol:
        mid = 0.5 * (a + b)
        if passes(math.exp(mid)):
            b = mid
        else:
            a = mid
    return math.exp(b)


def slowest_rates(ops: Sequence[OperatingPoint], base_rates: Mapping[str, float],
                  scheme: str = "gauss_seidel", divisors: Sequence[int] = (1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20,
                                                                            25, 30, 40, 50, 60, 80, 100),
                  components: Sequence[Mapping] | None = None) -> pd.DataFrame:
    """Per instance, the slowest rate among its own and fastest/n below it (n in `divisors`) that
    keeps every point "ok" with the others at `base_rates`.

    Returns a DataFrame: instance, rate_hz at base, slowest_ok_hz, slowest_stable_hz,
    first_failing_hz (the next slower candidate) and why it fails.
    """
    comps = list(components) if components is not None else [linear_components(op) for op in ops]
    conts = [continuous_poles(op, c) for op, c in zip(ops, comps)]
    caches = [dict() for _ in ops]
    fastest = max(base_rates.values())
    rows = []
    names = [m.name for m in ops[0].models]
    for name in names:
        results = []
        own = base_rates[name]
        candidates = sorted({fastest / n for n in divisors if n == 1 or fastest / n < own * (1 - 1e-9)} | {own},
                            reverse=True)
        for f in candidates:     # descending rates; stop at the first candidate that fails
            rates = dict(base_rates)
            rates[name] = f
            worst = None
            for op, c, sc, cache in zip(ops, comps, conts, caches):
                res = check(op, rates, scheme, components=c, continuous=sc, cache=cache)
                if worst is None or not res.ok:
                    worst = res
                if not res.stable:
                    break
            results.append((f, worst))
            if not worst.stable:
                break
        slowest_ok = slowest_stable = None
        for f, r in results:
            if not r.ok:
                break
            slowest_ok = f
        for f, r in results:
            if not r.stable:
                break
            slowest_stable = f
        fail = next(((f, r) for f, r in results if not r.ok), (math.nan, None))
        rows.append({"instance": name, "rate_hz": base_rates[name],
                     "slowest_ok_hz": slowest_ok if slowest_ok is not None else math.nan,
                     "slowest_stable_hz": slowest_stable if slowest_stable is not None else math.nan,
                     "first_failing_hz": fail[0],
                     "why": fail[1].reason if fail[1] is not None else "every candidate passes"})
    return pd.DataFrame(rows)


DEFAULT_POINTS = ("reference:1", "auto", "straight:0.2", "turn:0.5")
"""Operating points of `predict_unstable` (see `default_points`)."""


def default_points(system, info, points: Sequence[str] = DEFAULT_POINTS, extremes: bool = True
                   ) -> list[OperatingPoint]:
    """The quasi-steady points `predict_unstable` checks, linearized without the limits (a loop
    in saturation is open; what matters is the loop once the demand is back inside the limits):
    the robot on the oscillator at t = 1 s (``reference:1``: z = z_d, w = 0, u~ = 0, at the
    velocity the law demands), the end state (standstill for a regulation, the reference at the
    paper's settling time for tracking), straight:0.2 and turn:0.5, the last three at
    T = max(stop time, the paper's settling time), so a shortened run is judged like a full one;
    for tracking (`extremes`), also the reference at the times after the settling time where
    |omega_r| and |v_r| peak (`reference_extremes`).

    Not covered here: the start of a run with large initial errors, where the velocity loop is
    faster for a moment; `horizon.py` checks the whole run, its start included
    (docs/analysis.md 3.2)."""
    from .operating import operating_point
    paper = dict(info.get("paper") or {})
    t_end = max(float(system.stop_time), float(paper.get("settling_time", 0.0)))
    ops = []
    for at in points:
        if "@" not in at and at.split(":")[0] in ("straight", "turn", "standstill"):
            at = f"{at}@{t_end:g}"      # the end state, whatever the run's stop time
        if at == "auto":
            ref = next((i for i in system.instances if S.model_of(i, info) == "Reference"), None)
            regulation = ref is None or int(ref.parameters.get("kind", 1)) == 0
            at = f"standstill@{t_end:g}" if regulation else f"reference:{paper.get('settling_time', t_end):g}"
        try:
            ops.append(operating_point(system, info, at, limits=False))
        except (ValueError, StopIteration) as exc:   # a point that does not apply at this level
            import logging
            logging.getLogger(__name__).debug("point %s skipped: %s", at, exc)
    ref = next((i for i in system.instances if S.model_of(i, info) == "Reference"), None)
    if ref is not None and int(ref.parameters.get("kind", 1)) != 0 and extremes:
        t0 = float(paper.get("settling_time", 0.0))
        for t in reference_extremes(ref.parameters, t0, t_end):
            try:
                ops.append(operating_point(system, info, f"reference:{t:g}", limits=False))
            except (ValueError, StopIteration):
                pass
    return ops


def reference_extremes(params: Mapping[str, Any], t0: float, t1: float, dt: float = 0.05) -> list[float]:
    """Times in [t0, t1] where the reference's |omega_r| and |v_r| peak (the reference model
    (64) integrated from t = 0 as the FMU does): the quasi-steady points where the pose loop's
    gains, hence the rate it needs, are largest."""
    from modelmath import reference as rf
    from modelmath.integrate import rk4, substeps_for
    p = {**S.SPECS["Reference"].parameters, **params}
    kind, x0 = int(p["kind"]), float(p["x0"])
    if kind == 0 or t1 <= t0:
        return []
    th = [rf.initial_heading(kind, 0.0)]
    t, best = 0.0, {"omega": (0.0, None), "v": (0.0, None)}
    n = int(round(t1 / dt))
    for k in range(n + 1):
        t = k * dt
        if k:
            th = rk4(rf.theta_r_rate, t - dt, th, kind, dt, x0, substeps_for(dt, 1e-3))
        if t < t0 - 1e-9:
            continue
        _, _, xd, yd, _, _ = rf.path(kind, t)
        v, om = rf.velocities(th[0], xd, yd, x0)
        if abs(om) > best["omega"][0]:
            best["omega"] = (abs(om), t)
        if abs(v) > best["v"][0]:
            best["v"] = (abs(v), t)
    return sorted({round(b[1], 3) for b in best.values() if b[1] is not None})


def predict_unstable(system, info: Mapping[str, Any]) -> list[str]:
    """Warnings for `ssmr-cosim run`: the loops the chosen rates are predicted to destabilize.

    Checks `default_points` with `check` at the system's rates and scheme.

    Parameters
    ----------
    system : orchestration.engine.system.System
        As `build_system` resolved it (rates, parameters, scheme).
    info : mapping
        `build_system`'s info.

    Returns
    -------
    list of str
        One message per operating point where sampling destabilizes a loop, or where the loops
        would not stay stable with every rate 20 % lower (RATE_MARGIN); empty if all pass.
    """
    messages = []
    ticks = base_tick([i.step for i in system.instances], names=[i.name for i in system.instances]).counts
    events = hyperperiod_events(ticks)       # once, not at every point
    if events > MAX_EVENTS:
        return [f"note: the quasi-steady points are not checked at rates {rates_text(rates_of(system))}: their "
                f"steps repeat only after {events} step events (the lift composes up to {MAX_EVENTS}); the "
                f"whole-horizon check (SSMR_COSIM_HORIZON=on) judges any rates"]
    try:
        ops = default_points(system, info)
    except Exception as exc:  # the analysis must never stop a run
        return [f"rate check skipped: {exc}"]
    rates = rates_of(system)
    for op in ops:
        try:
            res = check(op, rates, system.scheme)
        except Exception as exc:
            messages.append(f"rate check at {op.name} skipped: {exc}")
            continue
        if not res.ok:
            what = ("predicted UNSTABLE" if not res.stable else
                    f"stable, but without the {RATE_MARGIN:g}x rate margin")
            fast = res.poles.iloc[0]
            pair = ("is unpaired (a delay of the coupling)" if not np.isfinite(fast.s_c_real) else
                    f"pairs with s = {fast.s_c_real:.4g}{fast.s_c_imag:+.4g}j 1/s")
            messages.append(
                f"rates {rates_text(rates)} at {op.name}: {what} (max|z| = {res.rho:.3f} over "
                f"{res.period * 1e3:.3g} ms; worst mode {pair}); `ssmr-cosim analyze` gives the slowest safe rates")
    return messages


def rates_text(rates: Mapping[str, float]) -> str:
    """Rates as a short text: "all F Hz" for one common rate, else "inst F Hz, ..."."""
    values = set(rates.values())
    if len(values) == 1:
        return f"all {next(iter(values)):g} Hz"
    return ", ".join(f"{k} {v:g} Hz" for k, v in rates.items())
