"""What the rate check judges: a `Case`, the resolved run typed (system, models, paper bounds, limits)."""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, NamedTuple

__all__ = ["Actuation", "Case", "record", "rates_text"]

_LIMITED = (("MotorController", ("u_L", "u_R"), "u_max"), ("DynamicController", ("tau_L", "tau_R"), "tau_max"))
"""The limited actuation of a level, by the model computing it: its outputs and the parameter of their limit."""


class Actuation(NamedTuple):
    """The limited actuation of a level: its signals (``"instance.output"``) and their limit."""

    signals: tuple[str, ...]
    limit: float

    @property
    def instance(self) -> str:
        return self.signals[0].split(".", 1)[0]


@dataclass(frozen=True)
class Case:
    """One run as the check sees it: the `orchestration.engine.system.System`, `models` (instance -> FMU model
    identifier), `paper` (the scenario's paper bounds; empty for a system file), and the scenario `name` and
    modelling `level` for messages."""

    system: Any
    models: Mapping[str, str]
    paper: Mapping[str, Any] = field(default_factory=dict)
    name: str = ""
    level: str = ""

    @classmethod
    def from_run(cls, resolved) -> "Case":
        """The case of an `orchestration.runspec.ResolvedRun`."""
        return cls.of(resolved.system, resolved.info.get("models"), resolved.paper, resolved.name, resolved.level)

    @classmethod
    def of(cls, system, models: Mapping[str, str] | None = None, paper: Mapping[str, Any] | None = None,
           name: str = "", level: str = "") -> "Case":
        """The case of a system; an instance missing from `models` is the model of its FMU's file name."""
        models = dict(models or {})
        table = {i.name: str(models.get(i.name) or Path(i.fmu).stem) for i in system.instances}
        return cls(system, MappingProxyType(table), MappingProxyType(dict(paper or {})), name, level)

    @property
    def instances(self) -> tuple[str, ...]:
        return tuple(i.name for i in self.system.instances)

    @property
    def scheme(self) -> str:
        return self.system.scheme

    @property
    def rates(self) -> dict[str, float]:
        """Communication rates [Hz] by instance."""
        return {i.name: 1.0 / i.step for i in self.system.instances}

    def record(self, name: str):
        """The parameter record of instance `name` (`record`)."""
        inst = next(i for i in self.system.instances if i.name == name)
        return record(self.models[name], inst.parameters)

    @property
    def actuation(self) -> Actuation | None:
        """The level's limited actuation (MotorController u_L, u_R against u_max, or DynamicController tau_L,
        tau_R against tau_max); None at the kinematic level, which has no limit."""
        from modelmath.interfaces import INTERFACES
        for model, outputs, limit in _LIMITED:
            inst = next((i for i in self.system.instances if self.models[i.name] == model), None)
            if inst is not None:
                params = {**INTERFACES[model].parameter_starts, **dict(inst.parameters)}
                return Actuation(tuple(f"{inst.name}.{o}" for o in outputs), float(params[limit]))
        return None

    def resolve_rates(self, rates: Mapping[str, float] | None) -> dict[str, float]:
        """The case's rates with `rates` [Hz by instance] applied. Raises ValueError if `rates` names an instance the
        system does not have, or a rate is not a finite number > 0."""
        full = self.rates
        for k, v in (rates or {}).items():
            if k not in full:
                raise ValueError(f"rate of {k!r}: no such instance (instances: {', '.join(full)})")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)) or float(v) <= 0:
                raise ValueError(f"rate of {k!r}: {v!r} is not a rate; give a finite number of Hz > 0")
            full[k] = float(v)
        return full

    def at(self, rates: Mapping[str, float], span: float | None = None) -> "Case":
        """The case with instance rates replaced (a MotorController's step_hint follows its rate when it was the
        default 1/rate). `span` [s]: the copy stops after it, shortened to a whole number of the new base tick
        when it is not one; None keeps the stop time, which must then be commensurate with the rates."""
        from orchestration.engine.errors import ConfigError
        from orchestration.engine.ticks import base_tick, tick_count
        system = self.system
        insts = []
        for inst in system.instances:
            if inst.name in rates:
                params = dict(inst.parameters)
                if "step_hint" in params and math.isclose(params["step_hint"], inst.step, rel_tol=0.0, abs_tol=1e-15):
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
        new = replace(system, instances=tuple(insts), base_step=None, output_interval=None, stop_time=stop)
        return replace(self, system=new)


def record(model: str, parameters: Mapping[str, Any]):
    """The model's parameter record (`modelmath.params`): the FMU's start values with `parameters` over them,
    validated (`modelmath.interfaces.Interface.params`)."""
    from modelmath.interfaces import INTERFACES
    iface = INTERFACES[model]
    return iface.params({**iface.parameter_starts, **dict(parameters)})


def rates_text(rates: Mapping[str, float]) -> str:
    """Rates as a short text: "all F Hz" for one common rate, else "inst F Hz, ..."."""
    values = set(rates.values())
    if len(values) == 1:
        return f"all {next(iter(values)):g} Hz"
    return ", ".join(f"{k} {v:g} Hz" for k, v in rates.items())
