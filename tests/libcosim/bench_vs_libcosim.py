"""Wall time of one run in the orchestrator and in libcosim, for the same system and stop time (not a test).

Usage::

    python tests/libcosim/bench_vs_libcosim.py [--scenario paper-regulation-1] [--level motor] [--stop-time 5]
                                               [--fmu-dir DIR] [--repeat 1]

Builds the seven FMUs into a temporary folder (unless ``--fmu-dir`` is given), resolves the scenario, runs it
with `orchestration.engine.master.run_system` (its own scheme, Gauss-Seidel for the shipped scenarios), exports it
with `orchestration.export.ssp.export_ssp` and runs the package in libcosim through tests/libcosim/run_libcosim.py
(a subprocess), twice: with libcosim's default worker threads (one fewer than the cores) and with
``numWorkerThreads = 0`` (the FMUs stepped in libcosim's calling thread). Both wall times cover loading the
FMUs, instantiating, initializing and stepping to the stop time, and exclude the interpreter start; the
orchestrator records its output points, libcosim's time-series observer samples every output at every base
step. Prints the times, the ratios and the subprocesses' totals.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RUNNER = Path(__file__).with_name("run_libcosim.py")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-regulation-1")
    parser.add_argument("--level", default="motor", choices=("kinematic", "dynamic", "motor"))
    parser.add_argument("--stop-time", type=float, default=5.0)
    parser.add_argument("--fmu-dir", type=Path, default=None, help="folder with the seven FMUs (default: build)")
    parser.add_argument("--repeat", type=int, default=1, help="runs of each master; the fastest is reported")
    args = parser.parse_args(argv)

    from orchestration.fmus import build_fmus
    from orchestration.engine.master import run_system
    from orchestration.scenarios import build_system, load_scenario
    from orchestration.export.ssp import export_ssp

    with tempfile.TemporaryDirectory(prefix="bench_libcosim_") as tmp:
        tmp = Path(tmp)
        fmu_dir = args.fmu_dir
        if fmu_dir is None:
            fmu_dir = tmp / "fmus"
            build_fmus(fmu_dir)
        system, info = build_system(load_scenario(args.scenario), level=args.level, stop_time=args.stop_time,
                                    fmu_dir=fmu_dir, build=args.fmu_dir is None)
        orchestrator = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            result = run_system(system)
            orchestrator.append(time.perf_counter() - t0)
            if not result.success:
                print(f"orchestrator run failed: {result.message}", file=sys.stderr)
                return 1
        variants = {"default threads": None, "numWorkerThreads=0": 0}
        libcosim: dict[str, list[float]] = {v: [] for v in variants}
        total: dict[str, list[float]] = {v: [] for v in variants}
        for variant, threads in variants.items():
            ssp = export_ssp(system, tmp / f"system-{threads}.ssp", info, worker_threads=threads)
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                proc = subprocess.run([sys.executable, str(RUNNER), str(ssp), str(tmp / "libcosim.csv")],
                                      capture_output=True, text=True)
                total[variant].append(time.perf_counter() - t0)
                if proc.returncode != 0:
                    print(f"libcosim run failed ({proc.returncode}):\n{proc.stderr[-3000:]}", file=sys.stderr)
                    return 1
                libcosim[variant].append(float(next(line for line in proc.stdout.splitlines()
                                                    if line.startswith("wall_seconds=")).split("=")[1]))
    t_orch = min(orchestrator)
    rates = ", ".join(f"{i.name} {1 / i.step:g} Hz" for i in system.instances)
    print(f"{args.scenario} at level {args.level}, {args.stop_time:g} s simulated ({rates}), scheme {system.scheme}")
    print(f"orchestrator: {t_orch:.3f} s wall ({t_orch / args.stop_time:.3f} s per simulated s; "
          f"loop {result.wall_seconds:.3f} s, of which in FMU calls {result.fmu_seconds:.3f} s)")
    for variant in variants:
        t_lc = min(libcosim[variant])
        print(f"libcosim ({variant}): {t_lc:.3f} s wall ({t_lc / args.stop_time:.3f} s per simulated s; "
              f"subprocess total {min(total[variant]):.3f} s); ratio libcosim / orchestrator {t_lc / t_orch:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
