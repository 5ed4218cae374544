"""Benchmarks that print numbers (no timed tests: the machines are shared and noisy).

- `run_bench`: wall seconds per simulated second per level at the default rates, and the share
  of the stepping loop spent outside FMU calls (the master's overhead).
- `fmu_step_costs`: microseconds per communication step of each FMU alone (set its connected
  inputs, doStep, read its outputs), with inputs taken from a recorded motor-level run.
- `sweep_speedup`: the wall time of one 16-run sweep study on 1 and on 2 local Dask workers
  (`ssmr-cosim bench --sweep`).
"""
from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path

__all__ = ["run_bench", "fmu_step_costs", "sweep_speedup"]


def fmu_step_costs(scenario: str = "paper-tracking-2", n_steps: int = 5000, fmu_dir=None) -> dict[str, float]:
    """Return {instance: microseconds per step} at the motor level's default rates."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave
    from .master import run_system
    from .runspec import RunOptions, resolve_run
    system = resolve_run(scenario, RunOptions(level="motor", stop_time=1.0, fmu_dir=fmu_dir)).system
    row = run_system(system).check().frame.iloc[-1]
    costs = {}
    for inst in system.instances:
        md = fmpy.read_model_description(inst.fmu)
        unzip = fmpy.extract(inst.fmu)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName=inst.name)
        slave.instantiate()
        slave.setupExperiment(startTime=0.0)
        for key, value in inst.parameters.items():
            (slave.setInteger if isinstance(value, int) and not isinstance(value, bool) else slave.setReal)(
                [vr[key]], [value])
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        ins = [(c.target.split(".", 1)[1], float(row[c.source])) for c in system.connections
               if c.target.split(".", 1)[0] == inst.name]
        in_vrs, in_vals = [vr[n] for n, _ in ins], [v for _, v in ins]
        out_vrs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
        h = inst.step
        t0 = time.perf_counter()
        for k in range(n_steps):
            if in_vrs:
                slave.setReal(in_vrs, in_vals)
            slave.getReal(out_vrs)
            slave.doStep(k * h, h)
        costs[inst.name] = (time.perf_counter() - t0) / n_steps * 1e6
        slave.terminate()
        slave.fmi2FreeInstance(slave.component)   # no dlclose of a pythonfmu library (PythonFMU #228)
    return costs


def run_bench(scenario: str = "paper-tracking-2", stop_time: float = 2.0,
              levels: Sequence[str] = ("kinematic", "dynamic", "motor"), *, libcosim: bool = False,
              fmu_dir: Path | None = None) -> int:
    """Print wall seconds per simulated second per level, the master's overhead and the per-FMU step costs.

    Parameters
    ----------
    scenario : str
        Scenario name or file, resolved by `runspec.resolve_run` at each level.
    stop_time : float
        Simulated seconds per level.
    levels : sequence of str
        Levels to time.
    libcosim : bool
        Also run the motor level in libcosim, side by side (tests/libcosim/bench_vs_libcosim.py).
    fmu_dir : pathlib.Path, optional
        Folder of the FMUs.

    Returns
    -------
    int
        `errors.EXIT_OK`, or `errors.EXIT_FAILED` if a run failed.
    """
    from .errors import EXIT_FAILED, EXIT_OK
    from .master import run_system
    from .runspec import RunOptions, resolve_run
    print(f"benchmark: scenario {scenario}, {stop_time:g} s simulated per level")
    print(f"{'level':10s} {'wall/sim':>9s} {'loop s':>8s} {'FMU s':>8s} {'overhead':>9s}  rates [Hz]")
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
              f"{res.fmu_seconds:8.2f} {100 * res.overhead:8.1f}%  {rates}")
    print("\nper-step cost of each FMU alone at the motor level (set inputs, get outputs, doStep):")
    for name, us in fmu_step_costs(scenario, fmu_dir=fmu_dir).items():
        print(f"  {name:10s} {us:8.1f} us/step")
    if libcosim:
        import subprocess
        from .fmus import PROJECT_ROOT
        script = PROJECT_ROOT / "tests" / "libcosim" / "bench_vs_libcosim.py"
        print("\nside by side with libcosim (same FMUs, connections, rates, stop time; motor level):", flush=True)
        if subprocess.run([sys.executable, str(script), "--scenario", scenario, "--level", "motor",
                           "--stop-time", repr(stop_time), "--repeat", "2"]).returncode:
            code = EXIT_FAILED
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
    from .sweep.engine import run_sweep
    from .sweep.study import parse_study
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
