"""The compiled model math (components/native.py, fmukit.native, orchestration.compiled): the same numbers as
pure Python, from one source, never stale, and pure Python whenever compiling is not possible or not wanted."""
from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from orchestration.compiled import cache_folder
from orchestration.components import COMPONENTS_DIR, component_module
from orchestration.fmus import MODELS

ROOT = Path(__file__).resolve().parents[1]
SUFFIX = sysconfig.get_config_var("EXT_SUFFIX")
PURE = "SSMR_COSIM_PURE_PYTHON"


def _native():
    return component_module("native.py")


def _compiler_available() -> bool:
    folder, _ = _native().ensure_compiled(COMPONENTS_DIR / "modelmath", cache_folder())
    return folder is not None


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in (PURE, "PYTHONPATH")}
    env.update(extra)
    return env


def _build(dest: Path, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(COMPONENTS_DIR / "build.py"), str(dest)], capture_output=True,
                          text=True, env=_env(**env), check=True)


@pytest.fixture(scope="module")
def pure_fmu_dir(tmp_path_factory) -> Path:
    """The seven FMUs built with SSMR_COSIM_PURE_PYTHON=1 (the build of a machine without a compiler)."""
    out = tmp_path_factory.mktemp("pure_fmus")
    proc = _build(out, **{PURE: "1"})
    assert proc.stderr.count("pure-Python model math") == 1, proc.stderr  # says so once
    return out


def test_the_cache_key_follows_every_byte_of_the_sources(tmp_path):
    native = _native()
    src = tmp_path / "modelmath"
    src.mkdir()
    for f in (COMPONENTS_DIR / "modelmath").glob("*.py"):
        (src / f.name).write_bytes(f.read_bytes())
    key = native.cache_key(src)
    assert native.cache_key(COMPONENTS_DIR / "modelmath") == key
    friction = src / "friction.py"
    friction.write_text(friction.read_text() + "\n# edited\n")
    assert native.cache_key(src) != key
    # nothing compiled is ever written into the source folder (it would shadow an edited .py)
    assert not list((COMPONENTS_DIR / "modelmath").glob("*.so"))
    assert not list((COMPONENTS_DIR / "modelmath").glob(f"*{SUFFIX}"))


def test_the_build_compiles_the_modules_fmukit_imports_and_every_law_module():
    """components/native.py compiles, in fmukit's import order, every modelmath module but the records and the
    composition (the laws composed into one loop for the rate check and the bench; no FMU imports it)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("fmukit_native_probe", COMPONENTS_DIR / "fmukit" / "native.py")
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)   # the module alone: fmukit/__init__ would import modelmath
    assert _native().COMPILED_MODULES == tuple(m for m in probe.LAW_MODULES if m not in ("params", "interfaces"))
    on_disk = {f.stem for f in (COMPONENTS_DIR / "modelmath").glob("*.py")} - {"__init__", "composition"}
    assert set(probe.LAW_MODULES) == on_disk


def test_pure_python_on_request_or_without_a_compiler(monkeypatch, tmp_path):
    native = _native()
    monkeypatch.setenv(PURE, "1")
    assert native.ensure_compiled(COMPONENTS_DIR / "modelmath", tmp_path) == (None, f"{PURE}=1")
    assert native.lookup(COMPONENTS_DIR / "modelmath", cache_folder()) is None
    monkeypatch.delenv(PURE)
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert native.ensure_compiled(COMPONENTS_DIR / "modelmath", tmp_path)[1] == "no C compiler found"
    assert not list(tmp_path.iterdir())       # nothing left behind


@pytest.mark.fmu
def test_pure_build_ships_no_extension_and_the_compiled_build_ships_them_beside_the_py(pure_fmu_dir, ssmr_fmu_dir):
    for model in MODELS:
        with zipfile.ZipFile(pure_fmu_dir / f"{model}.fmu") as z:
            assert not [n for n in z.namelist() if n.endswith(".so") and n.startswith("resources/")]
    if not _compiler_available():
        pytest.skip("no C compiler or mypy here: the FMUs are pure Python")
    native = _native()
    for model in MODELS:
        with zipfile.ZipFile(ssmr_fmu_dir / f"{model}.fmu") as z:
            names = set(z.namelist())
        for m in native.COMPILED_MODULES:
            assert f"resources/modelmath/{m}{SUFFIX}" in names and f"resources/modelmath/{m}.py" in names
        assert [n for n in names if n.startswith("resources/modelmath_native_") and n.endswith(f"__mypyc{SUFFIX}")]


_SIMULATE = """
import sys, json, fmpy, numpy as np
fmu, model = sys.argv[1], sys.argv[2]
start = {"Plant": {"v_x0": 0.4, "omega0": 0.8, "friction_map": 1}, "KinematicPlant": {"theta0": 0.3},
         "Drive": {"i_L0": 0.5}, "Plant:free_body": {"model": 1, "v_x0": 0.4, "omega0": 0.8}}.get(model, {})
md = fmpy.read_model_description(fmu)
names = [v.name for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
inputs = np.array([(0.0, *[0.1] * len(names)), (1.0, *[0.1] * len(names))],
                  dtype=[("time", float)] + [(n, float) for n in names]) if names else None
res = fmpy.simulate_fmu(fmu, stop_time=0.5, output_interval=0.01, start_values=start, input=inputs)
mods = sys.modules
print(json.dumps({"mode": mods["fmukit.native"].MODE, "blocks": mods["modelmath.blocks"].__file__,
                  "rows": [[float(v).hex() for v in row] for row in res.tolist()]}))
"""


def _simulate(fmu: Path, model: str, **env) -> dict:
    import json
    proc = subprocess.run([sys.executable, "-c", _SIMULATE, str(fmu), model], capture_output=True, text=True,
                          env=_env(**env), cwd=fmu.parent, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.splitlines()[-1])


@pytest.mark.fmu
@pytest.mark.parametrize("model", MODELS + ("Plant:free_body",))
def test_compiled_fmu_gives_the_pure_python_numbers_bit_for_bit(model, pure_fmu_dir, ssmr_fmu_dir):
    """fmpy.simulate_fmu in a fresh interpreter (no modelmath imported before the FMU: the FMU's own
    bundled modules run), every output at every 10 ms, compared as the bits of each double. "Plant:free_body":
    the Plant FMU with model = 1 (the 3-DOF body and its 3x3 Jacobian block)."""
    fmu = f"{model.split(':')[0]}.fmu"
    pure = _simulate(pure_fmu_dir / fmu, model)
    assert pure["mode"] == "python" and pure["blocks"].endswith(".py")
    if not _compiler_available():
        pytest.skip("no C compiler or mypy here: the FMUs are pure Python")
    compiled = _simulate(ssmr_fmu_dir / fmu, model)
    assert compiled["mode"] == "compiled" and compiled["blocks"].endswith(SUFFIX)
    assert len(compiled["rows"]) == 51 and compiled["rows"] == pure["rows"]


@pytest.mark.fmu
def test_an_extension_that_does_not_load_falls_back_to_the_py(ssmr_fmu_dir, tmp_path):
    """A damaged compiled module: the FMU still runs (its .py), and fmukit logs which module fell back."""
    if not _compiler_available():
        pytest.skip("no C compiler or mypy here: the FMUs are pure Python")
    broken = tmp_path / "Reference.fmu"
    with zipfile.ZipFile(ssmr_fmu_dir / "Reference.fmu") as zin, zipfile.ZipFile(broken, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == f"resources/modelmath/friction{SUFFIX}":
                data = b"not an ELF file"
            zout.writestr(item, data)
    code = ("import logging, sys; logging.basicConfig(level=logging.INFO); import fmpy; "
            "fmpy.simulate_fmu(sys.argv[1], stop_time=0.1); print(sys.modules['fmukit.native'].MODE)")
    proc = subprocess.run([sys.executable, "-c", code, str(broken)], capture_output=True, text=True, env=_env(),
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split()[-1] == "mixed"
    assert "modelmath.friction: the compiled module does not load" in proc.stderr


_RUN = ["run", "paper-tracking-2", "--stop-time", "2", "--no-plot", "--quiet", "--no-build"]


@pytest.mark.fmu
@pytest.mark.parametrize("level", ["kinematic", "dynamic", "motor"])
def test_compiled_cosimulation_equals_pure_python_bit_for_bit(level, pure_fmu_dir, ssmr_fmu_dir, tmp_path):
    """The master's run in a fresh process: compiled modelmath in-process and in the FMUs, against
    SSMR_COSIM_PURE_PYTHON=1 with the pure-Python FMUs: the CSVs are byte for byte the same."""
    if not _compiler_available():
        pytest.skip("no C compiler or mypy here: the FMUs are pure Python")
    cli = ["ssmr-cosim"]   # from PATH, as the other CLI subprocess tests
    probe = "from orchestration.compiled import use_model_math; print(use_model_math())"
    out = {}
    for name, fmu_dir, env in (("compiled", ssmr_fmu_dir, {}), ("pure", pure_fmu_dir, {PURE: "1"})):
        mode = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=_env(**env),
                              check=True).stdout.strip()
        assert mode == ("python" if name == "pure" else "compiled")
        csv = tmp_path / f"{name}.csv"
        subprocess.run([*cli, "--fmu-dir", str(fmu_dir), *_RUN, "--level", level, "--out", str(csv)],
                       capture_output=True, text=True, env=_env(**env), check=True, cwd=tmp_path, timeout=600)
        out[name] = csv.read_bytes()
    assert out["compiled"] == out["pure"]


def _probe(code: str, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env=_env(**env))


def test_importing_chooses_nothing_the_one_call_does(ssmr_fmu_dir):
    """Compiled or pure model math is chosen by `use_model_math` alone: importing the analysis (which once
    switched the process) or asking the mode leaves the sources; the call gives the compiled modules when a
    build left them (`ssmr_fmu_dir`: built, so they are in the cache), once, and refuses to come after an
    import of modelmath or to change its choice. The command line makes the call first thing."""
    built = "compiled" if _compiler_available() else "python"
    out = _probe("from orchestration.compiled import mode; first = mode(); import orchestration.analysis; "
                 "import modelmath.blocks; print(first, mode(), modelmath.blocks.__file__.endswith('.py'))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["python", "python", "True"]
    out = _probe("from orchestration.compiled import use_model_math, mode; a = use_model_math(); "
                 "import orchestration.analysis, modelmath.blocks; print(a, mode(), use_model_math('auto'), "
                 "modelmath.blocks.__file__.endswith('.py'))")
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [built, built, built, str(built == "python")]
    other = "python" if built == "compiled" else "compiled"
    out = _probe(f"from orchestration.compiled import use_model_math; use_model_math(); use_model_math({other!r})")
    assert out.returncode != 0 and "already runs" in out.stderr
    out = _probe("import modelmath; from orchestration.compiled import use_model_math; use_model_math()")
    assert out.returncode != 0 and "call it at program start" in out.stderr
    out = _probe("from orchestration.cli import main; from orchestration.compiled import mode; import io, "
                 "contextlib; contextlib.redirect_stdout(io.StringIO()).__enter__(); code = main(['cache']); "
                 "import sys; print(code, mode(), file=sys.stderr)")
    assert out.returncode == 0 and out.stderr.split()[-2:] == ["0", built], out.stderr
    out = _probe("from orchestration.compiled import use_model_math; print(use_model_math())", **{PURE: "1"})
    assert out.stdout.split() == ["python"]


def test_compiled_asked_without_a_build_is_an_error_and_auto_is_python(tmp_path):
    """An empty user cache (SSMR_COSIM_CACHE_DIR elsewhere): "compiled" names why it cannot be had; "auto"
    runs the sources."""
    env = {"SSMR_COSIM_CACHE_DIR": str(tmp_path)}
    out = _probe("from orchestration.compiled import use_model_math; use_model_math('compiled')", **env)
    assert out.returncode != 0 and "no build of the current sources in the cache" in out.stderr
    assert str(tmp_path / "compiled") in out.stderr
    out = _probe("from orchestration.compiled import use_model_math; print(use_model_math())", **env)
    assert out.returncode == 0 and out.stdout.split() == ["python"]


def test_the_compiled_cache_is_the_user_cache_bounded_after_a_build_and_touched_on_use(tmp_path, monkeypatch):
    """The compiled model math lives in the user cache's kind "compiled" (the build puts it there:
    `fmus.build_fmus` passes `compiled.cache_folder()`); `after_build` bounds the cache, removing the least
    recently used entries first and the current sources' folder last; a process that loads a folder marks it
    used, so the next eviction keeps it longer."""
    import shutil
    import time
    from orchestration import compiled, usercache
    real = _native().lookup(COMPONENTS_DIR / "modelmath", cache_folder())
    monkeypatch.setenv("SSMR_COSIM_CACHE_DIR", str(tmp_path))
    assert compiled.cache_folder() == usercache.folder("compiled") == tmp_path / "compiled"
    key = _native().cache_key(COMPONENTS_DIR / "modelmath")
    current = tmp_path / "compiled" / key
    current.mkdir(parents=True)
    (current / "complete.txt").write_text(key)          # a finished build of these sources (as native writes it)
    (current / "blob").write_bytes(b"x" * 1000)
    old = []
    for n in range(3):
        entry = tmp_path / "compiled" / f"old{n}"
        entry.mkdir()
        (entry / "blob").write_bytes(b"x" * 1000)
        old.append(entry)
    for age, entry in zip((400, 300, 200, 500), old + [current]):   # the current one the oldest
        t = time.time() - age
        os.utime(entry, (t, t))
    monkeypatch.setenv("SSMR_COSIM_CACHE_MAX", "2500")
    removed = compiled.after_build()
    assert removed == [old[0], old[1]] and current.exists() and old[2].exists()
    assert current.stat().st_mtime > time.time() - 60     # marked used
    if real is None or _native().pure_python_requested():
        return
    shutil.rmtree(current)
    shutil.copytree(real, current)                        # a real build, not used for a while
    t = time.time() - 1000
    os.utime(current, (t, t))
    out = _probe("from orchestration.compiled import use_model_math; print(use_model_math())",
                 SSMR_COSIM_CACHE_DIR=str(tmp_path))
    assert out.stdout.split() == ["compiled"], out.stderr
    assert current.stat().st_mtime > time.time() - 60
