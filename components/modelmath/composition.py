"""The stacked continuous closed loop of a system's instances, from `modelmath.blocks` alone.

`Composition` is the one composition of the model math: each instance's `modelmath.blocks.block` (its
state, rhs and outputs, the functions its FMU wrapper calls too), connected as the system's connections say,
with every controller continuous (the motor law with the inductance L_a of (145), not its ZOH gain). The
bench's monolithic run integrates it (`orchestration.bench.monolithic`), the rate check takes its trajectory
and linearizations from it (`orchestration.check.trajectory`), `ssmr-cosim analyze` its operating points.

Algebraic evaluation per right-hand side: the instances whose connected outputs depend on no input (plant,
drive, reference) first, then those with direct feedthrough (kinematic, dynamic, motor controllers) in
topological order of their connections. numpy only: no FMU, no python-control.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from . import blocks
from .interfaces import INTERFACES

__all__ = ["Composition", "compose"]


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


def _part(name: str, model: str, parameters: Mapping[str, Any], t0: float, consumed: set[str], limits: bool = True,
          blk: blocks.Block | None = None):
    """(_Part, initial state) of one instance from its model's modelmath functions (or the block `blk`)."""
    iface = INTERFACES[model]
    values = {**iface.parameter_starts, **parameters}
    if blk is None:
        blk = blocks.block(model, iface.params(values), limits=limits, t0=t0)
    x0 = blk.initial(values, t0)
    feedthrough = any(iface.depends.get(o) for o in iface.output_names if f"{name}.{o}" in consumed)
    return _Part(name, model, len(x0), blk.rhs, blk.outputs, iface.input_names, iface.output_names, feedthrough), \
        [float(v) for v in x0], {**iface.input_starts, **{v.name: v.start for v in iface.of("output")}}


class Composition:
    """The stacked ODE of a system's instances: ``rhs(t, x)`` and ``signals(t, x)``.

    Parameters
    ----------
    system : orchestration.engine.system.System
        Instances (their FMU file names give the models), parameters and connections.
    models : mapping, optional
        instance -> model, where the FMU's file name is not the model (`build_system`'s info).
    limits : bool
        The wrappers' limits (`modelmath.blocks.block`).
    blocks : mapping, optional
        instance -> the `modelmath.blocks.Block` to use in place of its model's (with the model's interface).
    """

    def __init__(self, system, models: Mapping[str, str] | None = None, limits: bool = True,
                 blocks: Mapping[str, Any] | None = None) -> None:
        t0 = system.start_time
        consumed = {c.source for c in system.connections}
        parts, x0, starts = [], [], {}
        for inst in system.instances:
            model = (models or {}).get(inst.name) or Path(inst.fmu).stem
            part, xi, input_starts = _part(inst.name, model, inst.parameters, t0, consumed, limits,
                                           (blocks or {}).get(inst.name))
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
        # the table as a list: each part's outputs one slice, in evaluation order, then the other keys (the inputs'
        # starts); an evaluation reads its inputs (each one's source, or the input itself when unconnected) by
        # index and writes its outputs as one slice
        in_keys = [tuple(s if s is not None else f"{p.name}.{i}" for s, i in zip(sources, p.inputs))
                   for p, sources in zip(order, self.sources)]
        out_keys = [tuple(f"{p.name}.{o}" for o in p.output_names) for p in order]
        keys = [k for ks in out_keys for k in ks]
        outputs = set(keys)
        keys += [k for k in starts if k not in outputs]
        self._keys = keys
        position = {k: i for i, k in enumerate(keys)}
        missing = [k for ks in in_keys for k in ks if k not in position]
        if missing:
            raise ValueError(f"no start value for {', '.join(missing)}")
        self._base = [float(starts[k]) if k in starts else math.nan for k in keys]
        self._in_idx = [tuple(position[k] for k in ks) for ks in in_keys]
        spans, k = [], 0
        for ks in out_keys:
            spans.append((k, k + len(ks)))
            k += len(ks)
        self._out_spans = spans

    def signals(self, t: float, x) -> dict[str, float]:
        """Every output of every instance at (t, x), ``{"instance.output": value}``."""
        vals = self._base.copy()
        xs = list(x)
        self._evaluate(t, xs, vals)
        self._evaluate(t, xs, vals)     # again: the first instances' unconsumed outputs see every input now
        return dict(zip(self._keys, vals))

    def ports(self, t: float, x) -> dict[str, tuple[tuple[float, ...], tuple[float, ...]]]:
        """By instance: (its inputs, its outputs) at (t, x), in its interface's order."""
        vals = self._base.copy()
        xs = list(x)
        self._evaluate(t, xs, vals)
        inputs = self._evaluate(t, xs, vals)
        return {p.name: (tuple(u), tuple(vals[o0:o1])) for p, u, (o0, o1) in zip(self.parts, inputs, self._out_spans)}

    def _evaluate(self, t: float, x: list[float], vals: list[float]) -> list[tuple[Any, ...]]:
        """Every instance's outputs into the table `vals`, in evaluation order; returns each one's inputs. `x` a list
        of Python floats (the compiled model math reads a list's items directly, a numpy array's generically)."""
        inputs = []
        for part, (a, b), in_idx, (o0, o1) in zip(self.parts, self.slices, self._in_idx, self._out_spans):
            u = tuple([vals[k] for k in in_idx])
            y = part.outputs(t, x[a:b], u)[:o1 - o0]      # the outputs (the model's extras after them dropped)
            if len(y) != o1 - o0:
                raise ValueError(f"{part.name}: {len(y)} outputs, {o1 - o0} expected")
            vals[o0:o1] = y
            inputs.append(u)
        return inputs

    def rhs(self, t: float, x) -> list[float]:
        """dx/dt of the stacked state (instances in system order)."""
        vals = self._base.copy()
        xs = x.tolist() if isinstance(x, np.ndarray) else list(x)
        # the no-feedthrough instances' consumed outputs depend on their state only; their own
        # unconsumed outputs (e.g. the drive's applied voltage) may see the start inputs here
        inputs = self._evaluate(t, xs, vals)
        dx = [0.0] * len(xs)
        for part, (a, b), in_idx, u in zip(self.parts, self.slices, self._in_idx, inputs):
            if part.rhs is None:
                continue
            if not part.feedthrough:   # inputs from the table as it stands now (every output computed)
                u = tuple([vals[k] for k in in_idx])
            dx[a:b] = part.rhs(t, xs[a:b], u)
        return dx

    def initial_state(self) -> np.ndarray:
        """x0, with each motor controller's derivative filter starting at its tau_d input (tau_d_dot = 0)."""
        x = self.x0.copy()
        vals = self._base.copy()
        for _ in range(2):
            inputs = self._evaluate(self.t0, x.tolist(), vals)
            for part, (a, b), u in zip(self.parts, self.slices, inputs):
                if part.model == "MotorController":
                    x[a:b] = u[0:2]
        return x




def compose(system, models: Mapping[str, str] | None = None, limits: bool = True) -> Composition:
    """The `Composition` of a system (see the module docstring)."""
    return Composition(system, models, limits)
