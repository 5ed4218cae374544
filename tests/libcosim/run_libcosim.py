"""Run an SSP package in libcosim (libcosimpy) and write every output of every component to a CSV file.

Usage::

    python tests/libcosim/run_libcosim.py SYSTEM.ssp OUT.csv [--stop-time T]

The execution is created from the package itself (``cosim_ssp_execution_create``: components, parameter
bindings, connections, ``osp:StepSizeHint`` and the ``osp:FixedStepAlgorithm`` base step all come from the
SSD). Values are taken from libcosim's time-series observer (full double precision; its CSV file observer
keeps only 6 significant digits), one row per base step from the start time (the values after
initialization) to the stop time; a component with a longer step is sampled when its step ends and holds its
values in between, as libcosim itself does. Columns: ``time`` [s], then ``<component>.<output>`` in SSD order, which is
the order of the orchestrator's result frames. Prints ``wall_seconds=<s>`` (initialization and stepping) on
stdout.

Run it in its own process: an exception inside libcosim during initialization aborts the process. The FMUs
built by pythonfmu run in this interpreter, so it needs numpy and the packages the FMUs import.
"""

from __future__ import annotations

import argparse
import csv
import ctypes
import sys
import time
import zipfile
from pathlib import Path

from lxml import etree

SSD = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
OSP = "{http://opensimulationplatform.com/SSP/OSPAnnotations}"
NS_PER_S = 1_000_000_000


def read_layout(ssp: Path) -> tuple[list[tuple[str, list[tuple[str, str]]]], float, float, float]:
    """Components with their (output, type) connectors in SSD order, start and stop time, base step."""
    with zipfile.ZipFile(ssp) as zf:
        root = etree.fromstring(zf.read("SystemStructure.ssd"))
    components = []
    for comp in root.iter(f"{SSD}Component"):
        outputs = []
        for conn in comp.iter(f"{SSD}Connector"):
            if conn.get("kind") == "output":
                outputs.append((conn.get("name"), etree.QName(conn[0]).localname))
        components.append((comp.get("name"), outputs))
    experiment = root.find(f"{SSD}DefaultExperiment")
    start = float(experiment.get("startTime", "0"))
    stop = float(experiment.get("stopTime", "nan"))
    base = float(next(experiment.iter(f"{OSP}FixedStepAlgorithm")).get("baseStepSize"))
    return components, start, stop, base


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ssp", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--stop-time", type=float, help="default: the SSD's DefaultExperiment stopTime")
    args = parser.parse_args(argv)

    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy._internal import get_last_error_message, libcosimc

    log_output_level(CosimLogLevel.WARNING)
    components, start, stop, base = read_layout(args.ssp)
    stop = args.stop_time if args.stop_time is not None else stop
    base_ns = round(base * NS_PER_S)
    n_steps = round((stop - start) * NS_PER_S) // base_ns
    t0 = time.perf_counter()
    execution = CosimExecution.from_ssp_file(str(args.ssp))
    observer = CosimObserver.create_time_series(buffer_size=n_steps + 10)
    if not execution.add_observer(observer):
        print(f"add_observer failed: {get_last_error_message()}", file=sys.stderr)
        return 1
    kinds = {"Real": CosimVariableType.REAL, "Integer": CosimVariableType.INTEGER}
    columns = []  # (name, slave index, value reference, kind)
    for name, outputs in components:
        index = execution.slave_index_from_instance_name(name)
        if index is None:
            print(f"libcosim has no slave {name!r}", file=sys.stderr)
            return 1
        refs = {v.name.decode(): v.reference for v in execution.slave_variables(index)}
        for var, kind in outputs:
            if kind not in kinds:
                continue
            columns.append((f"{name}.{var}", index, refs[var], kind))
            if not observer.start_time_series(index, refs[var], kinds[kind]):
                print(f"cannot observe {name}.{var}: {get_last_error_message()}", file=sys.stderr)
                return 1
    if not execution.step(n_steps):
        print(f"libcosim failed: {get_last_error_message()}", file=sys.stderr)
        return 1
    wall = time.perf_counter() - t0

    # the C calls directly: libcosimpy 0.0.6 drops the last sample when reading from step 0 (it counts
    # step number 0 as "no sample")
    lib = libcosimc()
    n = n_steps + 1
    getters = {"Real": (lib.cosim_observer_slave_get_real_samples, ctypes.c_double),
               "Integer": (lib.cosim_observer_slave_get_integer_samples, ctypes.c_int)}
    data: dict[str, list[float]] = {}
    times = [(round(start * NS_PER_S) + k * base_ns) / NS_PER_S for k in range(n)]
    for name, index, ref, kind in columns:
        fn, ctype = getters[kind]
        fn.restype = ctypes.c_int64
        values = (ctype * n)()
        steps = (ctypes.c_int64 * n)()
        points = (ctypes.c_int64 * n)()
        got = fn(observer.ptr(), ctypes.c_int(index), ctypes.c_uint32(ref), ctypes.c_int64(0), ctypes.c_size_t(n),
                 values, steps, points)
        if got < 1 or steps[0] != 0:
            print(f"{name}: no sample at step 0 ({got} samples)", file=sys.stderr)
            return 1
        # a simulator with a longer step is sampled when its step ends: hold its values in between
        column: list[float] = []
        for i in range(got):
            if steps[i] < len(column):
                print(f"{name}: step numbers out of order", file=sys.stderr)
                return 1
            if points[i] != round(start * NS_PER_S) + steps[i] * base_ns:
                print(f"{name}: sample of step {steps[i]} at {points[i]} ns, not on the base grid", file=sys.stderr)
                return 1
            if steps[i] > len(column):
                column.extend([column[-1]] * (steps[i] - len(column)))
            column.append(float(values[i]))
        if len(column) != n:
            print(f"{name}: samples up to step {len(column) - 1}, expected {n - 1}", file=sys.stderr)
            return 1
        data[name] = column
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["time"] + [c[0] for c in columns])
        for i in range(n):
            writer.writerow([repr(times[i])] + [repr(data[c[0]][i]) for c in columns])
    print(f"wall_seconds={wall:.6f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
