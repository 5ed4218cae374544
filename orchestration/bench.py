"""Benchmark: wall seconds per simulated second per level at the default rates, and the share
of the stepping loop spent outside FMU calls (the master's overhead). Prints numbers; asserts nothing."""
from __future__ import annotations

import sys

__all__ = ["run_bench"]


def run_bench(args) -> int:
    from .master import run_system
    from .scenarios import build_system, load_scenario
    sc = load_scenario(args.scenario)
    print(f"benchmark: scenario {sc.name}, {args.stop_time:g} s simulated per level")
    print(f"{'level':10s} {'wall/sim':>9s} {'loop s':>8s} {'FMU s':>8s} {'overhead':>9s}  rates")
    code = 0
    for level in args.levels.split(","):
        system, info = build_system(sc, level=level, stop_time=args.stop_time)
        res = run_system(system)
        if not res.success:
            print(f"{level}: run failed: {res.message}", file=sys.stderr)
            code = 1
            continue
        rates = ", ".join(f"{k} {v:g}" for k, v in info["rates_hz"].items())
        print(f"{level:10s} {res.wall_seconds / args.stop_time:9.3f} {res.wall_seconds:8.2f} "
              f"{res.fmu_seconds:8.2f} {100 * res.overhead:8.1f}%  {rates}")
    return code
