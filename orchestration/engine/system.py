"""Description of a co-simulation system: FMU instances, connections and the time grid.

A `System` knows nothing about what the FMUs model. It is validated when it is built (names, steps, the
integer-tick time grid); the checks that need the FMUs' model descriptions (variables, types, units,
feedthrough) are done by `orchestration.engine.master.run_system`.

Examples
--------
A TOML file read by `load_system` (relative ``fmu`` paths are resolved against the file's folder)::

    start_time = 0.0
    stop_time = 2.0
    output_interval = 0.01
    scheme = "gauss_seidel"
    call_timeout = 5.0    # optional: end the run if one FMU call has not returned after 5 s
    [instances.plant]
    fmu = "fmus/Plant.fmu"
    step = 0.001          # or: rate = 1000.0  (Hz); exactly one of the two
    [instances.plant.parameters]
    m = 1.0
    [[connections]]
    source = "controller.y"
    target = "plant.u"
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from os import PathLike
from pathlib import Path
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError
from .schedule import SCHEMES
from .ticks import RELATIVE_TOLERANCE, base_tick, tick_count
from .ticks import check_time as _check_time
from .validation import unknown_key_message

__all__ = [
    "check_call_timeout",
    "Instance",
    "Connection",
    "SCHEMES",
    "default_stop_time",
    "System",
    "TimeGrid",
    "load_system",
    "system_toml",
    "split_port",
    "tick_count",
    "tick_time",
]

ParameterValue = float | int | bool | str


def check_call_timeout(value: Any, what: str = "call_timeout") -> float | None:
    """`value` as a call timeout [s] (None: none).

    Raises
    ------
    ConfigError
        Naming `what`, what it takes and the value found, if `value` is not a finite number > 0 (a boolean is
        not a number here).
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{what}: expected a finite number of seconds > 0 (for no limit, leave it out), "
                          f"found {value!r}")
    return float(value)


def split_port(port: str, what: str = "port") -> tuple[str, str]:
    """Split ``"instance.variable"`` at its first dot.

    Parameters
    ----------
    port : str
        Qualified variable name; the variable part may itself contain dots (structured names).
    what : str
        Role of the name, used in the error message (e.g. ``"connection source"``).

    Returns
    -------
    tuple of str
        ``(instance, variable)``.

    Raises
    ------
    ConfigError
        If `port` is not a string of the form ``"instance.variable"``.
    """
    if not isinstance(port, str):
        raise ConfigError(f"{what} must be a string 'instance.variable', got {port!r}")
    instance, dot, variable = port.partition(".")
    if not dot or not instance or not variable:
        raise ConfigError(f"{what} {port!r} is not of the form 'instance.variable'")
    return instance, variable


def tick_time(start_time: float, base_step: float, k: int | NDArray[np.int64]) -> float | NDArray[np.float64]:
    """Return the simulated time of tick `k`: ``start_time + k * base_step`` (never accumulated).

    Parameters
    ----------
    start_time : float
        Time of tick 0 [s].
    base_step : float
        Base step [s].
    k : int or ndarray of int
        Tick number(s).

    Returns
    -------
    float or ndarray
        The time(s) [s].
    """
    return start_time + k * base_step


@dataclass(frozen=True)
class Instance:
    """One FMU instance of a system.

    Parameters
    ----------
    name : str
        Instance name, e.g. ``"plant"`` (no dots).
    fmu : pathlib.Path
        Path of the ``.fmu`` file.
    step : float
        Communication step [s]; an integer multiple of the system's base step.
    parameters : Mapping of str to float, int, bool or str
        Start values set before initialization, by variable name.
    """

    name: str
    fmu: Path
    step: float
    parameters: Mapping[str, ParameterValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name or "." in self.name or self.name != self.name.strip():
            raise ConfigError(f"instance name must be a non-empty string without dots or spaces, got {self.name!r}")
        object.__setattr__(self, "fmu", Path(self.fmu))
        object.__setattr__(self, "step", _check_time(self.step, f"step of instance {self.name!r}", positive=True))
        params = dict(self.parameters)
        for key, value in params.items():
            if not isinstance(key, str) or not key:
                raise ConfigError(f"parameter names of instance {self.name!r} must be strings, got {key!r}")
            if not isinstance(value, (bool, int, float, str)):
                raise ConfigError(
                    f"parameter {self.name}.{key} must be a number, boolean or string, got {value!r}"
                )
        object.__setattr__(self, "parameters", MappingProxyType(params))


@dataclass(frozen=True)
class Connection:
    """A value transfer from an output to an input.

    Parameters
    ----------
    source : str
        ``"instance.variable"`` of an output.
    target : str
        ``"instance.variable"`` of an input.
    """

    source: str
    target: str

    def __post_init__(self) -> None:
        split_port(self.source, "connection source")
        split_port(self.target, "connection target")


@dataclass(frozen=True)
class TimeGrid:
    """The integer-tick time grid of a system.

    Parameters
    ----------
    start_time : float
        Time of tick 0 [s].
    base_step : float
        Time between ticks [s].
    n_ticks : int
        Number of base steps from start to stop.
    output_every : int
        Ticks between recorded rows.
    output_interval : float
        Time between recorded rows [s].
    instance_ticks : tuple of int
        Ticks per communication step, per instance (in instance order).
    stop_time : float
        End time [s].
    """

    start_time: float
    base_step: float
    n_ticks: int
    output_every: int
    output_interval: float
    instance_ticks: tuple[int, ...]
    stop_time: float

    def time(self, k: int) -> float:
        """Return the time of tick `k` [s]."""
        return tick_time(self.start_time, self.base_step, k)

    @property
    def n_rows(self) -> int:
        """Number of recorded rows: every output point plus the final one at stop time."""
        n_grid = self.n_ticks // self.output_every + 1
        return n_grid if self.n_ticks % self.output_every == 0 else n_grid + 1

    def row_times(self, n: int | None = None) -> NDArray[np.float64]:
        """Return the times of the first `n` recorded rows (all rows by default).

        Row ``j`` on the output grid is at ``start_time + j * output_interval``; a final row that is not on
        the grid is at `stop_time`.
        """
        n_rows = self.n_rows if n is None else n
        n_grid = self.n_ticks // self.output_every + 1
        times = tick_time(self.start_time, self.output_interval, np.arange(min(n_rows, n_grid), dtype=np.int64))
        if n_rows > n_grid:
            times = np.append(times, self.stop_time)
        return np.asarray(times, dtype=np.float64)


@dataclass(frozen=True)
class System:
    """A set of FMU instances, their connections and the experiment's time grid.

    Parameters
    ----------
    instances : tuple of Instance
        The FMU instances, in recording order.
    connections : tuple of Connection
        Output-to-input transfers.
    start_time, stop_time : float
        Simulated interval [s].
    output_interval : float or None
        Time between recorded rows [s]; None records every base step.
    base_step : float or None
        Tick length [s]; None uses the greatest common divisor of the instance steps (`orchestration.engine.ticks`:
        80 Hz beside 1 kHz ticks at 0.5 ms).
    scheme : {"gauss_seidel", "jacobi", "container"}
        Coupling scheme (``container``: the container FMU's coupling, `orchestration.engine.schedule`).
    outputs : tuple of str or None
        ``"instance.variable"`` to record; None records every output of every instance.
    call_timeout : float or None
        Seconds an FMU call may take before the run ends as ``timed_out`` (`orchestration.engine.run_system`);
        None: no limit.

    Raises
    ------
    ConfigError
        On duplicate or unknown instance names, non-positive steps, steps without a common tick of 1 ns or
        more, steps or intervals that are not integer multiples of an explicit base step, a span or output
        interval that is not one of the base tick, an unknown scheme, or a call timeout that is not a number of
        seconds > 0.
    """

    instances: tuple[Instance, ...]
    connections: tuple[Connection, ...] = ()
    start_time: float = 0.0
    stop_time: float = 1.0
    output_interval: float | None = None
    base_step: float | None = None
    scheme: Literal["gauss_seidel", "jacobi", "container"] = "gauss_seidel"
    outputs: tuple[str, ...] | None = None
    call_timeout: float | None = None

    def __post_init__(self) -> None:
        instances = tuple(self.instances)
        connections = tuple(self.connections)
        object.__setattr__(self, "instances", instances)
        object.__setattr__(self, "connections", connections)
        if not instances:
            raise ConfigError("a system needs at least one instance")
        for inst in instances:
            if not isinstance(inst, Instance):
                raise ConfigError(f"instances must be Instance objects, got {inst!r}")
        for conn in connections:
            if not isinstance(conn, Connection):
                raise ConfigError(f"connections must be Connection objects, got {conn!r}")
        names = [inst.name for inst in instances]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ConfigError(f"duplicate instance names: {', '.join(duplicates)}")
        valid = ", ".join(names)
        for conn in connections:
            for port, what in ((conn.source, "connection source"), (conn.target, "connection target")):
                inst_name, _ = split_port(port, what)
                if inst_name not in names:
                    raise ConfigError(f"{what} {port!r}: unknown instance {inst_name!r} (instances: {valid})")
        if self.outputs is not None:
            outputs = tuple(self.outputs)
            object.__setattr__(self, "outputs", outputs)
            for port in outputs:
                inst_name, _ = split_port(port, "output")
                if inst_name not in names:
                    raise ConfigError(f"output {port!r}: unknown instance {inst_name!r} (instances: {valid})")
        if self.scheme not in SCHEMES:
            raise ConfigError(f"scheme must be one of {', '.join(SCHEMES)}, got {self.scheme!r}")
        object.__setattr__(self, "call_timeout", check_call_timeout(self.call_timeout))
        object.__setattr__(self, "start_time", _check_time(self.start_time, "start_time"))
        object.__setattr__(self, "stop_time", _check_time(self.stop_time, "stop_time"))
        if self.stop_time <= self.start_time:
            raise ConfigError(f"stop_time {self.stop_time!r} must be greater than start_time {self.start_time!r}")
        if self.output_interval is not None:
            object.__setattr__(
                self, "output_interval", _check_time(self.output_interval, "output_interval", positive=True)
            )
        if self.base_step is not None:
            object.__setattr__(self, "base_step", _check_time(self.base_step, "base_step", positive=True))
        self.time_grid()  # validates the tick arithmetic

    @property
    def resolved_base_step(self) -> float:
        """The base tick [s]: `base_step`, or else the greatest common divisor of the instance steps
        (`orchestration.engine.ticks.base_tick`; the smallest step when the others are whole multiples of it)."""
        return self._ticks().h

    def _ticks(self):
        return base_tick([inst.step for inst in self.instances], self.base_step,
                         [inst.name for inst in self.instances])

    def instance(self, name: str) -> Instance:
        """Return the instance called `name`.

        Raises
        ------
        ConfigError
            If there is no such instance (the message lists the valid names).
        """
        for inst in self.instances:
            if inst.name == name:
                return inst
        raise ConfigError(f"unknown instance {name!r} (instances: {', '.join(i.name for i in self.instances)})")

    def time_grid(self) -> TimeGrid:
        """Return the integer-tick time grid.

        Raises
        ------
        ConfigError
            If an instance step, the simulated span or the output interval is not an integer multiple of the
            base step.
        """
        ticks = self._ticks()
        base = ticks.h
        span = self.stop_time - self.start_time
        n_ticks = tick_count(span, base, f"stop_time - start_time ({self.stop_time!r} - {self.start_time!r}) =")
        interval = base if self.output_interval is None else self.output_interval
        output_every = round(interval / base)
        if output_every < 1 or abs(interval - output_every * base) > RELATIVE_TOLERANCE * interval:
            what = "" if self.base_step is not None else ", the greatest common divisor of the steps"
            raise ConfigError(f"output_interval {interval!r} is incommensurate with the base step {base!r} "
                              f"({ticks.exact} s{what}): it must be a whole multiple of it, "
                              f"e.g. {_valid_intervals(interval, ticks.exact)}")
        return TimeGrid(
            start_time=self.start_time,
            base_step=base,
            n_ticks=n_ticks,
            output_every=output_every,
            output_interval=interval,
            instance_ticks=ticks.counts,
            stop_time=self.stop_time,
        )


def _valid_intervals(interval: float, tick: Fraction) -> str:
    """Whole multiples of `tick` (a Fraction [s]) near `interval`: the next longer one and the shortest that
    is a whole number of milliseconds, as text that is accepted as typed."""
    def text(n: int) -> str:
        return f"{float(n * tick)!r} ({n} tick{'s' if n > 1 else ''})"

    n = max(1, math.ceil(interval / tick))
    whole_ms = int(Fraction(tick.numerator, math.gcd(tick.denominator, 1000)) / tick)  # lcm(p/q, 1/1000) / tick
    return text(n) if whole_ms == n else f"{text(n)} or {text(whole_ms)}"


_TOP_KEYS = ("start_time", "stop_time", "output_interval", "base_step", "scheme", "call_timeout", "outputs", "instances",
             "connections")
_INSTANCE_KEYS = ("fmu", "step", "rate", "parameters")
_CONNECTION_KEYS = ("source", "target")


def _check_keys(table: Mapping[str, Any], allowed: tuple[str, ...], where: str) -> None:
    for key in table:
        if key not in allowed:
            raise ConfigError(f"{unknown_key_message(key, allowed)} in {where}")


def _instance_from_toml(name: str, table: Any, folder: Path) -> Instance:
    where = f"[instances.{name}]"
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table with fmu and step (or rate), found {table!r}")
    _check_keys(table, _INSTANCE_KEYS, where)
    if "fmu" not in table:
        raise ConfigError(f"{where} needs fmu = \"path/to/file.fmu\"")
    if not isinstance(table["fmu"], str):
        raise ConfigError(f"{where} fmu: expected a string path to a .fmu file, found {table['fmu']!r}")
    if ("step" in table) == ("rate" in table):
        raise ConfigError(f"{where} needs exactly one of step [s] or rate [Hz]")
    if "step" in table:
        step = _check_time(table["step"], f"{where} step", positive=True)
    else:
        step = 1.0 / _check_time(table["rate"], f"{where} rate", positive=True)
    parameters = table.get("parameters", {})
    if not isinstance(parameters, Mapping):
        raise ConfigError(f"[instances.{name}.parameters]: expected a table of parameter = value, "
                          f"found {parameters!r}")
    fmu = Path(table["fmu"]).expanduser()
    if not fmu.is_absolute():
        fmu = folder / fmu
    return Instance(name=name, fmu=fmu, step=step, parameters=dict(parameters))


def default_stop_time(instances: Sequence[Instance]) -> tuple[float | None, dict[str, float]]:
    """The stop time the FMUs' ``<DefaultExperiment stopTime>`` agree on, and each one's value.

    Returns
    -------
    stop_time : float or None
        Their common value; None when none declares one.
    declared : dict of str to float
        Per instance whose FMU declares a stop time, its value.

    Raises
    ------
    ConfigError
        If they declare different stop times (naming each instance and its value).
    """
    import fmpy
    declared: dict[str, float] = {}
    for inst in instances:
        if not inst.fmu.is_file():
            continue
        try:
            experiment = fmpy.read_model_description(str(inst.fmu), validate=False).defaultExperiment
        except Exception:   # an unreadable FMU is named by the layout's check
            continue
        if experiment is not None and experiment.stopTime is not None:
            declared[inst.name] = float(experiment.stopTime)
    values = sorted(set(declared.values()))
    if len(values) > 1:
        raise ConfigError("no stop_time in the file, and the FMUs' DefaultExperiment stop times differ ("
                          + ", ".join(f"{name} {value:g} s" for name, value in declared.items())
                          + "); set stop_time in the file or give --stop-time")
    return (values[0] if values else None), declared


def load_system(path: str | PathLike[str], stop_time: float | None = None) -> System:
    """Read a system from a TOML file.

    Without ``stop_time`` in the file, the stop time is `stop_time` if given (``--stop-time``), else the one
    the FMUs' DefaultExperiment declare (`default_stop_time`; they must agree), else 1 s.

    Parameters
    ----------
    path : str or path-like
        The TOML file. Relative ``fmu`` paths are resolved against its folder.
    stop_time : float, optional
        The stop time to take when the file has none (the FMUs' DefaultExperiment are then not asked).

    Returns
    -------
    System
        The validated system.

    Raises
    ------
    ConfigError
        If the file cannot be read, is not valid TOML (the message has the file, line and column) or does not
        describe a valid system (the message starts with the file name).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read system file {path}: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc
    if not data:
        raise ConfigError(f"{path}: the file is empty (or holds only comments); a system file needs at least "
                          "one [instances.<name>] table with fmu and step")
    try:
        _check_keys(data, _TOP_KEYS, "the top level")
        instances_table = data.get("instances")
        if not isinstance(instances_table, Mapping) or not instances_table:
            raise ConfigError("needs at least one [instances.<name>] table")
        instances = tuple(
            _instance_from_toml(name, table, path.parent) for name, table in instances_table.items()
        )
        raw_connections = data.get("connections", [])
        if not isinstance(raw_connections, list):
            raise ConfigError("connections must be an array of tables: [[connections]]")
        connections = []
        for i, item in enumerate(raw_connections):
            if not isinstance(item, Mapping):
                raise ConfigError(f"connection #{i + 1} must be a table with source and target")
            _check_keys(item, _CONNECTION_KEYS, f"connection #{i + 1}")
            if "source" not in item or "target" not in item:
                raise ConfigError(f"connection #{i + 1} needs both source and target")
            connections.append(Connection(source=item["source"], target=item["target"]))
        outputs = data.get("outputs")
        if outputs is not None and (
            not isinstance(outputs, list) or not all(isinstance(o, str) for o in outputs)
        ):
            raise ConfigError("outputs must be an array of 'instance.variable' strings")
        kwargs: dict[str, Any] = {}
        for key in ("start_time", "stop_time", "output_interval", "base_step", "scheme", "call_timeout"):
            if key in data:
                kwargs[key] = data[key]
        if "stop_time" not in data:
            default = stop_time if stop_time is not None else default_stop_time(instances)[0]
            if default is not None:
                kwargs["stop_time"] = default
        return System(
            instances=instances,
            connections=tuple(connections),
            outputs=None if outputs is None else tuple(outputs),
            **kwargs,
        )
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("nan" if math.isnan(value) else ("inf" if value > 0 else "-inf"))
    if isinstance(value, int):
        return str(value)
    return json.dumps(str(value))  # a JSON string is a TOML basic string


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() and key.isascii() else json.dumps(key)


def system_toml(system: System) -> str:
    """The text of a system file (the format `load_system` reads) that describes `system`.

    Parameters
    ----------
    system : System
        Any system; its FMU paths are written as absolute paths, its steps as ``step`` [s].

    Returns
    -------
    str
        TOML; ``load_system`` of it gives back an equal system.
    """
    lines = [f"start_time = {_toml_value(system.start_time)}", f"stop_time = {_toml_value(system.stop_time)}"]
    if system.output_interval is not None:
        lines.append(f"output_interval = {_toml_value(system.output_interval)}")
    if system.base_step is not None:
        lines.append(f"base_step = {_toml_value(system.base_step)}")
    lines.append(f"scheme = {_toml_value(system.scheme)}")
    if system.call_timeout is not None:
        lines.append(f"call_timeout = {_toml_value(system.call_timeout)}")
    if system.outputs is not None:
        lines.append("outputs = [" + ", ".join(_toml_value(o) for o in system.outputs) + "]")
    for inst in system.instances:
        lines += ["", f"[instances.{inst.name}]", f"fmu = {_toml_value(str(inst.fmu.resolve()))}",
                  f"step = {_toml_value(inst.step)}"]
        if inst.parameters:
            lines.append(f"[instances.{inst.name}.parameters]")
            lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in inst.parameters.items()]
    for conn in system.connections:
        lines += ["", "[[connections]]", f"source = {_toml_value(conn.source)}", f"target = {_toml_value(conn.target)}"]
    return "\n".join(lines) + "\n"
