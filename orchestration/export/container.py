"""Export a resolved co-simulation system as one FMI 2.0 co-simulation container FMU (fmpy's container builder).

The container (``fmpy.container_fmu``, FMPy 0.3.32; its binary is the Rust ``container-fmu`` of FMPy's
``native/``) holds every FMU of the system under ``resources/<stem>/`` and a ``resources/container.json`` with
the components, the connections and, per container variable, the component variables it maps to. What it does
(read from its source and measured, docs/export.md, section 3):

- **One rate.** Every ``fmi2DoStep`` of the container makes ``n`` fixed steps of ``fixedStepSize``; in each,
  every component steps from ``t`` by ``fixedStepSize`` (in component order), then every connection copies its
  source output to its target input, in the order of the connection list. There is no multi-rate stepping
  (FMPy issue 409), so `export_container` runs every instance at the system's fastest rate, and refuses a
  ``--rate`` that asked for a slower one (`ContainerRateError`).
- **Coupling.** Because the connections are copied one after the other and these FMUs compute an output from
  their current inputs when it is read, the order of the list decides what a feedthrough component sees. The
  export orders the connections by the feedthrough graph (connections out of components without direct
  feedthrough first, then out of each feedthrough component after all connections into it), so every
  controller is evaluated at ``t_k`` from the newest plant outputs, as in this master's Gauss-Seidel. Unlike
  Gauss-Seidel, a component without feedthrough never sees another one's post-step outputs in the same step
  (the motor level's drive torque reaches the plant one step later): the outputs of every component without
  feedthrough are those of ``t_k``, as in Jacobi.
- **Initialization.** ``fmi2ExitInitializationMode`` of the container copies every connection once (in the same
  order) and then exits Initialization Mode in each component, so the feedthrough chains are resolved once at
  the start time.
- **Parameters.** A container variable with a ``start`` value is set in its components right after
  instantiation. Every parameter of every instance becomes a container parameter ``<instance>.<parameter>``,
  with the resolved run's value (scenario, level, ``--set``) as start, else the FMU's own; ``fmpy simulate
  --start-values`` overrides them.
- **Names.** Outputs are ``<instance>.<output>`` (the columns of this master's result CSV), unconnected inputs
  ``<instance>.<input>``, each with its unit; value reference 0 is ``time``, as the container binary requires.

pythonfmu FMUs run in the Python of the process that loads them, so a container of them runs in ``fmpy
simulate`` (a Python process), or in any host through the FMUs' loader (docs/interop.md, section 2a).
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import uuid
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import fmpy
from fmpy.container_fmu.cli import create_container_fmu
from fmpy.container_fmu.config import Component, Configuration, Connection
from fmpy.model_description import (
    BaseUnit,
    CoSimulation,
    DefaultExperiment,
    ModelDescription,
    ModelVariable,
    Unit,
    Unknown,
)

from ..engine.errors import ConfigError
from ..engine.system import System, split_port

__all__ = ["ContainerRateError", "ContainerExport", "container_step", "feedthrough_instances",
           "export_container", "single_rate"]


class ContainerRateError(ConfigError):
    """A rate set that fmpy's container FMU cannot represent (it steps every component at one rate)."""


@dataclass(frozen=True)
class ContainerExport:
    """What `export_container` wrote.

    Parameters
    ----------
    path : pathlib.Path
        The container FMU.
    step : float
        Its fixed step [s]: every component steps at this rate.
    promoted : mapping of str to float
        The instances whose step was longer in the system, with that step [s] (they step at `step` in the
        container).
    n_parameters, n_inputs, n_outputs : int
        Container variables of each kind.
    """

    path: Path
    step: float
    promoted: Mapping[str, float]
    n_parameters: int
    n_inputs: int
    n_outputs: int

    def notes(self) -> list[str]:
        """Lines for the user: the single rate, and which instances it speeds up."""
        lines = [f"the container steps every component at one rate, {1 / self.step:g} Hz (step {self.step:g} s): "
                 "fmpy's container FMU has no multi-rate stepping (FMPy issue 409)"]
        if self.promoted:
            lines.append("faster than in the system: " + ", ".join(
                f"{name} ({1 / step:g} Hz -> {1 / self.step:g} Hz)" for name, step in self.promoted.items()))
        return lines


def container_step(system: System, requested_rates: Mapping[str, float] | None = None) -> float:
    """The one step of the container: the system's fastest (smallest) instance step.

    Parameters
    ----------
    system : System
        The resolved system.
    requested_rates : mapping of str to float, optional
        The rates [Hz] the user asked for explicitly (``--rate instance=HZ``). One slower than the fastest
        instance cannot be honoured by the container and is refused.

    Returns
    -------
    float
        The container's fixed step [s].

    Raises
    ------
    ContainerRateError
        If a requested rate is slower than the fastest instance's.
    """
    step = min(inst.step for inst in system.instances)
    by_name = {inst.name: inst for inst in system.instances}
    for name, hz in (requested_rates or {}).items():
        inst = by_name.get(name)
        if inst is not None and not math.isclose(inst.step, step, rel_tol=1e-12):
            fastest = [i.name for i in system.instances if math.isclose(i.step, step, rel_tol=1e-12)]
            raise ContainerRateError(
                f"--rate {name}={hz:g}: fmpy's container FMU steps every component at one rate (FMPy issue 409) "
                f"and {', '.join(fastest)} run at {1 / step:g} Hz; give every instance the same rate "
                f"(e.g. --rate {name}={1 / step:g}) or drop --rate {name}")
    return step


def feedthrough_instances(models: Mapping[str, ModelDescription]) -> set[str]:
    """The instances with an output that depends directly on an input (FMI 2.0 ``<ModelStructure>``).

    Parameters
    ----------
    models : mapping of str to fmpy ModelDescription
        Instance name -> the model description of its FMU.

    Returns
    -------
    set of str
        The names of the instances with direct feedthrough. An output without a ``dependencies`` attribute
        depends on every input (FMI 2.0, section 2.2.8), as in this master.
    """
    result = set()
    for name, md in models.items():
        has_inputs = any(v.causality == "input" for v in md.modelVariables)
        for unknown in md.outputs:
            if unknown.dependencies is None and has_inputs or any(
                    d.causality == "input" for d in unknown.dependencies or ()):
                result.add(name)
                break
    return result


def _ordered_connections(system: System, feedthrough: set[str]) -> list[tuple[str, str, str, str]]:
    """The connections as (source instance, output, target instance, input), sources without feedthrough first,
    then each feedthrough source after every connection into it (topological order); a feedthrough cycle is an
    algebraic loop and refused."""
    conns = [(*split_port(c.source, "connection source"), *split_port(c.target, "connection target"))
             for c in system.connections]
    rank: dict[str, int] = {}

    def rank_of(name: str, path: tuple[str, ...]) -> int:
        if name not in feedthrough:
            return 0
        if name in path:
            raise ConfigError("algebraic loop through the feedthrough instances " + " -> ".join(path + (name,))
                              + ": the container cannot order its connections")
        if name not in rank:
            sources = {s for s, _, t, _ in conns if t == name}
            rank[name] = 1 + max((rank_of(s, path + (name,)) for s in sources), default=0)
        return rank[name]

    return sorted(conns, key=lambda c: rank_of(c[0], ()))


def _copy_variable(var: ModelVariable, name: str, causality: str, start: str | None) -> ModelVariable:
    unit = (var.unit or getattr(var.declaredType, "unit", None)) if var.type == "Real" else None
    return ModelVariable(name=name, type="Integer" if var.type == "Enumeration" else var.type,
                         causality=causality, description=var.description,
                         variability=var.variability if causality != "output" else (var.variability or "continuous"),
                         initial="calculated" if causality == "output" else None, unit=unit or None, start=start)


def _literal(value: object, var: ModelVariable) -> str:
    if var.type == "Boolean":
        return "true" if value in (True, 1, "true", "1") else "false"
    if var.type in ("Integer", "Enumeration"):
        return str(int(value))
    if var.type == "Real":
        return repr(float(value))
    return str(value)


_CONNECTION_TYPES = {"Real": "Float64", "Integer": "Int32", "Enumeration": "Int32"}


def _repair(built: Path, out: Path) -> None:
    """Copy the zip `built` to `out`, fixing two defects of fmpy 0.3.32's ``create_container_fmu``.

    1. ``write_configuration`` maps the FMI 2 type names of the container *variables* to the binary's names
       (``Real`` -> ``Float64``, ``Integer`` -> ``Int32``) but writes the *connections'* ``variableType`` as
       is, which the binary refuses (``Failed to parse configuration file: unknown variant `Real```).
    2. ``shutil.make_archive`` zips the folder the archive is being written into, so the FMU holds a stray,
       truncated ``Container.zip``; it is dropped.
    """
    with zipfile.ZipFile(built) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for item in src.infolist():
            if item.filename == "Container.zip":
                continue
            data = src.read(item.filename)
            if item.filename == "resources/container.json":
                config = json.loads(data)
                for conn in config["connections"]:
                    conn["variableType"] = _CONNECTION_TYPES.get(conn["variableType"], conn["variableType"])
                data = json.dumps(config, indent=4).encode()
            dst.writestr(item, data)


def export_container(system: System, out: str | Path, info: Mapping[str, object] | None = None, *,
                     requested_rates: Mapping[str, float] | None = None) -> ContainerExport:
    """Write `system` as one FMI 2.0 co-simulation container FMU.

    Parameters
    ----------
    system : System
        The resolved system (`orchestration.runspec.resolve_run`): instances with their parameters,
        connections, time span and output interval.
    out : path-like
        The ``.fmu`` to write (its folder is created).
    info : mapping, optional
        ``scenario`` and ``level`` name the model (``modelName``) and its description.
    requested_rates : mapping of str to float, optional
        The ``--rate`` values given explicitly; see `container_step`.

    Returns
    -------
    ContainerExport
        The path, the container step and the instances it speeds up.

    Raises
    ------
    ContainerRateError
        If a requested rate is slower than the system's fastest one.
    ConfigError
        If an FMU is missing or not FMI 2.0 co-simulation, two different FMUs share a file stem (the container
        unpacks each as ``resources/<stem>``), or the feedthrough instances form an algebraic loop.
    """
    info = info or {}
    out = Path(out)
    step = container_step(system, requested_rates)
    models: dict[str, ModelDescription] = {}
    stems: dict[str, Path] = {}
    for inst in system.instances:
        if not inst.fmu.is_file():
            raise ConfigError(f"instance {inst.name!r}: FMU file {inst.fmu} does not exist")
        md = fmpy.read_model_description(str(inst.fmu), validate=False)
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            raise ConfigError(f"instance {inst.name!r}: {inst.fmu} is not an FMI 2.0 co-simulation FMU")
        if stems.setdefault(inst.fmu.stem, inst.fmu.resolve()) != inst.fmu.resolve():
            raise ConfigError(f"instance {inst.name!r}: {inst.fmu} and {stems[inst.fmu.stem]} share the file name "
                              f"{inst.fmu.stem!r}; the container unpacks each FMU as resources/<stem>: rename one")
        models[inst.name] = md
    components = {inst.name: Component(name=inst.name, filename=inst.fmu, modelDescription=models[inst.name])
                  for inst in system.instances}
    variables = {name: {v.name: v for v in md.modelVariables} for name, md in models.items()}
    ordered = _ordered_connections(system, feedthrough_instances(models))
    connected = {(t, tv) for _, _, t, tv in ordered}
    recorded = set(system.outputs) if system.outputs is not None else None

    time_var = ModelVariable(name="time", type="Real", causality="independent", variability="continuous")
    container_vars: list[ModelVariable] = [time_var]
    mappings: dict[ModelVariable, list[tuple[Component, ModelVariable]]] = {}
    counts = {"parameter": 0, "input": 0, "output": 0}
    for causality in ("parameter", "input", "output"):
        for inst in system.instances:
            for var in models[inst.name].modelVariables:
                if var.causality != causality or var.type not in ("Real", "Integer", "Enumeration", "Boolean"):
                    continue
                name = f"{inst.name}.{var.name}"
                if causality == "input" and (inst.name, var.name) in connected:
                    continue
                if causality == "output" and recorded is not None and name not in recorded:
                    continue
                value = inst.parameters.get(var.name, var.start) if causality != "output" else None
                cvar = _copy_variable(var, name, causality, None if value is None else _literal(value, var))
                container_vars.append(cvar)
                mappings[cvar] = [(components[inst.name], var)]
                counts[causality] += 1
    units = []
    seen_units = {u for v in container_vars if (u := v.unit)}
    for md in models.values():
        for unit in md.unitDefinitions:
            if unit.name in seen_units and all(u.name != unit.name for u in units):
                base = unit.baseUnit
                units.append(Unit(name=unit.name, baseUnit=None if base is None else BaseUnit(
                    **{k: getattr(base, k) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad", "factor",
                                                     "offset")})))
    interval = system.output_interval if system.output_interval is not None else step
    description = (f"{info['scenario']} at level {info['level']}" if "scenario" in info and "level" in info
                   else "ssmr-cosim system")
    model_name = "-".join(str(info[k]) for k in ("scenario", "level") if k in info) or "ssmr-cosim-system"
    md = ModelDescription(
        fmiVersion="2.0", modelName=model_name, instantiationToken="{" + str(uuid.uuid4()) + "}",
        description=f"{description}: container FMU of {len(system.instances)} FMUs, one rate "
                    f"{1 / step:g} Hz (ssmr-cosim export-fmu)",
        generationTool="ssmr-cosim export-fmu (fmpy.container_fmu)",
        unitDefinitions=units,
        defaultExperiment=DefaultExperiment(startTime=repr(system.start_time), stopTime=repr(system.stop_time),
                                            stepSize=repr(interval)),
        coSimulation=CoSimulation(modelIdentifier="container_fmu", fixedInternalStepSize=step),
        modelVariables=container_vars)
    md.outputs = [Unknown(variable=v) for v in container_vars if v.causality == "output"]
    md.initialUnknowns = list(md.outputs)
    connections = [Connection(components[s], [variables[s][sv]], components[t], [variables[t][tv]])
                   for s, sv, t, tv in ordered]
    config = Configuration(parallelDoStep=False, modelDescription=md, components=list(components.values()),
                           connections=connections, variableMappings=mappings)
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="ssmr_container_"))
    try:
        unzipdir = work / "container"
        unzipdir.mkdir()
        built = work / "container.fmu"
        create_container_fmu(config, unzipdir, built)
        _repair(built, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    promoted = {inst.name: inst.step for inst in system.instances if not math.isclose(inst.step, step, rel_tol=1e-12)}
    return ContainerExport(path=out, step=step, promoted=promoted, n_parameters=counts["parameter"],
                           n_inputs=counts["input"], n_outputs=counts["output"])


def single_rate(system: System, step: float) -> System:
    """`system` with every instance at `step`: what the container runs, for comparing with this master.

    Parameters
    ----------
    system : System
        The resolved system.
    step : float
        The one communication step [s] (`container_step`).

    Returns
    -------
    System
        A copy with every instance's step set to `step` and the base step derived again.
    """
    return replace(system, instances=tuple(replace(i, step=step) for i in system.instances), base_step=None)
