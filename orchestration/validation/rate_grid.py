"""Generate the rate-check validation study (``results/validation/rate-validation.toml``) from the predicted boundaries.

``python -m orchestration.validation.rate_grid [--out FILE] [--rule smallest-step|microsecond] [--boundaries FILE.json]``

For each level (kinematic, motor, dynamic) x paper scenario (paper-tracking-1, -2, paper-regulation-1, -2) x
coupling (Gauss-Seidel, Jacobi) the predicted boundary of the common rate (every instance at one rate) and of
each instance alone (the others at the level's default rates): ``--method quasi-steady`` (the default)
`quasi_steady_boundary`, the quasi-steady part of the whole-horizon check, a second or less per rate;
``--method horizon`` the whole-horizon check's slowest stable rate (`ratecheck.slowest_stable_rate`), some 10 verdicts per
boundary (13-22 s each at the kinematic level on this machine). Either way each run's verdict in the study is
the whole-horizon one (the ``verdict`` metric). Each boundary gives the runs at `MULTIPLIERS` (0.5, 0.8, 1, 1.25, 2) times it, 40 s each (the
scenarios' stop time). An instance whose boundary is at the search's lower end (`NO_BOUNDARY_BELOW`: stable at
every rate down to 20 Hz, e.g. the open-loop Reference) has no boundary and no axis; the file says which.

Rates are rounded (`round_rate`) so that the master can run them:

* ``smallest-step`` (the default, for a master whose base tick is the smallest step): the step is a whole number of
  microseconds and, for a single instance, a whole multiple of the others' smallest step or a whole divisor of
  their steps' greatest common divisor; the candidate nearest in log to the target.
* ``microsecond`` (for a master with a GCD base tick): the step is the nearest whole number of microseconds.

* a common rate (every instance at it): its step is the base tick, and the master's span must be a whole number
  of base ticks, so the step is the divisor of 40 s (2^a 5^b us) nearest in log to the target (within 12 %;
  stopping such a run earlier instead would give each a trajectory of its own in the check's cache).

Runs that round to the same rates are one run (their label names every multiplier). Each run records a row
every ``k`` steps of the instance that computes the actuation (the kinematic controller's commands, the
dynamic controller's torque, the motor controller's voltage), ``k`` the smallest odd number with rows no
faster than 2 kHz (odd, so that a step-to-step alternation is not sampled away): the outcome classes
(`orchestration.validation.outcome`) read the chatter from these rows. Deterministic: the same boundaries give the
same file; ``--boundaries`` caches them in a JSON file (computed once, read on later calls).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..engine.errors import ConfigError
from ..files import atomic_write
from . import VALIDATION_DIR, ratecheck

__all__ = ["LEVELS", "SCENARIOS", "COUPLINGS", "MULTIPLIERS", "NO_BOUNDARY_BELOW", "ACTUATION", "round_rate",
           "RULES", "output_interval", "candidate_steps", "quasi_steady_boundary", "boundaries", "grid_runs",
           "estimate_seconds", "estimate", "METHODS", "study_toml", "main"]

LEVELS = ("kinematic", "motor", "dynamic")
"""In the order of the groups: the cheapest level first (runs are interleaved over the groups)."""
SCENARIOS = ("paper-tracking-1", "paper-tracking-2", "paper-regulation-1", "paper-regulation-2")
COUPLINGS = ("gauss-seidel", "jacobi")
MULTIPLIERS = (0.5, 0.8, 1.0, 1.25, 2.0)
NO_BOUNDARY_BELOW = 1.05
"""A boundary below this times the search's lower end (20 Hz) is none: stable at every rate searched."""
ACTUATION = {"kinematic": "kinematic", "dynamic": "dynamic", "motor": "motor"}
"""Per level, the instance whose output the chatter criterion reads (commands, torque, voltage)."""
MAX_ROW_HZ = 2000.0
STOP_US = 40_000_000
"""The scenarios' stop time, 40 s [us]."""
LO, HI = 20.0, 1e5
"""The boundary search's range [Hz] (`slowest_stable_rate`'s lo, hi)."""
_SCHEMES = {"gauss-seidel": "gauss_seidel", "jacobi": "jacobi"}
RULES = {"smallest-step": "the step is a whole number of microseconds and, for one instance, a whole multiple of "
                          "the others' smallest step or a whole divisor of the gcd of their steps (what a master "
                          "whose base tick is the smallest step runs); the candidate nearest in log",
         "microsecond": "the step is the nearest whole number of microseconds (a GCD base tick)"}
"""The rounding rules of `round_rate` (``--rule``), as the study file's header says them."""


def _divisors(n: int) -> list[int]:
    return sorted({d for k in range(1, math.isqrt(n) + 1) if n % k == 0 for d in (k, n // k)})


def round_rate(target: float, others_us: Sequence[int] = (), rule: str = "smallest-step") -> int:
    """The step [whole microseconds] nearest in log to 1/`target` that the master can run beside `others_us`.

    Parameters
    ----------
    target : float
        [Hz] the rate wanted.
    others_us : sequence of int
        The other instances' steps [us] (empty for a common rate: every instance at the rounded rate).
    rule : {"smallest-step", "microsecond"}
        ``smallest-step``: a whole multiple of min(`others_us`) or a whole divisor of their gcd;
        ``microsecond``: any whole number of microseconds (a master with a GCD base tick).

    Returns
    -------
    int
        The step in microseconds (the rate is 1e6 / step). A common step is the base tick, which must divide
        the 40 s span: it is the divisor of 40 s (2^a 5^b us) nearest in log, within 12 % of the target.
    """
    want = 1e6 / target
    if rule not in RULES:
        raise ValueError(f"rule {rule!r}: expected one of {', '.join(map(repr, RULES))}")
    if not others_us:          # the step is the base tick, which must divide the span: a divisor of 40 s
        candidates = _divisors(STOP_US)
    elif rule == "microsecond":
        return max(1, round(want))
    else:
        candidates = candidate_steps(others_us, 2 * want)
    return min(candidates, key=lambda s: (abs(math.log(s / want)), s))


def candidate_steps(others_us: Sequence[int], longest_us: float) -> list[int]:
    """The steps [us] up to `longest_us` that one instance can take beside `others_us` on a master whose base
    tick is the smallest step: whole multiples of min(`others_us`) and whole divisors of their gcd."""
    base, g = min(others_us), math.gcd(*others_us)
    return sorted(set(_divisors(g)) | {base * k for k in range(1, max(2, math.ceil(longest_us / base)) + 1)})


def quasi_steady_boundary(system: Any, names: Sequence[str] | None, passes: Callable[[Mapping[str, float]], bool],
                          lo: float = LO, hi: float = HI) -> float:
    """The slowest rate [Hz] of `names` (None: every instance, a common rate; else the others at the system's
    rates, over `candidate_steps`) at which `passes(rates)` holds: with `ratecheck.quasi_steady_test`, no
    quasi-steady point destabilized by sampling (no margin), the quasi-steady part of the whole-horizon check;
    by bisection. For one instance the search is below the others' rate if that passes, else above it. nan if
    no rate of the search passes, `lo` if `lo` does."""
    own = {i.name: 1.0 / i.step for i in system.instances}
    if names is None:
        return ratecheck.slowest_passing(lambda f: passes({k: f for k in own}), lo, hi, rtol=0.01)
    others = [round(1e6 / hz) for k, hz in own.items() if k not in names]
    rates = [1e6 / s for s in reversed(candidate_steps(others, 1e6 / lo)) if lo <= 1e6 / s <= hi]
    trial = lambda f: passes(dict(own, **{k: f for k in names}))   # noqa: E731
    # the stable rates need not be "from some rate up": at the motor level a single instance faster than the
    # others changes the Gauss-Seidel order (one-tick instances, orchestration/engine/schedule.py) and is predicted
    # unstable. So the search is on the side of the default rate: below it if it passes, else above it.
    mine = own[names[0]]
    default = min(range(len(rates)), key=lambda k: abs(math.log(rates[k] / mine)), default=0)
    if rates and trial(rates[default]):
        rates = rates[:default + 1]
    else:
        rates = rates[default + 1:]
        if not rates or not trial(rates[-1]):
            return math.nan
    if trial(rates[0]):
        return rates[0]
    a, b = 0, len(rates) - 1                 # rates[a] fails, rates[b] passes
    while b - a > 1:
        mid = (a + b) // 2
        a, b = (a, mid) if trial(rates[mid]) else (mid, b)
    return rates[b]


def output_interval(actuation_us: int) -> float:
    """Rows every k steps of the actuation's instance [s]: k the smallest odd number with rows <= 2 kHz."""
    k = max(1, math.ceil(1e6 / MAX_ROW_HZ / actuation_us))
    k += (k % 2 == 0)
    return k * actuation_us / 1e6


def boundaries(boundary: Callable[[Any, Any, Sequence[str] | None], float],
               resolve: Callable[[str, str, str], Any],
               on_entry: Callable[[str, Mapping[str, Any]], None] | None = None) -> dict[str, Any]:
    """Every predicted boundary: ``{"<level>/<scenario>/<coupling>": {"defaults_us": {...}, "common": Hz,
    "instances": {inst: Hz}}}``.

    Parameters
    ----------
    boundary : callable
        ``(system, info, names) -> Hz`` (e.g. `ratecheck.slowest_stable_rate`).
    resolve : callable
        ``(scenario, level, coupling) -> ResolvedRun`` at the level's default rates.
    on_entry : callable, optional
        Called with each key and entry when it is computed (progress).
    """
    out: dict[str, Any] = {}
    for level in LEVELS:
        for scenario in SCENARIOS:
            for coupling in COUPLINGS:
                res = resolve(scenario, level, coupling)
                defaults = {i.name: round(i.step * 1e6) for i in res.system.instances}
                entry = {"defaults_us": defaults, "common": boundary(res.system, res.info, None),
                         "instances": {name: boundary(res.system, res.info, [name]) for name in defaults}}
                out[f"{level}/{scenario}/{coupling}"] = entry
                if on_entry is not None:
                    on_entry(f"{level}/{scenario}/{coupling}", entry)
    return out


def _has_boundary(hz: float) -> bool:
    return math.isfinite(hz) and LO * NO_BOUNDARY_BELOW <= hz < 0.99 * HI


def grid_runs(bounds: Mapping[str, Any], rule: str = "smallest-step", multipliers: Sequence[float] = MULTIPLIERS,
              axes: Sequence[str] | None = None) -> tuple[list[dict[str, Any]], list[str]]:
    """The runs (tables of ``[[runs]]``) and the notes (boundaries, axes left out) of the study, at
    `multipliers` x each boundary, on every axis or those named in `axes` (``common`` and instance names).

    Returns
    -------
    (list of dict, list of str)
        Each run: scenario, level, coupling, label, ``rate.<instance>`` for every rate that differs from the
        level's default, output_interval (and stop_time where the step does not divide 40 s). Runs that round
        to the same rates are merged (one label). Interleaved over the (level, scenario, coupling) groups:
        the first run of each group, then the second of each, ... (the common-rate runs first); the runs that
        change the motor controller's rate after all others (each needs a trajectory of its own in the
        check's cache).
    """
    runs: dict[tuple, dict[str, Any]] = {}
    notes: list[str] = []
    keys = [f"{lv}/{sc}/{cp}" for lv in LEVELS for sc in SCENARIOS for cp in COUPLINGS]
    for key in [k for k in keys if k in bounds] + [k for k in bounds if k not in keys]:
        entry = bounds[key]
        level, scenario, coupling = key.split("/")
        defaults = dict(entry["defaults_us"])
        group_axes = [("common", entry["common"])] + list(entry["instances"].items())
        kept = []
        for name, hz in group_axes:
            if axes is not None and name not in axes:
                continue
            if not _has_boundary(hz):
                notes.append(f"{key}: {name}: no boundary (stable down to {LO:g} Hz)" if hz < LO * NO_BOUNDARY_BELOW
                             else f"{key}: {name}: no rate up to {HI:g} Hz predicted stable"
                             + ("" if name == "common" else " (this instance alone, the others at the default)"))
                continue
            kept.append(f"{name} {hz:.1f}")
            for mult in multipliers:
                if name == "common":
                    step = round_rate(mult * hz, (), rule)
                    steps = {inst: step for inst in defaults}
                else:
                    others = [s for inst, s in defaults.items() if inst != name]
                    steps = dict(defaults, **{name: round_rate(mult * hz, others, rule)})
                ident = (scenario, level, coupling, tuple(sorted(steps.items())))
                tag = f"{name} x{mult:g} of {hz:.1f} Hz"
                if ident in runs:
                    runs[ident]["label"] += f"; {tag}"
                    continue
                run = {"scenario": scenario, "level": level, "coupling": coupling, "label": tag}
                for inst, step in steps.items():
                    if step != defaults[inst] or name == "common":
                        run[f"rate.{inst}"] = 1e6 / step
                run["output_interval"] = output_interval(steps[ACTUATION[level]])
                runs[ident] = run
        notes.append(f"{key}: boundaries [Hz]: {', '.join(kept) or 'none'}")
    # interleaved: the first run of every (level, scenario, coupling), then the second of each, ...: a study
    # stopped early has the same share of every group (the common-rate runs of all first); the runs that change
    # the motor controller's rate come last: the check's cache keys its trajectory on the motor's step_hint, so
    # each of those costs a trajectory of its own (minutes) before its verdict
    rank: dict[tuple, int] = {}
    order = []
    for run in runs.values():
        group = (run["level"], run["scenario"], run["coupling"], "rate.motor" in run)
        rank[group] = rank.get(group, -1) + 1
        order.append(("rate.motor" in run, rank[group], run))
    return [run for *_, run in sorted(order, key=lambda item: item[:2])], notes


SECONDS_PER_STEP = 38e-6
"""[s] wall time per FMU step of a run on this machine (one process): 35-42 us measured at every level
(motor 8.5 s for 6 x 40000 steps, dynamic 6.4 s for 4 x 40000, kinematic 0.5 s for 3 x 4000)."""
SECONDS_PER_RUN = 1.3
"""[s] per run besides the steps (FMU set-up, metrics, the trace): kinematic runs of 40 s at 24-97 Hz took
1.5-1.9 s on a sweep worker."""


def estimate_seconds(run: Mapping[str, Any], defaults_us: Mapping[str, int], stop_time: float = 40.0) -> float:
    """The wall time of one run to its stop time [s] (`SECONDS_PER_STEP` x its FMU steps); a run that
    diverges stops earlier."""
    rates = {inst: run.get(f"rate.{inst}", 1e6 / us) for inst, us in defaults_us.items()}
    return SECONDS_PER_RUN + SECONDS_PER_STEP * stop_time * sum(rates.values())


def estimate(runs: Sequence[Mapping[str, Any]], bounds: Mapping[str, Any]) -> dict[str, float]:
    """Seconds of every run back to back, per level and ``total`` (`estimate_seconds`)."""
    out: dict[str, float] = {}
    for run in runs:
        defaults = bounds[f"{run['level']}/{run['scenario']}/{run['coupling']}"]["defaults_us"]
        sec = estimate_seconds(run, defaults)
        out[run["level"]] = out.get(run["level"], 0.0) + sec
        out["total"] = out.get("total", 0.0) + sec
    return out


def _toml_value(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    return repr(float(value))


METHODS = {
    "quasi-steady": "the quasi-steady part of the whole-horizon check (rate_grid.quasi_steady_boundary: no "
                    "quasi-steady point of the run destabilized by sampling), which costs a second "
                    "or less per rate; the whole-horizon slowest stable rate costs some 10 verdicts of 13-22 s "
                    "each per boundary on this machine, too much for the grid's 104 boundaries",
    "horizon": "the whole-horizon check's slowest stable rate (ratecheck.slowest_stable_rate)"}
"""How the boundaries were computed (``--method``), as the file's header says it."""


def study_toml(runs: Sequence[Mapping[str, Any]], notes: Sequence[str], rule: str,
               cost: Mapping[str, float] | None = None, method: str = "horizon", name: str = "rate-validation",
               multipliers: Sequence[float] = MULTIPLIERS, axes: Sequence[str] | None = None) -> str:
    """The study file's text: a header (how it was made, the rounding rule, the boundaries), the settings and
    the ``[[runs]]``."""
    lines = [
        "# The rate-check validation study: generated by `python -m orchestration.validation.rate_grid "
        f"--rule {rule} --method {method}" + _options_text(name, multipliers, axes) + "`; do not edit by hand.",
        "# Levels x the four paper scenarios x Gauss-Seidel and Jacobi x rates: the common rate (every instance) and",
        "# each instance alone (the others at the level's default)" + (f", axes {', '.join(axes)} only" if axes else "")
        + f", at {', '.join(f'{m:g}' for m in multipliers)} times its predicted",
        "# boundary, 40 s each. Every run's verdict (the predicted column) is the whole-horizon one,",
        "# the verdict metric (orchestration.validation.ratecheck), computed by the sweep on the client (from the resolved run, never its result).",
        f"# The boundaries that place the grid ({method}): {METHODS[method]}.",
        f"# Rounding rule ({rule}): {RULES[rule]}.",
        "# A common step is the base tick, which must divide the 40 s span: the divisor of 40 s (2^a 5^b us) nearest in",
        "# log (within 12 % of the target; the label gives the target). Runs that round to the same rates are one run",
        "# (the label lists every multiplier it stands for).",
        "# Rows every k steps of the instance computing the actuation (k odd, rows <= 2 kHz): the outcome classes",
        "# read the chatter from them (orchestration/validation/outcome.py).",
        f"# {len(runs)} runs"
        + ("" if not cost else "; estimated wall time to the stop time, back to back (rate_grid.estimate): "
           + ", ".join(f"{k} {v / 3600:.2f} h" for k, v in cost.items()) + " (a diverged run stops earlier)")
        + ". Boundaries and the axes left out:",
        *(f"#   {n}" for n in notes),
        f'name = "{name}"',
        'description = "the rate check against the outcome of 40 s runs around each predicted boundary"',
        "stop_time = 40.0",
        "",
        "[metrics]",
        'names = ["late_error", "failure_time", "peaks", "chatter", "outcome", "verdict"]',
        'bounds = "reachable"       # the paper bounds, X~ and theta~ raised to delta_d(settle) (105), at every level; diverged: a late error over 10 x them',
        "",
        "[[figures.paths]]          # the paths of one group (the default figures would load every trace)",
        'axis = "label"',
        'where = {level = "kinematic", scenario = "paper-tracking-2", coupling = "jacobi"}',
        "",
    ]
    for run in runs:
        lines.append("[[runs]]")
        lines.extend(f"{json.dumps(k)} = {_toml_value(v)}" if "." in k else f"{k} = {_toml_value(v)}"
                     for k, v in run.items())
    return "\n".join(lines) + "\n"


def _options_text(name: str, multipliers: Sequence[float], axes: Sequence[str] | None) -> str:
    out = "" if name == "rate-validation" else f" --name {name}"
    if tuple(multipliers) != MULTIPLIERS:
        out += " --multipliers " + ",".join(f"{m:g}" for m in multipliers)
    if axes:
        out += " --axes " + ",".join(axes)
    return out


def _resolver(fmu_dir: Path | None):
    from ..runspec import RunOptions, resolve_run

    def resolve(scenario: str, level: str, coupling: str):
        return resolve_run(scenario, RunOptions(level=level, scheme=_SCHEMES[coupling], fmu_dir=fmu_dir))
    return resolve


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m orchestration.validation.rate_grid``: write the study file; returns the exit code (2 for a bad
    option or a run that does not resolve, named in one line)."""
    parser = argparse.ArgumentParser(prog="python -m orchestration.validation.rate_grid",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=VALIDATION_DIR / "rate-validation.toml")
    parser.add_argument("--rule", choices=tuple(RULES), default="smallest-step")
    parser.add_argument("--method", choices=("quasi-steady", "horizon"), default="quasi-steady",
                        help="the boundaries: the quasi-steady part of the check (fast), or the whole-horizon "
                             "slowest stable rate (some 10 verdicts per boundary, 13-22 s each on this machine)")
    parser.add_argument("--boundaries", type=Path, default=None,
                        help="JSON cache of the boundaries (read if it exists, else computed and written)")
    parser.add_argument("--name", default="rate-validation", help="the study's name (default rate-validation)")
    parser.add_argument("--multipliers", default=None,
                        help="comma-separated factors of each boundary (default " + ",".join(f"{m:g}" for m in MULTIPLIERS)
                             + "); e.g. 0.65,1.6 for a held-out study between the shipped one's rates")
    parser.add_argument("--axes", default=None, help="comma-separated axes to keep: common and instance names (default all)")
    args = parser.parse_args(argv)
    try:
        multipliers = (tuple(float(m) for m in args.multipliers.split(",")) if args.multipliers else MULTIPLIERS)
    except ValueError:
        parser.error(f"--multipliers {args.multipliers!r}: expected comma-separated numbers, e.g. 0.65,1.6")
    if not all(m > 0 for m in multipliers):
        parser.error(f"--multipliers {args.multipliers!r}: every factor must be > 0")
    axes = tuple(a.strip() for a in args.axes.split(",")) if args.axes else None
    try:
        bounds = _boundaries(args.boundaries, args.method)
        runs, notes = grid_runs(bounds, args.rule, multipliers, axes)
        cost = estimate(runs, bounds)
        text = study_toml(runs, notes, args.rule, cost, args.method, args.name, multipliers, axes)
        atomic_write(args.out, lambda f: f.write(text))
    except (ConfigError, OSError, ValueError, KeyError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(f"{args.out}: {len(runs)} runs; to their stop time "
          + ", ".join(f"{k} {v / 3600:.2f} h" for k, v in cost.items()) + " back to back")
    return 0


def _boundaries(cache: Path | None, method: str) -> dict[str, Any]:
    """The boundaries from the JSON file `cache` if it exists, else computed by `method` (and written there)."""
    if cache is not None and cache.exists():
        return json.loads(cache.read_text())
    from ..compiled import use_model_math
    use_model_math("auto")           # the check runs the model math: compiled if built

    def boundary(system, info, names):
        if method == "quasi-steady":
            return float(quasi_steady_boundary(system, names, ratecheck.quasi_steady_test(system, info)))
        return ratecheck.slowest_stable_rate(system, info, names, LO, HI)
    started = time.perf_counter()

    def progress(key: str, entry: Mapping[str, Any]) -> None:
        print(f"{time.perf_counter() - started:7.1f} s  {key}: common {entry['common']:.1f} Hz, "
              + ", ".join(f"{k} {v:.1f}" for k, v in entry["instances"].items()), file=sys.stderr, flush=True)
    bounds = boundaries(boundary, _resolver(None), progress)
    if cache is not None:
        atomic_write(cache, lambda f: f.write(json.dumps(bounds, indent=1) + "\n"))
    return bounds


if __name__ == "__main__":
    raise SystemExit(main())
