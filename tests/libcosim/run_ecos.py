"""Run an SSP package in Ecos (pip ``ecospy``) and write every output of every component to a CSV file.

Usage::

    python tests/libcosim/run_ecos.py SYSTEM.ssp OUT.csv --step H [--stop-time T] [--parameter-set NAME]

The simulation is created from the package (``EcosSimulation(step_size, ssp_path=...)``: components, connections
and the components' parameter sets come from the SSD). Ecos steps every component with the one step given
here (it reads no ``osp:StepSizeHint``), and at initialization applies the parameter set named by
``--parameter-set`` (default: the export's `orchestration.export.ssp.PARAMETER_SET_NAME`, ``parameters``), which
Ecos assembles from the sets of that name of every component. Values are read with ``get_real`` /
``get_integer`` (full double precision) after initialization and after every step. Columns: ``time`` [s], then
``<component>.<output>`` in SSD order, the order of the orchestrator's result frames. Prints
``wall_seconds=<s>``.

ecospy's ``libecosc.so`` needs oneTBB's ``libtbb.so.12``, which pip's ``tbb`` package installs into
``<prefix>/lib`` of the environment (not a folder the dynamic linker searches). This script loads it from
there by full path (``RTLD_GLOBAL``) before importing ecospy, so no ``LD_LIBRARY_PATH`` is needed; with
neither on the path it exits with code 3 and says what it looked for.

Run it in its own process (pythonfmu FMUs run in this interpreter; an exception inside Ecos may abort it).
"""

from __future__ import annotations

import argparse
import csv
import ctypes
import os
import site
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_libcosim import read_layout  # noqa: E402  (the SSD reader of the libcosim runner, same folder)

DEFAULT_PARAMETER_SET = "parameters"
"""orchestration.export.ssp.PARAMETER_SET_NAME (not imported: this script needs only the package and ecospy)."""


def tbb_candidates() -> list[Path]:
    """Where pip's ``tbb`` puts ``libtbb.so.12``: ``<prefix>/lib`` of this environment, the base one, or the user
    base (``pip install --user``)."""
    seen, found = set(), []
    for prefix in (sys.prefix, sys.base_prefix, sys.exec_prefix, site.getuserbase()):
        path = Path(prefix) / "lib" / "libtbb.so.12"
        if path not in seen:
            seen.add(path)
            found.append(path)
    return found


def load_tbb() -> Path | None:
    """Load ``libtbb.so.12`` globally so that ``libecosc.so`` resolves against it; None if it is not found."""
    for path in tbb_candidates():
        if path.is_file():
            ctypes.CDLL(str(path), mode=os.RTLD_GLOBAL)
            return path
    try:  # already on the linker's path (LD_LIBRARY_PATH, a system package)
        ctypes.CDLL("libtbb.so.12", mode=os.RTLD_GLOBAL)
        return Path("libtbb.so.12")
    except OSError:
        return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ssp", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--step", type=float, required=True, help="the one step of every component [s]")
    parser.add_argument("--stop-time", type=float, help="default: the SSD's DefaultExperiment stopTime")
    parser.add_argument("--parameter-set", default=DEFAULT_PARAMETER_SET)
    args = parser.parse_args(argv)

    if load_tbb() is None:
        print("cannot load libtbb.so.12 (pip package tbb): looked in "
              + ", ".join(str(p) for p in tbb_candidates()) + " and on the linker's path", file=sys.stderr)
        return 3
    from ecospy import EcosSimulation

    components, start, stop, _ = read_layout(args.ssp)
    stop = args.stop_time if args.stop_time is not None else stop
    n_steps = round((stop - start) / args.step)
    t0 = time.perf_counter()
    sim = EcosSimulation(args.step, ssp_path=str(args.ssp))
    if not sim.init(start, args.parameter_set):
        print(f"Ecos could not initialize with parameter set {args.parameter_set!r}", file=sys.stderr)
        return 1
    columns = [(f"{name}.{var}", f"{name}::{var}", kind) for name, outputs in components for var, kind in outputs
               if kind in ("Real", "Integer")]
    getters = {"Real": sim.get_real, "Integer": sim.get_integer}
    rows = []
    for k in range(n_steps + 1):
        if k:
            sim.step(1)
        rows.append([start + k * args.step] + [float(getters[kind](ident)) for _, ident, kind in columns])
    wall = time.perf_counter() - t0
    sim.terminate()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["time"] + [c[0] for c in columns])
        for row in rows:
            writer.writerow([repr(v) for v in row])
    print(f"wall_seconds={wall:.6f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
