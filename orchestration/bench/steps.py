"""Per-step cost of each FMU alone, next to the FMI call floor of a trivial pythonfmu FMU.

`fmu_step_costs` loads each instance of a level (its parameters, its inputs frozen at the values of a short
recorded run), then times ``n_steps`` communication steps of it alone: set its connected inputs, get its
outputs, doStep. Two call paths are timed, each for every FMU and for the floor (`floor_fmu`: one input, one
output, an empty doStep) in the same process, and the floor again with each FMU's numbers of inputs and outputs
(what fmpy's and pythonfmu's per-value costs alone make of that FMU's calls):

- ``fmpy``: fmpy's Python API (``FMU2Slave.setReal / getReal / doStep``), the way an fmpy user steps an FMU;
- ``ctypes``: the master's own calls (`orchestration.engine.calls.c_function` on ready-made ctypes arrays).
"""

from __future__ import annotations

import ctypes
import subprocess
import sys
import time
import zipfile
from pathlib import Path

__all__ = ["FLOOR", "floor_fmu", "fmu_step_costs"]

FLOOR = "floor"
"""The name the floor FMU's row carries in `fmu_step_costs`."""
_SCRIPT = Path(__file__).with_name("bench_floor.py")


def floor_fmu(fmu_dir: Path | None = None) -> Path:
    """``BenchFloor.fmu`` in `fmu_dir` (default: `orchestration.fmus.default_fmu_dir`), built when missing or
    when its bundled script differs from ``bench_floor.py`` (in a fresh interpreter, as every FMU build)."""
    from ..engine.errors import ConfigError
    from ..fmus import default_fmu_dir
    dest = Path(fmu_dir) if fmu_dir is not None else default_fmu_dir()
    fmu = dest / "BenchFloor.fmu"
    source = _SCRIPT.read_bytes()
    try:
        with zipfile.ZipFile(fmu) as zf:
            if zf.read(f"resources/{_SCRIPT.name}") == source:
                return fmu
    except (OSError, KeyError, zipfile.BadZipFile):
        pass
    dest.mkdir(parents=True, exist_ok=True)
    code = "import sys; from pythonfmu import FmuBuilder; FmuBuilder.build_FMU(sys.argv[1], sys.argv[2])"
    proc = subprocess.run([sys.executable, "-c", code, str(_SCRIPT), str(dest)], capture_output=True, text=True)
    if proc.returncode != 0 or not fmu.is_file():
        raise ConfigError(f"building the bench's floor FMU into {dest} failed: {proc.stderr.strip()[-500:]}")
    return fmu


def _load(fmu: Path, name: str, parameters):
    import fmpy
    from fmpy.fmi2 import FMU2Slave
    from ..engine.lifecycle import forget_stale_slave_module
    from ..engine.unzip import extracted
    md = fmpy.read_model_description(str(fmu))
    unzip = extracted(fmu)
    forget_stale_slave_module(unzip)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=name)
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    for key, value in parameters.items():
        (slave.setInteger if isinstance(value, int) and not isinstance(value, bool) else slave.setReal)(
            [vr[key]], [value])
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]
    return slave, vr, outputs[:1] if name == FLOOR else outputs


def _time_fmpy(slave, in_vrs, in_vals, out_vrs, h: float, n_steps: int) -> float:
    t0 = time.perf_counter()
    for k in range(n_steps):
        if in_vrs:
            slave.setReal(in_vrs, in_vals)
        slave.getReal(out_vrs)
        slave.doStep(k * h, h)
    return (time.perf_counter() - t0) / n_steps * 1e6


def _time_ctypes(slave, in_vrs, in_vals, out_vrs, h: float, n_steps: int) -> float:
    from ..engine.calls import c_function
    comp = ctypes.c_void_p(slave.component)
    set_real, get_real, do_step = (c_function(slave, n) for n in ("fmi2SetReal", "fmi2GetReal", "fmi2DoStep"))
    ivr, ival = (ctypes.c_uint * len(in_vrs))(*in_vrs), (ctypes.c_double * len(in_vrs))(*in_vals)
    ovr, oval = (ctypes.c_uint * len(out_vrs))(*out_vrs), (ctypes.c_double * len(out_vrs))()
    ni, no = ctypes.c_size_t(len(in_vrs)), ctypes.c_size_t(len(out_vrs))
    t_c, h_c, true_c = ctypes.c_double(0.0), ctypes.c_double(h), ctypes.c_int(1)
    t0 = time.perf_counter()
    for k in range(n_steps):
        if in_vrs:
            set_real(comp, ivr, ni, ival)
        get_real(comp, ovr, no, oval)
        t_c.value = k * h
        do_step(comp, t_c, h_c, true_c)
    return (time.perf_counter() - t0) / n_steps * 1e6


def fmu_step_costs(scenario: str = "paper-tracking-2", n_steps: int = 5000, fmu_dir: Path | None = None,
                   level: str = "motor", repeat: int = 1) -> dict[str, dict[str, float]]:
    """Microseconds per step of each FMU alone and of the floor FMU, by call path.

    Parameters
    ----------
    scenario, level : str
        The system whose instances are timed (at its default rates).
    n_steps : int
        Steps timed per FMU and call path.
    fmu_dir : pathlib.Path, optional
        Folder of the FMUs (the floor FMU is built there too).
    repeat : int
        Timings per FMU and path; the fastest is kept.

    Returns
    -------
    dict of str to dict
        ``{instance: {"fmpy": us, "ctypes": us, "fmpy_io_floor": us, "ctypes_io_floor": us}}``, with `FLOOR`
        first: the ``*_io_floor`` entries time the floor FMU with that instance's numbers of inputs and outputs.
    """
    from ..engine.master import run_system
    from ..runspec import RunOptions, resolve_run
    system = resolve_run(scenario, RunOptions(level=level, stop_time=1.0, fmu_dir=fmu_dir)).system
    row = run_system(system).check().frame.iloc[-1]
    cases = [(FLOOR, floor_fmu(fmu_dir if fmu_dir is not None else Path(system.instances[0].fmu).parent), {},
              ["u0"], [0.5])]
    for inst in system.instances:
        ins = [(c.target.split(".", 1)[1], float(row[c.source])) for c in system.connections
               if c.target.split(".", 1)[0] == inst.name]
        cases.append((inst.name, Path(inst.fmu), inst.parameters, [n for n, _ in ins], [v for _, v in ins]))
    costs: dict[str, dict[str, float]] = {}
    shapes: dict[str, tuple[int, int]] = {}
    for name, fmu, parameters, in_names, in_vals in cases:
        slave, vr, out_vrs = _load(fmu, name, parameters)
        in_vrs = [vr[n] for n in in_names]
        shapes[name] = (len(in_vrs), len(out_vrs))
        h = next((i.step for i in system.instances if i.name == name), system.instances[0].step)
        try:
            costs[name] = _best(slave, in_vrs, in_vals, out_vrs, h, n_steps, repeat)
        finally:
            _free(slave)
    floor, vr, _ = _load(cases[0][1], FLOOR, {})
    try:    # the floor FMU with each FMU's number of inputs and outputs
        for name, (n_in, n_out) in shapes.items():
            in_vrs, out_vrs = [vr[f"u{i}"] for i in range(n_in)], [vr[f"y{i}"] for i in range(n_out)]
            best = _best(floor, in_vrs, [0.5] * n_in, out_vrs, 1e-3, n_steps, repeat)
            costs[name].update({f"{path}_io_floor": us for path, us in best.items()})
    finally:
        _free(floor)
    return costs


def _best(slave, in_vrs, in_vals, out_vrs, h: float, n_steps: int, repeat: int) -> dict[str, float]:
    """``{"fmpy": us, "ctypes": us}``: the fastest of `repeat` timings of `n_steps` steps through each call path."""
    return {"fmpy": min(_time_fmpy(slave, in_vrs, in_vals, out_vrs, h, n_steps) for _ in range(repeat)),
            "ctypes": min(_time_ctypes(slave, in_vrs, in_vals, out_vrs, h, n_steps) for _ in range(repeat))}


def _free(slave) -> None:
    slave.terminate()
    slave.fmi2FreeInstance(slave.component)   # no dlclose of a pythonfmu library (PythonFMU #228)
