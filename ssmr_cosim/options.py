"""The overrides of a run, from Python values or from the command line's texts, into one `RunOptions`."""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from orchestration.engine.errors import ConfigError
from orchestration.engine.master import DEFAULT_MAX_TICKS
from orchestration.runspec import RunOptions
from orchestration.scenarios import parse_assignment, parse_rate, parse_value

__all__ = ["run_options"]

Assignments = Mapping[str, Any] | Iterable[str] | None
"""``{"kinematic.k1": 0.5}``, or texts ``"kinematic.k1=0.5"`` as ``--set`` takes them."""
Rates = Mapping[str, float] | Iterable[str] | None
"""``{"kinematic": 200}``, or texts ``"kinematic=200"`` as ``--rate`` takes them."""


def _assignments(values: Assignments) -> tuple[tuple[tuple[str, str, Any], ...], dict[str, str]]:
    """(instance, parameter, value) triples and the texts a String variable takes as given."""
    if values is None:
        return (), {}
    if isinstance(values, str):
        values = [values]
    if not isinstance(values, Mapping):
        texts = list(values)
        sets = tuple(parse_assignment(t) for t in texts)
        return sets, {f"{i}.{p}": t.partition("=")[2].strip() for (i, p, _), t in zip(sets, texts)}
    triples, raw = [], {}
    for key, value in values.items():
        inst, dot, param = str(key).partition(".")
        if not dot or not inst or not param:
            raise ConfigError(f"set {key!r}: expected 'instance.parameter' keys, e.g. set={{'kinematic.k1': 0.5}}")
        if isinstance(value, str):
            raw[f"{inst}.{param}"] = value
            value = parse_value(value.strip())
        triples.append((inst, param, value))
    return tuple(triples), raw


def _rates(values: Rates) -> dict[str, Any]:
    if values is None:
        return {}
    if isinstance(values, str):
        values = [values]
    if isinstance(values, Mapping):
        return dict(values)
    return dict(parse_rate(t) for t in values)


def run_options(*, level: str | None = None, set: Assignments = None, rates: Rates = None,
                stop_time: float | None = None, output_interval: float | None = None, scheme: str | None = None,
                fmu_dir: str | Path | None = None, build: bool = True,
                max_ticks: int | None = DEFAULT_MAX_TICKS) -> RunOptions:
    """The typed overrides of a run (`orchestration.runspec.RunOptions`).

    Parameters
    ----------
    level : {"kinematic", "dynamic", "motor"}, optional
        Modelling level; None keeps the scenario's.
    set : mapping or iterable of str, optional
        Start values: ``{"kinematic.k1": 0.5}`` or ``["kinematic.k1=0.5"]`` (``--set``).
    rates : mapping or iterable of str, optional
        Communication rates [Hz]: ``{"kinematic": 200}`` or ``["kinematic=200"]`` (``--rate``).
    stop_time, output_interval : float, optional
        [s]; None keeps the file's.
    scheme : {"gauss_seidel", "jacobi", "container"}, optional
        Coupling; None keeps the file's.
    fmu_dir : path-like, optional
        Folder of the project FMUs (``--fmu-dir``).
    build : bool
        Whether missing or stale project FMUs may be built (``--no-build`` is False).
    max_ticks : int, optional
        Refuse a run estimated above this many master ticks or FMU-internal steps (``--max-ticks``).

    Raises
    ------
    ConfigError
        For a malformed assignment or rate, and for anything `RunOptions` refuses.
    """
    sets, texts = _assignments(set)
    return RunOptions(level=level, sets=sets, texts=texts, rates=_rates(rates), stop_time=stop_time,
                      output_interval=output_interval, scheme=scheme, fmu_dir=fmu_dir, build=build,
                      max_ticks=max_ticks)
