"""The rate-independent part of the check: the continuous closed loop (`modelmath.composition.Composition`)
integrated with scipy's BDF, and every instance linearized (`linearization.linearize_block`) at points along it
(`point_times`); the MotorController also per verdict at the ZOH gain of its step.
"""
from __future__ import annotations

import math
import time
from typing import Mapping

import numpy as np
from numpy.typing import NDArray

from . import rules
from .linearization import Linear, Part, closed_loop, linearize_block, parts_of

__all__ = ["CENTRAL", "Points", "point_times", "compute_points"]

CENTRAL = frozenset({"Plant", "KinematicPlant", "Drive"})
"""Models linearized by central differences (the friction's smooth sign and the current limit's layer are steep);
the controllers and the reference by forward differences."""


class Points:
    """The trajectory's points and the instances linearized there (`compute_points` builds it)."""

    def __init__(self, case, t: NDArray, parts: list[Part], lin: dict[str, Linear], motor: dict[str, dict],
                 t0: float, reached: float | None = None, stop_share: float = math.nan, seconds: float = 0.0,
                 cached: bool = False):
        self.case = case
        self.t = t
        self.t0 = float(t0)
        """Where the first interval starts [s] (the first point stands for [t0, t[0]])."""
        self.reached = float(case.system.stop_time) if reached is None else float(reached)
        """How far the continuous closed loop was integrated [s]: the stop time, or where it crawled
        (``points.max_evaluations``); no point after it."""
        self.stop_share = float(stop_share)
        """Where the integration stopped before the stop time: the limited actuation's largest |value| over its
        limit (1 at the limit); nan if it reached the stop time or has no limit."""
        self.parts = parts
        self.lin = lin
        """By instance: `Linear` over the points (continuous laws, L_a for the motor)."""
        self.pairs = [(c.source, c.target) for c in case.system.connections]
        self.motor = motor
        """By MotorController: {"x": states, "u": inputs} at the points (relinearized per gain)."""
        self.seconds = seconds
        self.cached = cached
        self._discrete: dict = {}
        self._motor_lin: dict = {}
        self.memo: dict = {}
        """What the growth keeps of these points across rates (the continuous loop's exponents)."""

    @property
    def dts(self) -> NDArray:
        return np.diff(np.concatenate([[self.t0], self.t]))

    @property
    def n_states(self) -> int:
        return sum(p.nx for p in self.parts)

    @property
    def directions(self) -> int:
        """The perturbation directions pushed along the run: ``growth.directions``, at most the states."""
        return min(int(rules.get("growth.directions")), max(1, self.n_states))

    def discrete(self, part: Part, step: float):
        """(Ad, Bd, C, D) of `part` stacked over the points, zero-order hold over its `step` [s] (the
        MotorController with the wrapper's gain for that step), kept by instance and step."""
        key = (part.name, step)
        if key not in self._discrete:
            lin = self.lin[part.name]
            if part.model == "MotorController":
                from modelmath import blocks
                lin = self.motor_lin(part.name, blocks.motor_gain_L(self.case.record(part.name), step))
            self._discrete[key] = lin.zoh(step)
        return self._discrete[key]

    def motor_lin(self, name: str, gain: float) -> Linear:
        """The MotorController `name` linearized at every point with the inductance gain `gain`."""
        key = (name, round(gain, 15))
        if key not in self._motor_lin:
            from modelmath import blocks
            part = next(p for p in self.parts if p.name == name)
            blk = blocks.block(part.model, self.case.record(name), gain_L=gain)
            self._motor_lin[key] = Linear.stack([
                linearize_block(blk.rhs, blk.outputs, float(tk), xk, uk, part.inputs, part.outputs, False)
                for tk, xk, uk in zip(self.t, self.motor[name]["x"], self.motor[name]["u"])])
        return self._motor_lin[key]

    def continuous_jacobians(self) -> NDArray:
        """The continuous closed loop's Jacobian at every point, (K, n, n), states in instance order."""
        if "acl" not in self.memo:
            self.memo["acl"] = closed_loop(self.parts, self.pairs, self.lin)
        return self.memo["acl"]

    def arrays(self) -> dict[str, NDArray]:
        """The points as named arrays (`from_arrays` reads them back)."""
        out = {"t": self.t, "reached": np.array(self.reached), "stop_share": np.array(self.stop_share)}
        for name, lin in self.lin.items():
            out.update({f"{name}:{m}": a for m, a in zip("ABCD", lin)})
        for name, v in self.motor.items():
            out.update({f"{name}:x": v["x"], f"{name}:u": v["u"]})
        return out

    @classmethod
    def from_arrays(cls, case, data: Mapping[str, NDArray], t0: float) -> "Points":
        """The `Points` of `case` from `arrays`' output (KeyError if one is missing)."""
        parts = parts_of(case)
        lin = {p.name: Linear(*(data[f"{p.name}:{m}"] for m in "ABCD")) for p in parts}
        motor = {p.name: {"x": data[f"{p.name}:x"], "u": data[f"{p.name}:u"]}
                 for p in parts if p.model == "MotorController"}
        return cls(case, data["t"], parts, lin, motor, t0, float(data["reached"]), float(data["stop_share"]),
                   cached=True)


def point_times(start: float, stop: float, after: float | None = None) -> tuple[float, NDArray]:
    """(t0, times): the points every ``points.dt_start`` up to ``points.start_window`` after the start, every
    ``points.dt_late`` after it, the stop time last; with `after` (the levels whose start is co-simulated) only
    those after it, the first interval starting there (none if the run ends before)."""
    window, dt_start, dt_late = (rules.get(k) for k in ("points.start_window", "points.dt_start", "points.dt_late"))
    tol = rules.get("time.tol")
    span = stop - start
    a = dt_start * np.arange(1, int(math.floor(min(span, window) / dt_start + tol)) + 1)
    b = window + dt_late * np.arange(1, int(math.floor((span - window) / dt_late + tol)) + 1) \
        if span > window else np.zeros(0)
    t = np.concatenate([a, b])
    if not t.size or span - t[-1] > tol:
        t = np.append(t, span)
    if after is not None:
        t = t[t > after - start + tol]
        return start + min(after - start, span), start + t
    return start, start + t


def _integrate(comp, t0: float, t1: float):
    """(dense output, time reached) of the composition's trajectory by scipy's BDF, stopped after
    ``points.max_evaluations`` right-hand sides."""
    from scipy.integrate import BDF, OdeSolution
    limit = rules.get("points.max_evaluations")
    solver = BDF(comp.rhs, t0, comp.initial_state(), t1, rtol=rules.get("points.rtol"), atol=rules.get("points.atol"))
    ts, interpolants = [t0], []
    while solver.status == "running" and solver.nfev < limit:
        message = solver.step()
        if solver.status == "failed":
            raise RuntimeError(f"the continuous closed loop could not be integrated: {message}")
        ts.append(solver.t)
        interpolants.append(solver.dense_output())
    if not interpolants:
        raise RuntimeError("the continuous closed loop could not be integrated: no step taken")
    sol = OdeSolution(ts, interpolants)
    return (lambda t: sol(t)), float(solver.t)


def _share(comp, dense, t: float, limited) -> float:
    """max |signal| / limit of the limited actuation `limited` at `t` on the trajectory (nan without a limit)."""
    if limited is None:
        return math.nan
    table = comp.signals(float(t), np.asarray(dense(t), float).reshape(-1))
    return max(abs(float(table[c])) for c in limited.signals) / float(limited.limit)


def _empty(case, parts, t0: float, reached: float | None, started: float, stop_share: float = math.nan) -> Points:
    """`Points` without a point (no interval to judge)."""
    lin = {p.name: Linear(np.zeros((0, p.nx, p.nx)), np.zeros((0, p.nx, len(p.inputs))),
                          np.zeros((0, len(p.outputs), p.nx)), np.zeros((0, len(p.outputs), len(p.inputs))))
           for p in parts}
    motor = {p.name: {"x": np.zeros((0, p.nx)), "u": np.zeros((0, len(p.input_names)))}
             for p in parts if p.model == "MotorController"}
    return Points(case, np.zeros(0), parts, lin, motor, t0, reached, stop_share, time.perf_counter() - started)


def compute_points(case, after: float | None) -> Points:
    """The `Points` of `case`: only the intervals after `after` [s] when given (`point_times`)."""
    from modelmath.composition import Composition
    started = time.perf_counter()
    t0, times = point_times(float(case.system.start_time), float(case.system.stop_time), after)
    parts = parts_of(case)
    if not times.size:                    # nothing after `after`: no interval to judge
        return _empty(case, parts, t0, None, started)
    comp = Composition(case.system, case.models)
    dense, reached = _integrate(comp, float(case.system.start_time), float(times[-1]))
    stop_share = math.nan
    if reached < times[-1]:      # the points the trajectory reached; the rest is not judged (`Points.reached`)
        stop_share = _share(comp, dense, reached, case.actuation)
        times = times[times <= reached + rules.get("time.tol")]
        if not times.size:
            return _empty(case, parts, t0, reached, started, stop_share)
    states = dense(times)
    order = {p.name: k for k, p in enumerate(comp.parts)}
    mats: dict[str, list] = {p.name: [] for p in parts}
    motor = {p.name: {"x": [], "u": []} for p in parts if p.model == "MotorController"}
    for k, tk in enumerate(times):
        x = states[:, k]
        table = comp.signals(float(tk), x)
        for part in parts:
            cp = comp.parts[order[part.name]]
            a, b = comp.slices[order[part.name]]
            u = [table[s] if s is not None else comp.starts[f"{part.name}.{n}"]
                 for s, n in zip(comp.sources[order[part.name]], cp.inputs)]
            mats[part.name].append(linearize_block(cp.rhs, cp.outputs, float(tk), x[a:b], u,
                                                   part.inputs, part.outputs, part.model in CENTRAL))
            if part.name in motor:
                motor[part.name]["x"].append(np.asarray(x[a:b], float))
                motor[part.name]["u"].append(np.asarray(u, float))
    lin = {n: Linear.stack(ms) for n, ms in mats.items()}
    motor = {n: {"x": np.stack(v["x"]), "u": np.stack(v["u"])} for n, v in motor.items()}
    return Points(case, times, parts, lin, motor, t0, reached, stop_share, time.perf_counter() - started)
