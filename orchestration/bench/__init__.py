"""Benchmarks that print numbers (no timed tests: the machines are shared and noisy).

`run_bench` (``ssmr-cosim bench``) prints, from one run:

1. wall seconds per simulated second per level at the default rates, and the master's share of the stepping
   loop outside FMU calls;
2. the cost of one step of each FMU alone next to the floor of a trivial pythonfmu FMU measured in the same run
   (`steps.fmu_step_costs`, through fmpy's Python API and through the master's ctypes calls);
3. the ratio against libcosim on the same exported system (`sidebyside.side_by_side`; skipped, with the
   reason, when libcosimpy is missing);
4. the ratio against the fastest accurate monolithic scipy simulation of the same equations
   (`monolithic.fastest_accurate`: the fastest of RK45, LSODA, Radau, BDF whose late X~, Y~, theta~ are within the
   regression tube of a 10 kHz co-simulation; which one won is printed), and how far the co-simulation's late
   errors are from it.

`sweep_speedup` (``ssmr-cosim bench --sweep``): one 16-run sweep study on 1 and on 2 local Dask workers.
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from .steps import FLOOR, floor_fmu, fmu_step_costs

__all__ = ["run_bench", "fmu_step_costs", "floor_fmu", "sweep_speedup", "late_error_gap", "LATE_SIGNALS"]

LATE_SIGNALS = ("kinematic.X_err", "kinematic.Y_err", "kinematic.theta_err")
"""The errors X~, Y~, theta~ of (63) whose late maxima the bench compares with the monolithic run."""


def late_error_gap(cosim, mono, settle_time: float) -> dict[str, tuple[float, float, float]]:
    """Per signal of `LATE_SIGNALS`: (co-simulation max |e|, monolithic max |e|, max |difference|) after
    `settle_time`, on the co-simulation's rows (the monolithic frame is on the same 10 ms grid)."""
    import numpy as np
    late_c = cosim[cosim["time"] > settle_time]
    late_m = mono[mono["time"] > settle_time]
    out = {}
    for name in LATE_SIGNALS:
        c = late_c[name].to_numpy()
        m = np.interp(late_c["time"].to_numpy(), late_m["time"].to_numpy(), late_m[name].to_numpy())
        out[name] = (float(np.abs(c).max()), float(np.abs(m).max()), float(np.abs(c - m).max()))
    return out


def run_bench(scenario: str = "paper-tracking-2", stop_time: float = 2.0,
              levels: Sequence[str] = ("kinematic", "dynamic", "motor"), *, libcosim: bool = True,
              monolithic: bool = True, libcosim_stop_time: float = 10.0, full_stop_time: float | None = None,
              n_steps: int = 5000, fmu_dir: Path | None = None, record=None) -> int:
    """Print the bench (see the module docstring) for one scenario.

    Parameters
    ----------
    scenario : str
        Scenario name or file, resolved by `runspec.resolve_run` at each level.
    stop_time : float
        Simulated seconds per level for the wall-time table.
    levels : sequence of str
        Levels of the wall-time table.
    libcosim : bool
        Run the motor level (Jacobi, `libcosim_stop_time`) in this master and in libcosim, alternately, twice
        each, in fresh interpreters (`sidebyside.side_by_side`).
    monolithic : bool
        Run the scenario's default motor-level co-simulation to `full_stop_time`, a 10 kHz one (every instance)
        as the accuracy reference, and the fastest accurate monolithic scipy simulation of the same equations
        (`monolithic.fastest_accurate`), and compare wall times and late errors.
    libcosim_stop_time : float
        Simulated seconds of the libcosim comparison.
    full_stop_time : float, optional
        Simulated seconds of the monolithic comparison (default: the scenario's stop time).
    n_steps : int
        Steps per FMU in the per-step table.
    fmu_dir : pathlib.Path, optional
        Folder of the FMUs.
    record : orchestration.bench.record.Record, optional
        Gets every number printed (``ssmr-cosim bench --markdown``).

    Returns
    -------
    int
        `errors.EXIT_OK`, or `errors.EXIT_FAILED` if a run failed.
    """
    from ..engine.errors import EXIT_FAILED, EXIT_OK
    from ..engine.master import run_system
    from ..runspec import RunOptions, resolve_run
    from ..compiled import mode
    from .record import Record
    record = record if record is not None else Record()
    math_mode = "compiled (mypyc)" if mode() == "compiled" else "pure Python"
    print(f"benchmark: scenario {scenario}, {stop_time:g} s simulated per level; model math in this process "
          f"{math_mode}", flush=True)
    print(f"{'level':10s} {'wall/sim':>9s} {'loop s':>8s} {'FMU s':>8s} {'master':>8s}  rates [Hz]")
    code = EXIT_OK
    for level in levels:
        resolved = resolve_run(scenario, RunOptions(level=level, stop_time=stop_time, fmu_dir=fmu_dir))
        res = run_system(resolved.system)
        if not res.success:
            print(f"{level}: run failed: {res.message}", file=sys.stderr)
            code = EXIT_FAILED
            continue
        rates = ", ".join(f"{k} {v:g}" for k, v in resolved.info["rates_hz"].items())
        print(f"{level:10s} {res.wall_seconds / stop_time:9.3f} {res.wall_seconds:8.2f} "
              f"{res.fmu_seconds:8.2f} {100 * res.overhead:7.1f}%  {rates}", flush=True)
        part = f"Wall time per level ({scenario}, {stop_time:g} s simulated, default rates)"
        record.add(part, f"{level}: wall seconds per simulated second", res.wall_seconds / stop_time, "s/s")
        record.add(part, f"{level}: the master's share of the loop outside FMU calls", 100 * res.overhead, "%")
    print("(master: the share of the loop's wall time outside FMU calls)")

    print(f"\nper-step cost of each FMU alone at the motor level (set inputs, get outputs, doStep; "
          f"{n_steps} steps, best of 3), against the floor FMU (one input, one output, empty doStep):")
    costs = fmu_step_costs(scenario, n_steps=n_steps, fmu_dir=fmu_dir, repeat=3)   # best of 3: a shared machine
    floor = costs[FLOOR]
    print(f"  {'FMU':10s} {'fmpy API':>9s} {'x floor':>8s} {'x I/O':>6s} {'ctypes':>8s} {'x floor':>8s} {'x I/O':>6s}")
    for name, c in costs.items():
        print(f"  {name:10s} {c['fmpy']:7.1f}us {c['fmpy'] / floor['fmpy']:7.2f}x "
              f"{c['fmpy'] / c['fmpy_io_floor']:5.2f}x {c['ctypes']:6.1f}us {c['ctypes'] / floor['ctypes']:7.2f}x "
              f"{c['ctypes'] / c['ctypes_io_floor']:5.2f}x", flush=True)
        part = f"One FMU step alone against the floor FMU (motor level, {n_steps} steps, best of 3)"
        record.add(part, f"{name}: one step through fmpy's API", c["fmpy"], "us")
        record.add(part, f"{name}: one step through the master's ctypes calls", c["ctypes"], "us")
        if name != FLOOR:
            record.add(part, f"{name}: fmpy's API / the floor", c["fmpy"] / floor["fmpy"], "x")
            record.add(part, f"{name}: ctypes / the floor", c["ctypes"] / floor["ctypes"], "x")
    print("(x I/O: against the floor FMU with that FMU's numbers of inputs and outputs)")

    if libcosim:
        from .sidebyside import libcosim_missing, side_by_side
        reason = libcosim_missing()
        print(f"\nlibcosim, same exported system ({scenario}, motor level, Jacobi, {libcosim_stop_time:g} s, "
              "numWorkerThreads=0, each side in a fresh interpreter, best of 2, alternated):")
        if reason:
            print(f"  skipped: {reason}")
        else:
            try:
                sbs = side_by_side(scenario, "motor", libcosim_stop_time, repeat=2, fmu_dir=fmu_dir)
            except RuntimeError as exc:
                print(f"  failed: {exc}", file=sys.stderr)
                code = EXIT_FAILED
            else:
                print(f"  this master {sbs.master:.3f} s (stepping {sbs.master_loop:.3f} s), libcosim "
                      f"{sbs.libcosim:.3f} s (stepping {sbs.libcosim_loop:.3f} s): libcosim / master "
                      f"{sbs.ratio:.2f}x (stepping {sbs.libcosim_loop / sbs.master_loop:.2f}x; CPU seconds "
                      f"{sbs.master_cpu:.3f} / {sbs.libcosim_cpu:.3f}: {sbs.libcosim_cpu / sbs.master_cpu:.2f}x)",
                      flush=True)
                part = f"libcosim on the same exported system (motor level, Jacobi, {libcosim_stop_time:g} s)"
                record.add(part, "this master: wall time", sbs.master, "s")
                record.add(part, "libcosim: wall time", sbs.libcosim, "s")
                record.add(part, "libcosim / this master, wall time", sbs.ratio, "x", "above 1: this master is faster")
                record.add(part, "libcosim / this master, stepping only", sbs.libcosim_loop / sbs.master_loop, "x")
                record.add(part, "libcosim / this master, CPU seconds", sbs.libcosim_cpu / sbs.master_cpu, "x")

    if monolithic:
        from ..regression import REFERENCE_TOL
        from .monolithic import SOLVERS, TOLERANCES, fastest_accurate
        resolved = resolve_run(scenario, RunOptions(level="motor", stop_time=full_stop_time, fmu_dir=fmu_dir))
        system = resolved.system
        span = system.stop_time - system.start_time
        settle = float(resolved.paper.get("settling_time", span / 2))
        if settle >= span:      # a shortened run: its second half stands for "late"
            settle = system.start_time + span / 2
        print(f"\nmonolithic scipy simulation of the same equations ({scenario}, motor level, {span:g} s; controllers "
              f"continuous): the fastest of solve_ivp {', '.join(SOLVERS)} (rtol = atol, loosest accurate of "
              f"{', '.join(f'{t:g}' for t in TOLERANCES)}) whose late X~, Y~, theta~ (after t = {settle:g} s) are "
              f"within the regression tube ({REFERENCE_TOL:g}) of a 10 kHz co-simulation:", flush=True)
        t0 = time.perf_counter()
        fine = resolve_run(scenario, RunOptions(level="motor", stop_time=full_stop_time, fmu_dir=fmu_dir,
                                                rates={name: 10000.0 for name in resolved.info["rates_hz"]}))
        ref = run_system(fine.system)
        print(f"  10 kHz reference co-simulation: {time.perf_counter() - t0:.1f} s", flush=True)
        t0, c0 = time.perf_counter(), time.process_time()
        res = run_system(system)
        cosim_wall, cosim_cpu = time.perf_counter() - t0, time.process_time() - c0
        if not res.success or not ref.success:
            print(f"  failed: {res.message or ref.message}", file=sys.stderr)
            return EXIT_FAILED
        own = late_error_gap(ref.frame, res.frame, settle)
        print(f"  co-simulation (default rates, {system.scheme}) {cosim_wall:.2f} s; its late errors from the 10 kHz "
              "run: " + ", ".join(f"{n.split('.')[-1]} {d:.2e}" for n, (_, _, d) in own.items()), flush=True)
        c0 = time.process_time()
        best, attempts = fastest_accurate(system, ref.frame, settle, REFERENCE_TOL)
        mono_cpu = time.process_time() - c0
        for a in attempts:
            r = a.result
            what = ("stopped: slower than the fastest accurate run" if r.over_budget else
                    f"failed: {r.message}" if not r.success else
                    ("accurate" if a.accurate else "outside the tube") + ", late gap " +
                    ", ".join(f"{d:.2e}" for _, _, d in a.gap.values()))
            print(f"    {a.method:6s} rtol {a.rtol:<6g} {r.wall_seconds:7.2f} s {r.nfev:7d} rhs {r.njev:5d} Jacobians: "
                  f"{what}", flush=True)
        if best is None:
            print("  no solver reached the co-simulation's accuracy", file=sys.stderr)
            return EXIT_FAILED
        mono = best.result
        print(f"  fastest accurate: {best.method} rtol {best.rtol:g}. co-simulation {cosim_wall:.2f} s, monolithic "
              f"{mono.wall_seconds:.2f} s: monolithic / co-simulation {mono.wall_seconds / cosim_wall:.2f}x "
              f"(CPU seconds of the co-simulation {cosim_cpu:.2f}, of all the solver runs {mono_cpu:.2f})", flush=True)
        part = f"The default run against a monolithic scipy simulation ({scenario}, motor level, {span:g} s)"
        record.add(part, f"the co-simulation at the default rates ({system.scheme})", cosim_wall, "s",
                   f"{span / cosim_wall:.3g} simulated seconds per second")
        record.add(part, f"the fastest accurate monolithic run ({best.method}, rtol {best.rtol:g})",
                   mono.wall_seconds, "s")
        record.add(part, "monolithic / co-simulation, wall time", mono.wall_seconds / cosim_wall, "x",
                   "above 1: the co-simulation is faster")
        print(f"  late errors after t = {settle:g} s: co-simulation max |e|, monolithic max |e|, max difference")
        for name, (c, m, d) in late_error_gap(res.frame, mono.frame, settle).items():
            print(f"    {name:20s} {c:.3e} {m:.3e} {d:.3e}")
    return code


def sweep_speedup(scenario: str = "paper-tracking-2", stop_time: float = 2.0, level: str = "motor",
                  n_runs: int = 16, workers: Sequence[int] = (1, 2), fmu_dir: Path | None = None,
                  out_dir: Path | None = None) -> dict[int, float]:
    """Print and return the wall time of one sweep study on each number of local workers, and the speed-up.

    The study varies ``kinematic.k1`` over `n_runs` values in [0.5, 1.5] (`orchestration.sweep`); the wall time
    is from the first submission to the last row (the cluster's start-up is not counted).

    Returns
    -------
    dict of int to float
        Workers -> wall seconds.
    """
    import tempfile
    from ..sweep.engine import run_sweep
    from ..sweep.study import parse_study
    study = parse_study({"name": f"bench-{n_runs}", "scenario": scenario, "level": level, "stop_time": stop_time,
                         "axes": {"kinematic.k1": {"start": 0.5, "stop": 1.5, "num": n_runs}},
                         "metrics": {"names": ["late_error"]}})
    walls: dict[int, float] = {}
    with tempfile.TemporaryDirectory(prefix="ssmr-bench-sweep-") as tmp:
        root = Path(out_dir) if out_dir is not None else Path(tmp)
        for n in workers:
            summary = run_sweep(study, root / f"workers-{n}", workers=n, progress=False, plot=False, quiet=True,
                                fmu_dir=fmu_dir)
            walls[n] = summary.wall_seconds
            print(f"sweep of {n_runs} runs ({scenario}, {level}, {stop_time:g} s each) on {n} worker(s): "
                  f"{summary.wall_seconds:.2f} s ({summary.statuses})", flush=True)
    base = walls[min(walls)]
    for n, wall in walls.items():
        if n != min(walls):
            print(f"speed-up on {n} workers against {min(walls)}: {base / wall:.2f}x")
    return walls
