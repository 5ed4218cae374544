"""Generic fixed-step co-simulation master for FMI 2.0 co-simulation FMUs (through fmpy).

The master knows nothing about what the FMUs model. It validates a `orchestration.system.System` against the
FMUs' model descriptions, instantiates every instance with fmpy's `FMU2Slave`, then advances an integer tick
counter ``k`` (``t_k = start_time + k * base_step``). Instance ``i`` makes one communication step every
``n_i = step_i / base_step`` ticks; between its steps its inputs and outputs are held (zero-order hold).

Gauss-Seidel (default), per tick ``k``:

1. every due instance's outputs are read into the value table (values at ``t_k``);
2. the due instances with direct feedthrough, in topological order of the feedthrough graph, get their inputs
   from the table and their outputs are read again;
3. a row is recorded if ``t_k`` is an output point;
4. the due instances step from ``t_k``: first those with feedthrough (their inputs are those of step 2), then
   the others (those with steps longer than one tick first), in instance order, each getting its inputs from
   the table just before its step. An instance
   without feedthrough whose step is one base tick has its outputs read right after its step, so the
   instances stepped after it in the same tick see its newest outputs (classic sequential Gauss-Seidel:
   e.g. a fast drive listed before the plant gives the plant the torque at ``t_k + h``, which is what a drive
   whose electrical time constant is far below ``h`` really delivers over the step). The outputs of an
   instance with a longer step become visible when its step ends, never earlier.

A sampled-data loop therefore has no extra delay: the plant steps with the controller output computed at
``t_k``. Jacobi (classic, as libcosim's fixed-step algorithm): every due instance's outputs are read at
``t_k``, then every due instance gets its inputs from that table and steps; a feedthrough controller's outputs
are thus those computed from its previous inputs, one step of delay per connection. Before the first step
the initial values are resolved once through the feedthrough graph (topological order), so the first step
starts from consistent inputs.

An algebraic loop (a cycle in the direct-feedthrough graph) is rejected. An output whose model structure entry
has no ``dependencies`` attribute is assumed to depend on every input, as FMI 2.0 prescribes.
"""

from __future__ import annotations

import ctypes
import logging
import math
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import fmpy
import numpy as np
import pandas as pd
from fmpy import calloc, free
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2True,
)
from fmpy.model_description import ModelDescription, ModelVariable

from .errors import ConfigError, Interrupted, StepFailed
from .system import System, TimeGrid, split_port

__all__ = ["CosimResult", "run_system", "STATUS_LABELS"]

logger = logging.getLogger(__name__)
fmu_logger = logging.getLogger("orchestration.fmu")

STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")
"""fmi2Status values as lower-case labels, indexed by the status code."""

MessageCallback = Callable[[str, str, str], None]

_KINDS = ("real", "int", "bool")
_KIND_OF_TYPE = {"Real": "real", "Integer": "int", "Enumeration": "int", "Boolean": "bool", "String": "str"}
_CTYPE = {"real": ctypes.c_double, "int": ctypes.c_int, "bool": ctypes.c_int}
_STORAGE = {"real": "real", "int": "int", "bool": "int"}
"""Value table of each kind: fmi2Integer and fmi2Boolean are both C ints, so they share one int32 table."""
_DTYPE = {"real": np.float64, "int": np.int32}
_FRAME_DTYPE = {"real": np.float64, "int": np.int64, "bool": np.bool_}
_FMI_NAME = {"real": "Real", "int": "Integer", "bool": "Boolean"}
_CHUNK = 256
"""Ticks between checks for Ctrl-C, progress updates and record bookkeeping."""
_PROGRESS_PERIOD = 0.05
"""Minimum wall time between progress bar updates [s]."""
_MAX_PERIOD = 1 << 16
"""Largest schedule period (lcm of the instances' ticks per step) that is tabulated."""
_KEEP_LOADED = True
"""FMU libraries are never unloaded (fmpy's freeInstance would dlclose them): unloading a pythonfmu 0.7
library corrupts the heap of the importing process, which then aborts at exit ("corrupted double-linked
list", PythonFMU issue #228). Instances are freed with fmi2FreeInstance only."""
_LEAKED_CALLBACKS: list[Any] = []
"""Logger callbacks of instances that could not be freed (see `_Runner.teardown`)."""


@dataclass(frozen=True)
class CosimResult:
    """Outcome of `run_system`.

    Parameters
    ----------
    frame : pandas.DataFrame
        Recorded signals: ``time`` then ``<instance>.<variable>`` in instance order, then variable order. After
        a failure it holds the rows recorded before it.
    success : bool
        True if the run reached stop time.
    status : str
        ``"ok"``, or why the run stopped: ``"error"``, ``"discard"``, ``"fatal"``, ``"nan"``, ``"interrupted"``.
    message : str
        Empty on success, else one line ``"instance <name> at t=<time>: <what>, <FMU log message>"``.
    messages : list of tuple of str
        ``(instance, status, text)`` of every FMU log message with status warning or worse.
    wall_seconds : float
        Wall time of the stepping loop (ticks, transfers, recording) [s].
    fmu_seconds : float
        Part of `wall_seconds` spent inside FMU calls [s].
    steps : dict of str to int
        Number of doStep calls per instance.
    base_step : float
        The tick length [s].
    setup_seconds : float
        Wall time outside the loop: reading, extracting, instantiating, initializing and freeing the FMUs [s].
    fmus : dict of str to dict
        Per instance: ``fmu`` path, ``guid``, ``version``, ``model_identifier`` and ``generation_tool`` of the
        FMU's model description.
    error : StepFailed or Interrupted or None
        The failure as an exception object (not raised); None on success. `check` raises it.
    """

    frame: pd.DataFrame
    success: bool
    status: str
    message: str
    messages: list[tuple[str, str, str]]
    wall_seconds: float
    fmu_seconds: float
    steps: dict[str, int]
    base_step: float
    setup_seconds: float = 0.0
    fmus: dict[str, dict[str, str | None]] = field(default_factory=dict)
    error: StepFailed | Interrupted | None = None

    @property
    def overhead(self) -> float:
        """Share of the loop's wall time spent outside FMU calls (0 to 1; NaN for an empty loop)."""
        if self.wall_seconds <= 0.0:
            return math.nan
        return 1.0 - self.fmu_seconds / self.wall_seconds

    def check(self) -> CosimResult:
        """Return the result if the run succeeded, else raise.

        Returns
        -------
        CosimResult
            This result.

        Raises
        ------
        Interrupted
            If the user pressed Ctrl-C.
        StepFailed
            If an FMU failed or produced a non-finite value.
        """
        if self.success:
            return self
        if self.error is not None:
            raise self.error
        raise StepFailed(instance="", time=math.nan, status=self.status, message=self.message)


# ----------------------------------------------------------------------------------------------------------------
# Model descriptions and validation


@dataclass
class _Model:
    """What the master needs from one FMU file's model description."""

    path: Path
    md: ModelDescription
    variables: dict[str, ModelVariable]
    order: dict[str, int]
    feedthrough: frozenset[str]
    """Names of the inputs some output depends on."""

    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.md.modelVariables if v.causality == causality]

    def settable(self) -> list[str]:
        """Variables that can be given a start value before initialization."""
        names = []
        for v in self.md.modelVariables:
            if v.variability == "constant" or v.causality in ("calculatedParameter", "independent"):
                continue
            if v.causality == "parameter" or (v.start is not None and v.initial != "calculated"):
                names.append(v.name)
        return names


def _read_model(path: Path, instance: str) -> _Model:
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
    variables = {v.name: v for v in md.modelVariables}
    inputs = [v.name for v in md.modelVariables if v.causality == "input"]
    feedthrough: set[str] = set()
    for unknown in md.outputs:
        if unknown.dependencies is None:  # FMI 2.0: absent attribute = depends on all knowns
            feedthrough.update(inputs)
        else:
            feedthrough.update(d.name for d in unknown.dependencies if d.causality == "input")
    order = {v.name: i for i, v in enumerate(md.modelVariables)}
    return _Model(path=path, md=md, variables=variables, order=order, feedthrough=frozenset(feedthrough))


def _unit(var: ModelVariable) -> str | None:
    if var.unit:
        return var.unit
    declared = var.declaredType
    return getattr(declared, "unit", None) or None


def _list(names: list[str]) -> str:
    return ", ".join(names) if names else "none"


def _variable(system: System, models: list[_Model], port: str, causality: str, what: str) -> tuple[int, str]:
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
    if _KIND_OF_TYPE.get(var.type, "str") == "str":
        raise ConfigError(f"{what} {port!r} has type {var.type}; only Real, Integer and Boolean can be connected")
    return ii, var_name


def _parameter_value(port: str, var: ModelVariable, value: Any) -> float | int | bool | str:
    kind = _KIND_OF_TYPE.get(var.type, "str")
    ok = False
    if kind == "real":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        value = float(value) if ok else value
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
class _Layout:
    """Validated, index-based description of the data flow (no FMU objects yet)."""

    names: list[str]
    models: list[_Model]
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
    feedthrough: list[bool]
    order: list[int]
    """Feedthrough instances in topological order."""
    read_early: list[bool]
    set_late: list[bool]
    parameters: list[list[tuple[str, str, Any]]]
    """Per instance: (kind incl. "str", variable, value)."""


def _strongly_connected(n: int, edges: dict[int, set[int]]) -> list[list[int]]:
    """Tarjan's algorithm; returns the components in discovery order."""
    index: dict[int, int] = {}
    low: dict[int, int] = {}
    stack: list[int] = []
    on_stack: set[int] = set()
    components: list[list[int]] = []

    def visit(v: int) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            components.append(sorted(component))

    for v in range(n):
        if v not in index:
            visit(v)
    return components


def _topological(n: int, edges: dict[int, set[int]]) -> list[int]:
    """Kahn's algorithm, ties broken by instance order (the graph is acyclic)."""
    indegree = [0] * n
    for targets in edges.values():
        for w in targets:
            indegree[w] += 1
    ready = sorted(v for v in range(n) if indegree[v] == 0)
    order = []
    while ready:
        v = ready.pop(0)
        order.append(v)
        for w in sorted(edges.get(v, ())):
            indegree[w] -= 1
            if indegree[w] == 0:
                ready.append(w)
                ready.sort()
    return order


def _load_models(system: System) -> list[_Model]:
    """Read each distinct FMU's model description once; one entry per instance."""
    cache: dict[Path, _Model] = {}
    models = []
    for inst in system.instances:
        key = inst.fmu.resolve()
        if key not in cache:
            cache[key] = _read_model(inst.fmu, inst.name)
        models.append(cache[key])
    return models


def _check_parameters(system: System, models: list[_Model]) -> list[list[tuple[str, str, Any]]]:
    """Per instance: (kind, variable, value) of each start value, checked against the model description."""
    parameters = []
    for inst, model in zip(system.instances, models):
        settable = model.settable()
        entries = []
        for key, value in inst.parameters.items():
            if key not in settable:
                raise ConfigError(
                    f"unknown parameter {inst.name}.{key} (parameters of {inst.name!r}: {_list(settable)})"
                )
            var = model.variables[key]
            entries.append((_KIND_OF_TYPE.get(var.type, "str"), key, _parameter_value(f"{inst.name}.{key}", var, value)))
        parameters.append(entries)
    return parameters


def _check_connections(system: System, models: list[_Model]) -> list[tuple[int, str, int, str]]:
    """Resolve the connections to (source instance, output, target instance, input), checking each one."""
    connections = []
    sources_of: dict[tuple[int, str], str] = {}
    for conn in system.connections:
        si, sv = _variable(system, models, conn.source, "output", "connection source")
        ti, tv = _variable(system, models, conn.target, "input", "connection target")
        svar, tvar = models[si].variables[sv], models[ti].variables[tv]
        if _KIND_OF_TYPE[svar.type] != _KIND_OF_TYPE[tvar.type]:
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


def _recorded_variables(system: System, models: list[_Model]) -> list[set[str]]:
    """Per instance, the variables to record: `system.outputs`, or every non-String output."""
    names = [inst.name for inst in system.instances]
    recorded: list[set[str]] = [set() for _ in models]
    if system.outputs is None:
        for ii, model in enumerate(models):
            recorded[ii].update(
                v.name for v in model.md.modelVariables
                if v.causality == "output" and _KIND_OF_TYPE.get(v.type, "str") != "str"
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
        if _KIND_OF_TYPE.get(model.variables[var_name].type, "str") == "str":
            raise ConfigError(f"output {port!r} has type String, which cannot be recorded")
        recorded[ii].add(var_name)
    return recorded


def _feedthrough_order(
    names: list[str], models: list[_Model], connections: list[tuple[int, str, int, str]]
) -> tuple[list[bool], list[int], list[bool], list[bool]]:
    """Feedthrough flags, topological order of the feedthrough instances, and the Gauss-Seidel shortcuts.

    An instance has feedthrough if one of its connected inputs reaches an output directly. ``read_early[i]`` is
    False when its step-1 read is useless (nothing reads it before its step-2 read); ``set_late[i]`` is False
    when its step-2 inputs are still current at step 4 (every source was updated before it).

    Raises
    ------
    ConfigError
        If the direct-feedthrough graph has a cycle (an algebraic loop).
    """
    n = len(names)
    edges: dict[int, set[int]] = {}
    feedthrough = [False] * n
    for si, _, ti, tv in connections:
        if tv in models[ti].feedthrough:
            edges.setdefault(si, set()).add(ti)
            feedthrough[ti] = True
    for component in _strongly_connected(n, edges):
        if len(component) > 1 or component[0] in edges.get(component[0], ()):
            members = set(component)
            links = [
                f"{names[si]}.{sv} -> {names[ti]}.{tv}"
                for si, sv, ti, tv in connections
                if si in members and ti in members and tv in models[ti].feedthrough
            ]
            raise ConfigError(
                f"algebraic loop between instances {', '.join(names[i] for i in component)}: "
                f"the direct-feedthrough connections {'; '.join(links)} form a cycle"
            )
    position = {ii: p for p, ii in enumerate(_topological(n, edges))}
    order = sorted((ii for ii in range(n) if feedthrough[ii]), key=position.__getitem__)
    read_early = [True] * n
    set_late = [True] * n
    for ii in order:
        read_early[ii] = any(
            si == ii and feedthrough[ti] and position[ti] <= position[ii] for si, _, ti, _ in connections
        )
        set_late[ii] = any(
            ti == ii and feedthrough[si] and position[si] >= position[ii] for si, _, ti, _ in connections
        )
    return feedthrough, order, read_early, set_late


def _compile(system: System) -> _Layout:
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
    feedthrough, order, read_early, set_late = _feedthrough_order(names, models, connections)

    # read = recorded or connected; per storage table, kind after kind, instance after instance, model order
    read_sets = [set(r) for r in recorded]
    for si, sv, _, _ in connections:
        read_sets[si].add(sv)
    reads: list[dict[str, list[str]]] = []
    for ii, model in enumerate(models):
        ordered = sorted(read_sets[ii], key=model.order.__getitem__)
        reads.append({kind: [v for v in ordered if _KIND_OF_TYPE[model.variables[v].type] == kind] for kind in _KINDS})
    slots: dict[tuple[int, str], tuple[str, int]] = {}
    sizes = dict.fromkeys(_DTYPE, 0)
    for kind in _KINDS:
        for ii in range(len(models)):
            for v in reads[ii][kind]:
                slots[(ii, v)] = (kind, sizes[_STORAGE[kind]])
                sizes[_STORAGE[kind]] += 1
    inputs: list[dict[str, list[tuple[str, int]]]] = [{kind: [] for kind in _KINDS} for _ in models]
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
    return _Layout(
        names=names,
        models=models,
        grid=grid,
        scheme=system.scheme,
        reads=reads,
        slots=slots,
        inputs=inputs,
        columns=columns,
        feedthrough=feedthrough,
        order=order,
        read_early=read_early,
        set_late=set_late,
        parameters=parameters,
    )


# ----------------------------------------------------------------------------------------------------------------
# Running


class _CallFailed(Exception):
    """Internal: an FMU call returned discard, error or fatal."""

    def __init__(self, instance: int, what: str, status: int, time: float) -> None:
        super().__init__(what)
        self.instance, self.what, self.status, self.time = instance, what, status, time


class _NonFinite(Exception):
    """Internal: the value table holds NaN or Inf."""

    def __init__(self, time: float) -> None:
        super().__init__(time)
        self.time = time


class _UserInterrupt(Exception):
    """Internal: Ctrl-C was pressed."""

    def __init__(self, time: float) -> None:
        super().__init__(time)
        self.time = time


@contextmanager
def _sigint_flag() -> Iterator[list[bool]]:
    """Turn the first Ctrl-C into a flag, checked between chunks of ticks.

    The FMUs of pythonfmu run Python code in this interpreter, so a KeyboardInterrupt raised inside an FMU
    callback would surface as an FMU error. The first Ctrl-C only sets the flag (and restores the previous
    handler, so a second Ctrl-C raises KeyboardInterrupt). Outside the main thread nothing is installed.
    """
    flag = [False]
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = signal.getsignal(signal.SIGINT)

    def handler(signum: int, frame: Any) -> None:
        flag[0] = True
        signal.signal(signal.SIGINT, previous)

    signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def _c_function(slave: FMU2Slave, name: str) -> Any:
    """A fresh ctypes handle on an FMI function of the slave's library, returning fmi2Status.

    It has no ``argtypes``: the hot loop passes ready-made ctypes objects of the exact C types (``c_void_p``,
    ``c_uint`` arrays, ``c_size_t``, typed pointers, ``c_double``, ``c_int``), which skips the per-call argument
    conversion of ctypes (about 0.4 us per call).
    """
    function = slave.dll[name]
    function.argtypes = None
    function.restype = ctypes.c_int
    return function


class _Runner:
    """One run: the FMU instances, their ctypes call tables, the value tables and the stepping loop."""

    def __init__(self, system: System, layout: _Layout, on_message: MessageCallback | None) -> None:
        self.system = system
        self.layout = layout
        self.grid = layout.grid
        self.on_message = on_message
        self.names = layout.names
        n = len(self.names)
        self.slaves: list[FMU2Slave | None] = [None] * n
        self.state = ["new"] * n  # new, instantiated, initialized, discard, error, fatal
        self._callbacks: list[Any] = []
        self.messages: list[tuple[str, str, str]] = []
        self._message_seq: list[int] = []
        self._seq = 0
        self._mark = 0
        self._last: list[tuple[int, str] | None] = [None] * n
        self.unzip_root: str | None = None
        self.fmu_seconds_loop = 0.0
        self.interrupted = [False]
        self.steps = [0] * n
        self.rows = 0
        self.tables = {
            storage: np.zeros(sum(1 for kind, _ in layout.slots.values() if _STORAGE[kind] == storage), dtype)
            for storage, dtype in _DTYPE.items()
        }
        self.records = {
            storage: np.empty((self.grid.n_rows, table.size), table.dtype) for storage, table in self.tables.items()
        }

    # -- messages --------------------------------------------------------------------------------------------

    def _logger_for(self, ii: int) -> Any:
        def log(env: Any, instance_name: bytes, status: int, category: bytes, message: bytes) -> None:
            try:
                self._log(ii, status, message)
            except Exception:  # never let an exception cross the C boundary
                logger.exception("failed to handle a log message of instance %s", self.names[ii])

        callbacks = fmi2CallbackFunctions()
        callbacks.logger = fmi2CallbackLoggerTYPE(log)
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(callbacks))  # formats the variadic message natively
        except Exception as exc:
            logger.warning("fmpy's logger proxy is unavailable, FMU messages are not formatted: %s", exc)
        self._callbacks.append((log, callbacks))
        return callbacks

    def _log(self, ii: int, status: int, message: bytes | None) -> None:
        text = (message or b"").decode("utf-8", errors="replace").strip()
        label = STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else f"status {status}"
        name = self.names[ii]
        self._seq += 1
        self._last[ii] = (self._seq, text)
        if status == 0:
            fmu_logger.debug("%s: %s", name, text)
            return
        self.messages.append((name, label, text))
        self._message_seq.append(self._seq)
        if self.on_message is None:
            level = logging.WARNING if status in (1, 2) else logging.ERROR
            fmu_logger.log(level, "%s: [%s] %s", name, label, text)
        else:
            try:
                self.on_message(name, label, text)
            except Exception:
                logger.exception("on_message raised for a message of instance %s", name)

    def _recent_log(self, ii: int) -> str:
        """Messages of instance `ii` since the current tick (or call) began, as one line."""
        name = self.names[ii]
        texts = [
            text for (inst, _, text), seq in zip(self.messages, self._message_seq) if inst == name and seq > self._mark
        ]
        if not texts and self._last[ii] is not None and self._last[ii][0] > self._mark:
            texts = [self._last[ii][1]]
        return " ".join("; ".join(t for t in texts if t).split())

    def _failure(self, ii: int, t: float, status: str, what: str) -> StepFailed:
        log = self._recent_log(ii)
        message = f"instance {self.names[ii]} at t={t:.12g}: {what}" + (f", {log}" if log else "")
        return StepFailed(instance=self.names[ii], time=t, status=status, message=message)

    # -- lifecycle -------------------------------------------------------------------------------------------

    def _call(self, ii: int, what: str, function: Callable[..., Any], *args: Any) -> Any:
        """Call a (non-hot-loop) fmpy method, translating its failures to _CallFailed."""
        try:
            return function(*args)
        except FMICallException as exc:
            label = STATUS_LABELS[exc.status] if 0 <= exc.status < len(STATUS_LABELS) else exc.status
            raise _CallFailed(ii, f"{what} returned {label}", exc.status, self.grid.start_time) from exc

    def setup(self) -> None:
        """Extract each distinct FMU once, instantiate, set up, parameterize and initialize every instance."""
        layout = self.layout
        self.unzip_root = tempfile.mkdtemp(prefix="orchestration-")
        unzipped: dict[Path, str] = {}
        for ii, (inst, model) in enumerate(zip(self.system.instances, layout.models)):
            key = model.path.resolve()
            if key not in unzipped:
                target = Path(self.unzip_root) / f"{len(unzipped)}_{model.path.stem}"
                unzipped[key] = str(fmpy.extract(str(model.path), unzipdir=str(target)))
            self._mark = self._seq
            try:
                slave = FMU2Slave(
                    guid=model.md.guid,
                    unzipDirectory=unzipped[key],
                    modelIdentifier=model.md.coSimulation.modelIdentifier,
                    instanceName=inst.name,
                )
            except Exception as exc:  # fmpy raises plain Exception when the binary cannot be loaded
                raise _CallFailed(ii, f"cannot load the FMU binary ({exc})", 3, self.grid.start_time) from exc
            try:
                slave.instantiate(visible=False, callbacks=self._logger_for(ii), loggingOn=True)
            except Exception as exc:  # fmpy raises plain Exception when fmi2Instantiate returns NULL
                slave.freeLibrary()
                raise _CallFailed(ii, "fmi2Instantiate failed", 3, self.grid.start_time) from exc
            self.slaves[ii] = slave
            self.state[ii] = "instantiated"
        setters = {"real": "setReal", "int": "setInteger", "bool": "setBoolean", "str": "setString"}
        for ii, slave in enumerate(self.slaves):
            self._mark = self._seq
            self._call(ii, "setupExperiment", slave.setupExperiment, None, self.grid.start_time, self.grid.stop_time)
            model = layout.models[ii]
            for kind, name, value in layout.parameters[ii]:
                vr = model.variables[name].valueReference
                self._call(ii, f"setting parameter {name} = {value!r}", getattr(slave, setters[kind]), [vr], [value])
        for ii, slave in enumerate(self.slaves):
            self._mark = self._seq
            self._call(ii, "enterInitializationMode", slave.enterInitializationMode)
        for ii, slave in enumerate(self.slaves):
            self._mark = self._seq
            self._call(ii, "exitInitializationMode", slave.exitInitializationMode)
            self.state[ii] = "initialized"

    def teardown(self) -> None:
        """Terminate every healthy instance, free the instantiated ones and remove the extracted files.

        An instance that returned fmi2Fatal is not freed (FMI 2.0 forbids any further call to it) and its
        library stays loaded. This also avoids a pythonfmu 0.7 bug: after a Python exception it has already
        released its Python objects, and fmi2FreeInstance releases them a second time, which corrupts the
        interpreter (a segmentation fault at a later garbage collection).
        """
        leaked = False
        for ii, slave in enumerate(self.slaves):
            if slave is None:
                continue
            if self.state[ii] in ("initialized", "discard"):
                try:
                    slave.terminate()
                except Exception as exc:
                    logger.warning("instance %s: fmi2Terminate failed: %s", self.names[ii], exc)
            if self.state[ii] == "fatal":
                logger.debug("instance %s returned fmi2Fatal: not freed", self.names[ii])
                leaked = True
            else:
                try:
                    slave.fmi2FreeInstance(slave.component)  # not freeInstance(): see _KEEP_LOADED
                except Exception as exc:
                    logger.warning("instance %s: fmi2FreeInstance failed: %s", self.names[ii], exc)
            self.slaves[ii] = None
        if leaked:  # the unfreed instance keeps pointers to our logger callbacks: keep them alive for good
            _LEAKED_CALLBACKS.extend(self._callbacks)
        self._callbacks.clear()
        if self.unzip_root is not None:
            shutil.rmtree(self.unzip_root, ignore_errors=True)
            self.unzip_root = None

    # -- call tables -----------------------------------------------------------------------------------------

    def _build_ops(self) -> None:
        """Precompute, per instance, the ctypes calls that read outputs, set inputs and step."""
        layout = self.layout
        pointer = ctypes.POINTER
        n = len(self.names)
        self._keep: list[Any] = []
        self.read_ops: list[tuple[Any, ...]] = []
        self.set_ops: list[tuple[Any, ...]] = []
        self.step_fns: list[Any] = []
        for ii in range(n):
            slave = self.slaves[ii]
            comp = ctypes.c_void_p(slave.component)
            model = layout.models[ii]
            reads, sets = [], []
            for kind in _KINDS:
                ctype = _CTYPE[kind]
                table = self.tables[_STORAGE[kind]]
                names = layout.reads[ii][kind]
                if names:
                    fn = _c_function(slave, f"fmi2Get{_FMI_NAME[kind]}")
                    vrs = (ctypes.c_uint * len(names))(*(model.variables[v].valueReference for v in names))
                    first = layout.slots[(ii, names[0])][1]
                    ptr = ctypes.cast(table.ctypes.data + first * table.itemsize, pointer(ctype))
                    reads.append((fn, comp, vrs, ctypes.c_size_t(len(names)), ptr, None, ii))
                    self._keep.append(vrs)
                entries = layout.inputs[ii][kind]
                if entries:
                    fn = _c_function(slave, f"fmi2Set{_FMI_NAME[kind]}")
                    vrs = (ctypes.c_uint * len(entries))(*(model.variables[v].valueReference for v, _ in entries))
                    src = [slot for _, slot in entries]
                    if src == list(range(src[0], src[0] + len(src))):  # contiguous: pass the table itself
                        ptr = ctypes.cast(table.ctypes.data + src[0] * table.itemsize, pointer(ctype))
                        gather = None
                    else:
                        buf = np.zeros(len(src), _DTYPE[kind])
                        ptr = buf.ctypes.data_as(pointer(ctype))
                        gather = (buf, table, np.asarray(src, dtype=np.intp))
                        self._keep.append(buf)
                    sets.append((fn, comp, vrs, ctypes.c_size_t(len(entries)), ptr, gather, ii))
                    self._keep.append(vrs)
            self.read_ops.append(tuple(reads))
            self.set_ops.append(tuple(sets))
            self.step_fns.append((_c_function(slave, "fmi2DoStep"), comp))

    def _plan(self, due: tuple[bool, ...], stepping: bool = True) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
        """Phase A (gets and sets before recording) and phase B (sets and doSteps) for a set of due instances."""
        layout = self.layout
        n = len(due)
        phase_a: list[Any] = []
        phase_b: list[Any] = []
        if layout.scheme == "jacobi":  # classic Jacobi: read every output at t_k, then set every input
            for ii in range(n):
                if due[ii]:
                    phase_a.extend(self.read_ops[ii])
            for ii in range(n):
                if due[ii]:
                    phase_a.extend(self.set_ops[ii])
        else:
            for ii in range(n):
                if due[ii] and (not layout.feedthrough[ii] or layout.read_early[ii]) and not (
                        stepping and self._post_read(ii)):
                    phase_a.extend(self.read_ops[ii])
            for ii in layout.order:
                if due[ii]:
                    phase_a.extend(self.set_ops[ii])
                    phase_a.extend(self.read_ops[ii])
        if stepping:
            h = self.grid.base_step
            step_order = list(range(n))
            if layout.scheme != "jacobi":  # feedthrough first, then longer steps, then one-tick steps in order
                step_order.sort(key=lambda ii: (not layout.feedthrough[ii], self._post_read(ii)))
            for ii in step_order:
                if due[ii]:
                    sets = ()
                    if layout.scheme != "jacobi" and (not layout.feedthrough[ii] or layout.set_late[ii]):
                        sets = self.set_ops[ii]
                    nt = self.grid.instance_ticks[ii]
                    fn, comp = self.step_fns[ii]
                    post = self.read_ops[ii] if self._post_read(ii) else ()
                    phase_b.append((sets, fn, comp, ctypes.c_double(nt * h), nt, ii, post))
        return tuple(phase_a), tuple(phase_b)

    def _post_read(self, ii: int) -> bool:
        """Gauss-Seidel reads this instance's outputs right after its step (no feedthrough, one-tick step)."""
        layout = self.layout
        return (layout.scheme != "jacobi" and not layout.feedthrough[ii]
                and self.grid.instance_ticks[ii] == 1)

    # -- the loop --------------------------------------------------------------------------------------------

    def _check_finite(self, t: float) -> None:
        table = self.tables["real"]
        if table.size and not np.isfinite(table).all():
            raise _NonFinite(t)

    def _non_finite_failure(self, t: float) -> StepFailed:
        table = self.tables["real"]
        slot = int(np.flatnonzero(~np.isfinite(table))[0])
        for (ii, name), (kind, s) in self.layout.slots.items():
            if kind == "real" and s == slot:
                self._mark = self._seq  # FMU messages are not the cause here
                causality = self.layout.models[ii].variables[name].causality
                return self._failure(ii, t, "nan", f"{causality} {name} is {float(table[slot])!r}")
        raise AssertionError("non-finite slot without owner")  # pragma: no cover

    def run(self, progress: bool) -> None:
        """Initial read, then every tick, then the final row at stop time."""
        grid = self.grid
        ticks = grid.instance_ticks
        n = len(ticks)
        period = math.lcm(*ticks)
        cache: dict[tuple[bool, ...], tuple[Any, ...]] = {}

        def plan_for(k: int) -> tuple[Any, ...]:
            due = tuple(k % nt == 0 for nt in ticks)
            if due not in cache:
                cache[due] = self._plan(due)
            return cache[due]

        plans = [plan_for(k) for k in range(period)] if period <= _MAX_PERIOD else None
        final_a, _ = self._plan((True,) * n, stepping=False)
        initial = tuple(op for ii in range(n) for op in self.read_ops[ii])
        if self.layout.scheme == "jacobi":
            # initial values resolved through the feedthrough graph before the first step (as libcosim's
            # initialization does), so that Jacobi's first step starts from consistent inputs
            initial += tuple(op for ii in self.layout.order for op in (*self.set_ops[ii], *self.read_ops[ii]))

        pc = time.perf_counter
        t0, h, K = grid.start_time, grid.base_step, grid.n_ticks
        every = grid.output_every
        table_real = self.tables["real"]
        check_nan = table_real.size > 0
        dot = table_real.dot
        isfinite = math.isfinite
        record_pairs = [(self.records[s], table) for s, table in self.tables.items() if table.size]
        steps = self.steps
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=grid.stop_time - grid.start_time, unit="s", unit_scale=False, leave=False,
                       bar_format="{l_bar}{bar}| {n:.4g}/{total:.4g} s [{elapsed}<{remaining}]")
        shown_tick = 0
        last_shown = pc()
        fmu = 0.0
        k = 0
        t = t0
        r = 0
        t_c = ctypes.c_double(t0)  # doStep's currentCommunicationPoint, updated in place
        true_c = ctypes.c_int(fmi2True)  # noSetFMUStatePriorToCurrentPoint
        with _sigint_flag() as interrupted:
            self.interrupted = interrupted
            try:
                # initial values (used by Jacobi at tick 0 and checked for NaN)
                for fn, comp, vr, nv, ptr, gather, ii in initial:
                    if gather is not None:
                        gather[0][:] = gather[1][gather[2]]
                    t1 = pc()
                    st = fn(comp, vr, nv, ptr)
                    fmu += pc() - t1
                    if st > 1:
                        raise _CallFailed(ii, f"{fn.__name__} returned {STATUS_LABELS[min(st, 5)]}", st, t)
                if check_nan and not isfinite(dot(table_real)):
                    self._check_finite(t)
                next_row = 0
                k_begin = 0
                while k_begin <= K:
                    k_end = min(K + 1, k_begin + _CHUNK)
                    for k in range(k_begin, k_end):
                        t = t0 + k * h
                        t_c.value = t
                        self._mark = self._seq
                        if k < K:
                            phase_a, phase_b = plans[k % period] if plans is not None else plan_for(k)
                        else:
                            phase_a, phase_b = final_a, ()
                        # phase A: gets (and sets of feedthrough / Jacobi instances), in plan order
                        for fn, comp, vr, nv, ptr, gather, ii in phase_a:
                            if gather is not None:
                                gather[0][:] = gather[1][gather[2]]
                            t1 = pc()
                            st = fn(comp, vr, nv, ptr)
                            fmu += pc() - t1
                            if st > 1:
                                raise _CallFailed(ii, f"{fn.__name__} returned {STATUS_LABELS[min(st, 5)]}", st, t)
                        if check_nan and not isfinite(dot(table_real)):
                            self._check_finite(t)  # raises unless it was a harmless overflow of the dot product
                        if k == next_row or k == K:
                            for rec, tab in record_pairs:
                                rec[r] = tab
                            r += 1
                            next_row += every
                        # phase B: set inputs, then step
                        for sets, fn, comp, size, nt, ii, post in phase_b:
                            for sfn, scomp, vr, nv, ptr, gather, _ in sets:
                                if gather is not None:
                                    gather[0][:] = gather[1][gather[2]]
                                t1 = pc()
                                st = sfn(scomp, vr, nv, ptr)
                                fmu += pc() - t1
                                if st > 1:
                                    raise _CallFailed(ii, f"{sfn.__name__} returned {STATUS_LABELS[min(st, 5)]}",
                                                      st, t)
                            if k + nt > K:  # the last step of a slow instance ends at stop time
                                size = ctypes.c_double((K - k) * h)
                            t1 = pc()
                            st = fn(comp, t_c, size, true_c)
                            fmu += pc() - t1
                            if st > 1:
                                raise _CallFailed(
                                    ii,
                                    f"doStep(t={t:.12g}, h={size.value:.12g}) returned {STATUS_LABELS[min(st, 5)]}",
                                    st, t,
                                )
                            steps[ii] += 1
                            for rfn, rcomp, vr, nv, ptr, _, _ in post:  # newest outputs for later instances
                                t1 = pc()
                                st = rfn(rcomp, vr, nv, ptr)
                                fmu += pc() - t1
                                if st > 1:
                                    raise _CallFailed(ii, f"{rfn.__name__} returned {STATUS_LABELS[min(st, 5)]}",
                                                      st, t)
                    k_begin = k_end
                    if interrupted[0]:
                        raise _UserInterrupt(t0 + min(k_end, K) * h)
                    if bar is not None and pc() - last_shown >= _PROGRESS_PERIOD:
                        shown = min(k_end, K)
                        bar.update((shown - shown_tick) * h)
                        shown_tick, last_shown = shown, pc()
            except KeyboardInterrupt:
                raise _UserInterrupt(t) from None
            finally:
                self.fmu_seconds_loop = fmu
                self.rows = r
                if bar is not None:
                    bar.close()

    # -- result ----------------------------------------------------------------------------------------------

    def frame(self) -> pd.DataFrame:
        """The recorded rows as a DataFrame (``time`` first)."""
        r = self.rows
        data: dict[str, Any] = {"time": self.grid.row_times(r)}
        for name, kind, slot in self.layout.columns:
            data[name] = self.records[_STORAGE[kind]][:r, slot].astype(_FRAME_DTYPE[kind])
        return pd.DataFrame(data)


def _fmu_metadata(layout: _Layout) -> dict[str, dict[str, str | None]]:
    return {
        name: {
            "fmu": str(model.path),
            "guid": model.md.guid,
            "version": model.md.version,
            "model_identifier": model.md.coSimulation.modelIdentifier,
            "generation_tool": model.md.generationTool,
        }
        for name, model in zip(layout.names, layout.models)
    }


def run_system(
    system: System,
    *,
    progress: bool = False,
    on_message: MessageCallback | None = None,
) -> CosimResult:
    """Co-simulate `system` from start to stop time.

    Parameters
    ----------
    system : System
        Instances, connections, time grid and coupling scheme.
    progress : bool
        Show a tqdm progress bar over simulated time (updated at most 20 times a second).
    on_message : callable, optional
        ``on_message(instance, status, text)`` for each FMU log message with status warning or worse. By
        default they go to the ``orchestration.fmu`` logger. Messages with status ok go to that logger at debug
        level only.

    Returns
    -------
    CosimResult
        The recorded frame and run statistics. A failure during the run (an FMU call returning discard, error
        or fatal; a NaN or Inf value; Ctrl-C) does not raise: it gives ``success=False``, a `status`, a one-line
        `message` and the rows recorded before the failure. Use `CosimResult.check` to raise instead.

    Raises
    ------
    ConfigError
        If the system does not match its FMUs: unknown instance, variable or parameter (the message lists the
        valid names), a connection from a non-output or to a non-input, mismatched types or units, an input
        connected twice, or an algebraic loop (the message names its instances).
    """
    started = time.perf_counter()
    layout = _compile(system)
    runner = _Runner(system, layout, on_message)
    error: StepFailed | Interrupted | None = None
    loop_seconds = 0.0
    try:
        try:
            runner.setup()
            runner._build_ops()
            loop_start = time.perf_counter()
            try:
                runner.run(progress)
            finally:
                loop_seconds = time.perf_counter() - loop_start
        except _CallFailed as exc:
            label = STATUS_LABELS[exc.status] if 0 <= exc.status < len(STATUS_LABELS) else "error"
            label = label if label in ("discard", "error", "fatal") else "error"
            if runner.state[exc.instance] != "new":
                runner.state[exc.instance] = label
            if runner.interrupted[0]:  # Ctrl-C inside an FMU's Python code surfaces as an FMU failure
                error = Interrupted(f"interrupted by the user at t={exc.time:.12g}")
            else:
                error = runner._failure(exc.instance, exc.time, label, exc.what)
        except _NonFinite as exc:
            error = runner._non_finite_failure(exc.time)
        except _UserInterrupt as exc:
            error = Interrupted(f"interrupted by the user at t={exc.time:.12g}")
    finally:
        runner.teardown()
    frame = runner.frame()
    fmu_loop = runner.fmu_seconds_loop
    wall = time.perf_counter() - started
    if error is None:
        status, message = "ok", ""
    elif isinstance(error, Interrupted):
        status, message = "interrupted", str(error)
    else:
        status, message = error.status, error.message
    if error is not None:
        logger.info("run stopped: %s", message)
    return CosimResult(
        frame=frame,
        success=error is None,
        status=status,
        message=message,
        messages=list(runner.messages),
        wall_seconds=loop_seconds,
        fmu_seconds=fmu_loop,
        steps=dict(zip(layout.names, runner.steps)),
        base_step=layout.grid.base_step,
        setup_seconds=wall - loop_seconds,
        fmus=_fmu_metadata(layout),
        error=error,
    )
