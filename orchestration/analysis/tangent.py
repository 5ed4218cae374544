"""The rate check on the master's own step events: the tangent map of the sampled loop along the run.

Why. The hyperperiod lift (`sampled.lift`) needs rates whose steps repeat within 2^16 base ticks (79 Hz
beside 1 kHz repeats every 79000: "skipped"), and its frozen-time eigenvalues, filtered by their angle,
depend on how the rates divide each other (at 80 Hz beside 1 kHz a mode that flips sign every 12.5 ms is
squared by the 25 ms hyperperiod and passes for a slow one: the check said "stable" and the run diverged).
Here the verdict comes from the growth of a perturbation along the run, composed step event by step event
with the schedule the master runs (`orchestration.engine.schedule`), whatever the rates.

Method (docs/analysis.md 3.5).

1. `Points` (rate-independent, cached on disk): the level's continuous closed loop (`composition.Composition`,
   the model math of `modelmath.blocks` with its limits) integrated with scipy's BDF over the stop time;
   a point every DT_START over the start (t <= START_WINDOW) and every DT_LATE after it; at each point every
   instance linearized by central differences (states and connected inputs; `linearize_block`), the
   MotorController at both its continuous gain L_a and, per verdict, the ZOH gain of the step the FMU takes.
2. `growth(points, rates, scheme)`: each point stands for the interval that ends at it. Over an interval,
   every step event of the master (the base ticks where some instance is due) is one linear map on
   [instance states, inputs as set in the FMUs, value table of connected outputs], made of the schedule's
   Read / Set / Step operations with each instance's linearization discretized with zero-order hold over its
   own step; consecutive events with the same due instances are one map raised to a power, and an interval whose
   events repeat is one map (`event_maps.interval_maps`). An orthonormal
   set of P_DIRECTIONS perturbations is pushed through the product and re-orthonormalized (QR) once per
   interval: the log of R's diagonal is the growth of the leading 1, 2, ... directions over the interval (the
   finite-time Lyapunov exponents of the sampled loop). The same is done for the continuous closed loop
   (expm of its Jacobian over the interval; rate-independent, `Points.continuous`). The excess of interval j
   for direction k, rank for rank, is E_k(j) = ls_k(j) - max(0, lc_k(j)): what sampling adds to the growth,
   where the continuous loop's own growth is not charged to the rates, and no credit is taken for its decay;
   0 where the continuous loop itself is unstable (ABSCISSA_MAX). The *growth* is the largest sum of E_k over
   consecutive intervals, decay counted (max over k and over intervals).
"""
from __future__ import annotations

import functools
import hashlib
import math
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
import scipy.linalg as sla
from scipy.linalg.lapack import dgeqrf as _dgeqrf, dorgqr as _dorgqr
from numpy.typing import NDArray

from modelmath import blocks
from modelmath.interfaces import INTERFACES

from ..engine.schedule import Read, Set, build_schedule
from ..engine.ticks import base_tick
from ..files import atomic_write
from .composition import model_of
from .event_maps import Item, event_runs, interval_maps, iter_chunks

__all__ = ["START_WINDOW", "DT_START", "DT_LATE", "P_DIRECTIONS", "DAMPING_WINDOW", "DAMPED_MIN", "Points", "points", "Growth", "growth",
           "linearize_block", "event_steps", "point_times", "cache_key"]

START_WINDOW = 8.0
"""End of the start [s] (points every DT_START up to it)."""
DT_START = 0.01
"""Spacing of the points over the start [s]: the saturated start changes within tens of milliseconds."""
DT_LATE = 0.05
"""Spacing of the points after the start [s]."""
P_DIRECTIONS = 6
"""Perturbation directions pushed along the run (the leading finite-time exponents)."""
REL_STEP = 1e-6
"""Central-difference step, relative to max(1, |value|)."""
ABSCISSA_MAX = 0.01
"""[1/s] Where the continuous closed loop has a pole right of this (the standstill friction pair of
docs/analysis.md 2.4, +24.6 +- 23.8j 1/s at the end of paper-regulation-1), the interval is not judged:
neither growth nor decay is counted. The linearization there describes a motion the run cannot stay at;
its growth, continuous or sampled (112 1/s at 1 kHz, 70 at 2 kHz, 32 at 5 kHz in paper-regulation-1 at
30 s), stops where the friction's smooth sign saturates (a limit cycle of a few mm/s, 2.4), at any rate."""
STRETCH_MAX = 1e4
"""Within an interval the perturbations are orthonormalized again (QR, their logs summed) once an entry passes
this: pushed through e^150 of growth in one interval (a held-out draw of paper-regulation-1 at the dynamic
level, right after its start, in intervals where the continuous loop itself is unstable; tests/test_tangent.py),
the directions past the first had lost every digit to the first, and the growth of the intervals after it
changed by 26 % with the order of the products."""
DAMPING_WINDOW = 2.0
"""[s] The window over which `Growth.damping` averages the rates of a direction (the least damped finding)."""
DAMPED_MIN = 50.0
"""[1/s] A direction counts for `Growth.damping` where the continuous loop damps it at least this fast on average
over the window (a time constant under 20 ms: on the scale of the steps that sampling acts on)."""
RTOL, ATOL = 1e-4, 1e-6
"""scipy BDF tolerances of the continuous trajectory (a point to linearize at, not a result: the
linearizations change by less than 1e-3 relative between 1e-4 and 1e-8, docs/analysis.md 3.5)."""


# ---------------------------------------------------------------------------------------------
# the points: trajectory and linearizations (rate-independent)

CENTRAL = frozenset({"Plant", "KinematicPlant", "Drive"})
"""Models linearized by central differences: the friction's smooth sign (k_s = 1000 s/m, curvature ~k_s^2
at zero slip: a forward step errs by ~1e-3 there, docs/analysis.md 1) and the current limit's layer. The
controllers and the reference by forward differences (half the evaluations; their laws are smooth on the
scale of the step)."""


def linearize_block(fn_rhs, fn_out, t: float, x: Sequence[float], u: Sequence[float], cols: Sequence[int],
                    rows: Sequence[int], central: bool = True) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """(A, B, C, D) of one instance at (t, x, u) by central (or forward) differences with steps
    REL_STEP max(1, |v|): B and D over the inputs `cols` only, C and D over the outputs `rows` only (the
    connected ones)."""
    # lists of Python floats, not arrays: the compiled model math reads a list's items directly (the same doubles)
    x = [float(v) for v in x]
    u = [float(v) for v in u]
    nx, rows, cols = len(x), list(rows), list(cols)
    has_rhs = fn_rhs is not None and nx > 0

    def ev(xx, uu):          # [f..., y_rows...] as one list (one array per block below, not per evaluation)
        y = fn_out(t, xx, uu)
        return (list(fn_rhs(t, xx, uu)) if has_rhs else []) + [y[r] for r in rows]
    plus, minus, widths = [], [], []
    base = None if central else ev(x, u)
    for j in range(nx):
        h = REL_STEP * max(1.0, abs(x[j]))
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h if central else 0.0
        plus.append(ev(xp, u))
        minus.append(ev(xm, u) if central else base)
        widths.append(2 * h if central else h)
    for j in cols:
        h = REL_STEP * max(1.0, abs(u[j]))
        up, um = u.copy(), u.copy()
        up[j] += h
        um[j] -= h if central else 0.0
        plus.append(ev(x, up))
        minus.append(ev(x, um) if central else base)
        widths.append(2 * h if central else h)
    nf = nx if has_rhs else 0
    width = nf + len(rows)
    if plus:
        J = ((np.array(plus, float).reshape(len(plus), width) - np.array(minus, float).reshape(len(plus), width))
             / np.array(widths)[:, None]).T           # column k: the difference quotient of variable k
    else:
        J = np.zeros((width, 0))
    A, B = (J[:nf, :nx].copy(), J[:nf, nx:].copy()) if nf else (np.zeros((nx, nx)), np.zeros((nx, len(cols))))
    C, D = J[nf:, :nx].copy(), J[nf:, nx:].copy()
    return A, B, C, D


@dataclass
class _Inst:
    """One instance as the check composes it."""

    name: str
    model: str
    nx: int
    inputs: list[int]
    """Indices (interface order) of its connected inputs."""
    outputs: list[int]
    """Indices of its outputs that are the source of a connection."""
    feedthrough: frozenset[str]
    input_names: tuple[str, ...] = ()
    """Every input of its model, in order (`inputs` indexes these)."""
    output_names: tuple[str, ...] = ()


class Points:
    """The rate-independent part of the check of one resolved run (`points` builds it)."""

    def __init__(self, system, info, t: NDArray, insts: list[_Inst], lin: dict[str, list[NDArray]],
                 pairs: list[tuple[str, str]], motor: dict[str, dict], seconds: float = 0.0, cached: bool = False,
                 t0: float | None = None, reached: float | None = None, stop_share: float = math.nan):
        self.system, self.info = system, info
        self.t = t
        self.t0 = float(system.start_time) if t0 is None else float(t0)
        """Where the first interval starts [s] (the first point stands for [t0, t[0]])."""
        self.reached = float(system.stop_time) if reached is None else float(reached)
        """How far the continuous closed loop was integrated [s]: the stop time, or where it crawled
        (`MAX_EVALUATIONS`); no point after it."""
        self.stop_share = float(stop_share)
        """Where the integration stopped before the stop time: the limited actuation's largest |value| there over
        its limit (1 at the limit; `points`' `limited`); nan if it reached the stop time or has no limit."""
        self.insts = insts
        self.lin = lin
        """By instance: [A, B, C, D] stacked over the points (continuous laws, L_a for the motor)."""
        self.pairs = pairs
        self.motor = motor
        """By MotorController: {"x": states, "u": inputs} at the points (relinearized per gain)."""
        self.seconds = seconds
        self.cached = cached
        self._acl: NDArray | None = None
        self._continuous: tuple[NDArray, NDArray] | None = None
        self._motor_lin: dict = {}
        self._discrete: dict = {}

    @property
    def dts(self) -> NDArray:
        return np.diff(np.concatenate([[self.t0], self.t]))

    @property
    def n_states(self) -> int:
        return sum(i.nx for i in self.insts)

    @property
    def directions(self) -> int:
        """The perturbation directions pushed along the run: P_DIRECTIONS, at most the states."""
        return min(P_DIRECTIONS, max(1, self.n_states))

    def continuous(self) -> tuple[NDArray, NDArray]:
        """(lc, judged), rate-independent, computed once: the continuous closed loop's exponents over each
        interval for its `directions` leading directions (QR of the product of expm(A dt)), and whether the
        interval is judged (no pole of the continuous loop right of ABSCISSA_MAX)."""
        if self._continuous is None:
            Acl = self.continuous_jacobians()
            Phi = sla.expm(Acl * self.dts[:, None, None])
            P, n = self.directions, self.n_states
            Pc = min(P, n)
            Qc = np.eye(n)[:, :Pc]
            lc = np.zeros((self.t.size, P))
            for j in range(self.t.size):
                Qc, d = _qr(Phi[j] @ Qc)
                lc[j, :Pc] = np.log(np.maximum(d, 1e-300))
            abscissa = np.max(np.linalg.eigvals(Acl).real, axis=-1) if n else np.zeros(self.t.size)
            self._continuous = (lc, abscissa <= ABSCISSA_MAX)
        return self._continuous

    def discrete(self, inst: "_Inst", step: float) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """(Ad, Bd, C, D) of `inst` stacked over the points, zero-order hold over its `step` [s] (the
        MotorController with the wrapper's gain for that step, step_hint aside); kept by instance and step, so
        a rate search that changes one instance's rate discretizes only that one again."""
        key = (inst.name, step)
        if key not in self._discrete:
            A, B, C, D = self.lin[inst.name]
            if inst.model == "MotorController":
                g = blocks.motor_gain_L(_record(self.system, inst.name, inst.model), step)
                A, B, C, D = self.motor_lin(inst.name, g)
            self._discrete[key] = (*_zoh(A, B, step), C, D)
        return self._discrete[key]

    def motor_lin(self, name: str, gain: float) -> list[NDArray]:
        """The MotorController `name` linearized at every point with the inductance gain `gain`."""
        key = (name, round(gain, 15))
        if key not in self._motor_lin:
            inst = next(i for i in self.insts if i.name == name)
            p = _record(self.system, name, inst.model)
            blk = blocks.block(inst.model, p, gain_L=gain)
            mats = [linearize_block(blk.rhs, blk.outputs, float(tk), xk, uk, inst.inputs, inst.outputs, False)
                    for tk, xk, uk in zip(self.t, self.motor[name]["x"], self.motor[name]["u"])]
            self._motor_lin[key] = [np.stack([m[p] for m in mats]) for p in range(4)]
        return self._motor_lin[key]

    def continuous_jacobians(self) -> NDArray:
        """The continuous closed loop's Jacobian at every point, (K, n, n), states in instance order."""
        if self._acl is None:
            self._acl = _closed_loop(self.insts, self.pairs, self.lin)
        return self._acl


def _record(system, name: str, model: str):
    inst = next(i for i in system.instances if i.name == name)
    iface = INTERFACES[model]
    return iface.params({**iface.parameter_starts, **inst.parameters})


def _port_index(insts: list[_Inst]):
    out_pos = {i.name: {n: k for k, n in enumerate(i.output_names)} for i in insts}
    in_pos = {i.name: {n: k for k, n in enumerate(i.input_names)} for i in insts}
    return out_pos, in_pos


def _closed_loop(insts: list[_Inst], pairs, lin) -> NDArray:
    """A + B P (I - D P)^-1 C stacked over the points (P: connected inputs from connected outputs)."""
    K = next(iter(lin.values()))[0].shape[0]
    nx = sum(i.nx for i in insts)
    nu = sum(len(i.inputs) for i in insts)
    ny = sum(len(i.outputs) for i in insts)
    A, B = np.zeros((K, nx, nx)), np.zeros((K, nx, nu))
    C, D = np.zeros((K, ny, nx)), np.zeros((K, ny, nu))
    xo = uo = yo = 0
    urow, yrow = {}, {}
    out_pos, in_pos = _port_index(insts)
    for i in insts:
        Ai, Bi, Ci, Di = lin[i.name]
        A[:, xo:xo + i.nx, xo:xo + i.nx] = Ai
        B[:, xo:xo + i.nx, uo:uo + len(i.inputs)] = Bi
        C[:, yo:yo + len(i.outputs), xo:xo + i.nx] = Ci
        D[:, yo:yo + len(i.outputs), uo:uo + len(i.inputs)] = Di
        for c, j in enumerate(i.inputs):
            urow[(i.name, j)] = uo + c
        for r, j in enumerate(i.outputs):
            yrow[(i.name, j)] = yo + r
        xo, uo, yo = xo + i.nx, uo + len(i.inputs), yo + len(i.outputs)
    P = np.zeros((nu, ny))
    for s, tg in pairs:
        si, sv = s.split(".", 1)
        ti, tv = tg.split(".", 1)
        P[urow[(ti, in_pos[ti][tv])], yrow[(si, out_pos[si][sv])]] = 1.0
    Y = np.linalg.solve(np.eye(ny)[None] - D @ P[None], C)         # y = (I - D P)^-1 C x
    return A + B @ P[None] @ Y


def cache_key(system, info, times: NDArray) -> str:
    """The points' cache key: models, parameters (step_hint aside: one set for every motor rate), connections,
    times, tolerances and the sources of the model math and of this module."""
    h = hashlib.sha256()
    for inst in system.instances:
        params = {k: v for k, v in sorted(inst.parameters.items()) if k != "step_hint"}
        h.update(repr((inst.name, model_of(inst, info), params)).encode())
    h.update(repr(sorted((c.source, c.target) for c in system.connections)).encode())
    h.update(repr((float(system.start_time), times.size, float(times[0]) if times.size else 0.0,
                   float(times[-1]) if times.size else 0.0,
                   RTOL, ATOL, REL_STEP)).encode())
    h.update(_sources_digest())
    return h.hexdigest()[:16]


@functools.cache
def _sources_digest() -> bytes:
    """The model math's, this module's and the composition's sources, read once per process: a process keeps
    the code it loaded, so its points must not be filed under the key of sources edited after it started."""
    from . import composition
    h = hashlib.sha256()
    for f in sorted(Path(blocks.__file__).parent.glob("*.py")):
        h.update(f.read_bytes())
    h.update(Path(__file__).read_bytes())
    h.update(Path(composition.__file__).read_bytes())
    return h.digest()


def point_times(start: float, stop: float, after: float | None = None) -> tuple[float, NDArray]:
    """(t0, times): the points every DT_START up to START_WINDOW after the start, every DT_LATE after it,
    the stop time last; with `after` (= START_WINDOW, the levels whose start is co-simulated) only those
    after it, the first interval starting there (none if the run ends before)."""
    span = stop - start
    a = DT_START * np.arange(1, int(math.floor(min(span, START_WINDOW) / DT_START + 1e-9)) + 1)
    b = START_WINDOW + DT_LATE * np.arange(1, int(math.floor((span - START_WINDOW) / DT_LATE + 1e-9)) + 1) \
        if span > START_WINDOW else np.zeros(0)
    t = np.concatenate([a, b])
    if not t.size or span - t[-1] > 1e-9:
        t = np.append(t, span)
    if after is not None:
        t = t[t > after - start + 1e-9]
        return start + min(after - start, span), start + t
    return start, start + t


MAX_EVALUATIONS = 30_000
"""Right-hand sides the continuous trajectory may cost (a paper scenario's motor level takes 4-5 thousand over
40 s). Drawn gains can make the continuous loop slide along a limit, where an implicit solver crawls (the
held-out study's run 76: k3 4.88, k4 3.55 at the motor level, 200 thousand evaluations to reach 3.6 s): the
trajectory then ends there and the intervals after it are not judged (the verdict says so)."""


def _integrate(comp, t0: float, t1: float):
    """(dense output, time reached) of the composition's trajectory by scipy's BDF, stopped after
    MAX_EVALUATIONS right-hand sides."""
    from scipy.integrate import BDF, OdeSolution
    solver = BDF(comp.rhs, t0, comp.initial_state(), t1, rtol=RTOL, atol=ATOL)
    ts, interpolants = [t0], []
    while solver.status == "running" and solver.nfev < MAX_EVALUATIONS:
        message = solver.step()
        if solver.status == "failed":
            raise RuntimeError(f"the continuous closed loop could not be integrated: {message}")
        ts.append(solver.t)
        interpolants.append(solver.dense_output())
    if not interpolants:
        raise RuntimeError("the continuous closed loop could not be integrated: no step taken")
    sol = OdeSolution(ts, interpolants)
    return (lambda t: sol(t)), float(solver.t)


def _no_points(system, info, insts: list[_Inst], pairs, t0: float, reached: float | None, started: float,
               stop_share: float = math.nan) -> Points:
    """`Points` without a point (no interval to judge)."""
    lin = {i.name: [np.zeros((0, i.nx, i.nx)), np.zeros((0, i.nx, len(i.inputs))),
                    np.zeros((0, len(i.outputs), i.nx)), np.zeros((0, len(i.outputs), len(i.inputs)))] for i in insts}
    motor = {i.name: {"x": np.zeros((0, i.nx)), "u": np.zeros((0, len(i.input_names)))}
             for i in insts if i.model == "MotorController"}
    return Points(system, info, np.zeros(0), insts, lin, pairs, motor, time.perf_counter() - started, t0=t0,
                  reached=reached, stop_share=stop_share)


def _share(comp, dense, t: float, limited) -> float:
    """max |signal| / limit of the `limited` (signals, limit) at `t` on the trajectory (nan without a limit)."""
    if limited is None:
        return math.nan
    table = comp.signals(float(t), np.asarray(dense(t), float).reshape(-1))
    cols, limit = limited
    return max(abs(float(table[c])) for c in cols) / float(limit)


def _points(system, info, cache_dir: Path | None = None, after: float | None = None, limited=None) -> Points:
    """The `Points` of a resolved run (read from `cache_dir` when there, else computed and kept there)."""
    from .composition import compose

    started = time.perf_counter()
    models = {i.name: model_of(i, info) for i in system.instances}
    t0, times = point_times(float(system.start_time), float(system.stop_time), after)
    consumed = {c.source for c in system.connections}
    connected = {c.target for c in system.connections}
    insts = []
    for inst in system.instances:
        iface = INTERFACES[models[inst.name]]
        nx = len(blocks.block(iface.model, _record(system, inst.name, iface.model)).states)
        insts.append(_Inst(inst.name, iface.model, nx,
                           [k for k, n in enumerate(iface.input_names) if f"{inst.name}.{n}" in connected],
                           [k for k, n in enumerate(iface.output_names) if f"{inst.name}.{n}" in consumed],
                           frozenset(i for deps in iface.depends.values() for i in deps),
                           tuple(iface.input_names), tuple(iface.output_names)))
    pairs = [(c.source, c.target) for c in system.connections]
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"tangent-{cache_key(system, info, times)}.npz"
        if path.exists():
            try:
                data = np.load(path)
                lin = {i.name: [data[f"{i.name}:{m}"] for m in "ABCD"] for i in insts}
                motor = {i.name: {"x": data[f"{i.name}:x"], "u": data[f"{i.name}:u"]}
                         for i in insts if i.model == "MotorController"}
                return Points(system, info, data["t"], insts, lin, pairs, motor,
                              time.perf_counter() - started, cached=True, t0=t0, reached=float(data["reached"]),
                              stop_share=float(data["stop_share"]))
            except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
                pass                       # unreadable: computed again below
    if not times.size:                    # nothing after `after`: no interval to judge
        return _no_points(system, info, insts, pairs, t0, None, started)
    comp = compose(system, models)
    dense, reached = _integrate(comp, float(system.start_time), float(times[-1]))
    stop_share = math.nan
    if reached < times[-1]:      # the points the trajectory reached; the rest is not judged (`Points.reached`)
        stop_share = _share(comp, dense, reached, limited)
        times = times[times <= reached + 1e-12]
        if not times.size:
            return _no_points(system, info, insts, pairs, t0, reached, started, stop_share)
    states = dense(times)
    order = {p.name: k for k, p in enumerate(comp.parts)}
    slices = {p.name: comp.slices[k] for k, p in enumerate(comp.parts)}
    mats: dict[str, list[list[NDArray]]] = {i.name: [] for i in insts}
    motor = {i.name: {"x": [], "u": []} for i in insts if i.model == "MotorController"}
    for k, tk in enumerate(times):
        x = states[:, k]
        table = comp.signals(float(tk), x)
        for inst in insts:
            part = comp.parts[order[inst.name]]
            a, b = slices[inst.name]
            u = [table[s] if s is not None else comp.starts[f"{inst.name}.{n}"]
                 for s, n in zip(comp.sources[order[inst.name]], part.inputs)]
            mats[inst.name].append(linearize_block(part.rhs, part.outputs, float(tk), x[a:b], u,
                                                   inst.inputs, inst.outputs, inst.model in CENTRAL))
            if inst.name in motor:
                motor[inst.name]["x"].append(np.asarray(x[a:b], float))
                motor[inst.name]["u"].append(np.asarray(u, float))
    lin = {n: [np.stack([m[p] for m in ms]) for p in range(4)] for n, ms in mats.items()}
    motor = {n: {"x": np.stack(v["x"]), "u": np.stack(v["u"])} for n, v in motor.items()}
    if path is not None:
        arrays = {"t": times}
        for n, ms in lin.items():
            arrays.update({f"{n}:{m}": a for m, a in zip("ABCD", ms)})
        for n, v in motor.items():
            arrays.update({f"{n}:x": v["x"], f"{n}:u": v["u"]})
        arrays["reached"] = np.array(reached)
        arrays["stop_share"] = np.array(stop_share)
        atomic_write(path, lambda f: np.savez_compressed(f, **arrays), binary=True, mkdir=True)
    return Points(system, info, times, insts, lin, pairs, motor, time.perf_counter() - started, t0=t0,
                  reached=reached, stop_share=stop_share)


# ---------------------------------------------------------------------------------------------
# the growth at some rates

def _qr(Z: NDArray) -> tuple[NDArray, NDArray]:
    """(Q, |diag R|) of the reduced QR of Z (rows >= columns) by LAPACK's dgeqrf and dorgqr, called directly:
    the same factorization as numpy.linalg.qr at a third of its overhead on these 6-column matrices (the check
    factors one per interval, 1440 over a 40 s kinematic run)."""
    qr, tau, _, info = _dgeqrf(Z)
    if info != 0:
        raise np.linalg.LinAlgError(f"dgeqrf: info {info}")
    k = Z.shape[1]
    d = np.abs(np.diagonal(qr)[:k]).copy()
    q, _, info = _dorgqr(qr[:, :k], tau)
    if info != 0:
        raise np.linalg.LinAlgError(f"dorgqr: info {info}")
    return q, d


def _push(Q: NDArray, seq: Sequence[Item]) -> tuple[NDArray, NDArray | float] | None:
    """The perturbations `Q` through an interval's events `seq` (`event_maps.Item`s in time order), orthonormalized
    again whenever an entry passes STRETCH_MAX (checked every 8 events and at the end of each run): (Z, the sum
    of the logs of the R diagonals taken on the way), or None once Z is not finite."""
    Z, logs = Q, 0.0
    for item in seq:
        m, count, cols = item              # the map cut to the columns its events use (`event_maps.live_columns`)
        for e in range(count):
            Z = m @ (Z if cols is None else Z[cols])
            if (e & 7 == 7 or e == count - 1) and not np.abs(Z).max() <= STRETCH_MAX:
                if not np.all(np.isfinite(Z)):
                    return None
                Z, d = _qr(Z)       # orthonormal again: the directions past the first keep their digits
                logs = logs + np.log(np.maximum(d, 1e-300))
    return Z, logs


def _zoh(A: NDArray, B: NDArray, h: float) -> tuple[NDArray, NDArray]:
    """(Ad, Bd) of (A, B) stacked over points, zero-order hold over h (one batched expm). When A is zero at every
    point (the kinematic controller: its phase rate does not depend on its phase) the hold is exact without one:
    exp([[0, B h], [0, 0]]) = I + [[0, B h], [0, 0]] (scipy.linalg.expm loops over the stack's slices in Python,
    a fifth of a kinematic-level verdict)."""
    K, n, m = B.shape
    if n == 0:
        return np.zeros((K, 0, 0)), np.zeros((K, 0, m))
    if not A.any():
        return np.broadcast_to(np.eye(n), (K, n, n)).copy(), B * h
    M = np.zeros((K, n + m, n + m))
    M[:, :n, :n] = A * h
    M[:, :n, n:] = B * h
    E = sla.expm(M)
    return E[:, :n, :n], E[:, :n, n:]


def event_steps(steps: Sequence[float], names: Sequence[str]):
    """The master's base tick for `steps` [s] (no bound on the hyperperiod: events are composed one by
    one) and each instance's tick count."""
    return base_tick(list(steps), names=list(names))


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
    """Per interval: its length [s] (the first one starts at `Points.t0`)."""
    excess: NDArray | None = None
    """Per interval: the excess rate [1/s] of the direction whose growth decides (`directions`; the leading one
    when none grows): the figure's curve, whose running sum, decay counted, peaks at `growth`."""
    sampled_rate: NDArray | None = None
    """Per interval: the sampled loop's exponent [1/s] of that direction (and the continuous loop's below)."""
    continuous_rate: NDArray | None = None
    judged: NDArray | None = None
    """Per interval: whether it was judged (the continuous loop stable there, ABSCISSA_MAX)."""
    peak_rate: float = math.nan
    """The largest excess rate of that direction [1/s] over the counted intervals, and where."""
    t_peak: float = math.nan
    damping: float = -math.inf
    """The least damped direction [1/s]: the largest mean rate of the sampled loop over DAMPING_WINDOW in a direction
    that the continuous loop damps at DAMPED_MIN or faster over the same window, judged intervals only (-inf if no
    window has one); a value near 0 means that sampling has taken nearly all of that direction's damping."""
    damping_from: float = math.nan
    damping_to: float = math.nan
    """The window of `damping` [s]."""
    damping_continuous: float = math.nan
    """The continuous loop's mean rate [1/s] of that direction over that window."""
    events: int = 0
    reached: float = math.nan
    """How far the continuous closed loop was integrated [s] (`Points.reached`) and the run's stop time: no
    interval after `reached` (the figure shades them)."""
    stop_time: float = math.nan
    stopped: float = math.nan
    """Where the composition stopped because a running excess reached `growth`'s `stop_over` [s] (nan: the whole
    run): `growth` is then at least stop_over, and nothing after it was composed."""
    seconds: float = 0.0

    def first_time(self, threshold: float) -> float:
        return self.first_over.get(threshold, math.nan)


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


def _least_damped(ls: NDArray, lc: NDArray, judged: NDArray, t_end: NDArray, dts: NDArray,
                  window: float = DAMPING_WINDOW, damped_min: float = DAMPED_MIN) -> tuple[float, float, float, float]:
    """(rate, window start, window end, continuous rate) of `Growth.damping`: over every window of judged intervals
    ending at an interval and covering at least `window` seconds of them, the mean rates sum(ls) / sum(dt) and
    sum(lc) / sum(dt) of each direction (ls, lc: (K, P) logs per interval); the largest sampled mean among the
    directions whose continuous mean is -`damped_min` or below. (-inf, nan, nan, nan) if none."""
    ok = judged & np.isfinite(ls).all(axis=1)
    if not ok.any():
        return -math.inf, math.nan, math.nan, math.nan
    zero = np.zeros((1, ls.shape[1]))
    cls = np.concatenate([zero, np.cumsum(np.where(ok[:, None], ls, 0.0), axis=0)])
    clc = np.concatenate([zero, np.cumsum(np.where(ok[:, None], lc, 0.0), axis=0)])
    ct = np.concatenate([[0.0], np.cumsum(np.where(ok, dts, 0.0))])
    # the window ending at interval j starts at the last interval a with ct[j+1] - ct[a] >= window
    ends = np.arange(1, ls.shape[0] + 1)
    starts = np.searchsorted(ct, ct[ends] - window * (1.0 - 1e-9), side="right") - 1   # 40 x 0.05 s is 2 s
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


def _growth(pts: Points, rates: Mapping[str, float], scheme: str = "gauss_seidel",
            thresholds: Sequence[float] = (), stop_over: float | None = None) -> Growth:
    """`growth`, BLAS threads as they are."""
    started = time.perf_counter()
    insts = pts.insts
    names = [i.name for i in insts]
    if not pts.t.size:                     # no interval to judge
        return Growth({i.name: float(rates.get(i.name, 1.0 / s.step)) for i, s in zip(insts, pts.system.instances)},
                      scheme, 0.0, math.nan, math.nan, 0, {th: math.nan for th in thresholds},
                      t=pts.t, dt=np.zeros(0), excess=np.zeros(0), sampled_rate=np.zeros(0), continuous_rate=np.zeros(0),
                      judged=np.zeros(0, bool))
    steps = [1.0 / float(rates[i.name]) if i.name in rates else
             next(s.step for s in pts.system.instances if s.name == i.name) for i in insts]
    grid = event_steps(steps, names)
    h, ticks = grid.h, grid.counts
    pairs = pts.pairs
    schedule = build_schedule(names, ticks, [i.feedthrough for i in insts], pairs, scheme)
    # layout: states, connected inputs, table of connected source outputs
    xs, us, k = {}, {}, 0
    for i in insts:
        xs[i.name] = slice(k, k + i.nx)
        k += i.nx
    nx_total = k
    for i in insts:
        us[i.name] = slice(k, k + len(i.inputs))
        k += len(i.inputs)
    sources = sorted({s for s, _ in pairs}, key=lambda s: (names.index(s.split(".")[0]), s))
    tpos = {s: k + n for n, s in enumerate(sources)}
    N = k + len(sources)
    src_of = {t: s for s, t in pairs}
    rows_out = {i.name: [tpos[f"{i.name}.{i.output_names[j]}"] for j in i.outputs] for i in insts}
    set_src = {i.name: [tpos[src_of[f"{i.name}.{i.input_names[j]}"]] for j in i.inputs] for i in insts}
    # per instance: continuous (C, D), discretized (Ad, Bd) stacked over points
    mats = {}
    for i, nt in zip(insts, ticks):
        mats[i.name] = pts.discrete(i, nt * h)
    K = pts.t.size
    K_end = np.rint((pts.t - pts.system.start_time) / h).astype(np.int64)
    K_start = np.concatenate([[int(round((pts.t0 - pts.system.start_time) / h))], K_end[:-1]])
    P = pts.directions
    ops_of: dict[int, tuple] = {}

    def compose(plan, sl: slice, M: NDArray) -> NDArray:
        """The operations of `plan` applied to M, stacked over the intervals `sl` (M: (len, N, N))."""
        for op in plan:
            inst = insts[op.instance]
            Ad, Bd, C, D = mats[inst.name]
            x, u = xs[inst.name], us[inst.name]
            if isinstance(op, Read):
                M[:, rows_out[inst.name]] = C[sl] @ M[:, x] + D[sl] @ M[:, u]
            elif isinstance(op, Set):
                M[:, u] = M[:, set_src[inst.name]]
            elif inst.nx:
                M[:, x] = Ad[sl] @ M[:, x] + Bd[sl] @ M[:, u]
        return M

    def pattern_map(code: int, sl: slice) -> NDArray:
        plan = ops_of.get(code)
        if plan is None:
            plan = ops_of[code] = schedule.tick(runs.due(code, len(insts))).ops
        return compose(plan, sl, np.broadcast_to(np.eye(N), (sl.stop - sl.start, N, N)).copy())
    # the perturbations start in the states, with the table and the inputs as the master initializes them
    # (otherwise the first read of a table entry that a gain makes large counts as growth)
    init = schedule.initial + schedule.tick((True,) * len(insts)).sample
    M0 = compose(init, slice(0, 1), np.eye(N)[None].copy())[0]
    G0 = np.random.default_rng(0).standard_normal((nx_total, P)) if nx_total > P else np.eye(max(nx_total, 1))[:, :P]
    Q, _ = np.linalg.qr(M0[:, :nx_total] @ G0[:nx_total])
    ls = np.zeros((K, P))
    runs = event_runs(K_start, K_end, ticks)
    n_events = runs.events
    lc, judged = pts.continuous()           # the continuous loop over the same intervals
    floor = np.maximum(lc, 0.0)
    cur = np.zeros(P)                       # the running excess of each direction, decay counted (`_kadane`)
    stopped = math.nan
    intervals = ((j, seq) for j0, j1 in iter_chunks(K)
                 for j, seq in enumerate(interval_maps(runs, j0, j1, N, P, pattern_map, STRETCH_MAX), start=j0))
    for j, seq in intervals:
        pushed = _push(Q, seq)
        if pushed is None:                 # over 700 e-folds within a few events: unbounded
            ls[j] = math.inf
        else:
            Z, logs = pushed
            Q, d = _qr(Z)
            ls[j] = logs + np.log(np.maximum(d, 1e-300))
        if stop_over is not None and judged[j]:
            cur = np.maximum(cur, 0.0) + (ls[j] - floor[j])
            if not cur.max() < stop_over:  # decided: the rest of the run is not composed
                stopped = float(pts.t[j])
                break
    if math.isfinite(stopped):
        judged = judged & (pts.t <= stopped)   # the intervals after the stop count for nothing
    dts = pts.dts
    t_end = pts.t
    t_start = np.concatenate([[pts.t0], t_end[:-1]])
    excess = ls - np.maximum(lc, 0.0)       # direction by direction, rank for rank
    excess[~judged] = 0.0                   # the continuous loop itself unstable there: not judged
    best = Growth(dict(zip(names, (1.0 / s for s in steps))), scheme, 0.0, math.nan, math.nan, 0,
                  {th: math.nan for th in thresholds})
    for kdir in range(P):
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
    best.sampled_rate = ls[:, k] / dts
    best.continuous_rate = lc[:, k] / dts
    best.judged = judged
    best.damping, best.damping_from, best.damping_to, best.damping_continuous = _least_damped(
        ls, lc, judged, t_end, dts)
    best.events = int(n_events)
    best.reached, best.stop_time = pts.reached, float(pts.system.stop_time)
    best.stopped = stopped
    best.seconds = time.perf_counter() - started
    return best


def _one_thread():
    """BLAS on one thread: the check multiplies thousands of small matrices, where OpenBLAS's threads only
    contend (a verdict of paper-regulation-1 at the motor level took 25 s with them on a loaded 2-core
    machine, 1.6 s on one)."""
    from threadpoolctl import threadpool_limits
    return threadpool_limits(limits=1, user_api="blas")


def points(system, info, cache_dir: Path | None = None, after: float | None = None, limited=None) -> Points:
    """The `Points` of a resolved run (read from `cache_dir` when there, else computed and kept there);
    `after`: only the intervals after this time (`point_times`); `limited`: (signals, limit) of the level's limited
    actuation (`chatter.actuation`), whose share of its limit `Points.stop_share` gives where the integration stops."""
    with _one_thread():
        return _points(system, info, cache_dir, after, limited)


def growth(pts: Points, rates: Mapping[str, float], scheme: str = "gauss_seidel",
           thresholds: Sequence[float] = (), stop_over: float | None = None) -> Growth:
    """The excess growth of the sampled loop at `rates` [Hz by instance; the others keep their step]
    with `scheme`, along the points (module docstring). `thresholds`: e-folds whose first passing
    time to report. `stop_over` [e-folds]: stop composing once a running excess reaches it (`Growth.stopped`; the
    slowest-rate search needs only to know that a candidate fails); None: the whole run."""
    with _one_thread():
        return _growth(pts, rates, scheme, thresholds, stop_over)
