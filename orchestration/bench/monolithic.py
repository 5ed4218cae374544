"""One monolithic ODE of a level's equations, built from modelmath and solved by scipy (the bench's yardstick).

`monolithic_run` composes the instances of a resolved system from `modelmath.blocks` (each component's
``*_rhs`` and ``*_outputs``, the functions its FMU wrapper and the analysis call too), with every controller
continuous (the motor law with the inductance L_a of (145), not its ZOH gain), connects them as the system's
connections say, and integrates the stacked state with `scipy.integrate.solve_ivp` (Radau by default). It is
the bench's reference for the cost of simulating the same equations without co-simulation, and for how far
the co-simulation's late errors are from the continuous closed loop's.

Algebraic evaluation per right-hand side: the instances whose connected outputs depend on no input (plant,
drive, reference) first, then those with direct feedthrough (kinematic, dynamic, motor controllers) in
topological order of their connections. Like the analysis, this layer reads the model math (numpy only, no
FMU); the co-simulation never does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd

__all__ = ["Composition", "compose", "monolithic_run", "MonolithicResult"]


@dataclass(frozen=True)
class _Part:
    """One instance in the composition."""

    name: str
    model: str
    n_states: int
    rhs: Callable | None
    outputs: Callable
    inputs: tuple[str, ...]
    output_names: tuple[str, ...]
    feedthrough: bool


def _part(name: str, model: str, parameters: Mapping[str, Any], t0: float, consumed: set[str]):
    """(_Part, initial state) of one instance from its model's modelmath functions."""
    from modelmath import blocks
    from modelmath.interfaces import INTERFACES

    iface = INTERFACES[model]
    values = {**iface.parameter_starts, **parameters}
    p = iface.params(values)
    if model == "Plant":
        rhs = lambda t, x, u: blocks.plant_rhs(t, x, u, p)            # noqa: E731
        out = lambda t, x, u: blocks.plant_outputs(t, x, u, p)        # noqa: E731
    elif model == "KinematicPlant":
        rhs = lambda t, x, u: blocks.kinematic_plant_rhs(t, x, u, p)  # noqa: E731
        out = lambda t, x, u: blocks.kinematic_plant_outputs(t, x, u, p)  # noqa: E731
    elif model == "Drive":
        rhs = lambda t, x, u: blocks.drive_rhs(t, x, u, p)            # noqa: E731
        out = lambda t, x, u: blocks.drive_outputs(t, x, u, p)        # noqa: E731
    elif model == "Reference":
        rhs = lambda t, x, u: blocks.reference_rhs(t, x, u, p)        # noqa: E731
        out = lambda t, x, u: blocks.reference_outputs(t, x, u, p)    # noqa: E731
    elif model == "KinematicController":      # the wrapper counts time from the experiment's start
        rhs = lambda t, x, u: blocks.kinematic_rhs(t - t0, x, u, p)   # noqa: E731
        out = lambda t, x, u: blocks.kinematic_outputs(t - t0, x, u, p)  # noqa: E731
    elif model == "DynamicController":
        rhs = None
        out = lambda t, x, u: blocks.dynamic_outputs(t, x, u, p)      # noqa: E731
    elif model == "MotorController":              # x0 set to tau_d at t0 by `Composition.initial_state`
        gain = blocks.motor_gain_L(p, 0.0, continuous=True)
        rhs = lambda t, x, u: blocks.motor_rhs(t, x, u, p)            # noqa: E731
        out = lambda t, x, u: blocks.motor_outputs(t, x, u, p, gain)  # noqa: E731
    else:
        raise ValueError(f"instance {name!r}: no modelmath composition for model {model!r}")
    x0 = blocks.initial_state(model, values, p, t0)
    feedthrough = any(iface.depends.get(o) for o in iface.output_names if f"{name}.{o}" in consumed)
    return _Part(name, model, len(x0), rhs, out, iface.input_names, iface.output_names, feedthrough), \
        [float(v) for v in x0], {**iface.input_starts, **{v.name: v.start for v in iface.of("output")}}


class Composition:
    """The stacked ODE of a system's instances: ``rhs(t, x)`` and ``signals(t, x)``.

    Parameters
    ----------
    system : orchestration.system.System
        Instances (their FMU file names give the models), parameters and connections.
    """

    def __init__(self, system) -> None:
        t0 = system.start_time
        consumed = {c.source for c in system.connections}
        parts, x0, starts = [], [], {}
        for inst in system.instances:
            part, xi, input_starts = _part(inst.name, Path(inst.fmu).stem, inst.parameters, t0, consumed)
            parts.append(part)
            x0.extend(xi)
            starts.update({f"{inst.name}.{k}": float(inst.parameters.get(k, v)) for k, v in input_starts.items()})
        # outputs start at their declared start values (read before computed only by unconsumed outputs)
        source_of = {c.target: c.source for c in system.connections}
        order = [p for p in parts if not p.feedthrough]
        pending = [p for p in parts if p.feedthrough]
        while pending:                            # topological order of the feedthrough instances
            ready = [p for p in pending if not any(
                source_of.get(f"{p.name}.{i}", "").split(".")[0] in {q.name for q in pending if q is not p}
                for i in p.inputs)]
            if not ready:
                raise ValueError(f"algebraic loop among {', '.join(p.name for p in pending)}")
            order += ready
            pending = [p for p in pending if p not in ready]
        self.parts = order
        offsets, k = {}, 0
        for p in parts:
            offsets[p.name] = (k, k + p.n_states)
            k += p.n_states
        self.slices = [offsets[p.name] for p in order]
        self.sources = [tuple(source_of.get(f"{p.name}.{i}") for i in p.inputs) for p in order]
        self.starts = starts
        self.t0 = t0
        self.x0 = np.array(x0, dtype=float)

    def signals(self, t: float, x) -> dict[str, float]:
        """Every output of every instance at (t, x), ``{"instance.output": value}``."""
        table = dict(self.starts)
        self._evaluate(t, x, table)
        self._evaluate(t, x, table)     # again: the first instances' unconsumed outputs see every input now
        return table

    def _evaluate(self, t: float, x, table: dict[str, float]) -> list[tuple[Any, ...]]:
        inputs = []
        for part, (a, b), sources in zip(self.parts, self.slices, self.sources):
            u = tuple(table[s] if s is not None else table[f"{part.name}.{i}"]
                      for s, i in zip(sources, part.inputs))
            y = part.outputs(t, x[a:b], u)
            for name, value in zip(part.output_names, y):
                table[f"{part.name}.{name}"] = value
            inputs.append(u)
        return inputs

    def rhs(self, t: float, x) -> list[float]:
        """dx/dt of the stacked state (instances in system order)."""
        table = dict(self.starts)
        # the no-feedthrough instances' consumed outputs depend on their state only; their own
        # unconsumed outputs (e.g. the drive's applied voltage) may see the start inputs here
        inputs = self._evaluate(t, x, table)
        dx = [0.0] * len(x)
        for part, (a, b), sources, u in zip(self.parts, self.slices, self.sources, inputs):
            if part.rhs is None:
                continue
            if not part.feedthrough:   # inputs from the table as it stands now (every output computed)
                u = tuple(table[s] if s is not None else table[f"{part.name}.{i}"]
                          for s, i in zip(sources, part.inputs))
            dx[a:b] = part.rhs(t, x[a:b], u)
        return dx

    def initial_state(self) -> np.ndarray:
        """x0, with each motor controller's derivative filter starting at its tau_d input (tau_d_dot = 0)."""
        x = self.x0.copy()
        table = dict(self.starts)
        for _ in range(2):
            inputs = self._evaluate(self.t0, x, table)
            for part, (a, b), u in zip(self.parts, self.slices, inputs):
                if part.model == "MotorController":
                    x[a:b] = u[0:2]
        return x


def compose(system) -> Composition:
    """The `Composition` of a system (see the module docstring)."""
    return Composition(system)


@dataclass(frozen=True)
class MonolithicResult:
    """`monolithic_run`'s outcome: the recorded signals, the solver's wall time and its statistics."""

    frame: pd.DataFrame
    wall_seconds: float
    nfev: int
    njev: int
    success: bool
    message: str


def monolithic_run(system, *, method: str = "Radau", rtol: float = 1e-8, atol: float = 1e-8,
                   output_interval: float = 0.01) -> MonolithicResult:
    """Integrate the system's `Composition` from its start to its stop time with `solve_ivp`.

    Parameters
    ----------
    system : orchestration.system.System
        The resolved system (its instances' models, parameters and connections).
    method, rtol, atol : str, float, float
        `solve_ivp`'s method and tolerances.
    output_interval : float
        Spacing of the recorded rows [s] (dense output, evaluated after the timing).

    Returns
    -------
    MonolithicResult
        ``frame`` (``time`` then ``instance.output``), ``wall_seconds`` of composition plus integration.
    """
    from scipy.integrate import solve_ivp

    started = time.perf_counter()
    comp = compose(system)
    x0 = comp.initial_state()
    sol = solve_ivp(comp.rhs, (system.start_time, system.stop_time), x0, method=method, rtol=rtol, atol=atol,
                    dense_output=True)
    wall = time.perf_counter() - started
    n = int(round((system.stop_time - system.start_time) / output_interval))
    times = system.start_time + output_interval * np.arange(n + 1)
    rows = [comp.signals(t, sol.sol(t)) for t in times] if sol.success else []
    frame = pd.DataFrame(rows)
    frame.insert(0, "time", times[:len(rows)])
    return MonolithicResult(frame, wall, int(sol.nfev), int(sol.njev), bool(sol.success), str(sol.message))
