"""The container FMU of `ssmr-cosim export-fmu`, run by fmpy's command line (`python -m fmpy simulate`) in a
subprocess, against this master.

1. Probe systems (tests/fmu_sources: an integrator without feedthrough, a gain with it) measure the coupling of
   fmpy's container: a gain in a loop with an integrator is evaluated from the integrator's newest output
   (Gauss-Seidel: the container equals this master's Gauss-Seidel bit for bit and differs from its Jacobi), and
   two integrators in a loop see each other's outputs of t_k (Jacobi: equal to this master's Jacobi bit for
   bit, different from its Gauss-Seidel, which hands the first integrator's post-step output to the second).
2. Each level of paper-regulation-1, exported by the command line, run by `fmpy simulate`: at the kinematic and
   dynamic levels (the dynamic level at the container's single rate, 5 kHz for all) every output at every
   output point equals this master's Gauss-Seidel run of the same system at that single rate, bit for bit.
   At the motor level the drive and the plant (both without feedthrough) are coupled as in Jacobi, the
   controllers as in Gauss-Seidel; no scheme of this master is that mix, so the comparison with each is a
   strict expected failure, and docs/export.md, section 3, gives the measured differences.
3. The export's refusals: a --rate slower than the fastest, --jacobi.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from orchestration.export.container import ContainerRateError, container_step, export_container, single_rate
from orchestration.engine.master import run_system
from orchestration.runspec import RunOptions, resolve_run
from orchestration.engine.system import Connection, Instance, System

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "paper-regulation-1"
STOP_TIME = {"kinematic": 2.0, "dynamic": 0.5, "motor": 2.0}


def fmpy_simulate(fmu: Path, out: Path, *extra: str) -> pd.DataFrame:
    """`python -m fmpy simulate FMU --output-file OUT` in a subprocess (the venv's python: pythonfmu FMUs run in
    the Python of the process that loads them)."""
    proc = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(fmu), "--output-file", str(out), *extra],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"fmpy simulate failed ({proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return pd.read_csv(out)


def _assert_same(frame: pd.DataFrame, container: pd.DataFrame) -> None:
    """Same columns, same time grid, every value equal (bit for bit)."""
    assert list(container.columns) == list(frame.columns)
    np.testing.assert_array_equal(container.to_numpy(dtype=float), frame.to_numpy(dtype=float))


def _max_difference(frame: pd.DataFrame, container: pd.DataFrame) -> float:
    return float(np.abs(container.to_numpy(dtype=float) - frame.to_numpy(dtype=float)).max())


# --- 1. probes -------------------------------------------------------------------------------------------------

H = 0.1


def _probe(tfmu: dict[str, Path], kind: str) -> System:
    if kind == "gain-loop":   # x' = k x: the integrator without feedthrough, the gain with it
        instances = (Instance("plant", tfmu["integrator"], H, {"x0": 1.0}), Instance("ctrl", tfmu["gain"], H, {"k": -2.0}))
        connections = (Connection("plant.x", "ctrl.u"), Connection("ctrl.y", "plant.u"))
    else:                     # a' = b, b' = a: two integrators without feedthrough
        # x0 = 1 is also the integrator's value before fmi2ExitInitializationMode, which is what the container
        # copies at initialization (this test FMU sets x = x0 only on leaving Initialization Mode)
        instances = (Instance("a", tfmu["integrator"], H, {"x0": 1.0}), Instance("b", tfmu["integrator"], H, {"x0": 1.0}))
        connections = (Connection("b.x", "a.u"), Connection("a.x", "b.u"))
    return System(instances=instances, connections=connections, stop_time=1.0, output_interval=H)


@pytest.mark.parametrize("kind, same, other", [("gain-loop", "gauss_seidel", "jacobi"),
                                               ("integrator-loop", "jacobi", "gauss_seidel")])
def test_probe_measures_the_container_coupling(tfmu: dict[str, Path], tmp_path: Path, kind: str, same: str,
                                               other: str) -> None:
    system = _probe(tfmu, kind)
    export = export_container(system, tmp_path / "probe.fmu")
    assert export.step == H and not export.promoted
    container = fmpy_simulate(export.path, tmp_path / "probe.csv")
    frames = {s: run_system(dataclasses.replace(system, scheme=s)).check().frame for s in (same, other, "container")}
    _assert_same(frames[same], container)
    _assert_same(frames["container"], container)   # the master's named scheme, on both probes
    assert _max_difference(frames[other], container) > 1e-3
    x = container["plant.x" if kind == "gain-loop" else "a.x"].to_numpy()
    if kind == "gain-loop":   # Gauss-Seidel: x_(k+1) = x_k + h k x_k
        np.testing.assert_allclose(x, (1 - 2 * H) ** np.arange(len(x)), rtol=1e-14)
    else:                     # Jacobi: (a, b)_(k+1) = (a_k + h b_k, b_k + h a_k)
        a, b, expected = 1.0, 1.0, []
        for _ in range(len(x)):
            expected.append(a)
            a, b = a + H * b, b + H * a
        np.testing.assert_allclose(x, expected, rtol=1e-14)


# --- 2. the levels ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def level_runs(ssmr_fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    """Per level: the container (exported by the command line), fmpy simulate's CSV, this master's frames."""
    out = tmp_path_factory.mktemp("container")
    runs = {}
    for level, stop in STOP_TIME.items():
        fmu = out / f"{level}.fmu"
        proc = subprocess.run([sys.executable, "-m", "orchestration.cli", "--fmu-dir", str(ssmr_fmu_dir),
                               "export-fmu", SCENARIO, str(fmu), "--level", level, "--stop-time", repr(stop)],
                              capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert proc.returncode == 0, proc.stderr
        resolved = resolve_run(SCENARIO, RunOptions(level=level, stop_time=stop, fmu_dir=ssmr_fmu_dir))
        step = container_step(resolved.system)
        system = single_rate(resolved.system, step)
        runs[level] = {"stderr": proc.stderr, "step": step, "resolved": resolved, "fmu": fmu,
                       "container": fmpy_simulate(fmu, out / f"{level}.csv"),
                       "frames": {s: run_system(dataclasses.replace(system, scheme=s)).check().frame
                                  for s in ("gauss_seidel", "jacobi", "container")}}
    return runs


def test_export_says_which_rate_it_uses(level_runs: dict) -> None:
    assert "one rate, 1000 Hz" in level_runs["kinematic"]["stderr"]
    assert "faster than" not in level_runs["kinematic"]["stderr"]
    dynamic = level_runs["dynamic"]["stderr"]
    assert "one rate, 5000 Hz" in dynamic and "reference (1000 Hz -> 5000 Hz)" in dynamic


@pytest.mark.parametrize("level", ["kinematic", "dynamic"])
def test_container_equals_gauss_seidel(level_runs: dict, level: str) -> None:
    run = level_runs[level]
    _assert_same(run["frames"]["gauss_seidel"], run["container"])
    assert _max_difference(run["frames"]["jacobi"], run["container"]) > 1e-4


def test_container_starts_where_the_master_starts(level_runs: dict) -> None:
    """t = 0 at the motor level: every output equals both schemes' (the scenario's Y0 = 1, not the FMU's 0)."""
    run = level_runs["motor"]
    assert run["container"].loc[0, "plant.Y"] == 1.0
    for frame in run["frames"].values():
        np.testing.assert_array_equal(run["container"].iloc[0].to_numpy(float), frame.iloc[0].to_numpy(float))


def test_container_applies_set_values(ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    """--set values (Real and Integer) are the container's parameter start values, set in the components."""
    options = RunOptions(level="kinematic", stop_time=0.05, fmu_dir=ssmr_fmu_dir,
                         sets=(("plant", "Y0", 0.5), ("reference", "kind", 2)))
    resolved = resolve_run(SCENARIO, options)
    export = export_container(resolved.system, tmp_path / "set.fmu", resolved.info)
    container = fmpy_simulate(export.path, tmp_path / "set.csv")
    assert container.loc[0, "plant.Y"] == 0.5
    frame = run_system(resolved.system).check().frame
    _assert_same(frame, container)
    assert frame["reference.v_r"].abs().max() > 0   # kind 2 (a curve) moves; kind 0 (set-point) would not


@pytest.mark.parametrize("level", ["kinematic", "dynamic", "motor"])
def test_container_equals_the_container_scheme(level_runs: dict, level: str) -> None:
    """`fmpy simulate` of the container equals this master's ``--scheme container``, bit for bit, every level."""
    run = level_runs[level]
    _assert_same(run["frames"]["container"], run["container"])


def test_container_at_motor_level_is_neither_gauss_seidel_nor_jacobi(level_runs: dict) -> None:
    """Semantics, not error: the container hands the drive torque to the plant one step later than Gauss-Seidel
    and evaluates the controllers from the newest plant outputs, unlike Jacobi (docs/export.md, section 3)."""
    run = level_runs["motor"]
    for scheme in ("gauss_seidel", "jacobi"):
        assert _max_difference(run["frames"][scheme], run["container"]) > 1e-2, scheme


def test_fmpy_start_values_override_the_parameters(level_runs: dict, tmp_path: Path) -> None:
    """`fmpy simulate --start-values` sets a container parameter in its component (after the exported value)."""
    container = fmpy_simulate(level_runs["kinematic"]["fmu"], tmp_path / "sv.csv", "--stop-time", "0.05",
                              "--start-values", "plant.Y0", "0.5", "reference.kind", "2")
    assert container.loc[0, "plant.Y"] == 0.5
    assert container["reference.v_r"].abs().max() > 0


# --- 3. refusals -----------------------------------------------------------------------------------------------


def test_a_slower_requested_rate_is_refused(ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    resolved = resolve_run(SCENARIO, RunOptions(level="dynamic", rates={"reference": 1000.0}, fmu_dir=ssmr_fmu_dir))
    with pytest.raises(ContainerRateError, match=r"--rate reference=1000.*FMPy issue 409.*5000 Hz"):
        export_container(resolved.system, tmp_path / "x.fmu", requested_rates={"reference": 1000.0})
    assert not (tmp_path / "x.fmu").exists()


def test_cli_refuses_jacobi(ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    from orchestration.cli import main
    assert main(["--fmu-dir", str(ssmr_fmu_dir), "export-fmu", SCENARIO, str(tmp_path / "x.fmu"), "--jacobi"]) == 2
    assert not (tmp_path / "x.fmu").exists()
