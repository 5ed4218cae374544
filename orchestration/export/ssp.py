"""Export a co-simulation system as an SSP 1.0 package (``.ssp``) for other co-simulation tools.

The package is a zip holding ``SystemStructure.ssd`` and, under ``resources/``, one copy of each distinct FMU of
the system. The SSD (SSP 1.0, namespaces ``ssd``/``ssc``/``ssv``) has

- one ``ssd:Component`` per instance (``type="application/x-fmu-sharedlibrary"``,
  ``source="resources/<Model>.fmu"``), with its ``ssd:Connectors``: every input and output of the FMU, in model
  description order (connected or not), then the parameters the system sets (``kind="parameter"``), each typed
  ``ssc:Real`` (with its ``unit``), ``ssc:Integer``, ``ssc:Boolean``, ``ssc:String`` or ``ssc:Enumeration``
  (naming its type, declared once in the SSD's ``ssd:Enumerations`` with the FMU's items);
- the parameter values as an ``ssd:ParameterBindings`` with an inline ``ssv:ParameterSet`` (SSV 1.0) whose
  names are the FMU variable names (relative to the component, as SSP prescribes); an Enumeration's value is its
  item name (``ssv:Enumeration``). Every component's set has
  the same name, `PARAMETER_SET_NAME`: libcosim applies every binding whatever its name, Ecos collects the
  components' sets by name and applies the one named at initialization, so one name makes both apply every
  parameter (Ecos reads no system-level ``ssd:ParameterBindings``; docs/export.md, section 1);
- the step of each instance as the Open Simulation Platform annotation read by libcosim's SSP parser
  (``ssc:Annotation type="com.opensimulationplatform"`` holding ``<osp:StepSizeHint value="..."/>``);
- ``ssd:Connections`` (``startElement``/``startConnector`` -> ``endElement``/``endConnector``);
- ``ssd:Units``: every unit used, with the base-unit exponents of the FMUs' ``<UnitDefinitions>``;
- ``ssd:DefaultExperiment`` with start and stop time, and the base step as libcosim's
  ``<osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="..."/></osp:Algorithm>`` (optionally with
  ``numWorkerThreads``);
- a top-level annotation ``type="org.ssmr-cosim"`` with what SSP 1.0 has no place for: the coupling scheme,
  the output interval and, when given, the scenario and level the system was resolved from.

libcosim (0.11) reads the SSD with literal prefixes (``ssd:``, ``ssc:``, ``ssv:``, ``osp:``), so the export
always uses exactly those. See docs/export.md and docs/interop.md for what importers do with the package.
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import fmpy
from fmpy.model_description import ModelDescription, ModelVariable
from lxml import etree

from ..engine.errors import ConfigError
from ..files import atomic_write
from ..engine.system import System, split_port

__all__ = [
    "SSD_NS",
    "SSC_NS",
    "SSV_NS",
    "OSP_NS",
    "SSMR_NS",
    "OSP_ANNOTATION_TYPE",
    "SSMR_ANNOTATION_TYPE",
    "PARAMETER_SET_NAME",
    "export_ssp",
]

logger = logging.getLogger(__name__)

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
"""Namespace of libcosim's SSP annotations (libcosim tests/data/ssp/OSPAnnotations.xsd)."""
SSMR_NS = "urn:ssmr-cosim:ssp"
"""Namespace of this project's own annotation (scheme, output interval, scenario)."""
OSP_ANNOTATION_TYPE = "com.opensimulationplatform"
SSMR_ANNOTATION_TYPE = "org.ssmr-cosim"
PARAMETER_SET_NAME = "parameters"
"""The name of every component's inline ssv:ParameterSet (Ecos: ``sim.init(parameter_set=PARAMETER_SET_NAME)``)."""
FMU_TYPE = "application/x-fmu-sharedlibrary"
SSD_NAME = "SystemStructure.ssd"

_NSMAP = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "osp": OSP_NS}
_CONNECTOR_KINDS = {"input": "input", "output": "output", "parameter": "parameter",
                    "calculatedParameter": "calculatedParameter"}
_SSC_TYPE = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean", "String": "String",
             "Enumeration": "Enumeration"}
_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def _q(ns: str, tag: str) -> str:
    return f"{{{ns}}}{tag}"


def _double(value: float) -> str:
    """xs:double text of `value`: the shortest round-trip repr, INF/-INF/NaN for the non-finite ones."""
    value = float(value)
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "INF" if value > 0 else "-INF"
    return repr(value)


def _project_version() -> str:
    try:
        from importlib.metadata import version

        return version("ssmr-cosim")
    except Exception:  # not installed (sources on sys.path only)
        return "unknown"


def _resource_names(system: System) -> dict[Path, str]:
    """One ``resources/<stem>.fmu`` entry per distinct FMU file (a numeric suffix if two stems clash)."""
    names: dict[Path, str] = {}
    taken: set[str] = set()
    for inst in system.instances:
        key = inst.fmu.resolve()
        if key in names:
            continue
        stem, n = inst.fmu.stem, 1
        name = f"resources/{stem}.fmu"
        while name in taken:
            n += 1
            name = f"resources/{stem}_{n}.fmu"
        taken.add(name)
        names[key] = name
    return names


def _read_models(system: System) -> dict[Path, ModelDescription]:
    models: dict[Path, ModelDescription] = {}
    for inst in system.instances:
        key = inst.fmu.resolve()
        if key in models:
            continue
        if not inst.fmu.is_file():
            raise ConfigError(f"instance {inst.name!r}: FMU file {inst.fmu} does not exist")
        try:
            md = fmpy.read_model_description(str(inst.fmu), validate=False)
        except Exception as exc:  # zip or XML problems
            raise ConfigError(
                f"instance {inst.name!r}: cannot read the model description of {inst.fmu}: {exc}"
            ) from exc
        if md.fmiVersion != "2.0" or md.coSimulation is None:
            raise ConfigError(f"instance {inst.name!r}: {inst.fmu} is not an FMI 2.0 co-simulation FMU")
        models[key] = md
    return models


def _unit_of(var: ModelVariable) -> str | None:
    if var.unit:
        return var.unit
    return getattr(var.declaredType, "unit", None) or None


def _base_unit(unit: Any) -> dict[str, str]:
    """Non-default BaseUnit attributes of an fmpy Unit definition (all zero for a dimensionless unit)."""
    base = unit.baseUnit
    attrs: dict[str, str] = {}
    if base is None:
        return attrs
    for name in _BASE_UNITS:
        exponent = int(getattr(base, name, 0) or 0)
        if exponent:
            attrs[name] = str(exponent)
    factor = float(getattr(base, "factor", 1.0) or 1.0)
    offset = float(getattr(base, "offset", 0.0) or 0.0)
    if factor != 1.0:
        attrs["factor"] = _double(factor)
    if offset != 0.0:
        attrs["offset"] = _double(offset)
    return attrs


def _unit_table(models: Mapping[Path, ModelDescription]) -> dict[str, dict[str, str]]:
    """Unit name -> BaseUnit attributes, from every FMU; a unit defined differently by two FMUs is an error."""
    table: dict[str, dict[str, str]] = {}
    for path, md in models.items():
        for unit in md.unitDefinitions:
            attrs = _base_unit(unit)
            if unit.name in table and table[unit.name] != attrs:
                raise ConfigError(
                    f"unit {unit.name!r} is defined differently by two FMUs ({path.name}: {attrs}, "
                    f"another: {table[unit.name]}); an SSD can declare it only once"
                )
            table[unit.name] = attrs
    return table


def _enumeration_items(var: ModelVariable) -> list[tuple[str, int]]:
    """(name, value) of the items of an Enumeration variable's declared type."""
    return [(item.name, int(item.value)) for item in getattr(var.declaredType, "items", None) or ()]


def _parameter_element(parent: etree._Element, port: str, var: ModelVariable, value: Any) -> None:
    """Append the ssv:<Type value=...> of one parameter, checking the value against the variable's type."""
    from ..engine.layout import typed_value
    kind = var.type
    ok = True
    value = typed_value(f"parameter {port}", var, value)   # an Enumeration's item name, a Boolean's 1/0, ... as in a run
    if kind == "Enumeration" and var.declaredType is not None:
        names = [name for name, number in _enumeration_items(var) if number == value]
        etree.SubElement(parent, _q(SSV_NS, "Enumeration"), value=names[0] if names else str(value),
                         name=var.declaredType.name)
        return
    if kind == "Real":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        text = _double(value) if ok else ""
    elif kind in ("Integer", "Enumeration"):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        ok = isinstance(value, int) and not isinstance(value, bool) and -(2**31) <= value < 2**31
        text = str(value)
        kind = "Integer"
    elif kind == "Boolean":
        ok = isinstance(value, bool)
        text = "true" if value else "false"
    else:
        ok = isinstance(value, str)
        text = str(value)
    if not ok:
        raise ConfigError(f"parameter {port} is of type {var.type}, got {value!r}")
    etree.SubElement(parent, _q(SSV_NS, kind), value=text)


def _connector(parent: etree._Element, var: ModelVariable, kind: str, units: dict[str, dict[str, str]],
               used_units: set[str], port: str, enumerations: dict[str, list[tuple[str, int]]] | None = None) -> None:
    if var.type not in _SSC_TYPE:
        raise ConfigError(f"{port} has type {var.type}, which this export does not support "
                          "(FMI 2.0's Real, Integer, Boolean, String and Enumeration only)")
    connector = etree.SubElement(parent, _q(SSD_NS, "Connector"), name=var.name, kind=kind)
    typed = etree.SubElement(connector, _q(SSC_NS, _SSC_TYPE[var.type]))
    if var.type == "Enumeration":
        if var.declaredType is None:
            raise ConfigError(f"{port} is an Enumeration without a declared type; its FMU is not valid FMI 2.0")
        items = _enumeration_items(var)
        name = var.declaredType.name
        if enumerations is not None:
            if enumerations.get(name, items) != items:
                raise ConfigError(f"enumeration {name!r} is declared differently by two FMUs ({port}: {items}, "
                                  f"another: {enumerations[name]}); an SSD can declare it only once")
            enumerations[name] = items
        typed.set("name", name)
        return
    unit = _unit_of(var) if var.type == "Real" else None
    if unit is None:
        return
    if unit not in units:
        logger.warning("%s: unit %r has no <UnitDefinitions> entry in its FMU; exported without a unit", port, unit)
        return
    typed.set("unit", unit)
    used_units.add(unit)


def _component(elements: etree._Element, inst: Any, md: ModelDescription, source: str,
               units: dict[str, dict[str, str]], used_units: set[str],
               enumerations: dict[str, list[tuple[str, int]]] | None = None) -> etree._Element:
    variables = {v.name: v for v in md.modelVariables}
    component = etree.SubElement(elements, _q(SSD_NS, "Component"), name=inst.name, type=FMU_TYPE, source=source)
    connectors = etree.SubElement(component, _q(SSD_NS, "Connectors"))
    for var in md.modelVariables:
        if var.causality in ("input", "output"):
            _connector(connectors, var, var.causality, units, used_units, f"{inst.name}.{var.name}", enumerations)
    for name in inst.parameters:
        if name not in variables:
            raise ConfigError(f"unknown parameter {inst.name}.{name} (FMU {inst.fmu.name} has no variable {name!r})")
        var = variables[name]
        if var.causality in ("parameter", "calculatedParameter"):
            _connector(connectors, var, _CONNECTOR_KINDS[var.causality], units, used_units, f"{inst.name}.{name}",
                       enumerations)
    if not len(connectors):
        component.remove(connectors)
    if inst.parameters:
        bindings = etree.SubElement(component, _q(SSD_NS, "ParameterBindings"))
        binding = etree.SubElement(bindings, _q(SSD_NS, "ParameterBinding"))
        values = etree.SubElement(binding, _q(SSD_NS, "ParameterValues"))
        pset = etree.SubElement(values, _q(SSV_NS, "ParameterSet"), version="1.0", name=PARAMETER_SET_NAME)
        params = etree.SubElement(pset, _q(SSV_NS, "Parameters"))
        for name, value in inst.parameters.items():
            parameter = etree.SubElement(params, _q(SSV_NS, "Parameter"), name=name)
            _parameter_element(parameter, f"{inst.name}.{name}", variables[name], value)
    annotations = etree.SubElement(component, _q(SSD_NS, "Annotations"))
    annotation = etree.SubElement(annotations, _q(SSC_NS, "Annotation"), type=OSP_ANNOTATION_TYPE)
    etree.SubElement(annotation, _q(OSP_NS, "StepSizeHint"), value=_double(inst.step))
    return component


def _check_connections(system: System, models: Mapping[Path, ModelDescription]) -> None:
    by_name = {inst.name: models[inst.fmu.resolve()] for inst in system.instances}
    for conn in system.connections:
        for port, causality, what in ((conn.source, "output", "connection source"),
                                      (conn.target, "input", "connection target")):
            inst, var = split_port(port, what)
            found = [v for v in by_name[inst].modelVariables if v.name == var]
            if not found or found[0].causality != causality:
                raise ConfigError(f"{what} {port!r} is not an {causality} of instance {inst!r}")


def _ssd(system: System, models: Mapping[Path, ModelDescription], sources: Mapping[Path, str],
         info: Mapping[str, Any] | None, name: str, worker_threads: int | None) -> etree._Element:
    info = info or {}
    _check_connections(system, models)
    units = _unit_table(models)
    used_units: set[str] = set()
    stamp = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).strftime("%Y-%m-%dT%H:%M:%SZ")
    root = etree.Element(_q(SSD_NS, "SystemStructureDescription"), nsmap=_NSMAP, version="1.0", name=name,
                         generationTool=f"ssmr-cosim {_project_version()}", generationDateAndTime=stamp)
    description = f"{info['scenario']} at level {info['level']}" if "scenario" in info and "level" in info else None
    sys_el = etree.SubElement(root, _q(SSD_NS, "System"), name=name)
    if description:
        sys_el.set("description", description)
    elements = etree.SubElement(sys_el, _q(SSD_NS, "Elements"))
    enumerations: dict[str, list[tuple[str, int]]] = {}
    for inst in system.instances:
        key = inst.fmu.resolve()
        _component(elements, inst, models[key], sources[key], units, used_units, enumerations)
    if system.connections:
        connections = etree.SubElement(sys_el, _q(SSD_NS, "Connections"))
        for conn in system.connections:
            s_inst, s_var = split_port(conn.source, "connection source")
            t_inst, t_var = split_port(conn.target, "connection target")
            etree.SubElement(connections, _q(SSD_NS, "Connection"), startElement=s_inst, startConnector=s_var,
                             endElement=t_inst, endConnector=t_var)
    if enumerations:
        enums_el = etree.SubElement(root, _q(SSD_NS, "Enumerations"))
        for enum_name, items in enumerations.items():
            enum_el = etree.SubElement(enums_el, _q(SSC_NS, "Enumeration"), name=enum_name)
            for item_name, number in items:
                etree.SubElement(enum_el, _q(SSC_NS, "Item"), name=item_name, value=str(number))
    if used_units:
        units_el = etree.SubElement(root, _q(SSD_NS, "Units"))
        for unit in sorted(used_units):
            unit_el = etree.SubElement(units_el, _q(SSC_NS, "Unit"), name=unit)
            etree.SubElement(unit_el, _q(SSC_NS, "BaseUnit"), **units[unit])
    experiment = etree.SubElement(root, _q(SSD_NS, "DefaultExperiment"), startTime=_double(system.start_time),
                                  stopTime=_double(system.stop_time))
    annotations = etree.SubElement(experiment, _q(SSD_NS, "Annotations"))
    annotation = etree.SubElement(annotations, _q(SSC_NS, "Annotation"), type=OSP_ANNOTATION_TYPE)
    algorithm = etree.SubElement(annotation, _q(OSP_NS, "Algorithm"))
    fixed_step = etree.SubElement(algorithm, _q(OSP_NS, "FixedStepAlgorithm"),
                                  baseStepSize=_double(system.resolved_base_step))
    if worker_threads is not None:
        fixed_step.set("numWorkerThreads", str(worker_threads))
    own = etree.SubElement(root, _q(SSD_NS, "Annotations"))
    annotation = etree.SubElement(own, _q(SSC_NS, "Annotation"), type=SSMR_ANNOTATION_TYPE)
    attrs = {"scheme": system.scheme, "baseStepSize": _double(system.resolved_base_step)}
    if system.output_interval is not None:
        attrs["outputInterval"] = _double(system.output_interval)
    for key in ("scenario", "level"):
        if key in info:
            attrs[key] = str(info[key])
    etree.SubElement(annotation, _q(SSMR_NS, "Experiment"), nsmap={"ssmr": SSMR_NS}, **attrs)
    return root


def export_ssp(system: System, out: str | os.PathLike[str], info: Mapping[str, Any] | None = None, *,
               worker_threads: int | None = None) -> Path:
    """Write `system` as an SSP 1.0 package: ``SystemStructure.ssd`` plus the FMUs under ``resources/``.

    Parameters
    ----------
    system : System
        Instances (FMU, step, parameters), connections and time span.
    out : path-like
        The ``.ssp`` file to write. It is written to a temporary name in the same folder and renamed, so an
        existing file is never half-overwritten.
    info : mapping, optional
        `orchestration.runspec.ResolvedRun.info`: its ``scenario`` and ``level``
        name the SSD (``<scenario>-<level>``) and are recorded in the ``org.ssmr-cosim`` annotation. Without
        it the SSD is named after `out`.
    worker_threads : int, optional
        ``numWorkerThreads`` of libcosim's fixed-step algorithm; None leaves libcosim's default (one thread
        fewer than the machine's cores). ``0`` makes libcosim step the FMUs in its calling thread, which is
        faster for pythonfmu FMUs: they all share one Python interpreter and its global lock.

    Returns
    -------
    pathlib.Path
        `out`.

    Raises
    ------
    ConfigError
        If an FMU is missing or is not an FMI 2.0 co-simulation FMU, a parameter is not a variable of its FMU or
        has a value of the wrong type, a connection does not join an output to an input, a variable has a type
        other than Real, Integer, Boolean or String, or two FMUs define one unit differently.
    """
    out = Path(out)
    models = _read_models(system)
    sources = _resource_names(system)
    if info and "scenario" in info and "level" in info:
        name = f"{info['scenario']}-{info['level']}"
    else:
        name = out.stem
    if worker_threads is not None and (isinstance(worker_threads, bool) or not isinstance(worker_threads, int)
                                       or worker_threads < 0):
        raise ConfigError(f"worker_threads must be an integer >= 0 or None, got {worker_threads!r}")
    root = _ssd(system, models, sources, info, name, worker_threads)
    xml = etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)
    out.parent.mkdir(parents=True, exist_ok=True)

    def write(file) -> None:
        with zipfile.ZipFile(file, "w") as zf:
            zf.writestr(zipfile.ZipInfo(SSD_NAME, date_time=(1980, 1, 1, 0, 0, 0)), xml,
                        compress_type=zipfile.ZIP_DEFLATED)
            for key, entry in sources.items():
                zf.write(key, entry, compress_type=zipfile.ZIP_STORED)  # FMUs are zips already

    atomic_write(out, write, binary=True)  # the umask's mode; a killed write's temporary is cleaned next time
    logger.info("wrote %s: %d components, %d connections", out, len(system.instances), len(system.connections))
    return out
