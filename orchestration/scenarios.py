"""SSMR scenarios: a scenario file (parameters, initial pose, paper bounds) on a level topology.

A scenario TOML names the modelling level it runs at by default (`level`), the stop time, the
output interval, the ICR coordinate `x0` shared by every instance that uses it, the initial pose
(`q0`, or `q_tilde0` relative to the reference at t = 0, as the paper's tracking captions give
it), per-instance `[parameters.<instance>]`, optional `[rates]` (Hz) and the paper's bounds
(`[paper]`). The level topologies (instances, FMUs, default rates, connections) live in
scenarios/levels/<level>.toml. `build_system` resolves both into a generic `System`.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from .engine.errors import ConfigError
from .fmus import ensure_fmus
from .engine.system import SCHEMES, Connection, Instance, System
from .engine.validation import Choice, Number, Numbers, Scalar, Table, Tables, Text, check_file, nearest

__all__ = ["SCENARIO_DIR", "LEVELS", "Scenario", "Level", "list_scenarios", "load_scenario",
           "load_level", "build_system", "parse_assignment", "parse_rate"]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
LEVELS = ("kinematic", "dynamic", "motor")
_X0_TARGETS = {"Reference": "x0", "KinematicController": "x0", "DynamicController": "x0",
               "Plant": "x_icr0", "KinematicPlant": "x0"}


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: TOML syntax error: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}") from None


@dataclass(frozen=True)
class Level:
    """A level topology: instances (name -> (FMU model, default rate Hz, parameters)) and links."""

    name: str
    description: str
    instances: Mapping[str, tuple[str, float, Mapping[str, Any]]]
    connections: tuple[Connection, ...]


def load_level(name: str) -> Level:
    """Read scenarios/levels/<name>.toml."""
    if name not in LEVELS:
        raise ConfigError(f"unknown level {name!r}; valid levels: {', '.join(LEVELS)}")
    path = SCENARIO_DIR / "levels" / f"{name}.toml"
    data = _read_toml(path)
    instances = {}
    for inst, table in data.get("instances", {}).items():
        instances[inst] = (table["fmu"], float(table["rate"]), dict(table.get("parameters", {})))
    conns = []
    for link in data.get("links", []):
        for var in link["variables"]:
            src, _, dst = var.partition(":")
            conns.append(Connection(f"{link['from']}.{src}", f"{link['to']}.{dst or src}"))
    return Level(name, data.get("description", ""), instances, tuple(conns))


@dataclass(frozen=True)
class Scenario:
    """A scenario file as read (see the module docstring for its keys)."""

    name: str
    path: Path
    description: str = ""
    level: str = "motor"
    stop_time: float = 40.0
    output_interval: float = 0.01
    x0: float | None = None
    q0: tuple[float, float, float] | None = None
    q_tilde0: tuple[float, float, float] | None = None
    parameters: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    rates: Mapping[str, float] = field(default_factory=dict)
    paper: Mapping[str, Any] = field(default_factory=dict)
    scheme: str = "gauss_seidel"


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _all_instances() -> set[str]:
    return {inst for lv in LEVELS for inst in load_level(lv).instances}


def _scenario_schema() -> Table:
    """The typed schema of a scenario file (`orchestration.engine.validation`)."""
    instances = tuple(sorted(_all_instances()))
    seconds = Number(positive=True, what="a time in seconds > 0")
    bound = Number(positive=True, what="a bound > 0")
    return Table({
        "name": Text(), "description": Text(), "level": Choice(LEVELS),
        "stop_time": seconds, "output_interval": seconds,
        "x0": Number(what="a finite ICR coordinate in m"),
        "q0": Numbers(3, "[X, Y, theta]"), "q_tilde0": Numbers(3, "[X, Y, theta]"),
        "parameters": Tables(Tables(Scalar(), "a table of parameter = value"),
                             "a table of [parameters.<instance>] tables", keys=instances),
        "rates": Tables(Number(positive=True, what="a rate in Hz > 0"), "a table of instance = rate in Hz",
                        keys=instances),
        "paper": Table({"figure": Text(), "settling_time": seconds, "X_err": bound, "Y_err": bound,
                        "theta_err": bound}),
        "scheme": Choice(SCHEMES),
    })


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name, or a scenario file by path."""
    path = Path(name_or_path)
    if not path.suffix:
        path = SCENARIO_DIR / f"{name_or_path}.toml"
        if not path.exists():
            guess = nearest(str(name_or_path), list_scenarios())
            raise ConfigError(f"unknown scenario {str(name_or_path)!r}"
                              + (f" (did you mean {guess!r}?)" if guess else "")
                              + f"; shipped scenarios: {', '.join(list_scenarios())} (or give a path to a "
                              ".toml file)")
    elif not path.exists():
        raise ConfigError(f"scenario file {path} does not exist")
    elif not path.is_file():
        raise ConfigError(f"scenario file {path} is not a file")
    data = check_file(path, _read_toml(path), _scenario_schema(), "scenario")
    if "q0" in data and "q_tilde0" in data:
        raise ConfigError(f"{path}: give either q0 or q_tilde0, not both")
    level = data.get("level", "motor")
    return Scenario(
        name=data.get("name", path.stem), path=path, description=data.get("description", ""),
        level=level, stop_time=float(data.get("stop_time", 40.0)),
        output_interval=float(data.get("output_interval", 0.01)),
        x0=data.get("x0"), q0=data.get("q0"), q_tilde0=data.get("q_tilde0"),
        parameters={k: dict(v) for k, v in data.get("parameters", {}).items()},
        rates=dict(data.get("rates", {})),
        paper=dict(data.get("paper", {})), scheme=data.get("scheme", "gauss_seidel"))


def parse_value(text: str) -> Any:
    """A --set value: integer, float, true/false, or a string."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def parse_assignment(text: str) -> tuple[str, str, Any]:
    """Parse ``instance.param=value``."""
    key, sep, value = text.partition("=")
    inst, dot, param = key.strip().partition(".")
    if not sep or not dot or not inst or not param or not value.strip():
        raise ConfigError(f"--set {text!r}: expected instance.parameter=value, e.g. kinematic.k1=0.5")
    return inst, param, parse_value(value.strip())


def parse_rate(text: str) -> tuple[str, float]:
    """Parse ``instance=HZ``."""
    inst, sep, value = text.partition("=")
    try:
        hz = float(value)
    except ValueError:
        hz = float("nan")
    if not sep or not inst.strip() or not (math.isfinite(hz) and hz > 0):
        raise ConfigError(f"--rate {text!r}: expected instance=HZ with HZ > 0, e.g. plant=5000")
    return inst.strip(), hz


def _reference_start(params: Mapping[str, Any]) -> tuple[float, float, float]:
    """q_r(0) from the Reference's model math (`modelmath.blocks`, the functions its FMU evaluates at t = 0:
    the same floats; theta_r(0) by the docs/paper-notes.md convention). No FMU is built or run here."""
    from modelmath import blocks
    from modelmath.interfaces import REFERENCE
    from modelmath.params import ParameterError
    start = {**REFERENCE.parameter_starts, **params}
    try:
        p = REFERENCE.params(start)
    except (ParameterError, ValueError, TypeError) as exc:
        raise ConfigError(f"cannot evaluate the reference at t = 0: {exc}") from None
    x = blocks.initial_state("Reference", start, p)
    X, Y, theta = blocks.reference_outputs(0.0, x, (), p)[:3]
    return float(X), float(Y), float(theta)


def build_system(scenario: Scenario, *, level: str | None = None, sets=(), rates=None,
                 stop_time: float | None = None, output_interval: float | None = None,
                 scheme: str | None = None, fmu_dir: Path | None = None, build: bool = True,
                 outputs=None) -> tuple[System, dict]:
    """Resolve `scenario` at `level` into a System, plus a description of what was resolved.

    Parameters
    ----------
    sets : iterable of (instance, parameter, value)
        Overrides (from --set); an instance not present at this level is an error.
    rates : mapping instance -> Hz
        Rate overrides (from --rate); an unknown instance is an error.

    Returns
    -------
    (System, dict)
        The dict records the level, rates, parameters per instance and the parameters of the
        scenario that do not apply at this level.
    """
    lv = load_level(level or scenario.level)
    present = set(lv.instances)
    params = {inst: dict(p) for inst, (_, _, p) in lv.instances.items()}
    skipped = []
    # shared x0 and the initial pose
    if scenario.x0 is not None:
        for inst, (model, _, _) in lv.instances.items():
            if model in _X0_TARGETS:
                params[inst][_X0_TARGETS[model]] = scenario.x0
    for inst, values in scenario.parameters.items():
        if inst not in present:
            skipped.extend(f"{inst}.{k}" for k in values)
            continue
        params[inst].update(values)
    for inst, param, value in sets:
        if inst not in present:
            raise ConfigError(f"--set {inst}.{param}: no instance {inst!r} at level {lv.name}; "
                              f"instances: {', '.join(sorted(present))}")
        params[inst][param] = value
    hz = {inst: r for inst, (_, r, _) in lv.instances.items()}
    for source in (scenario.rates, rates or {}):
        for inst, r in source.items():
            if inst not in present:
                if source is scenario.rates:
                    skipped.append(f"rate of {inst}")
                    continue
                raise ConfigError(f"--rate {inst}: no instance {inst!r} at level {lv.name}; "
                                  f"instances: {', '.join(sorted(present))}")
            hz[inst] = r
    paths = ensure_fmus(sorted({m for m, _, _ in lv.instances.values()}), fmu_dir, build)
    models = {inst: m for inst, (m, _, _) in lv.instances.items()}
    if "motor" in present:
        params["motor"].setdefault("step_hint", 1.0 / hz["motor"])
    pose = scenario.q0
    if scenario.q_tilde0 is not None:
        ref = next((i for i in present if models[i] == "Reference"), None)
        q_r = _reference_start(params[ref]) if ref else (0.0, 0.0, 0.0)
        pose = tuple(a + b for a, b in zip(q_r, scenario.q_tilde0))
    plant = next((i for i in present if models[i] in ("Plant", "KinematicPlant")), None)
    if pose is not None and plant is not None:
        for key, value in zip(("X0", "Y0", "theta0"), pose):
            params[plant].setdefault(key, value)
    instances = tuple(Instance(inst, paths[models[inst]], 1.0 / hz[inst], params[inst])
                      for inst in lv.instances)
    system = System(instances=instances, connections=lv.connections, start_time=0.0,
                    stop_time=stop_time if stop_time is not None else scenario.stop_time,
                    output_interval=output_interval if output_interval is not None else scenario.output_interval,
                    scheme=scheme or scenario.scheme, outputs=tuple(outputs) if outputs else None)
    info = {"scenario": scenario.name, "scenario_file": str(scenario.path), "level": lv.name,
            "rates_hz": hz, "models": {i: models[i] for i in lv.instances},
            "parameters": params, "initial_pose": list(pose) if pose else None,
            "not_applicable_at_level": skipped, "paper": dict(scenario.paper)}
    return system, info
