"""The master's view of a system: model descriptions, validation and the layout of the value tables.

`compile_layout` validates a `orchestration.engine.system.System` against the FMUs' model descriptions (no FMU is
loaded) and returns a `Layout`: what each instance reads and sets, where each value lives in the value tables,
what is recorded, the start values, and the coupling schedule (`orchestration.engine.schedule`). An output whose
model structure entry has no ``dependencies`` attribute is assumed to depend on every input, as FMI 2.0
prescribes.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import fmpy
import numpy as np
from fmpy.model_description import ModelDescription, ModelVariable

from .errors import ConfigError
from .schedule import Schedule, build_schedule
from .system import System, TimeGrid, split_port
from .validation import nearest

__all__ = ["KINDS", "KIND_OF_TYPE", "STORAGE", "DTYPE", "FRAME_DTYPE", "FMI_NAME", "Model", "Layout",
           "read_model", "check_archive", "compile_layout", "unsettable_reason", "typed_value"]

KINDS = ("real", "int", "bool")
"""Kinds of connectable variables."""
KIND_OF_TYPE = {"Real": "real", "Integer": "int", "Enumeration": "int", "Boolean": "bool", "String": "str"}
"""Kind of each FMI 2.0 variable type ("str" cannot be connected or recorded)."""
STORAGE = {"real": "real", "int": "int", "bool": "int"}
"""Value table of each kind: fmi2Integer and fmi2Boolean are both C ints, so they share one int32 table."""
DTYPE = {"real": np.float64, "int": np.int32}
"""numpy type of each value table."""
FRAME_DTYPE = {"real": np.float64, "int": np.int64, "bool": np.bool_}
"""numpy type of each kind's recorded column."""
FMI_NAME = {"real": "Real", "int": "Integer", "bool": "Boolean"}
"""FMI function name part of each kind (fmi2GetReal, ...)."""

@dataclass
class Model:
    """What the master needs from one FMU file's model description."""

    path: Path
    md: ModelDescription
    variables: dict[str, ModelVariable]
    order: dict[str, int]
    feedthrough: frozenset[str]
    """Names of the inputs some output depends on."""
    dependencies: dict[str, frozenset[str]] | None = None
    """Per output, the inputs it depends on directly (all inputs where ``dependencies`` is absent)."""

    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality == causality]

    def settable(self) -> list[str]:
        """Variables that can be given a start value before initialization (`unsettable_reason` is None)."""
        return [v.name for v in self.md.modelVariables if unsettable_reason(v) is None]


def unsettable_reason(var: ModelVariable) -> str | None:
    """Why a master may not set `var` before initialization, or None if it may (FMI 2.0, section 3.2.3: a
    parameter, an input, or a variable with a start value whose ``initial`` is exact or approx)."""
    if var.variability == "constant":
        return "it is a constant"
    if var.causality in ("calculatedParameter", "independent"):
        return f"a {var.causality} is computed by the FMU, never set"
    if var.causality in ("parameter", "input"):
        return None
    if var.start is None:
        return "it has no start value"
    if var.initial == "calculated":
        return "its initial is calculated (the FMU computes it)"
    return None


def typed_value(port: str, var: ModelVariable, value: Any) -> float | int | bool | str:
    """`value` as the type of `var`, from a number, a bool or a text (``--set``, a file).

    Real: a number; Integer: a whole number; Enumeration: its integer or an item name; Boolean: true/false or
    1/0; String: the text as it is (a number is written back as text).

    Raises
    ------
    ConfigError
        Naming the variable, its type and what it takes.
    """
    kind = var.type
    got = value
    if isinstance(value, str) and kind != "String":
        text = value.strip()
        if kind == "Boolean":
            value = {"true": True, "false": False, "1": True, "0": False}.get(text.lower(), value)
        elif kind == "Enumeration":
            items = {item.name: int(item.value) for item in getattr(var.declaredType, "items", None) or ()}
            if text in items:
                value = items[text]
            else:
                try:
                    value = int(text)
                except ValueError:
                    raise ConfigError(f"{port} is an Enumeration ({var.declaredType.name}): got {got!r}; give one "
                                      f"of its items {', '.join(f'{n} ({v})' for n, v in items.items())} "
                                      "or its integer") from None
        else:
            for conv in ((int, float) if kind == "Integer" else (float,)):
                try:
                    value = conv(text)
                    break
                except ValueError:
                    pass
    if kind == "String":
        return value if isinstance(value, str) else str(value).lower() if isinstance(value, bool) else str(value)
    if kind == "Boolean" and isinstance(value, int) and not isinstance(value, bool) and value in (0, 1):
        value = bool(value)
    if kind == "Enumeration" and isinstance(value, int) and not isinstance(value, bool):
        values = [int(item.value) for item in getattr(var.declaredType, "items", None) or ()]
        if values and value not in values:
            raise ConfigError(f"{port} is an Enumeration ({var.declaredType.name}): {value} is none of its items "
                              + ", ".join(f"{item.name} ({item.value})" for item in var.declaredType.items))
    what = {"Real": "a number", "Integer": "a whole number", "Boolean": "true, false, 1 or 0",
            "Enumeration": "an item name or its integer"}.get(kind, "a value")
    try:
        return _parameter_value(port, var, value)
    except ConfigError as exc:
        if "is of type" not in str(exc):
            raise
        raise ConfigError(f"{port} is of type {kind}, got {got!r}; give {what}") from None


def read_model(path: Path, instance: str) -> Model:
    """Read and check the model description of the FMU file of `instance` (FMI 2.0 co-simulation only)."""
    if not path.is_file():
        raise ConfigError(f"instance {instance!r}: FMU file {path} does not exist")
    try:
        md = fmpy.read_model_description(str(path), validate=True)
    except Exception as exc:  # zip, XML, schema or validation problems: all are configuration errors
        raise ConfigError(f"instance {instance!r}: cannot read the model description of {path}: {exc}") from exc
    if md.fmiVersion != "2.0" or md.coSimulation is None:
        raise ConfigError(
            f"instance {instance!r}: {path} must be an FMI 2.0 co-simulation FMU "
            f"(fmiVersion {md.fmiVersion!r}, co-simulation {'yes' if md.coSimulation else 'no'})"
        )
    check_archive(path, md, instance)
    variables = {v.name: v for v in md.modelVariables}
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    dependencies: dict[str, frozenset[str]] = {}
    for unknown in md.outputs:
        if unknown.dependencies is None:  # FMI 2.0: absent attribute = depends on all knowns
            dependencies[unknown.variable.name] = frozenset(inputs)
        else:
            dependencies[unknown.variable.name] = frozenset(
                d.name for d in unknown.dependencies if d.causality == "input")
    feedthrough = frozenset().union(*dependencies.values()) if dependencies else frozenset()
    order = {v.name: i for i, v in enumerate(md.modelVariables)}
    return Model(path=path, md=md, variables=variables, order=order, feedthrough=feedthrough,
                 dependencies=dependencies)


def check_archive(path: Path, md: ModelDescription, instance: str) -> None:
    """Check, without loading it, that the FMU archive `path` can be loaded on this platform.

    The co-simulation binary ``binaries/<platform>/<modelIdentifier><ext>`` must be present; an FMU made by
    PythonFMU also needs ``resources/slavemodule.txt`` and the script it names (``resources/<name>.py``):
    without them fmi2Instantiate crashes the process instead of failing.

    Raises
    ------
    ConfigError
        Naming the instance, the FMU and the missing part.
    """
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            slave = zf.read("resources/slavemodule.txt") if "resources/slavemodule.txt" in names else None
    except (OSError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"instance {instance!r}: {path} is not a readable FMU archive: {exc}") from exc
    ident = md.coSimulation.modelIdentifier
    binary = f"binaries/{fmpy.platform}/{ident}{fmpy.sharedLibraryExtension}"
    if binary not in names:
        platforms = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
        raise ConfigError(f"instance {instance!r}: {path} has no binary for this platform ({binary} is missing; "
                          f"binaries for: {', '.join(platforms) or 'none'}); rebuild the FMU on this platform")
    if (md.generationTool or "").startswith("PythonFMU"):
        if slave is None:
            raise ConfigError(f"instance {instance!r}: {path} is a PythonFMU FMU without "
                              "resources/slavemodule.txt (the name of its Python script); rebuild the FMU")
        module = slave.decode("utf-8", errors="replace").strip()
        if f"resources/{module}.py" not in names:
            raise ConfigError(f"instance {instance!r}: {path} is a PythonFMU FMU whose script "
                              f"resources/{module}.py (named by resources/slavemodule.txt) is missing; rebuild "
                              "the FMU")


def _unit(var: ModelVariable) -> str | None:
    if var.unit:
        return var.unit
    declared = var.declaredType
    return getattr(declared, "unit", None) or None


def _list(names: list[str]) -> str:
    return ", ".join(names) if names else "none"


def _variable(system: System, models: list[Model], port: str, causality: str, what: str) -> tuple[int, str]:
    inst_name, var_name = split_port(port, what)
    ii = [inst.name for inst in system.instances].index(inst_name)
    model = models[ii]
    valid = model.names(causality)
    kind = f"{causality}s"
    if var_name not in model.variables:
        raise ConfigError(
            f"{what} {port!r}: instance {inst_name!r} has no variable {var_name!r} ({kind}: {_list(valid)})"
        )
    var = model.variables[var_name]
    if var.causality != causality:
        raise ConfigError(
            f"{what} {port!r} is not an {causality} (causality {var.causality!r}); "
            f"{kind} of {inst_name!r}: {_list(valid)}"
        )
    if KIND_OF_TYPE.get(var.type, "str") == "str":
        raise ConfigError(f"{what} {port!r} has type {var.type}; only Real, Integer and Boolean can be connected")
    return ii, var_name


def _parameter_value(port: str, var: ModelVariable, value: Any) -> float | int | bool | str:
    kind = KIND_OF_TYPE.get(var.type, "str")
    ok = False
    if kind == "real":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
        start = var.start
        try:
            start_finite = start is None or math.isfinite(float(start))
        except ValueError:
            start_finite = True
        if ok and not math.isfinite(value) and start_finite:
            raise ConfigError(f"parameter {port} = {value!r}: expected a finite number (its FMU's start value is "
                              f"{start})")
    elif kind == "int":
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        ok = isinstance(value, int) and not isinstance(value, bool) and -(2**31) <= value < 2**31
    elif kind == "bool":
        ok = isinstance(value, bool)
    else:
        ok = isinstance(value, str)
    if not ok:
        raise ConfigError(f"parameter {port} is of type {var.type}, got {value!r}")
    return value


@dataclass
class Layout:
    """Validated, index-based description of the data flow (no FMU objects yet)."""

    names: list[str]
    models: list[Model]
    grid: TimeGrid
    scheme: str
    reads: list[dict[str, list[str]]]
    """Per instance, per kind: variables to read, in model order."""
    slots: dict[tuple[int, str], tuple[str, int]]
    """(instance, variable) -> (kind, index in the value table of that kind's storage)."""
    inputs: list[dict[str, list[tuple[str, int]]]]
    """Per instance, per kind: (input variable, source slot), sorted by source slot."""
    columns: list[tuple[str, str, int]]
    """Recorded columns: (name, kind, slot), in instance then variable order."""
    schedule: Schedule
    """The coupling schedule (which instance is read, set and stepped when)."""
    parameters: list[list[tuple[str, str, Any]]]
    """Per instance: (kind incl. "str", variable, value)."""



def _load_models(system: System) -> list[Model]:
    """Read each distinct FMU's model description once; one entry per instance."""
    cache: dict[Path, Model] = {}
    models = []
    for inst in system.instances:
        key = inst.fmu.resolve()
        if key not in cache:
            cache[key] = read_model(inst.fmu, inst.name)
        models.append(cache[key])
    return models


def _check_parameters(system: System, models: list[Model]) -> list[list[tuple[str, str, Any]]]:
    """Per instance: (kind, variable, value) of each start value, checked against the model description."""
    parameters = []
    for inst, model in zip(system.instances, models):
        settable = model.settable()
        entries = []
        for key, value in inst.parameters.items():
            if key in model.variables and key not in settable:
                var = model.variables[key]
                raise ConfigError(f"parameter {inst.name}.{key}: causality {var.causality}, it cannot be set before "
                                  f"initialization: {unsettable_reason(var)} (settable: {_list(settable)})")
            if key not in settable:
                guess = nearest(key, settable)
                raise ConfigError(
                    f"unknown parameter {inst.name}.{key} (parameters of {inst.name!r}: {_list(settable)})"
                    + (f"; did you mean {guess!r}?" if guess else "")
                )
            var = model.variables[key]
            entries.append((KIND_OF_TYPE.get(var.type, "str"), key, typed_value(f"parameter {inst.name}.{key}", var, value)))
        parameters.append(entries)
    return parameters


def _check_connections(system: System, models: list[Model]) -> list[tuple[int, str, int, str]]:
    """Resolve the connections to (source instance, output, target instance, input), checking each one."""
    connections = []
    sources_of: dict[tuple[int, str], str] = {}
    for conn in system.connections:
        si, sv = _variable(system, models, conn.source, "output", "connection source")
        ti, tv = _variable(system, models, conn.target, "input", "connection target")
        svar, tvar = models[si].variables[sv], models[ti].variables[tv]
        if KIND_OF_TYPE[svar.type] != KIND_OF_TYPE[tvar.type]:
            raise ConfigError(
                f"connection {conn.source} -> {conn.target} joins mismatched types {svar.type} and {tvar.type}"
            )
        su, tu = _unit(svar), _unit(tvar)
        if su and tu and su != tu:
            raise ConfigError(f"connection {conn.source} -> {conn.target} joins mismatched units {su!r} and {tu!r}")
        if (ti, tv) in sources_of:
            raise ConfigError(f"input {conn.target} is connected twice: from {sources_of[(ti, tv)]} and {conn.source}")
        sources_of[(ti, tv)] = conn.source
        connections.append((si, sv, ti, tv))
    return connections


def _recorded_variables(system: System, models: list[Model]) -> list[set[str]]:
    """Per instance, the variables to record: `system.outputs`, or every non-String output."""
    names = [inst.name for inst in system.instances]
    recorded: list[set[str]] = [set() for _ in models]
    if system.outputs is None:
        for ii, model in enumerate(models):
            recorded[ii].update(
                v.name for v in model.md.modelVariables
                if v.causality == "output" and KIND_OF_TYPE.get(v.type, "str") != "str"
            )
        return recorded
    for port in system.outputs:
        inst_name, var_name = split_port(port, "output")
        ii = names.index(inst_name)
        model = models[ii]
        if var_name not in model.variables:
            raise ConfigError(
                f"output {port!r}: instance {inst_name!r} has no variable {var_name!r} "
                f"(outputs: {_list(model.names('output'))})"
            )
        if KIND_OF_TYPE.get(model.variables[var_name].type, "str") == "str":
            raise ConfigError(f"output {port!r} has type String, which cannot be recorded")
        recorded[ii].add(var_name)
    return recorded



def compile_layout(system: System) -> Layout:
    """Validate `system` against its FMUs' model descriptions and lay out the value tables."""
    grid = system.time_grid()
    names = [inst.name for inst in system.instances]
    models = _load_models(system)
    parameters = _check_parameters(system, models)
    connections = _check_connections(system, models)
    for inst, model, nt in zip(system.instances, models, grid.instance_ticks):
        if grid.n_ticks % nt and model.md.coSimulation.canHandleVariableCommunicationStepSize is False:
            raise ConfigError(
                f"stop_time - start_time is not a multiple of the step {inst.step!r} of instance {inst.name!r}, "
                "and its FMU cannot shorten its last step (canHandleVariableCommunicationStepSize=false)"
            )
    recorded = _recorded_variables(system, models)
    schedule = build_schedule(names, grid.instance_ticks,
                              [model.dependencies if model.dependencies is not None else model.feedthrough
                               for model in models],
                              [(conn.source, conn.target) for conn in system.connections], system.scheme)

    # read = recorded or connected; per storage table, kind after kind, instance after instance, model order
    read_sets = [set(r) for r in recorded]
    for si, sv, _, _ in connections:
        read_sets[si].add(sv)
    reads: list[dict[str, list[str]]] = []
    for ii, model in enumerate(models):
        ordered = sorted(read_sets[ii], key=model.order.__getitem__)
        reads.append({kind: [v for v in ordered if KIND_OF_TYPE[model.variables[v].type] == kind] for kind in KINDS})
    slots: dict[tuple[int, str], tuple[str, int]] = {}
    sizes = dict.fromkeys(DTYPE, 0)
    for kind in KINDS:
        for ii in range(len(models)):
            for v in reads[ii][kind]:
                slots[(ii, v)] = (kind, sizes[STORAGE[kind]])
                sizes[STORAGE[kind]] += 1
    inputs: list[dict[str, list[tuple[str, int]]]] = [{kind: [] for kind in KINDS} for _ in models]
    for si, sv, ti, tv in connections:
        kind, slot = slots[(si, sv)]
        inputs[ti][kind].append((tv, slot))
    for per_kind in inputs:
        for entries in per_kind.values():
            entries.sort(key=lambda item: item[1])
    columns = [
        (f"{names[ii]}.{v}", *slots[(ii, v)])
        for ii, model in enumerate(models)
        for v in sorted(recorded[ii], key=model.order.__getitem__)
    ]
    return Layout(
        names=names,
        models=models,
        grid=grid,
        scheme=system.scheme,
        reads=reads,
        slots=slots,
        inputs=inputs,
        columns=columns,
        schedule=schedule,
        parameters=parameters,
    )

