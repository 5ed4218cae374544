"""Shared pytest fixtures."""

from __future__ import annotations

import contextlib
import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):   # as orchestration/cli.py
    os.environ.setdefault(_var, "1")

# The rate check's cache (orchestration.usercache, kind "check") starts empty for each test run and is not the
# user's; the compiled model math is the user's (compiled once per source hash, reused): a link to it.
if "SSMR_COSIM_CACHE_DIR" not in os.environ:
    import tempfile as _tempfile
    from orchestration import usercache as _usercache
    _compiled = _usercache.home() / "compiled"
    _compiled.mkdir(parents=True, exist_ok=True)
    os.environ["SSMR_COSIM_CACHE_DIR"] = _SESSION_CACHE = _tempfile.mkdtemp(prefix="ssmr-cosim-test-cache-")
    os.symlink(_compiled, os.path.join(_SESSION_CACHE, "compiled"))
else:
    _SESSION_CACHE = None

from orchestration.compiled import use_model_math  # noqa: E402

# As the command line does first: before any test module imports modelmath. Only in the process that runs the
# tests: a sweep's worker that imports a test module (to unpickle a test's metric) imports this file too, and
# there the sweep chooses (its FmuPlugin makes the client's choice).
if os.environ.setdefault("SSMR_COSIM_TEST_PID", str(os.getpid())) == str(os.getpid()):
    use_model_math("auto")

# ---------------------------------------------------------------------------------------------------------------
# BEGIN master test FMUs (owner: orchestration master; tests/test_master.py, tests/test_system.py)
# Small pythonfmu FMUs with known answers, built once per session from tests/fmu_sources/tfmu_*.py.
# pythonfmu writes no `dependencies` and no units into modelDescription.xml; `patch_fmu` adds them.

import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path

import pytest

TFMU_SOURCES = Path(__file__).parent / "fmu_sources"


COMPONENTS = Path(__file__).resolve().parents[1] / "components"


def build_fmu_fresh(script: Path, dest: Path, project_files: tuple[Path, ...] = ()) -> Path:
    """pythonfmu's FmuBuilder.build_FMU, run in a fresh interpreter, its Linux library then put behind the
    project's loader as in every FMU the project ships (components/fmuloader.py: what keeps a host from
    aborting at exit, PythonFMU #228).

    Once this process has run a pythonfmu FMU, `import pythonfmu` resolves to the copy bundled in that FMU's
    resources/, which has no binaries: building in-process would write FMUs without binaries
    (see orchestration.fmus.build_fmus)."""
    import subprocess
    import sys

    code = ("import sys; from pythonfmu import FmuBuilder; sys.path.insert(0, sys.argv[1]); "
            "from fmuloader import install_loader; "
            "fmu = FmuBuilder.build_FMU(sys.argv[2], sys.argv[3], project_files=sys.argv[4:]); "
            "install_loader(fmu); print(fmu)")
    proc = subprocess.run([sys.executable, "-c", code, str(COMPONENTS), str(script), str(dest),
                           *map(str, project_files)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"building {script} failed:\n{proc.stderr[-3000:]}")
    return Path(proc.stdout.strip().splitlines()[-1])
TFMU_SCRIPTS = ("tfmu_integrator", "tfmu_gain", "tfmu_counter", "tfmu_failer")


def _read_fmu(src: Path):
    """(every file of the FMU `src` by name, its parsed modelDescription.xml)."""
    with zipfile.ZipFile(src) as zf:
        entries = {name: zf.read(name) for name in zf.namelist()}
    return entries, ET.fromstring(entries["modelDescription.xml"])


def _write_fmu(dest: Path, entries: dict, root) -> Path:
    """The FMU `dest` from `entries` with the model description `root`."""
    entries["modelDescription.xml"] = ET.tostring(root, encoding="utf-8", xml_declaration=True)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in entries.items():
            zf.writestr(name, data)
    return dest


def patch_fmu(
    src: Path,
    dest: Path,
    dependencies: Mapping[str, tuple[str, ...]] | None = None,
    units: Mapping[str, str] | None = None,
) -> Path:
    """Copy the FMU `src` to `dest`, declaring output dependencies and Real units in modelDescription.xml.

    Parameters
    ----------
    src, dest : pathlib.Path
        Built FMU and the patched copy to write.
    dependencies : mapping of str to tuple of str, optional
        Output name -> names of the inputs it depends on (an empty tuple: no direct feedthrough).
    units : mapping of str to str, optional
        Variable name -> unit; the units are also declared in ``<UnitDefinitions>``.
    """
    entries, root = _read_fmu(src)
    variables = root.find("ModelVariables").findall("ScalarVariable")
    index = {sv.get("name"): i + 1 for i, sv in enumerate(variables)}
    for name, unit in (units or {}).items():
        sv = variables[index[name] - 1]
        sv.find("Real").set("unit", unit)
    if units:
        definitions = ET.Element("UnitDefinitions")
        for unit in sorted(set(units.values())):
            ET.SubElement(definitions, "Unit", name=unit)
        position = list(root).index(root.find("CoSimulation")) + 1
        root.insert(position, definitions)
    for unknown in root.find("ModelStructure").find("Outputs") if dependencies else ():
        name = variables[int(unknown.get("index")) - 1].get("name")
        if name in dependencies:
            unknown.set("dependencies", " ".join(str(index[d]) for d in dependencies[name]))
    return _write_fmu(dest, entries, root)


@pytest.fixture(scope="session")
def tfmu(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Built test FMUs by short name: integrator, gain, counter, failer (dependencies declared)."""
    raw = tmp_path_factory.mktemp("tfmu_raw")
    out = tmp_path_factory.mktemp("tfmu")
    built = {}
    for script in TFMU_SCRIPTS:
        built[script.removeprefix("tfmu_")] = build_fmu_fresh(TFMU_SOURCES / f"{script}.py", raw)
    no_feedthrough = {"integrator": {"x": ()}, "counter": {o: () for o in ("count", "last_step", "last_time",
                                                                            "u_seen", "odd", "n_seen")},
                      "failer": {"y": ()}, "gain": {"y": ("u",)}}
    return {
        name: patch_fmu(path, out / path.name, dependencies=no_feedthrough[name])
        for name, path in built.items()
    }


@pytest.fixture(scope="session")
def tfmu_raw_gain(tfmu: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The gain FMU exactly as pythonfmu builds it (no `dependencies` attribute)."""
    return build_fmu_fresh(TFMU_SOURCES / "tfmu_gain.py", tmp_path_factory.mktemp("tfmu_plain"))


@pytest.fixture(scope="session")
def patch_fmu_xml() -> Callable[..., Path]:
    """The `patch_fmu` helper, for tests that need other dependencies or units."""
    return patch_fmu


def declare_types(src: Path, dest: Path, enumerations: tuple[str, ...], starts: Mapping[str, str]) -> Path:
    """Copy the FMU `src` to `dest`, declaring the Integer variables `enumerations` as the Enumeration
    ``Speed`` (items slow = 1, fast = 2) and adding Real start values `starts` (pythonfmu writes none for a
    local variable)."""
    entries, root = _read_fmu(src)
    types = ET.Element("TypeDefinitions")
    simple = ET.SubElement(types, "SimpleType", name="Speed")
    enum = ET.SubElement(simple, "Enumeration")
    ET.SubElement(enum, "Item", name="slow", value="1")
    ET.SubElement(enum, "Item", name="fast", value="2")
    root.insert(list(root).index(root.find("LogCategories")), types)
    for sv in root.find("ModelVariables").findall("ScalarVariable"):
        name = sv.get("name")
        if name in enumerations:
            integer = sv.find("Integer")
            integer.tag = "Enumeration"
            integer.set("declaredType", "Speed")
        if name in starts:
            sv.find("Real").set("start", starts[name])
    return _write_fmu(dest, entries, root)


@pytest.fixture(scope="session")
def tfmu_foreign(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Test FMUs for FMI semantics foreign FMUs rely on, by short name:

    - ``cross``: ``y1 = u1 + k u2`` (depends on u1, u2), ``y2 = x + u2`` (on u2 only), ``x' = u1``;
    - ``cross_loop``: the same FMU declaring ``y2`` dependent on u1 too (a real loop when cross-wired);
    - ``ender``: ends the simulation itself at ``end_time`` (Discard + fmi2Terminated);
    - ``types``: a parameter and an input of every type (Enumerations ``mode``, ``e_in``), a local state ``x``
      with a start value, and a DefaultExperiment (stop 0.3 s, step 0.1 s).
    """
    raw = tmp_path_factory.mktemp("tfmu21_raw")
    out = tmp_path_factory.mktemp("tfmu21")
    built = {name: build_fmu_fresh(TFMU_SOURCES / f"tfmu_{name}.py", raw) for name in ("cross", "ender", "types")}
    types = declare_types(built["types"], out / "TfmuTypesRaw.fmu", ("mode", "e_in"), {"x": "0.5"})
    return {
        "cross": patch_fmu(built["cross"], out / "TfmuCross.fmu", {"y1": ("u1", "u2"), "y2": ("u2",)}),
        "cross_loop": patch_fmu(built["cross"], out / "TfmuCrossLoop.fmu", {"y1": ("u1", "u2"), "y2": ("u1", "u2")}),
        "ender": patch_fmu(built["ender"], out / "TfmuEnder.fmu", {"y": ()}),
        "types": patch_fmu(types, out / "TfmuTypes.fmu", {"x_out": (), "label_len": (), "s_len": ("s_in",),
                                                           "mode_out": (), "e_out": ("e_in",), "b_out": ("b_in",)}),
    }


_STAIR_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="TfmuStair" guid="{5f1d2c3a-6b7e-4c1d-9a0b-7e3f2a1c4d50}"
    generationTool="tests/conftest.py" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="TfmuStair" canHandleVariableCommunicationStepSize="true"/>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.2"/>
  <ModelVariables>
    <ScalarVariable name="t" valueReference="0" causality="output" variability="continuous" initial="calculated"
        description="[s] the internal time"><Real/></ScalarVariable>
    <ScalarVariable name="counter" valueReference="1" causality="output" variability="discrete"
        initial="calculated" description="[1] 1, then one more at every whole second"><Integer/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="1" dependencies=""/><Unknown index="2" dependencies=""/></Outputs>
    <InitialUnknowns><Unknown index="1"/><Unknown index="2"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


_CRASHER_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="TfmuCrasher" guid="{0c6b1f64-3f0e-4d59-8d7e-2a4c9b1e7f21}"
    generationTool="tests/conftest.py" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="TfmuCrasher" canHandleVariableCommunicationStepSize="true"/>
  <ModelVariables>
    <ScalarVariable name="mode" valueReference="0" causality="parameter" variability="fixed" initial="exact"
        description="[1] 0 none, 1 segfault, 2 abort, 3 _exit(7), 4 endless loop, 5 segfault at initialization">
      <Integer start="0"/></ScalarVariable>
    <ScalarVariable name="crash_time" valueReference="1" causality="parameter" variability="fixed" initial="exact"
        description="[s] first step start time at which it happens"><Real start="1e300"/></ScalarVariable>
    <ScalarVariable name="touch" valueReference="2" causality="parameter" variability="fixed" initial="exact"
        description="[1] a file to create just before it happens (empty: none)"><String start=""/></ScalarVariable>
    <ScalarVariable name="u" valueReference="3" causality="input" variability="continuous"
        description="[1] any input"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="4" causality="output" variability="continuous" initial="calculated"
        description="[s] time at the end of the last step"><Real/></ScalarVariable>
    <ScalarVariable name="u_seen" valueReference="5" causality="output" variability="continuous"
        initial="calculated" description="[1] u at the last step"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="5" dependencies=""/><Unknown index="6" dependencies=""/></Outputs>
    <InitialUnknowns><Unknown index="5"/><Unknown index="6"/></InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def build_c_fmu(source: Path, model_identifier: str, description: str, folder: Path) -> Path:
    """An FMU of the C file `source` (compiled with gcc -shared against fmpy's FMI 2.0 headers) and the model
    description `description`, written to `folder`; skips the test where gcc is missing."""
    import fmpy

    library = compile_c(source, folder / f"{model_identifier}.so")
    fmu = folder / f"{model_identifier}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml", description)
        zf.write(library, f"binaries/{fmpy.platform}/{model_identifier}.so")
    return fmu


def wrap_fmu(fmu: Path, dest: Path, wrapper: Path) -> Path:
    """A copy of `fmu` at `dest` whose Linux library is the compiled tests/fmu_sources/tfmu_wrap.c `wrapper` (a
    native FMU that forwards every call to the original, renamed <id>_inner.so, and crashes or hangs as the
    environment's TFMU_WRAP_CRASH asks), its generationTool no longer pythonfmu's: the master supervises it."""
    import fmpy

    binaries = f"binaries/{fmpy.platform}/"
    with zipfile.ZipFile(fmu) as zin:
        model_id = ET.fromstring(zin.read("modelDescription.xml")).find("CoSimulation").get("modelIdentifier")
        renamed = {f"{binaries}{model_id}.so": f"{binaries}{model_id}_inner.so",      # the project's loader
                   f"{binaries}{model_id}_pythonfmu.so": f"{binaries}{model_id}_inner_pythonfmu.so"}
        with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
            for item in zin.infolist():
                data = zin.read(item)
                if item.filename == "modelDescription.xml":
                    root = ET.fromstring(data)
                    root.set("generationTool", f"tfmu_wrap around {root.get('generationTool')}")
                    data = ET.tostring(root, xml_declaration=True, encoding="UTF-8")
                zout.writestr(renamed.get(item.filename, item.filename), data)
            zout.write(wrapper, f"{binaries}{model_id}.so")
    return dest


def compile_c(source: Path, library: Path) -> Path:
    """`source` compiled with gcc into the shared library `library` (fmpy's FMI 2.0 headers); skips the test
    where gcc is missing."""
    import shutil
    import subprocess

    import fmpy

    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip(f"gcc is not available to compile {source.name}")
    proc = subprocess.run([gcc, "-std=c11", "-O2", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC",
                           f"-I{Path(fmpy.__file__).parent / 'c-code'}", str(source), "-o", str(library), "-lm",
                           "-ldl"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return library


@pytest.fixture(scope="session")
def ssmr_fmu_dir_wrapped(ssmr_fmu_dir, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The SSMR FMUs with Reference.fmu wrapped in the native tests/fmu_sources/tfmu_wrap.c (`wrap_fmu`): set
    TFMU_WRAP_CRASH in a run's environment to make it crash or hang."""
    import shutil

    folder = tmp_path_factory.mktemp("ssmr_fmus_wrapped")
    wrapper = compile_c(TFMU_SOURCES / "tfmu_wrap.c", folder / "tfmu_wrap.so")
    for fmu in ssmr_fmu_dir.glob("*.fmu"):
        if fmu.name == "Reference.fmu":
            wrap_fmu(fmu, folder / fmu.name, wrapper)
        else:
            shutil.copy2(fmu, folder / fmu.name)
    wrapper.unlink()
    return folder


@pytest.fixture(scope="session")
def tfmu_stair(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``TfmuStair.fmu``: tests/fmu_sources/tfmu_stair.c compiled with gcc (a counter that ends the simulation at
    t = 9 s, inside a communication step, reporting that time as fmi2LastSuccessfulTime)."""
    return build_c_fmu(TFMU_SOURCES / "tfmu_stair.c", "TfmuStair", _STAIR_DESCRIPTION,
                       tmp_path_factory.mktemp("tfmu_stair"))


@pytest.fixture(scope="session")
def tfmu_crasher(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``TfmuCrasher.fmu``: tests/fmu_sources/tfmu_crasher.c compiled with gcc (a native clock that segfaults,
    aborts, calls _exit or never returns inside doStep at its crash_time, as its parameter mode says)."""
    return build_c_fmu(TFMU_SOURCES / "tfmu_crasher.c", "TfmuCrasher", _CRASHER_DESCRIPTION,
                       tmp_path_factory.mktemp("tfmu_crasher"))


# END master test FMUs
# ---------------------------------------------------------------------------------------------------------------
# BEGIN SSMR FMUs (owner: components; built once per session from the current sources, never from fmus/)


@pytest.fixture(scope="session")
def ssmr_fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with all seven SSMR FMUs freshly built from components/."""
    from orchestration.fmus import build_fmus

    out = tmp_path_factory.mktemp("ssmr_fmus")
    build_fmus(out)
    return out


# END SSMR FMUs


# BEGIN scenario runs (owner: orchestration; one co-simulation per (scenario, level) per session)


@pytest.fixture(scope="session")
def scenario_run(ssmr_fmu_dir):
    """run(name, level) -> (Scenario, CosimResult), each run done once per session and shared."""
    from orchestration.engine.master import run_system
    from orchestration.scenarios import build_system, load_scenario

    cache = {}

    def run(name, level):
        if (name, level) not in cache:
            sc = load_scenario(name)
            system, _ = build_system(sc, level=level, fmu_dir=ssmr_fmu_dir)
            cache[(name, level)] = (sc, run_system(system))
        return cache[(name, level)]
    return run


# END scenario runs


def pytest_unconfigure(config):
    """The test run's own check cache is removed (the compiled model math it links to stays)."""
    if _SESSION_CACHE is not None and not hasattr(config, "workerinput"):   # not inside an xdist worker
        import shutil
        shutil.rmtree(_SESSION_CACHE, ignore_errors=True)


# ---------------------------------------------------------------------------------------------------------------
# BEGIN external Dask clusters (owner: sweep; tests/test_sweep_engine.py, tests/test_sweep_tls.py)

@contextlib.contextmanager
def dask_cluster(folder: Path, env: Mapping[str, str], options=(), scheduler_options=(), security=None):
    """A `dask scheduler` and two `dask worker` processes (one thread each) on 127.0.0.1, started with `env`
    and `options` (both), `scheduler_options` (the scheduler only); yields the scheduler's address once both
    workers have joined (`security`: the client's, for a TLS cluster), and ends them on exit."""
    import json
    import subprocess
    import sys
    import time
    sched_file = folder / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", *scheduler_options, "--host",
                               "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file),
                               *options], env=dict(env), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads",
                                           "1", "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1",
                                           "--local-directory", str(folder), *options], env=dict(env),
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client
        with Client(address, timeout=30, security=security) as client:
            client.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
# END external Dask clusters
