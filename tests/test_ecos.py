"""Ecos (pip ``ecospy``) as a second SSP importer: the exported package run in Ecos, against this master's Jacobi.

Ecos 0.7 (src/ecos/simulation.cpp, algorithm/fixed_step_algorithm.cpp) steps every component with one step from
``t_k`` with the inputs transferred after the previous step (classic Jacobi); it reads no ``osp:StepSizeHint``,
so each level is run at one rate (the dynamic level at 5 kHz for every component) and compared with this
master's ``--jacobi`` run of the same single-rate system. It applies one named parameter set at
initialization, assembled from the components' ``ssv:ParameterSet`` of that name; the export gives every
component's set the name `orchestration.export.ssp.PARAMETER_SET_NAME`, so Ecos applies every parameter.

What is compared: every output of the components without direct feedthrough (reference, plants, drive) at every
step, to 1e-9 (measured: 1.1e-14 kinematic, 9.1e-11 motor, from Ecos's accumulated time ``t += h``). The
dynamic level at 5 kHz amplifies round-off (this master against itself with X0 moved by 1e-15 m: 0.08 rad/s),
so there Ecos is held to that measured sensitivity, and to 1e-9 for the first 70 ms. The
controllers' outputs Ecos *reports* are read after it has set their next inputs (``transferData``, then
``apply_sets``/``apply_gets``), so they are the controllers evaluated from their newest inputs, not the values
passed on in the step; the plant, which integrates the values passed on, agrees to the figures above, which
shows that those are Jacobi's. Ecos runs in a subprocess (tests/libcosim/run_ecos.py), which finds the ``tbb``
library itself (no LD_LIBRARY_PATH). Skipped, with the reason, only when ecospy or tbb is not installed.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pandas as pd
import pytest

from orchestration.export.container import container_step, feedthrough_instances, single_rate
from orchestration.engine.master import run_system
from orchestration.runspec import RunOptions, resolve_run
from orchestration.export.ssp import export_ssp

if importlib.util.find_spec("ecospy") is None:
    pytest.skip("ecospy is not installed (pip install ecospy tbb: the project's test extra)", allow_module_level=True)
pytestmark = pytest.mark.fmu

RUNNER = Path(__file__).parent / "libcosim" / "run_ecos.py"
SCENARIO = "paper-regulation-1"
STOP_TIME = {"kinematic": 2.0, "dynamic": 0.5, "motor": 2.0}
TOL = 1e-9


def run_ecos(ssp: Path, out: Path, step: float, *extra: str) -> pd.DataFrame:
    """tests/libcosim/run_ecos.py in a subprocess; skip if tbb is missing (exit code 3)."""
    proc = subprocess.run([sys.executable, str(RUNNER), str(ssp), str(out), "--step", repr(step), *extra],
                          capture_output=True, text=True, timeout=300)
    if proc.returncode == 3:
        pytest.skip(f"Ecos needs the tbb package: {proc.stderr.strip()}")
    assert proc.returncode == 0, f"Ecos run failed ({proc.returncode}):\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return pd.read_csv(out)


def _resolved(level: str, fmu_dir: Path, stop: float):
    resolved = resolve_run(SCENARIO, RunOptions(level=level, stop_time=stop, fmu_dir=fmu_dir))
    step = container_step(resolved.system)
    return resolved, single_rate(dataclasses.replace(resolved.system, output_interval=step), step), step


def _without_feedthrough(system) -> list[str]:
    models = {i.name: fmpy.read_model_description(str(i.fmu), validate=False) for i in system.instances}
    direct = feedthrough_instances(models)
    return [i.name for i in system.instances if i.name not in direct]


@pytest.fixture(scope="module")
def ecos_runs(ssmr_fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    out = tmp_path_factory.mktemp("ecos")
    runs = {}
    for level, stop in STOP_TIME.items():
        resolved, system, step = _resolved(level, ssmr_fmu_dir, stop)
        ssp = export_ssp(system, out / f"{level}.ssp", resolved.info)
        runs[level] = {"system": system, "ecos": run_ecos(ssp, out / f"{level}.csv", step),
                       "jacobi": run_system(dataclasses.replace(system, scheme="jacobi")).check().frame}
    return runs


@pytest.mark.parametrize("level", list(STOP_TIME))
def test_ecos_applies_every_parameter(ecos_runs: dict, level: str) -> None:
    """t = 0: every output equals the master's, the scenario's Y0 = 1 included (the FMU's default is 0)."""
    run = ecos_runs[level]
    ecos, frame = run["ecos"], run["jacobi"]
    assert list(ecos.columns) == list(frame.columns)
    assert ecos.loc[0, "plant.Y"] == 1.0
    np.testing.assert_allclose(ecos.iloc[0].to_numpy(float), frame.iloc[0].to_numpy(float), rtol=0, atol=1e-12)


@pytest.mark.parametrize("level", ["kinematic", "motor"])
def test_ecos_agrees_with_jacobi(ecos_runs: dict, level: str) -> None:
    run = ecos_runs[level]
    ecos, frame = run["ecos"], run["jacobi"]
    np.testing.assert_allclose(ecos["time"], frame["time"], rtol=0, atol=1e-12)
    columns = [c for c in frame.columns if c.split(".")[0] in _without_feedthrough(run["system"])]
    assert "plant.X" in columns and len(columns) >= 10
    np.testing.assert_allclose(ecos[columns].to_numpy(float), frame[columns].to_numpy(float), rtol=0, atol=TOL)


def test_ecos_at_dynamic_level_within_the_round_off_sensitivity(ecos_runs: dict, ssmr_fmu_dir: Path) -> None:
    """The dynamic level at 5 kHz with Jacobi amplifies round-off: this master itself, with X0 moved by 1e-15 m,
    departs by up to 0.08 rad/s in the wheel speeds and 1e-5 in the pose over 0.5 s. Ecos (time accumulated as
    ``t += h``) departs from this master by at most twice that, per signal (measured: 0.067 rad/s, pose 9.1e-6),
    and agrees to 1e-9 for the first 70 ms."""
    run = ecos_runs["dynamic"]
    ecos, frame = run["ecos"], run["jacobi"]
    columns = [c for c in frame.columns if c.split(".")[0] in _without_feedthrough(run["system"])]
    resolved = resolve_run(SCENARIO, RunOptions(level="dynamic", stop_time=STOP_TIME["dynamic"], fmu_dir=ssmr_fmu_dir,
                                                sets=(("plant", "X0", 1e-15),)))
    step = container_step(resolved.system)
    moved = single_rate(dataclasses.replace(resolved.system, output_interval=step, scheme="jacobi"), step)
    sensitivity = np.abs(run_system(moved).check().frame[columns].to_numpy(float) - frame[columns].to_numpy(float))
    difference = np.abs(ecos[columns].to_numpy(float) - frame[columns].to_numpy(float))
    assert sensitivity.max() > 1e-3   # the amplification is real
    np.testing.assert_array_less(difference.max(axis=0), 2 * sensitivity.max(axis=0) + TOL)
    early = frame["time"].to_numpy() <= 0.07
    np.testing.assert_allclose(ecos[columns].to_numpy(float)[early], frame[columns].to_numpy(float)[early],
                               rtol=0, atol=TOL)


def test_without_the_parameter_set_ecos_runs_fmu_defaults(ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    """The control: naming another set leaves the FMUs' defaults (Y0 = 0), so the test above sees the set."""
    resolved, system, step = _resolved("kinematic", ssmr_fmu_dir, 0.01)
    ssp = export_ssp(system, tmp_path / "k.ssp", resolved.info)
    ecos = run_ecos(ssp, tmp_path / "k.csv", step, "--parameter-set", "no-such-set")
    assert ecos.loc[0, "plant.Y"] == 0.0
