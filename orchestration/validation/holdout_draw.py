"""Draw a held-out study of the rate check on the master's step events (``results/validation/rate-events-holdout.toml``).

``python -m orchestration.validation.holdout_draw --seed SEED [--per-cell N] [--name NAME] [--out FILE]``

Rates as users choose them, not on a grid: for each level (kinematic, motor, dynamic) x paper scenario x coupling,
`per_cell` runs, each on an axis drawn at random (the common rate, every instance at it, or the kinematic
controller alone, the others at the level's default rates) at a rate drawn log-uniformly from 0.3 to 3 times the
axis's predicted boundary (the boundaries listed in the header of ``rate-validation.toml``), written with
four significant digits as a user types a rate (a common rate also a multiple of 0.025 Hz: the master runs 40 s
only as a whole number of its base ticks). And parameters the earlier studies never varied, each drawn
log-uniformly around the scenario's value: k1, k2, alpha1 (x 0.5-2, every level), k3, eps2 (x 0.5-2, dynamic and
motor levels), k4 (x 0.5-2, motor level) and the robot's mass m (x 0.8-1.25; the controllers keep their estimate
m0). A draw the master would refuse (over `MAX_TICKS` base ticks) is drawn again. Deterministic for a seed.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..engine.errors import ConfigError
from ..files import atomic_write
from . import VALIDATION_DIR
from .rate_grid import ACTUATION, COUPLINGS, LEVELS, MAX_ROW_HZ, SCENARIOS   # the rate-validation study's own

__all__ = ["LEVELS", "SCENARIOS", "COUPLINGS", "RATE_SPAN", "PARAMETERS", "MAX_TICKS", "boundaries", "draw", "study_toml",
           "main"]

RATE_SPAN = (0.3, 3.0)
"""Multipliers of the predicted boundary the rates are drawn between (log-uniform)."""
PARAMETERS = {  # parameter -> (levels, factor range)
    "kinematic.k1": (LEVELS, (0.5, 2.0)),
    "kinematic.k2": (LEVELS, (0.5, 2.0)),
    "kinematic.alpha1": (LEVELS, (0.5, 2.0)),
    "dynamic.k3": (("motor", "dynamic"), (0.5, 2.0)),
    "dynamic.eps2": (("motor", "dynamic"), (0.5, 2.0)),
    "motor.k4": (("motor",), (0.5, 2.0)),
    "plant.m": (("motor", "dynamic"), (0.8, 1.25)),
}
"""What is varied, where and by how much (the kinematic level's plant is kinematic: no mass)."""
MAX_TICKS = 50_000_000
"""The command line's default limit on a run's base ticks (`orchestration.engine.master.DEFAULT_MAX_TICKS`)."""
_LINE = re.compile(r"#\s+(\w+)/([\w-]+)/([\w-]+): boundaries \[Hz\]: (.*)$")


def boundaries(path: Path = VALIDATION_DIR / "rate-validation.toml") -> dict[tuple[str, str, str], dict[str, float]]:
    """The predicted boundaries [Hz] the header of the rate-validation study lists, by (level, scenario,
    coupling) and axis (``common``, instance names)."""
    out: dict[tuple[str, str, str], dict[str, float]] = {}
    for line in path.read_text().splitlines():
        m = _LINE.match(line)
        if m:
            axes = dict((k.strip(), float(v)) for k, v in (p.strip().rsplit(" ", 1) for p in m.group(4).split(",")))
            out.setdefault((m.group(1), m.group(2), m.group(3)), {}).update(axes)
    return out


def _sig(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}")


def _defaults(scenario: str, level: str, fmu_dir: Path | None) -> tuple[dict[str, float], dict[str, float]]:
    """(rates [Hz] by instance, parameter values by "instance.parameter") of a scenario at a level."""
    from ..scenarios import build_system, load_scenario
    system, info = build_system(load_scenario(scenario), level=level, fmu_dir=fmu_dir, build=False)
    rates = {i.name: 1.0 / i.step for i in system.instances}
    params = {f"{i.name}.{k}": float(v) for i in system.instances for k, v in i.parameters.items()
              if isinstance(v, (int, float)) and not isinstance(v, bool)}
    from modelmath.interfaces import INTERFACES
    for i in system.instances:       # the FMU defaults where the scenario sets none
        for k, v in INTERFACES[info["models"][i.name]].parameter_starts.items():
            params.setdefault(f"{i.name}.{k}", float(v))
    return rates, params


def _accepted(rates: dict[str, float], stop: float) -> bool:
    from ..engine.errors import ConfigError
    from ..engine.ticks import base_tick, tick_count
    try:
        g = base_tick([1.0 / r for r in rates.values()], names=list(rates))
        return tick_count(stop, g.h, "stop time") <= MAX_TICKS
    except ConfigError:
        return False


def draw(seed: int, per_cell: int = 9, stop: float = 40.0, fmu_dir: Path | None = None) -> list[dict[str, Any]]:
    """The runs of the study (see the module docstring); `fmu_dir`: the built FMUs (they give the default
    rates and parameters)."""
    rng = np.random.default_rng(seed)
    bounds = boundaries()
    runs = []
    for level in LEVELS:
        for scenario in SCENARIOS:
            rates0, params0 = _defaults(scenario, level, fmu_dir)
            for coupling in COUPLINGS:
                axes = bounds[(level, scenario, coupling)]
                for _ in range(per_cell):
                    while True:
                        axis = str(rng.choice(sorted(axes)))
                        mult = math.exp(rng.uniform(*np.log(RATE_SPAN)))
                        rate = _sig(axes[axis] * mult)
                        if axis == "common":
                            rate = max(0.025, round(rate / 0.025) * 0.025)
                            rates = {k: rate for k in rates0}
                        else:
                            rates = {**rates0, axis: rate}
                        sets = {}
                        for name, (levels, (lo, hi)) in PARAMETERS.items():
                            if level in levels and name in params0:
                                sets[name] = _sig(params0[name] * math.exp(rng.uniform(math.log(lo), math.log(hi))))
                        if _accepted(rates, stop):
                            break
                    label = f"{axis} x{mult:.3g} of {axes[axis]:g} Hz; " + ", ".join(
                        f"{k.split('.')[1]} {v:g}" for k, v in sets.items())
                    run = {"scenario": scenario, "level": level, "coupling": coupling, "label": label}
                    run.update({f"rate.{k}": float(v) for k, v in rates.items() if axis == "common" or k == axis})
                    act = rates[ACTUATION[level]]
                    k = max(1, math.ceil(act / MAX_ROW_HZ))
                    k += (k % 2 == 0)              # odd: a step-to-step alternation is not sampled away
                    run["output_interval"] = k / act
                    run.update(sets)
                    runs.append(run)
    return runs


def _value(v: Any) -> str:
    return f'"{v}"' if isinstance(v, str) else repr(float(v))


def study_toml(runs: Sequence[dict[str, Any]], seed: int, name: str) -> str:
    """The study file."""
    head = [f"# A held-out study of the rate check on the master's step events: generated by "
            f"`python -m orchestration.validation.holdout_draw --seed {seed} --name {name}`; do not edit by hand.",
            "# " + __doc__.split("\n\n", 2)[2].replace("\n", "\n# ").rstrip("# \n"),
            f"# {len(runs)} runs of 40 s. Verdicts are written down before the runs are looked at "
            "(`python -m orchestration.validation.predictions`), then judged once against the outcome classes.",
            f'name = "{name}"',
            'description = "the rate check on the master\'s step events against 40 s runs at drawn rates and gains"',
            "stop_time = 40.0", "",
            "[metrics]",
            'names = ["late_error", "failure_time", "peaks", "chatter", "outcome"]',
            'bounds = "reachable"', ""]
    body = []
    for r in runs:
        body.append("[[runs]]")
        body += [f'{k if "." not in k else chr(34) + k + chr(34)} = {_value(v)}' for k, v in r.items()]
    return "\n".join(head + body) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m orchestration.validation.holdout_draw``: write the study file; returns the exit code (2 for a
    bad option, missing FMUs or an unwritable file, named in one line)."""
    parser = argparse.ArgumentParser(prog="python -m orchestration.validation.holdout_draw",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--per-cell", type=int, default=9)
    parser.add_argument("--name", default="rate-events-holdout")
    parser.add_argument("--out", type=Path, default=None, help="the study file (default: NAME.toml in "
                                                                 f"{VALIDATION_DIR})")
    args = parser.parse_args(argv)
    if args.per_cell < 1:
        parser.error(f"--per-cell {args.per_cell}: expected a number of runs >= 1")
    out = args.out or VALIDATION_DIR / f"{args.name}.toml"
    try:
        runs = draw(args.seed, args.per_cell)
        text = study_toml(runs, args.seed, args.name)
        atomic_write(out, lambda f: f.write(text))
    except (ConfigError, OSError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(f"{len(runs)} runs -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
