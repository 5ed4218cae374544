"""What the rate check costs against the run it guards, per level (``ssmr-cosim bench``'s last table).

For each level, in one process and on one machine: the scenario's whole run at its default rates (its own wall
time, FMU set-up included), the first-time verdict at those rates (the points computed in a fresh cache, the
growth, the co-simulated start of a limited level), the same verdict read back from the book, and, at rates
predicted unstable (`UNSTABLE`), the verdict with the slowest-rate search that `ssmr-cosim run` prints after it.
Ratios are to the run's wall time measured in the same call.
"""
from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

__all__ = ["UNSTABLE", "CheckCost", "check_costs", "print_check_costs"]

UNSTABLE = {
    "kinematic": ("paper-tracking-2", {"kinematic": 80.0}, (), "gauss_seidel"),
    "dynamic": ("paper-tracking-2", {"dynamic": 2000.0}, (("dynamic", "k3", 15.0),), "jacobi"),
    "motor": ("paper-tracking-2", {k: 700.0 for k in ("reference", "kinematic", "dynamic", "motor", "drive", "plant")},
              (), "gauss_seidel"),
}
"""Per level: scenario, rates, parameter sets and coupling of a run predicted unstable (its ratio is to that run's own
wall time, the run stopping where it fails)."""


@dataclass(frozen=True)
class CheckCost:
    level: str
    run_s: float
    first_s: float
    cached_s: float
    verdict: str
    unstable_verdict: str
    unstable_s: float
    unstable_run_s: float
    slowest_hz: float


def _case(scenario: str, level: str, sets=(), fmu_dir: Path | None = None, stop_time: float | None = None):
    from ..check import Case
    from ..runspec import RunOptions, resolve_run
    return Case.from_run(resolve_run(scenario, RunOptions(level=level, sets=tuple(sets), fmu_dir=fmu_dir,
                                                          stop_time=stop_time)))


def check_costs(scenario: str = "paper-regulation-1", levels: Sequence[str] = ("kinematic", "dynamic", "motor"),
                fmu_dir: Path | None = None, stop_time: float | None = None) -> list[CheckCost]:
    """The costs of the module docstring, per level (`stop_time`: another than the scenario's, for tests)."""
    from ..check import book, slowest_rate, verdict
    from ..engine.master import run_system
    out = []
    for level in levels:
        case = _case(scenario, level, fmu_dir=fmu_dir, stop_time=stop_time)
        t0 = time.perf_counter()
        run = run_system(case.system)
        run_s = time.perf_counter() - t0 if run.success else float("nan")
        with tempfile.TemporaryDirectory() as cache:
            book.forget()
            t0 = time.perf_counter()
            v = verdict(case, cache=cache)
            first = time.perf_counter() - t0
            book.forget()
            t0 = time.perf_counter()
            verdict(case, cache=cache)
            cached = time.perf_counter() - t0
        bad_scenario, rates, sets, scheme = UNSTABLE[level]
        bad = _case(bad_scenario, level, sets, fmu_dir, stop_time)
        bad = replace(bad, system=replace(bad.system, scheme=scheme, instances=tuple(
            replace(i, step=1.0 / rates[i.name]) if i.name in rates else i for i in bad.system.instances)))
        with tempfile.TemporaryDirectory() as cache:
            book.forget()
            t0 = time.perf_counter()
            vb = verdict(bad, cache=cache)
            common = len(set(bad.rates.values())) == 1
            slow = slowest_rate(bad, cache=cache, fails_at=max(rates.values()) if common else None) \
                if not vb.stable else float("nan")
            unstable = time.perf_counter() - t0
        t0 = time.perf_counter()
        run_system(bad.system)
        bad_run = time.perf_counter() - t0
        out.append(CheckCost(level, run_s, first, cached, v.status.value, vb.status.value, unstable, bad_run, slow))
    return out


def print_check_costs(scenario: str = "paper-regulation-1", levels: Sequence[str] = ("kinematic", "dynamic", "motor"),
                      fmu_dir: Path | None = None, record=None) -> None:
    """Print `check_costs` as a table (each number also into `record`, a `record.Record`, when given)."""
    print(f"\nthe rate check against the run ({scenario}, default rates, the whole stop time; one process):")
    print(f"  {'level':10s} {'run s':>7s} {'first s':>8s} {'x run':>6s} {'cached s':>9s}  {'unstable run s':>14s} "
          f"{'+slowest s':>10s} {'x run':>6s}  slowest safe")
    for c in check_costs(scenario, levels, fmu_dir):
        print(f"  {c.level:10s} {c.run_s:7.2f} {c.first_s:8.2f} {c.first_s / c.run_s:6.2f} {c.cached_s:9.3f}  "
              f"{c.unstable_run_s:14.2f} {c.unstable_s:10.2f} {c.unstable_s / c.unstable_run_s:6.2f}  "
              f"{c.slowest_hz:.4g} Hz (verdicts: default "
              f"rates {c.verdict}, the unstable case {c.unstable_verdict})", flush=True)
        if record is not None:
            part = f"The rate check against the run it guards ({scenario}, default rates, whole stop time)"
            record.add(part, f"{c.level}: the run", c.run_s, "s")
            record.add(part, f"{c.level}: a first-time verdict / the run", c.first_s / c.run_s, "x")
            record.add(part, f"{c.level}: a verdict read back from the cache", c.cached_s * 1e3, "ms")
            record.add(part, f"{c.level}: at unstable rates, verdict and slowest safe rate / that run",
                       c.unstable_s / c.unstable_run_s, "x", f"the run stops where it fails, {c.unstable_run_s:.2f} s")
    print("  (unstable: " + "; ".join(f"{lv}: {sc} " + (", ".join(f"{k} {v:g} Hz" for k, v in r.items()) if len(r) < 6
                                                         else f"all {next(iter(r.values())):g} Hz")
                                     + "".join(f", {i}.{p} = {v:g}" for i, p, v in s) + f", {sch}"
                                     for lv, (sc, r, s, sch) in UNSTABLE.items()) + ")")
