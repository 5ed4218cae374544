"""libcosim as a second master: the exported SSP run in libcosim, against the orchestrator and libcosim's algorithm.

libcosim (libcosimpy 0.0.6, libcosim 0.11.2) loads the package written by `orchestration.export.ssp.export_ssp` and
runs it in a subprocess (tests/libcosim/run_libcosim.py: an exception inside libcosim during initialization
aborts the process). Three checks:

1. The run is exactly libcosim's fixed-step algorithm applied to the system we exported: `_replay_libcosim`
   re-implements that algorithm (src/cosim/algorithm/fixed_step_algorithm.cpp, slave_simulator.cpp and the
   time-series observer of libcosim 0.11) with fmpy, and libcosim agrees with it to 1e-12 at every base step,
   on every output, at all three levels (measured: 0.0, bit for bit). This proves that libcosim read every
   component, parameter, connection and step size of the SSD as we meant them.
2. At the kinematic level libcosim agrees with the orchestrator, in both of its schemes, within the csv-compare
   tube of tol 0.002, from t = 2 h on. The first two rows carry a difference of initialization (docs/interop.md):
   libcosim gives each connected input, before fmi2ExitInitializationMode, the source output as read in
   Initialization Mode, where these FMUs still return their start values. At t = 0 the outputs of the FMUs
   without direct feedthrough (reference, plant) agree to 1e-12.
3. At the motor level the three coupling semantics (libcosim's classic Jacobi, the orchestrator's Jacobi and its
   Gauss-Seidel) give different trajectories: the 1 kHz current loop of the motor controller and the drive is
   sensitive to the one-tick delays in which they differ, and the orchestrator's own two schemes differ from
   each other as much as from libcosim. That comparison is an expected failure (strict), kept so that it is
   noticed when the semantics are aligned (docs/interop.md gives the numbers).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import fmpy
import numpy as np
import pandas as pd
import pytest
from fmpy.fmi2 import FMU2Slave

from orchestration.compare import compare_frames
from orchestration.engine.master import run_system
from orchestration.scenarios import build_system, load_scenario
from orchestration.export.ssp import export_ssp
from orchestration.engine.system import System, split_port

pytest.importorskip("libcosimpy")
pytestmark = pytest.mark.fmu

RUNNER = Path(__file__).parent / "libcosim" / "run_libcosim.py"
SCENARIO = "paper-regulation-1"
STOP_TIME = {"kinematic": 2.0, "dynamic": 0.5, "motor": 2.0}
TOL = 0.002
"""csv-compare's default tube size (relative to the signal range and to the time span)."""
NS = 1_000_000_000


def _replay_libcosim(system: System) -> pd.DataFrame:
    """Run `system` with libcosim 0.11's fixed-step algorithm, re-implemented on fmpy.

    Per simulator, libcosim keeps a cache of the outputs it last read and a set of pending input values. Setup:
    start values of non-inputs, fmi2SetupExperiment, fmi2EnterInitializationMode, read outputs. Then N times
    (N = number of simulators): every simulator sets its pending values and reads its outputs, then every
    connection copies the source's cache to the target's pending values. Then every simulator sets its pending
    values, calls fmi2ExitInitializationMode and reads, and the connections transfer. Step k (time in integer
    nanoseconds): every due simulator sets its pending values, steps from t_k by its step (to_double_duration:
    ``(t + d) / 1e9 - t / 1e9``) and reads; then the step counter advances and every connection between two
    simulators that are both at the end of a step transfers. The observer samples a simulator when its step
    ends, so a slow simulator's outputs are held until then.
    """
    base_ns = round(system.resolved_base_step * NS)
    start_ns = round(system.start_time * NS)
    n_steps = round((system.stop_time - system.start_time) * NS) // base_ns
    root = tempfile.mkdtemp(prefix="replay_")
    sims: list[dict[str, Any]] = []
    try:
        for i, inst in enumerate(system.instances):
            md = fmpy.read_model_description(str(inst.fmu))
            slave = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(inst.fmu), unzipdir=f"{root}/{i}"),
                              modelIdentifier=md.coSimulation.modelIdentifier, instanceName=inst.name)
            slave.instantiate(loggingOn=False)
            sims.append({"name": inst.name, "fmu": slave, "vars": {v.name: v for v in md.modelVariables},
                         "outputs": [v.name for v in md.modelVariables if v.causality == "output"],
                         "pending": dict(inst.parameters), "cache": {}, "seen": {},
                         "df": max(1, round(inst.step * NS) // base_ns)})

        def set_pending(sim: dict[str, Any], inputs: bool = True) -> None:
            for name, value in sim["pending"].items():
                var = sim["vars"][name]
                if not inputs and var.causality == "input":
                    continue
                setter = {"Real": sim["fmu"].setReal, "Boolean": sim["fmu"].setBoolean}.get(var.type,
                                                                                           sim["fmu"].setInteger)
                setter([var.valueReference], [value])
            if inputs:
                sim["pending"].clear()

        def read(sim: dict[str, Any]) -> None:
            names = sim["outputs"]
            values = sim["fmu"].getReal([sim["vars"][n].valueReference for n in names])
            sim["cache"] = dict(zip(names, values))

        by_name = {sim["name"]: sim for sim in sims}
        links = []
        for conn in system.connections:
            (si, sv), (ti, tv) = split_port(conn.source), split_port(conn.target)
            links.append((by_name[si], sv, by_name[ti], tv))
        counter = 0

        def transfer() -> None:
            for src, sv, dst, dv in links:
                if counter % math.lcm(src["df"], dst["df"]) == 0:
                    dst["pending"][dv] = src["cache"][sv]

        for sim in sims:
            set_pending(sim, inputs=False)  # start values of non-inputs; they stay pending
            sim["fmu"].setupExperiment(startTime=start_ns / NS)
            sim["fmu"].enterInitializationMode()
            read(sim)
        for _ in range(len(sims)):
            for sim in sims:
                set_pending(sim)
                read(sim)
            transfer()
        for sim in sims:
            set_pending(sim)
            sim["fmu"].exitInitializationMode()
            read(sim)
        transfer()
        rows = []

        def record(t_ns: int) -> None:
            row = [t_ns / NS]
            for sim in sims:
                if counter % sim["df"] == 0:
                    sim["seen"] = dict(sim["cache"])
                row.extend(sim["seen"][n] for n in sim["outputs"])
            rows.append(row)

        record(start_ns)
        for k in range(n_steps):
            t = start_ns + k * base_ns
            for sim in sims:
                if counter % sim["df"] == 0:
                    d = base_ns * sim["df"]
                    set_pending(sim)
                    sim["fmu"].doStep(currentCommunicationPoint=t / NS, communicationStepSize=(t + d) / NS - t / NS)
                    read(sim)
            counter += 1
            transfer()
            record(t + base_ns)
        columns = ["time"] + [f"{sim['name']}.{n}" for sim in sims for n in sim["outputs"]]
        return pd.DataFrame(rows, columns=columns)
    finally:
        for sim in sims:
            sim["fmu"].terminate()
            sim["fmu"].freeInstance()
        shutil.rmtree(root, ignore_errors=True)


def run_libcosim(ssp: Path, out: Path, stop_time: float | None = None, timeout: float = 300.0) -> float:
    """Run tests/libcosim/run_libcosim.py on `ssp` in a subprocess; return libcosim's wall time [s]."""
    command = [sys.executable, str(RUNNER), str(ssp), str(out)]
    if stop_time is not None:
        command += ["--stop-time", repr(stop_time)]
    proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, (
        f"libcosim run failed (exit code {proc.returncode}{', killed by a signal' if proc.returncode < 0 else ''}):\n"
        f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    )
    return float(next(line for line in proc.stdout.splitlines() if line.startswith("wall_seconds="))
                 .split("=")[1])


@pytest.fixture(scope="module")
def runs(ssmr_fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """Per level: the System, the orchestrator's frames (both schemes, every base step) and libcosim's CSV."""
    out = tmp_path_factory.mktemp("libcosim")
    scenario = load_scenario(SCENARIO)
    result: dict[str, dict[str, Any]] = {}
    for level, stop in STOP_TIME.items():
        system, info = build_system(scenario, level=level, stop_time=stop, fmu_dir=ssmr_fmu_dir)
        system = dataclasses.replace(system, output_interval=system.resolved_base_step)  # every base step
        frames = {scheme: run_system(dataclasses.replace(system, scheme=scheme)).check().frame
                  for scheme in ("gauss_seidel", "jacobi")}
        ssp = export_ssp(system, out / f"{SCENARIO}-{level}.ssp", info)
        csv = out / f"{SCENARIO}-{level}-libcosim.csv"
        run_libcosim(ssp, csv)
        result[level] = {"system": system, "frames": frames, "libcosim": pd.read_csv(csv), "csv": csv}
    return result


@pytest.mark.parametrize("level", list(STOP_TIME))
def test_libcosim_result_has_the_orchestrator_layout(runs: dict, level: str) -> None:
    run = runs[level]
    libcosim, frame = run["libcosim"], run["frames"]["gauss_seidel"]
    assert list(libcosim.columns) == list(frame.columns)
    np.testing.assert_allclose(libcosim["time"], frame["time"], rtol=0, atol=1e-12)


@pytest.mark.parametrize("level", list(STOP_TIME))
def test_libcosim_runs_the_ssp_with_its_documented_algorithm(runs: dict, level: str) -> None:
    run = runs[level]
    replay = _replay_libcosim(run["system"])
    libcosim = run["libcosim"]
    assert list(replay.columns) == list(libcosim.columns)
    np.testing.assert_allclose(libcosim.to_numpy(), replay.to_numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("scheme", ["jacobi", "gauss_seidel"])
def test_libcosim_agrees_with_the_orchestrator_at_kinematic_level(runs: dict, scheme: str) -> None:
    run = runs["kinematic"]
    frame, libcosim = run["frames"][scheme], run["libcosim"]
    # t = 0: the FMUs without direct feedthrough agree exactly; the controller's outputs are computed in
    # libcosim from the plant's Initialization Mode outputs (its start values), see docs/interop.md
    without_feedthrough = [c for c in frame.columns if c.startswith(("reference.", "plant."))]
    np.testing.assert_allclose(libcosim.loc[0, without_feedthrough].astype(float),
                               frame.loc[0, without_feedthrough].astype(float), rtol=0, atol=1e-12)
    report = compare_frames(frame, libcosim.iloc[2:].reset_index(drop=True), method="tube", tol=TOL)
    assert report.passed, report.to_text()


@pytest.mark.parametrize("scheme", [
    "jacobi",
    pytest.param("gauss_seidel", marks=pytest.mark.xfail(strict=True, reason=(
        "semantics, not error: Gauss-Seidel gives the controllers the newest plant outputs and the plant the "
        "drive torque of t_k + h; libcosim is Jacobi (one step of delay per connection), and the 1 kHz motor "
        "loop is sensitive to that step (docs/interop.md)"))),
])
def test_libcosim_agrees_with_the_orchestrator_at_motor_level(runs: dict, scheme: str) -> None:
    run = runs["motor"]
    frame, libcosim = run["frames"][scheme], run["libcosim"]
    report = compare_frames(frame, libcosim.iloc[2:].reset_index(drop=True), method="tube", tol=TOL)
    assert report.passed, report.to_text()


def test_cycle_of_instances_not_of_variables_equals_libcosim(tfmu_foreign, tmp_path: Path) -> None:
    """Two cross-wired feedthrough FMUs (``a.y1 -> b.u1``, ``b.y2 -> a.u2``; ``y2`` does not depend on ``u1``):
    a cycle of instances, none of variables. This master runs it under both couplings; libcosim's run of the
    same system equals this master's Jacobi."""
    from orchestration.engine.system import Connection, Instance

    fmu = tfmu_foreign["cross"]
    system = System(instances=(Instance("a", fmu, 0.1, {"u1": 1.0, "k": -1.0}), Instance("b", fmu, 0.1, {"x0": 0.25})),
                    connections=(Connection("a.y1", "b.u1"), Connection("b.y2", "a.u2")), stop_time=1.0)
    frames = {s: run_system(dataclasses.replace(system, scheme=s)).check().frame for s in ("gauss_seidel", "jacobi")}
    ssp = tmp_path / "cross.ssp"
    export_ssp(dataclasses.replace(system, scheme="jacobi"), ssp)
    run_libcosim(ssp, tmp_path / "cross-libcosim.csv")
    libcosim = pd.read_csv(tmp_path / "cross-libcosim.csv")
    jacobi = frames["jacobi"]
    assert len(libcosim) == len(jacobi) == 11
    for column in jacobi.columns:
        np.testing.assert_allclose(libcosim[column], jacobi[column], rtol=0, atol=1e-12, err_msg=column)
    assert np.abs(frames["gauss_seidel"]["b.y2"] - jacobi["b.y2"]).max() > 1e-3   # the couplings do differ
