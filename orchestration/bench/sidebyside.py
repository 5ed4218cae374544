"""This master and libcosim side by side on the same exported system (`ssmr-cosim bench`'s libcosim ratio).

`side_by_side` resolves a scenario at a level with the Jacobi scheme (libcosim's fixed-step algorithm is
Jacobi), writes it as an SSP package (`orchestration.export.ssp.export_ssp`, ``numWorkerThreads = 0``: libcosim
steps the FMUs in its calling thread; pythonfmu calls serialize on the interpreter lock anyway), then runs it,
alternately, in this master and in libcosim (libcosimpy), each in a fresh interpreter (``python -m
orchestration.bench.sidebyside master|libcosim ...``), so neither finds the FMU libraries already loaded.
Both wall times cover loading the FMUs, instantiating, initializing and stepping to the stop time; the master
records every output every 10 ms (its result frame), libcosim's time-series observer samples every output
(libcosim's observers sample at each base step; its only decimating observer is the CSV file writer).
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["SideBySide", "libcosim_missing", "side_by_side"]

NS_PER_S = 1_000_000_000


def libcosim_missing() -> str | None:
    """None when libcosimpy can be imported, else a one-line reason."""
    if importlib.util.find_spec("libcosimpy") is None:
        return "libcosimpy is not installed (pip install libcosimpy)"
    return None


@dataclass(frozen=True)
class SideBySide:
    """Best wall times [s] of each side (load, instantiate, initialize, step), of their stepping alone, and the
    CPU seconds of the process over the same span as the wall time (less sensitive to other load)."""

    master: float
    libcosim: float
    master_loop: float
    libcosim_loop: float
    stop_time: float
    master_cpu: float = float("nan")
    libcosim_cpu: float = float("nan")

    @property
    def ratio(self) -> float:
        """libcosim wall / master wall (above 1: this master is faster)."""
        return self.libcosim / self.master


def _fresh(args: list[str]) -> dict[str, float]:
    proc = subprocess.run([sys.executable, "-m", "orchestration.bench.sidebyside", *args], capture_output=True,
                          text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{args[0]} run failed ({proc.returncode}): {proc.stderr.strip()[-800:]}")
    return {k: float(v) for k, v in (line.split("=", 1) for line in proc.stdout.split() if "=" in line)}


def side_by_side(scenario: str = "paper-tracking-2", level: str = "motor", stop_time: float = 10.0,
                 repeat: int = 2, fmu_dir: Path | None = None) -> SideBySide:
    """Run the scenario `repeat` times on each side, alternately; keep each side's fastest run.

    Raises
    ------
    RuntimeError
        If a run fails (the message ends with its standard error).
    """
    from ..runspec import RunOptions, resolve_run
    from ..export.ssp import export_ssp
    resolved = resolve_run(scenario, RunOptions(level=level, stop_time=stop_time, scheme="jacobi", fmu_dir=fmu_dir))
    master: list[tuple[float, float]] = []
    libcosim: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory(prefix="ssmr-bench-libcosim-") as tmp:
        ssp = export_ssp(resolved.system, Path(tmp) / "system.ssp", resolved.info, worker_threads=0)
        fmus = str(fmu_dir) if fmu_dir is not None else ""
        for _ in range(repeat):
            got = _fresh(["master", scenario, level, repr(stop_time), fmus])
            master.append((got["wall_seconds"], got["loop_seconds"], got["cpu_seconds"]))
            got = _fresh(["libcosim", str(ssp), repr(stop_time)])
            libcosim.append((got["wall_seconds"], got["loop_seconds"], got["cpu_seconds"]))
    return SideBySide(min(m[0] for m in master), min(c[0] for c in libcosim), min(m[1] for m in master),
                      min(c[1] for c in libcosim), stop_time, min(m[2] for m in master),
                      min(c[2] for c in libcosim))


def _run_master(scenario: str, level: str, stop_time: float, fmu_dir: str) -> None:
    from ..engine.master import run_system
    from ..runspec import RunOptions, resolve_run
    resolved = resolve_run(scenario, RunOptions(level=level, stop_time=stop_time, scheme="jacobi",
                                                fmu_dir=Path(fmu_dir) if fmu_dir else None, build=False))
    t0, c0 = time.perf_counter(), time.process_time()
    result = run_system(resolved.system, timing=False).check()   # libcosim does not time its FMU calls either
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"wall_seconds={wall:.6f} loop_seconds={result.wall_seconds:.6f} cpu_seconds={cpu:.6f} "
          f"rows={len(result.frame)}")


def _run_libcosim(ssp: str, stop_time: float) -> None:
    import zipfile

    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from lxml import etree

    import modelmath  # noqa: F401  (the FMUs import it in this interpreter: not counted, as for the master)
    ssd, osp = ("{http://ssp-standard.org/SSP1/SystemStructureDescription}",
                "{http://opensimulationplatform.com/SSP/OSPAnnotations}")
    with zipfile.ZipFile(ssp) as zf:
        root = etree.fromstring(zf.read("SystemStructure.ssd"))
    outputs = {comp.get("name"): [c.get("name") for c in comp.iter(f"{ssd}Connector") if c.get("kind") == "output"
                                  and etree.QName(c[0]).localname == "Real"]
               for comp in root.iter(f"{ssd}Component")}
    base = float(next(root.iter(f"{osp}FixedStepAlgorithm")).get("baseStepSize"))
    n_steps = round(stop_time * NS_PER_S) // round(base * NS_PER_S)
    log_output_level(CosimLogLevel.WARNING)
    t0, c0 = time.perf_counter(), time.process_time()
    execution = CosimExecution.from_ssp_file(ssp)
    observer = CosimObserver.create_time_series(buffer_size=n_steps + 10)
    execution.add_observer(observer)
    for name, names in outputs.items():
        index = execution.slave_index_from_instance_name(name)
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        for var in names:
            observer.start_time_series(index, refs[var], CosimVariableType.REAL)
    t1 = time.perf_counter()
    if not execution.step(n_steps):
        raise SystemExit("libcosim failed to step")
    t2, c2 = time.perf_counter(), time.process_time()
    print(f"wall_seconds={t2 - t0:.6f} loop_seconds={t2 - t1:.6f} cpu_seconds={c2 - c0:.6f}")


def main(argv: list[str] | None = None) -> int:
    """``master SCENARIO LEVEL STOP [FMU_DIR]`` or ``libcosim SSP STOP``: one timed run, ``key=value`` lines."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("side", choices=("master", "libcosim"))
    parser.add_argument("args", nargs="+")
    ns = parser.parse_args(argv)
    if ns.side == "master":
        scenario, level, stop, *rest = ns.args
        _run_master(scenario, level, float(stop), rest[0] if rest else "")
    else:
        _run_libcosim(ns.args[0], float(ns.args[1]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
