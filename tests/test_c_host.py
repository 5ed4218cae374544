"""The FMUs in a plain C host (tests/c_host/host.c), outside any Python process, against the orchestrator.

The host is compiled with the system compiler and runs each of the seven FMUs for 1 s with a 1 ms step, with a
few parameters and (constant) inputs set before initialization; every output at every communication point must
equal the orchestrator's run of the same one-instance system exactly (same bits). The host runs with no
environment but PATH (on which /usr/bin/python3, another Python, may be found): the FMUs' Linux loader
(components/loader/fmi2_loader.c) loads the building interpreter's libpython and gives it its home itself. Its
override SSMR_COSIM_LIBPYTHON is tested with files that are no libpython (fmi2Instantiate returns NULL and logs
what it tried), and inside a Python process, where the loader must use the Python already there.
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

from orchestration.engine.master import run_system
from orchestration.engine.system import Instance, System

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


def host_environment(**extra: str) -> dict[str, str]:
    """The whole environment of the C host: PATH only (plus `extra`); no LD_PRELOAD, PYTHONHOME or PYTHONPATH.

    PYTHONPATH is not needed: the FMU code uses the standard library only (see
    `test_fmu_code_needs_only_the_standard_library`).
    """
    return {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), **extra}


@pytest.fixture(scope="module")
def host(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """tests/c_host/host.c compiled with gcc (the FMI 2.0 headers fmpy ships, if present)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not available to compile tests/c_host/host.c")
    if _libpython() is None:
        pytest.skip(f"this Python has no shared libpython ({sysconfig.get_config_var('LDLIBRARY')!r} in "
                    f"{sysconfig.get_config_var('LIBDIR')!r}), which the FMUs' loader needs in a C host")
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
    np.testing.assert_array_equal(hosted["time"].to_numpy(dtype=float), frame["time"].to_numpy(dtype=float))
    for var in outputs:  # %.17g round-trips a double: the same bits
        np.testing.assert_array_equal(hosted[f"{TYPE_CODE[var.type]}{var.valueReference}"].to_numpy(dtype=float),
                                      frame[f"{instance}.{var.name}"].to_numpy(dtype=float),
                                      err_msg=f"{model}.{var.name}")
    nonzero = [v.name for v in outputs if np.any(frame[f"{instance}.{v.name}"].to_numpy(dtype=float) != 0.0)]
    assert len(nonzero) >= len(outputs) // 2, f"{model}: only {nonzero} are non-zero, the case tests little"


def test_c_host_runs_the_compiled_model_math(host: Path, ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    """A compiled build's modelmath extensions load in a C host with no environment variables (PYTHONVERBOSE
    only makes the interpreter report each extension module it loads)."""
    with zipfile.ZipFile(ssmr_fmu_dir / "Reference.fmu") as zf:
        if not [n for n in zf.namelist() if n.startswith("resources/modelmath/") and n.endswith(".so")]:
            pytest.skip("the FMUs were built without a C compiler or mypy: pure-Python model math")
    folder = _unzip(ssmr_fmu_dir / "Reference.fmu", tmp_path / "Reference")  # fmukit imports every module
    md = fmpy.read_model_description(str(ssmr_fmu_dir / "Reference.fmu"))
    vr = next(v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real")
    proc = subprocess.run([str(host), str(folder), repr(STEP), repr(STOP), "-o", "r", str(vr)], capture_output=True,
                          text=True, env=host_environment(PYTHONVERBOSE="1"), cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for module in ("dynamics", "integrate", "blocks"):
        assert f"extension module 'modelmath.{module}' loaded from '{folder}/resources/modelmath/" in proc.stderr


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
    # modelmath_native_<key>__mypyc: mypyc's shared library of the compiled modelmath, in resources/ too
    foreign = {n for n in json.loads(proc.stdout) if not n.startswith("modelmath_native_")}
    assert foreign <= {module, "modelmath", "fmukit", "pythonfmu"}, proc.stdout


FMI2_CO_SIMULATION_FUNCTIONS = (  # FMI 2.0 standard, section 2.1 (common) and 4.2 (co-simulation)
    "fmi2GetTypesPlatform", "fmi2GetVersion", "fmi2SetDebugLogging", "fmi2Instantiate", "fmi2FreeInstance",
    "fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate",
    "fmi2Reset", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString", "fmi2SetReal",
    "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString", "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
    "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate",
    "fmi2GetDirectionalDerivative", "fmi2SetRealInputDerivatives", "fmi2GetRealOutputDerivatives", "fmi2DoStep",
    "fmi2CancelStep", "fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus", "fmi2GetBooleanStatus",
    "fmi2GetStringStatus",
)


def _run_host(host: Path, fmu_dir: Path, env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(host), str(fmu_dir), repr(STEP), "0.01", "-o", "r", "0"], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=120)


def test_loader_is_the_fmus_linux_binary(ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    """binaries/linux64/<id>.so is the loader (all FMI 2.0 co-simulation functions), pythonfmu's is beside it."""
    import ctypes

    folder = _unzip(ssmr_fmu_dir / "Drive.fmu", tmp_path) / "binaries" / "linux64"
    assert sorted(p.name for p in folder.iterdir()) == ["Drive.so", "Drive_pythonfmu.so"]
    loader = ctypes.CDLL(str(folder / "Drive.so"))  # loads no Python: that happens in fmi2Instantiate
    missing = [name for name in FMI2_CO_SIMULATION_FUNCTIONS if not hasattr(loader, name)]
    assert not missing, f"the loader does not export {missing}"
    loader.fmi2GetVersion.restype = loader.fmi2GetTypesPlatform.restype = ctypes.c_char_p
    assert (loader.fmi2GetVersion(), loader.fmi2GetTypesPlatform()) == (b"2.0", b"default")


@pytest.mark.parametrize("bad", ["missing", "not-libpython"])
def test_libpython_override_that_fails_gives_null_and_says_why(bad: str, host: Path, ssmr_fmu_dir: Path,
                                                               tmp_path: Path) -> None:
    """SSMR_COSIM_LIBPYTHON naming no libpython: fmi2Instantiate returns NULL, the message names the file."""
    fmu_dir = _unzip(ssmr_fmu_dir / "Drive.fmu", tmp_path / "Drive")
    path = (tmp_path / "no" / "libpython3.11.so" if bad == "missing"
            else fmu_dir / "binaries" / "linux64" / "Drive.so")  # loads, but has no Py_IsInitialized
    proc = _run_host(host, fmu_dir, host_environment(SSMR_COSIM_LIBPYTHON=str(path)), tmp_path)
    assert proc.returncode == 1, f"expected a clean failure, got {proc.returncode}:\n{proc.stderr}"
    assert proc.stdout == ""
    assert "fmi2Instantiate returned NULL" in proc.stderr
    assert f"{path}" in proc.stderr and "SSMR_COSIM_LIBPYTHON" in proc.stderr, proc.stderr
    assert ("cannot load libpython" if bad == "missing" else "is not a libpython") in proc.stderr, proc.stderr


def test_libpython_override_loads_another_python(host: Path, ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    """SSMR_COSIM_LIBPYTHON naming another CPython 3.11 (Debian's): the FMU runs on it, same numbers."""
    other = Path("/usr/lib/x86_64-linux-gnu/libpython3.11.so.1.0")
    if not other.is_file() or other.resolve() == _libpython().resolve():
        pytest.skip(f"no other CPython 3.11 at {other}")
    fmu_dir = _unzip(ssmr_fmu_dir / "Drive.fmu", tmp_path / "Drive")
    runs = [_run_host(host, fmu_dir, host_environment(**extra), tmp_path)
            for extra in ({}, {"SSMR_COSIM_LIBPYTHON": str(other)})]
    assert [r.returncode for r in runs] == [0, 0], [r.stderr for r in runs]
    assert runs[0].stdout == runs[1].stdout and len(runs[0].stdout.splitlines()) == 12


def test_python_host_keeps_its_own_python(ssmr_fmu_dir: Path, tmp_path: Path) -> None:
    """In a Python process (fmpy) the loader loads no libpython: a bogus override is not even looked at."""
    code = ("import fmpy, json, pathlib; r = fmpy.simulate_fmu(%r, stop_time=0.01, output_interval=0.001); "
            "maps = pathlib.Path('/proc/self/maps').read_text().splitlines(); "
            "print(json.dumps([len(r), sorted({l.split()[-1] for l in maps if 'libpython' in l})]))"
            % str(ssmr_fmu_dir / "Reference.fmu"))
    env = {**os.environ, "SSMR_COSIM_LIBPYTHON": str(tmp_path / "bogus.so")}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp_path,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    rows, libs = json.loads(proc.stdout)
    assert rows == 11
    assert len(libs) <= 1, f"more than one libpython loaded: {libs}"


def _fmuloader():
    """components/fmuloader.py, loaded from its file (components/ is not a package on sys.path)."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "components" / "fmuloader.py"
    spec = importlib.util.spec_from_file_location("ssmr_components_fmuloader", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_build_without_a_c_compiler_says_what_it_tried(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    fmuloader = _fmuloader()
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty folder: no cc, gcc or clang
    monkeypatch.setenv("CC", "my-cc -O1")
    with pytest.raises(RuntimeError, match=r"no C compiler found.*\$CC='my-cc -O1', cc on PATH, gcc on PATH, "
                                           r"clang on PATH"):
        fmuloader.find_compiler()


def test_recorded_paths_with_any_characters_compile(host: Path, tmp_path: Path) -> None:
    """Quotes, backslashes, '?' and non-ASCII in the recorded paths reach the loader's message unchanged."""
    fmuloader = _fmuloader()
    odd = str(tmp_path / 'a "b\\c??=é' / "libpython3.11.so")
    binary = fmuloader.compile_loader(fmuloader.RecordedPython(odd, "", str(tmp_path)))
    lib = tmp_path / "Odd.so"
    lib.write_bytes(binary)
    (tmp_path / "modelDescription.xml").write_text(
        '<fmiModelDescription guid="{x}"><CoSimulation modelIdentifier="Odd"/></fmiModelDescription>')
    (tmp_path / "binaries" / "linux64").mkdir(parents=True)
    lib.rename(tmp_path / "binaries" / "linux64" / "Odd.so")
    proc = _run_host(host, tmp_path, host_environment(), tmp_path)
    assert proc.returncode == 1 and f"cannot load libpython {odd} (recorded at build time" in proc.stderr, \
        proc.stderr


def test_twenty_host_processes_end_without_an_abort(ssmr_fmu_dir: Path) -> None:
    """tests/c_host/exit_soak.py, small: 14 fmpy processes (which unload the library), 5 C hosts and one C host
    under valgrind (where installed) each run Drive.fmu and end as hosts do, with no exit workaround: every one
    ends with code 0 and no heap message. The valgrind run is what fails with the loader before it released
    pythonfmu's interpreter state itself (an invalid write at exit; the plain processes ended with 0 then too)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("exit_soak", Path(__file__).parent / "c_host" / "exit_soak.py")
    soak = sys.modules[spec.name] = importlib.util.module_from_spec(spec)   # (its dataclass looks itself up there)
    spec.loader.exec_module(soak)
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not available to compile tests/c_host/host.c")
    n_valgrind = 1 if shutil.which("valgrind") else 0
    tallies = soak.soak(ssmr_fmu_dir / "Drive.fmu", 14, 5, n_valgrind, jobs=2, quiet=True)
    for kind, n in zip(soak.KINDS, (14, 5, n_valgrind)):
        assert tallies[kind].clean == n, tallies[kind].line(kind, n) + "\n" + "\n".join(tallies[kind].examples)
