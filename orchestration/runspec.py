"""One resolution of a run: a scenario (name or file) or a plain system file, plus the command-line overrides.

Every command that simulates or describes a run (`run`, `analyze`, `export-ssp`, `paper`, `bench`, `reference`)
resolves it here, so an override means the same for all of them. Each override in `RunOptions` either applies
or is refused with a `ConfigError` naming the flag, the value and what would be right:

========================  =================================  ==========================================
override (flag)           scenario                           plain system file
========================  =================================  ==========================================
``level`` (--level)       the level topology to use          refused: a system file has no levels
``sets`` (--set)          parameter of an instance at the    parameter of an instance of the file (the
                          level                              FMU's modelDescription names the valid ones)
``rates`` (--rate)        communication rate of an instance  the instance's step becomes 1 / rate
``stop_time``             stop time                          stop time
``output_interval``       output interval                    output interval
``scheme`` (--jacobi)     coupling scheme                    coupling scheme
``fmu_dir`` (--fmu-dir)   folder of the project FMUs         refused: the file names its FMUs
``build`` (--no-build)    whether stale FMUs may be rebuilt  nothing is ever built (always satisfied)
========================  =================================  ==========================================

The FMU source-stamp check applies to both: a scenario's FMUs must carry the stamp of the current sources
(`fmus.ensure_fmus`); the project FMUs of a system file (those that carry a stamp) must carry one and the same
stamp (`fmus.check_same_stamp`); foreign FMUs without a stamp are not checked.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from .engine.errors import ConfigError
from .fmus import check_same_stamp
from .engine.master import DEFAULT_MAX_TICKS
from .scenarios import LEVELS, Scenario, build_system, list_scenarios, load_scenario
from .engine.system import SCHEMES, System, load_system
from .engine.ticks import check_time
from .engine.validation import nearest

__all__ = ["RunOptions", "ResolvedRun", "is_system_file", "resolve_run", "SYSTEM_LEVEL"]

SYSTEM_LEVEL = "system"
"""The `ResolvedRun.level` of a plain system file (it has no modelling level)."""


def _positive_time(value: float | None, flag: str) -> float | None:
    return None if value is None else check_time(value, flag, positive=True, example=f"{flag} 2")


@dataclass(frozen=True)
class RunOptions:
    """The overrides of a run (the shared run options of the command line), typed.

    Parameters
    ----------
    level : str, optional
        Modelling level (``--level``); None uses the scenario's. Refused for a system file.
    sets : tuple of (instance, parameter, value)
        Start values (``--set instance.variable=value``), applied in order: any variable a master may set before
        initialization (parameters, inputs, variables with a start value whose ``initial`` is exact or approx),
        typed by the FMU's model description (`orchestration.engine.layout.typed_value`).
    texts : mapping of str to str
        ``"instance.variable"`` -> the text given on the command line, which a String variable takes as it is
        (``--set ft.s=0123``); the value of `sets` otherwise.
    rates : mapping of instance to Hz
        Communication rates (``--rate instance=HZ``).
    stop_time, output_interval : float, optional
        ``--stop-time`` and ``--output-interval`` [s]; None keeps the file's.
    scheme : {"gauss_seidel", "jacobi"}, optional
        Coupling scheme (``--jacobi``); None keeps the file's.
    fmu_dir : pathlib.Path, optional
        Folder of the project FMUs for scenarios (``--fmu-dir``); None: <project>/fmus. Refused for a system
        file (it names its FMUs itself).
    build : bool
        Whether missing or stale project FMUs of a scenario may be rebuilt (``--no-build`` makes it False).
        The FMUs of a system file are never built, so False is what a system file always gets.
    outputs : tuple of str, optional
        ``"instance.variable"`` to record; None keeps the file's (a scenario records every output).
    max_ticks : int, optional
        ``--max-ticks``: `resolve_run` refuses a run whose estimated work (`master.estimate_work`: master ticks,
        FMU-internal steps) exceeds it, before anything runs; None: no limit.

    Raises
    ------
    ConfigError
        If a time is not a finite number > 0, a rate is not > 0, the level or scheme is unknown, or an
        assignment is not an (instance, parameter, value) triple.
    """

    level: str | None = None
    sets: tuple[tuple[str, str, Any], ...] = ()
    texts: Mapping[str, str] = field(default_factory=dict)
    rates: Mapping[str, float] = field(default_factory=dict)
    stop_time: float | None = None
    output_interval: float | None = None
    scheme: str | None = None
    fmu_dir: Path | None = None
    build: bool = True
    outputs: tuple[str, ...] | None = None
    max_ticks: int | None = DEFAULT_MAX_TICKS

    def __post_init__(self) -> None:
        if self.max_ticks is not None and (isinstance(self.max_ticks, bool) or not isinstance(self.max_ticks, int)
                                           or self.max_ticks <= 0):
            raise ConfigError(f"--max-ticks {self.max_ticks!r}: expected a whole number > 0, e.g. --max-ticks 1e8")
        if self.level is not None and self.level not in LEVELS:
            raise ConfigError(f"--level {self.level!r}: unknown level; valid levels: {', '.join(LEVELS)}")
        if self.scheme is not None and self.scheme not in SCHEMES:
            raise ConfigError(f"scheme {self.scheme!r}: valid schemes: {', '.join(SCHEMES)}")
        sets = tuple(tuple(s) for s in self.sets)
        for s in sets:
            if len(s) != 3 or not all(isinstance(x, str) and x for x in s[:2]):
                raise ConfigError(f"--set {s!r}: expected (instance, parameter, value), e.g. ('kinematic', 'k1', 0.5)")
        object.__setattr__(self, "sets", sets)
        rates = {}
        for inst, hz in dict(self.rates).items():
            if isinstance(hz, bool) or not isinstance(hz, (int, float)) or not math.isfinite(hz) or hz <= 0:
                raise ConfigError(f"--rate {inst}={hz!r}: expected a rate in Hz > 0, e.g. --rate plant=5000")
            rates[inst] = float(hz)
        object.__setattr__(self, "rates", MappingProxyType(rates))
        object.__setattr__(self, "stop_time", _positive_time(self.stop_time, "--stop-time"))
        object.__setattr__(self, "output_interval", _positive_time(self.output_interval, "--output-interval"))
        if self.fmu_dir is not None:
            object.__setattr__(self, "fmu_dir", Path(self.fmu_dir))
        if self.outputs is not None:
            object.__setattr__(self, "outputs", tuple(self.outputs))


@dataclass(frozen=True)
class ResolvedRun:
    """A run resolved from its source and options, ready for the master, the analysis or the SSP export.

    Parameters
    ----------
    system : System
        The system to simulate, with every override applied.
    info : dict
        What the result sidecar and the analysis read: ``level``, ``rates_hz``, ``models``, ``parameters``
        and, for a scenario, ``scenario``, ``scenario_file``, ``initial_pose``, ``not_applicable_at_level`` and
        ``paper``; for a system file ``system_file``.
    name : str
        The scenario's name, or the system file's stem.
    level : str
        The modelling level, or `SYSTEM_LEVEL` for a system file.
    scenario : Scenario or None
        The scenario as read; None for a system file.
    paper : mapping
        The scenario's paper bounds (``[paper]``); empty for a system file.
    """

    system: System
    info: dict
    name: str
    level: str
    scenario: Scenario | None
    paper: Mapping[str, Any]


def is_system_file(source: str | Path) -> bool:
    """Whether `source` is a plain system file: an existing ``.toml`` with an ``[instances]`` table."""
    path = Path(source)
    if path.suffix != ".toml" or not path.is_file():
        return False
    try:
        with open(path, "rb") as fh:
            return "instances" in tomllib.load(fh)
    except (tomllib.TOMLDecodeError, OSError):
        return False


def resolve_run(source: str | Path, options: RunOptions = RunOptions()) -> ResolvedRun:
    """Resolve a scenario (shipped name or file) or a plain system file with `options` applied.

    Parameters
    ----------
    source : str or path-like
        A shipped scenario name, a scenario ``.toml`` or a system ``.toml`` (see `is_system_file`).
    options : RunOptions
        The overrides; see the module docstring for what each does to either kind of file.

    Returns
    -------
    ResolvedRun

    Raises
    ------
    ConfigError
        For an unknown scenario or level, a bad file, an override that does not apply (naming the flag, the value
        and what would be right), FMUs built from different sources, a system its FMUs refuse
        (`layout.compile_layout`), or work above ``options.max_ticks``.
    """
    resolved = _resolve(source, options)
    if options.max_ticks is not None:
        from .engine.layout import compile_layout
        from .engine.master import check_work
        check_work(compile_layout(resolved.system), resolved.system, options.max_ticks)
    return resolved


def _resolve(source: str | Path, options: RunOptions) -> ResolvedRun:
    if is_system_file(source):
        return _resolve_system_file(Path(source), options)
    scenario = load_scenario(source)
    system, info = build_system(scenario, level=options.level, sets=options.sets, rates=options.rates,
                                stop_time=options.stop_time, output_interval=options.output_interval,
                                scheme=options.scheme, fmu_dir=options.fmu_dir, build=options.build,
                                outputs=options.outputs)
    if options.sets:
        _typed_sets(system, options)   # checked; the scenario's own records typed them
    return ResolvedRun(system, info, scenario.name, info["level"], scenario, MappingProxyType(dict(scenario.paper)))


def _model_variables(fmu: Path, instance: str) -> tuple[str, dict[str, Any]]:
    """(model identifier, {variable name: fmpy ModelVariable}) of an FMU's modelDescription."""
    import fmpy
    try:
        md = fmpy.read_model_description(str(fmu), validate=False)
    except Exception as exc:  # zip or XML problems
        raise ConfigError(f"instance {instance!r}: cannot read the model description of {fmu}: {exc}") from exc
    ident = md.coSimulation.modelIdentifier if md.coSimulation is not None else md.modelName
    return ident, {v.name: v for v in md.modelVariables}


def _variables(system: System) -> dict[str, tuple[str, dict[str, Any]]]:
    """Per instance whose FMU file exists: (model identifier, {variable: ModelVariable})."""
    return {inst.name: _model_variables(inst.fmu, inst.name) for inst in system.instances if inst.fmu.is_file()}


def _typed_sets(system: System, options: RunOptions,
                variables: Mapping[str, tuple[str, Mapping[str, Any]]] | None = None) -> dict[tuple[str, str], Any]:
    """Each --set value typed by its variable (`layout.typed_value`); a variable its FMU cannot be given a
    value of before initialization is refused, naming it, its causality and why (the modelDescription is the
    truth)."""
    from .engine.layout import typed_value, unsettable_reason
    variables = _variables(system) if variables is None else variables
    typed = {}
    for inst, param, value in options.sets:
        if inst not in variables:
            typed[(inst, param)] = value
            continue
        flag = f"--set {inst}.{param}={options.texts.get(f'{inst}.{param}', value)}"
        model_vars = variables[inst][1]
        settable = sorted(n for n, v in model_vars.items() if unsettable_reason(v) is None)
        var = model_vars.get(param)
        if var is None:
            guess = nearest(param, settable)
            raise ConfigError(f"{flag}: the FMU of instance {inst!r} ({system.instance(inst).fmu.name}) has no "
                              f"variable {param!r}" + (f" (did you mean {guess!r}?)" if guess else "") + "; "
                              f"variables it can be given: {', '.join(settable) or 'none'}")
        why = unsettable_reason(var)
        if why is not None:
            raise ConfigError(f"{flag}: {inst}.{param} has causality {var.causality} and cannot be set before "
                              f"initialization: {why}; a master sets parameters, inputs and variables with a start "
                              f"value whose initial is exact or approx ({inst!r}: {', '.join(settable) or 'none'})")
        if var.type == "String":
            value = options.texts.get(f"{inst}.{param}", value)
        try:
            typed[(inst, param)] = typed_value(f"{inst}.{param}", var, value)
        except ConfigError as exc:
            raise ConfigError(f"{flag}: {exc}") from None
    return typed


def _resolve_system_file(path: Path, options: RunOptions) -> ResolvedRun:
    if options.fmu_dir is not None:
        raise ConfigError(f"--fmu-dir {options.fmu_dir}: a system file names its FMUs itself (fmu = \"...\" in "
                          f"each [instances.<name>] of {path}); drop --fmu-dir, or edit the paths in the file")
    if options.level is not None:
        raise ConfigError(f"--level {options.level}: a system file has no levels ({path} lists its instances "
                          "itself); drop --level, or give a scenario instead "
                          f"(shipped: {', '.join(list_scenarios())})")
    system = load_system(path, stop_time=options.stop_time)
    names = [inst.name for inst in system.instances]
    check_same_stamp({inst.name: inst.fmu for inst in system.instances if inst.fmu.is_file()})
    variables = _variables(system)

    params = {inst.name: dict(inst.parameters) for inst in system.instances}
    for inst, param, value in options.sets:
        flag = f"--set {inst}.{param}={value}"
        if inst not in params:
            raise ConfigError(f"{flag}: no instance {inst!r} in {path}; instances: {', '.join(names)}")
    for (inst, param), value in _typed_sets(system, options, variables).items():
        params[inst][param] = value
    steps = {inst.name: inst.step for inst in system.instances}
    for inst, hz in options.rates.items():
        if inst not in steps:
            raise ConfigError(f"--rate {inst}={hz:g}: no instance {inst!r} in {path}; instances: {', '.join(names)}")
        steps[inst] = 1.0 / hz
    changes: dict[str, Any] = {}
    flags = [f"--set {i}.{p}={v}" for i, p, v in options.sets] + [f"--rate {i}={h:g}" for i, h in options.rates.items()]
    if options.sets or options.rates:
        changes["instances"] = tuple(dataclasses.replace(inst, step=steps[inst.name], parameters=params[inst.name])
                                     for inst in system.instances)
    for key, flag in (("stop_time", "--stop-time {:g}"), ("output_interval", "--output-interval {:g}"),
                      ("scheme", "scheme {}"), ("outputs", "outputs {}")):
        value = getattr(options, key)
        if value is not None:
            changes[key] = value
            flags.append("--jacobi" if key == "scheme" and value == "jacobi" else flag.format(value))
    if changes:
        try:
            system = dataclasses.replace(system, **changes)
        except ConfigError as exc:
            raise ConfigError(f"{path} with {' '.join(flags)}: {exc}") from None
    info = {"system_file": str(path), "level": SYSTEM_LEVEL,
            "rates_hz": {inst.name: 1.0 / inst.step for inst in system.instances},
            "models": {name: ident for name, (ident, _) in variables.items()},
            "parameters": {inst.name: dict(inst.parameters) for inst in system.instances}}
    return ResolvedRun(system, info, path.stem, SYSTEM_LEVEL, None, MappingProxyType({}))
