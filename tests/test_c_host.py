"""The FMUs in a plain C host (tests/c_host/host.c), outside any Python process, against the orchestrator.

The host is compiled with the system compiler and runs each of the seven FMUs for 1 s with a 1 ms step, with a
few parameters and (constant) inputs set before initialization; every output at every communication point must
equal the orchestrator's run of the same one-instance system to 1e-12. The pythonfmu binaries are not linked to
libpython: the host gets it through LD_PRELOAD, PYTHONHOME (the embedded interpreter cannot find its standard
library from the host's path) and PYTHONPATH (the site-packages with numpy), and no other environment.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pandas as pd
import pytest

from orchestration.master import run_system
from orchestration.system import Instance, System

pytestmark = pytest.mark.fmu

HOST_SOURCE = Path(__file__).parent / "c_host" / "host.c"
STEP = 1e-3
STOP = 1.0
CASES = {  # model -> (instance, start values of parameters and inputs)
    "Plant": ("plant", {"model": 1, "friction_map": 1, "X0": 0.1, "Y0": -0.2, "theta0": 0.3,
                        "tau_L": 0.02, "tau_R": 0.035}),
    "KinematicPlant": ("plant", {"theta0": 0.1, "v": 0.2, "omega": 0.5}),
    "Drive": ("drive", {"R_a": 4.0, "u_L": 6.0, "u_R": -3.0, "omega_L": 1.0, "omega_R": 2.0}),
    "Reference": ("reference", {"kind": 2}),
    "KinematicController": ("kinematic", {"k1": 0.5, "alpha1": 0.3, "phi": -1.8325957145940461,
                                          "X": 0.1, "Y": 1.0, "theta": 0.2, "v_x": 0.05, "omega": 0.1}),
    "DynamicController": ("dynamic", {"eps2": 2.0, "X": 0.0, "Y": 1.0, "theta": 0.1, "v_x": 0.05, "omega": 0.2,
                                      "u_d1": 0.3, "u_d2": 0.1, "u_d1_dot": 0.01, "z_d1": 0.5, "z_d2": -0.2}),
    "MotorController": ("motor", {"k4": 10.0, "tau_d_L": 0.1, "tau_d_R": -0.05, "coupling_L": 0.01,
                                  "i_L": 0.2, "omega_L": 3.0}),
}
TYPE_CODE = {"Real": "r", "Integer": "i", "Enumeration": "i", "Boolean": "b"}


def _libpython() -> Path | None:
    libdir, name = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("LDLIBRARY")
    if not libdir or not name or not name.endswith(".so"):
        return None
    path = Path(libdir) / name
    return path if path.is_file() else None


def host_environment() -> dict[str, str]:
    """The environment a non-Python process needs to run these pythonfmu FMUs on Linux.

    PYTHONPATH is not needed by these FMUs (their code uses the standard library only, see
    `test_fmu_code_needs_only_the_standard_library`), but by FMUs whose code imports installed packages, when
    those are not in the base prefix's site-packages (a virtual environment).
    """
    import numpy

    libpython = _libpython()
    assert libpython is not None
    site = [str(Path(numpy.__file__).resolve().parents[1])]
    purelib = sysconfig.get_paths()["purelib"]
    if purelib not in site:
        site.append(purelib)
    return {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "LD_PRELOAD": str(libpython),
            "PYTHONHOME": sys.base_prefix, "PYTHONPATH": os.pathsep.join(site), "PYTHONNOUSERSITE": "1"}


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """tests/c_host/host.c compiled with gcc (the FMI 2.0 headers fmpy ships, if present)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not available to compile tests/c_host/host.c")
    if _libpython() is None:
        pytest.skip(f"this Python has no shared libpython ({sysconfig.get_config_var('LDLIBRARY')!r} in "
                    f"{sysconfig.get_config_var('LIBDIR')!r}), which the pythonfmu binaries need in a C host")
    out = tmp_path_factory.mktemp("c_host") / "host"
    headers = Path(fmpy.__file__).parent / "c-code"
    command = [gcc, "-std=c11", "-O2", "-Wall", "-Wextra", "-Werror"]
    if (headers / "fmi2FunctionTypes.h").is_file():
        command.append(f"-I{headers}")
    command += [str(HOST_SOURCE), "-o", str(out), "-ldl", "-lm"]
    proc = subprocess.run(command, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return out


def _unzip(fmu: Path, dest: Path) -> Path:
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(dest)
    return dest


@pytest.mark.parametrize("model", list(CASES))
def test_c_host_matches_the_orchestrator(model: str, host: Path, ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    instance, values = CASES[model]
    fmu = ssmr_fmu_dir / f"{model}.fmu"
    md = fmpy.read_model_description(str(fmu))
    variables = {v.name: v for v in md.modelVariables}
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    command = [str(host), str(_unzip(fmu, tmp_path / model)), repr(STEP), repr(STOP), "-n", instance]
    for name, value in values.items():
        var = variables[name]
        command += ["-s", TYPE_CODE[var.type], f"{var.valueReference}={value!r}"]
    for var in outputs:
        command += ["-o", TYPE_CODE[var.type], str(var.valueReference)]
    proc = subprocess.run(command, capture_output=True, text=True, env=host_environment(), cwd=tmp_path,
                          timeout=120)
    assert proc.returncode == 0, f"host failed ({proc.returncode}):\n{proc.stderr[-4000:]}"
    hosted = pd.read_csv(io.StringIO(proc.stdout))
    assert list(hosted.columns) == ["time"] + [f"{TYPE_CODE[v.type]}{v.valueReference}" for v in outputs]

    system = System(instances=(Instance(instance, fmu, STEP, values),), stop_time=STOP, output_interval=STEP)
    frame = run_system(system).check().frame
    assert len(hosted) == len(frame) == round(STOP / STEP) + 1
    np.testing.assert_allclose(hosted["time"], frame["time"], rtol=0, atol=1e-12)
    for var in outputs:
        np.testing.assert_allclose(hosted[f"{TYPE_CODE[var.type]}{var.valueReference}"].to_numpy(dtype=float),
                                   frame[f"{instance}.{var.name}"].to_numpy(dtype=float), rtol=1e-12, atol=1e-12,
                                   err_msg=f"{model}.{var.name}")
    nonzero = [v.name for v in outputs if np.any(frame[f"{instance}.{v.name}"].to_numpy(dtype=float) != 0.0)]
    assert len(nonzero) >= len(outputs) // 2, f"{model}: only {nonzero} are non-zero, the case tests little"


@pytest.mark.parametrize("model", list(CASES))
def test_fmu_code_needs_only_the_standard_library(model: str, ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    """The Python code in resources/ imports (and instantiates) with no site-packages and no user site."""
    resources = _unzip(ssmr_fmu_dir / f"{model}.fmu", tmp_path) / "resources"
    module = (resources / "slavemodule.txt").read_text().strip()
    code = (f"import json, sys; sys.path.insert(0, {str(resources)!r}); import {module} as m; "
            f"m.{model}(instance_name='t'); "
            "print(json.dumps(sorted({n.split('.')[0] for n in sys.modules} - set(sys.stdlib_module_names) "
            "- set(sys.builtin_module_names) - {'__main__'})))")
    proc = subprocess.run([sys.executable, "-S", "-I", "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert set(json.loads(proc.stdout)) <= {module, "modelmath", "fmukit", "pythonfmu"}, proc.stdout
