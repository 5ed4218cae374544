"""A sweep study file (TOML): what to vary, what is fixed, what to measure; parsed, validated and expanded.

The minimal form::

    scenario = "paper-regulation-1"
    level = "kinematic"
    stop_time = 2.0
    [axes]
    "kinematic.phi" = [0.0, 1.0]
    "rate.kinematic" = [500, 1000]

gives the 4 runs of the grid (the last axis varies fastest). The keys (``scenario``, ``level``, ``stop_time``,
``output_interval``, ``coupling``, ``name``, ``description``, ``[set]``, ``[rates]``, ``[axes]``,
``[zip.<group>]``, ``[[runs]]``, ``[metrics]``, ``[figures]``), the axes (``"instance.parameter"``,
``"rate.instance"``, ``"coupling"``, ``"level"``, ``"scenario"``, ``"stop_time"``, ``"output_interval"``,
``"label"``) and their values (a list, a range ``{start, stop, num}``, a seeded random sample ``{distribution,
low, high, n, seed}`` drawn with numpy's ``default_rng(seed)``) are the user's guide's, docs/sweep.md, "The
study file"; `parse_study` is their one reading. Every error is a `ConfigError` naming the file, the key, what
is wrong and what would be right.
"""
from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..engine.errors import ConfigError
from ..runspec import RunOptions
from ..scenarios import LEVELS
from . import STUDY_DIR, list_studies
from .metrics import Metric, MetricSettings, metric_columns, metric_settings

__all__ = ["Axis", "FigureSpec", "Study", "StudyRun", "COUPLINGS", "load_study", "parse_study", "expand_study"]

COUPLINGS = {"gauss-seidel": "gauss_seidel", "gauss_seidel": "gauss_seidel", "jacobi": "jacobi"}
"""Coupling names of a study file -> `orchestration.engine.system.SCHEMES`."""
_SPECIAL_AXES = ("coupling", "level", "scenario", "stop_time", "output_interval", "label")
_TOP_KEYS = ("scenario", "level", "stop_time", "output_interval", "coupling", "name", "description", "set",
             "rates", "axes", "zip", "runs", "metrics", "figures")
_DISTRIBUTIONS = ("uniform", "loguniform", "integers")
_AXIS_FORMS = ('"instance.parameter" (e.g. "kinematic.phi"), "rate.instance" (e.g. "rate.plant"), '
               '"coupling", "level", "scenario", "stop_time", "output_interval" or "label"')


@dataclass(frozen=True)
class Axis:
    """One varied setting: its name as in the study file and its values, in run order (None: a run of a
    ``[[runs]]`` list that leaves the axis out)."""

    name: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class FigureSpec:
    """One figure of a study: ``kind`` ``"paths"``, ``"signals"`` or ``"metric"`` (see the module docstring)."""

    kind: str
    axes: tuple[str, ...] = ()
    where: Mapping[str, Any] = field(default_factory=dict)
    signal: str = ""
    metric: str = ""


@dataclass(frozen=True)
class StudyRun:
    """One run of a study: its index in the expansion, the axis values and the run's options.

    Parameters
    ----------
    index : int
        Position in the expansion (row order of ``runs.csv``).
    values : mapping of str to value
        Axis name (as in the study file) -> this run's value.
    source : str
        Scenario name or file of this run.
    options : RunOptions
        What `orchestration.runspec.resolve_run` gets for this run.
    """

    index: int
    values: Mapping[str, Any]
    source: str
    options: RunOptions


@dataclass(frozen=True)
class Study:
    """A study file as parsed (see the module docstring)."""

    name: str
    path: Path | None
    scenario: str | None
    fixed: Mapping[str, Any]
    sets: tuple[tuple[str, str, Any], ...]
    rates: Mapping[str, float]
    factors: tuple[tuple[Axis, ...], ...]
    metrics: MetricSettings
    figures: tuple[FigureSpec, ...] = ()
    description: str = ""
    raw: Mapping[str, Any] = field(default_factory=dict)

    @property
    def axes(self) -> tuple[Axis, ...]:
        """Every axis in column order (the axes of [axes], then those of each zip group)."""
        return tuple(ax for factor in self.factors for ax in factor)

    @property
    def n_runs(self) -> int:
        """Number of runs of the grid (a ``[[runs]]`` list counts its runs)."""
        return math.prod(len(factor[0].values) for factor in self.factors)


def _where(path: Path | None) -> str:
    return str(path) if path is not None else "study"


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{what}: expected a finite number, got {value!r}")
    return float(value)


def _values(where: str, name: str, spec: Any) -> tuple[Any, ...]:
    """The values of one axis from a list, a range table or a random-sample table."""
    what = f"{where}: axis {name!r}"
    if isinstance(spec, list):
        values = tuple(spec)
    elif isinstance(spec, Mapping) and "distribution" in spec:
        keys = {"distribution", "low", "high", "n", "seed"}
        if set(spec) != keys:
            raise ConfigError(f"{what}: a random sample takes exactly the keys {', '.join(sorted(keys))}, "
                              f"got {', '.join(sorted(spec))}; e.g. {{distribution = \"uniform\", low = 0.1, "
                              f"high = 1.0, n = 8, seed = 1}}")
        dist = spec["distribution"]
        if dist not in _DISTRIBUTIONS:
            raise ConfigError(f"{what}: distribution {dist!r} unknown; valid: {', '.join(_DISTRIBUTIONS)}")
        low, high = _number(spec["low"], f"{what} low"), _number(spec["high"], f"{what} high")
        n, seed = spec["n"], spec["seed"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f"{what}: n must be an integer >= 1, got {n!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"{what}: seed must be an integer >= 0, got {seed!r}")
        if not low < high or (dist == "loguniform" and low <= 0):
            raise ConfigError(f"{what}: need low < high{' and low > 0' if dist == 'loguniform' else ''}, "
                              f"got low {low:g}, high {high:g}")
        rng = np.random.default_rng(seed)
        if dist == "uniform":
            values = tuple(float(v) for v in rng.uniform(low, high, n))
        elif dist == "loguniform":
            values = tuple(float(v) for v in np.exp(rng.uniform(math.log(low), math.log(high), n)))
        else:
            if low != int(low) or high != int(high):
                raise ConfigError(f"{what}: integers need integer low and high, got {low:g}, {high:g}")
            values = tuple(int(v) for v in rng.integers(int(low), int(high), n, endpoint=True))
    elif isinstance(spec, Mapping):
        allowed = {"start", "stop", "num", "endpoint"}
        if not {"start", "stop", "num"} <= set(spec) <= allowed:
            raise ConfigError(f"{what}: a range takes the keys start, stop, num (and optionally endpoint), "
                              f"got {', '.join(sorted(spec))}; e.g. {{start = 0.0, stop = 1.0, num = 5}}; "
                              f"a random sample takes distribution, low, high, n, seed")
        start, stop = _number(spec["start"], f"{what} start"), _number(spec["stop"], f"{what} stop")
        num, endpoint = spec["num"], spec.get("endpoint", True)
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise ConfigError(f"{what}: num must be an integer >= 1, got {num!r}")
        if not isinstance(endpoint, bool):
            raise ConfigError(f"{what}: endpoint must be true or false, got {endpoint!r}")
        values = tuple(float(v) for v in np.linspace(start, stop, num, endpoint=endpoint))
    else:
        raise ConfigError(f"{what}: expected a list of values, a range {{start, stop, num}} or a random sample "
                          f"{{distribution, low, high, n, seed}}, got {spec!r}")
    if not values:
        raise ConfigError(f"{what}: no values (an axis needs at least one)")
    for v in values:
        _check_value(what, name, v)
    return values


def _check_value(what: str, name: str, value: Any) -> None:
    if name == "coupling":
        if value not in COUPLINGS:
            raise ConfigError(f"{what}: coupling {value!r} unknown; valid: \"gauss-seidel\", \"jacobi\"")
    elif name == "level":
        if value not in LEVELS:
            raise ConfigError(f"{what}: level {value!r} unknown; valid levels: {', '.join(LEVELS)}")
    elif name == "scenario":
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{what}: a scenario is a name or a .toml path (a string), got {value!r}")
    elif name == "label":
        if not isinstance(value, str):
            raise ConfigError(f"{what}: a label is a string, got {value!r}")
    elif name in ("stop_time", "output_interval"):
        if _number(value, f"{what} value") <= 0:
            raise ConfigError(f"{what}: a {name.replace('_', ' ')} in s must be > 0, got {value!r}")
    elif name.startswith("rate."):
        hz = _number(value, f"{what} value")
        if hz <= 0:
            raise ConfigError(f"{what}: a rate in Hz must be > 0, got {value!r}")
    elif isinstance(value, (list, dict)) or (isinstance(value, float) and not math.isfinite(value)):
        raise ConfigError(f"{what}: a parameter value is a number, boolean or string, got {value!r}")
    elif not isinstance(value, (bool, int, float, str)):
        raise ConfigError(f"{what}: a parameter value is a number, boolean or string, got {value!r}")


def _run_list(where: str, runs: Any, seen: set[str]) -> tuple[Axis, ...]:
    """The ``[[runs]]`` list as one factor: an axis per key (in order of first use), None where a run omits it."""
    if not isinstance(runs, list) or not runs or not all(isinstance(r, Mapping) and r for r in runs):
        raise ConfigError(f"{where}: runs must be a non-empty array of non-empty tables ([[runs]] with "
                          f"axis = value lines), got {runs!r}")
    names: list[str] = []
    for k, run in enumerate(runs):
        for name, value in run.items():
            what = f"{where} [[runs]] #{k + 1}"
            if name not in names:
                _check_axis_name(what, name)
                if name in seen:
                    raise ConfigError(f"{where}: axis {name!r} is given twice ([axes], zip groups and [[runs]]); "
                                      "give it once")
                names.append(name)
            _check_value(f"{what}: axis {name!r}", name, value)
    seen.update(names)
    return tuple(Axis(name, tuple(run.get(name) for run in runs)) for name in names)


def _check_axis_name(where: str, name: str) -> None:
    if name in _SPECIAL_AXES:
        return
    inst, dot, param = name.partition(".")
    if not dot or not inst or not param or "." in param:
        raise ConfigError(f"{where}: unknown axis {name!r}; an axis is {_AXIS_FORMS}")


def parse_study(data: Mapping[str, Any], path: Path | None = None,
                metrics: Mapping[str, Metric] | None = None) -> Study:
    """Validate a study's TOML table and return the `Study`.

    Parameters
    ----------
    data : mapping
        The parsed TOML (see the module docstring for its keys).
    path : pathlib.Path, optional
        The file it came from (for messages, the default name and relative scenario paths).
    metrics : mapping of str to Metric, optional
        The client's metrics the study may ask for by name, beside the built-ins
        (`orchestration.sweep.metrics.Metric`).

    Raises
    ------
    ConfigError
        For an unknown key or axis, a value of the wrong type, an empty axis or study, a zip group whose
        axes differ in length, an axis given twice, or a missing scenario.
    """
    where = _where(path)
    if not data:
        raise ConfigError(f"{where}: empty study; a study needs at least scenario = \"...\" and an [axes] table")
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(_TOP_KEYS)}")
    for key in ("set", "rates", "axes", "zip", "metrics"):
        if key in data and not isinstance(data[key], Mapping):
            raise ConfigError(f"{where}: {key} must be a table ([{key}]), got {data[key]!r}")
    factors: list[tuple[Axis, ...]] = []
    seen: set[str] = set()
    for name, spec in data.get("axes", {}).items():
        _check_axis_name(where, name)
        factors.append((Axis(name, _values(where, name, spec)),))
        seen.add(name)
    for group, table in data.get("zip", {}).items():
        if not isinstance(table, Mapping) or not table:
            raise ConfigError(f"{where}: [zip.{group}] must be a table of at least one axis, got {table!r}")
        axes = []
        for name, spec in table.items():
            _check_axis_name(f"{where} [zip.{group}]", name)
            if name in seen:
                raise ConfigError(f"{where}: axis {name!r} is given twice ([axes] and zip groups); give it once")
            seen.add(name)
            axes.append(Axis(name, _values(f"{where} [zip.{group}]", name, spec)))
        lengths = {ax.name: len(ax.values) for ax in axes}
        if len(set(lengths.values())) > 1:
            raise ConfigError(f"{where}: the axes of [zip.{group}] vary together and need one length, got "
                              + ", ".join(f"{k} {v}" for k, v in lengths.items()))
        factors.append(tuple(axes))
    if "runs" in data:
        factors.append(_run_list(where, data["runs"], seen))
    if not factors:
        raise ConfigError(f"{where}: no axes; add an [axes] table, e.g. \"kinematic.phi\" = [0.0, 1.0]")
    scenario = data.get("scenario")
    if scenario is None and "scenario" not in seen:
        raise ConfigError(f"{where}: no scenario; give scenario = \"paper-regulation-1\" (a shipped name or a "
                          ".toml path) or a \"scenario\" axis")
    if scenario is None and any(v is None for ax in (a for f in factors for a in f) if ax.name == "scenario"
                                for v in ax.values):
        raise ConfigError(f"{where}: a run of [[runs]] gives no scenario and there is no top-level scenario; "
                          "give scenario = \"...\" or a scenario in every run")
    if scenario is not None and (not isinstance(scenario, str) or not scenario):
        raise ConfigError(f"{where}: scenario must be a name or a .toml path (a string), got {scenario!r}")
    fixed: dict[str, Any] = {}
    if "level" in data:
        _check_value(f"{where}: level", "level", data["level"])
        fixed["level"] = data["level"]
    if "coupling" in data:
        _check_value(f"{where}: coupling", "coupling", data["coupling"])
        fixed["coupling"] = data["coupling"]
    for key in ("stop_time", "output_interval"):
        if key in data:
            value = _number(data[key], f"{where}: {key}")
            if value <= 0:
                raise ConfigError(f"{where}: {key} must be > 0 [s], got {data[key]!r}")
            fixed[key] = value
    sets = []
    for key, value in data.get("set", {}).items():
        _check_axis_name(f"{where} [set]", key)
        if key in _SPECIAL_AXES:
            raise ConfigError(f"{where} [set]: {key!r} is a top-level key (e.g. {key} = ...), not a parameter")
        _check_value(f"{where} [set] {key!r}", key, value)
        inst, _, param = key.partition(".")
        sets.append((inst, param, value))
    rates = {}
    for inst, hz in data.get("rates", {}).items():
        _check_value(f"{where} [rates] {inst!r}", "rate." + inst, hz)
        rates[inst] = float(hz)
    settings = metric_settings(data.get("metrics", {}), where, metrics)
    figures = _figures(where, data.get("figures", {}), [ax.name for f in factors for ax in f], settings)
    name = data.get("name", path.stem if path is not None else "study")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{where}: name must be a non-empty string, got {name!r}")
    return Study(name=name, path=path, scenario=scenario, fixed=fixed, sets=tuple(sets), rates=rates,
                 factors=tuple(factors), metrics=settings, figures=figures, description=str(data.get("description", "")),
                 raw=dict(data))


def _figures(where: str, table: Any, axes: list[str], metrics: MetricSettings) -> tuple[FigureSpec, ...]:
    """The [figures] table as `FigureSpec` objects (validated against the study's axes and metrics)."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: figures must be a table ([[figures.paths]], ...), got {table!r}")
    allowed = {"paths": {"axis", "where"}, "signals": {"signal", "where"}, "metric": {"metric", "axes", "where"}}
    specs = []
    for kind, entries in table.items():
        if kind not in allowed:
            raise ConfigError(f"{where}: unknown figure kind [[figures.{kind}]]; valid: {', '.join(allowed)}")
        if not isinstance(entries, list) or not all(isinstance(e, Mapping) for e in entries):
            raise ConfigError(f"{where}: figures.{kind} must be an array of tables ([[figures.{kind}]])")
        for entry in entries:
            what = f"{where} [[figures.{kind}]]"
            extra = sorted(set(entry) - allowed[kind])
            if extra:
                raise ConfigError(f"{what}: unknown key(s) {', '.join(extra)}; valid: {', '.join(sorted(allowed[kind]))}")
            fixed = entry.get("where", {})
            if not isinstance(fixed, Mapping) or any(k not in axes for k in fixed):
                raise ConfigError(f"{what}: where must be a table of study axes ({', '.join(axes)}), got {fixed!r}")
            if kind == "paths":
                if entry.get("axis") not in axes:
                    raise ConfigError(f"{what}: axis must be one of the study's axes ({', '.join(axes)}), "
                                      f"got {entry.get('axis')!r}")
                specs.append(FigureSpec("paths", (entry["axis"],), dict(fixed)))
            elif kind == "signals":
                if entry.get("signal") not in ("torque", "voltage"):
                    raise ConfigError(f"{what}: signal must be \"torque\" or \"voltage\", got {entry.get('signal')!r}")
                specs.append(FigureSpec("signals", (), dict(fixed), signal=entry["signal"]))
            else:
                cols = metric_columns(metrics) + ("wall_s",)
                names = entry.get("axes")
                if entry.get("metric") not in cols:
                    raise ConfigError(f"{what}: metric must be a column of the study's metrics ({', '.join(cols)}), "
                                      f"got {entry.get('metric')!r}")
                if not isinstance(names, list) or not 1 <= len(names) <= 2 or any(n not in axes for n in names):
                    raise ConfigError(f"{what}: axes must list one or two of the study's axes ({', '.join(axes)}), "
                                      f"got {names!r}")
                specs.append(FigureSpec("metric", tuple(names), dict(fixed), metric=entry["metric"]))
    return tuple(specs)


def load_study(path: str | Path, metrics: Mapping[str, Metric] | None = None) -> Study:
    """Read and validate a study file, a shipped study name (`orchestration/sweep/studies/<name>.toml`) or a path;
    `metrics`: the client's metrics it may ask for (`parse_study`).

    Raises
    ------
    ConfigError
        If the file is missing or not TOML, or for anything `parse_study` refuses.
    """
    p = Path(path)
    if not p.suffix and not p.exists():
        p = STUDY_DIR / f"{path}.toml"
        if not p.exists():
            raise ConfigError(f"unknown study {str(path)!r}; shipped studies: {', '.join(list_studies())} "
                              "(or give a path to a .toml file)")
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: TOML syntax error: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"cannot read study {p}: {exc.strerror}") from None
    return parse_study(data, p, metrics)


def _source(study: Study, scenario: str) -> str:
    """A scenario named by path is relative to the study file; a shipped name stays a name."""
    if study.path is not None and Path(scenario).suffix == ".toml" and not Path(scenario).is_absolute():
        candidate = study.path.parent / scenario
        if candidate.exists():
            return str(candidate)
    return scenario


def expand_study(study: Study, fmu_dir: Path | None = None, build: bool = True) -> list[StudyRun]:
    """The runs of the grid: the product of the factors in file order, the last varying fastest.

    Parameters
    ----------
    study : Study
    fmu_dir, build
        `RunOptions.fmu_dir` and `RunOptions.build` of every run (``--fmu-dir``, ``--no-build``).

    Returns
    -------
    list of StudyRun
        One per run; each run's options are the study's fixed settings with the axis values applied (an
        axis value overrides a fixed ``[set]`` or ``[rates]`` entry of the same name).
    """
    runs = []
    for index, combo in enumerate(itertools.product(*(range(len(f[0].values)) for f in study.factors))):
        values: dict[str, Any] = {}
        for factor, i in zip(study.factors, combo):
            for ax in factor:
                values[ax.name] = ax.values[i]
        settings = dict(study.fixed)
        sets = {(inst, param): value for inst, param, value in study.sets}
        rates = dict(study.rates)
        scenario = study.scenario
        for name, value in values.items():
            if value is None or name == "label":
                continue
            if name == "scenario":
                scenario = value
            elif name in ("level", "coupling"):
                settings[name] = value
            elif name in ("stop_time", "output_interval"):
                settings[name] = float(value)
            elif name.startswith("rate."):
                rates[name[len("rate."):]] = float(value)
            else:
                inst, _, param = name.partition(".")
                sets[(inst, param)] = value
        coupling = settings.get("coupling")
        options = RunOptions(level=settings.get("level"), sets=tuple((i, p, v) for (i, p), v in sets.items()),
                             rates=rates, stop_time=settings.get("stop_time"),
                             output_interval=settings.get("output_interval"),
                             scheme=COUPLINGS[coupling] if coupling else None, fmu_dir=fmu_dir, build=build)
        runs.append(StudyRun(index, values, _source(study, scenario), options))
    return runs
