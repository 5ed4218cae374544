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

from orchestration.fmus import COMPONENTS_DIR, MODELS, component_module

ROOT = Path(__file__).resolve().parents[1]
SUFFIX = sysconfig.get_config_var("EXT_SUFFIX")
PURE = "SSMR_COSIM_PURE_PYTHON"


def _native():
    return component_module("native.py")


def _compiler_available() -> bool:
    folder, _ = _native().ensure_compiled(COMPONENTS_DIR / "modelmath")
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
    """components/native.py compiles, in fmukit's import order, every modelmath module but the records."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("fmukit_native_probe", COMPONENTS_DIR / "fmukit" / "native.py")
    probe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(probe)   # the module alone: fmukit/__init__ would import modelmath
    assert _native().COMPILED_MODULES == tuple(m for m in probe.LAW_MODULES if m not in ("params", "interfaces"))
    on_disk = {f.stem for f in (COMPONENTS_DIR / "modelmath").glob("*.py")} - {"__init__"}
    assert set(probe.LAW_MODULES) == on_disk


def test_pure_python_on_request_or_without_a_compiler(monkeypatch):
    native = _native()
    monkeypatch.setenv(PURE, "1")
    assert native.ensure_compiled(COMPONENTS_DIR / "modelmath") == (None, f"{PURE}=1")
    assert native.lookup(COMPONENTS_DIR / "modelmath") is None
    monkeypatch.delenv(PURE)
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert native.ensure_compiled(COMPONENTS_DIR / "modelmath")[1] == "no C compiler found"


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
    probe = "import orchestration.analysis; from orchestration.compiled import mode; print(mode())"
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


def test_asking_the_mode_first_does_not_fix_the_process_on_python(ssmr_fmu_dir, monkeypatch):
    """`compiled.mode()` asked before anything imported modelmath (the bench's first line) activates the compiled
    modules instead of importing the pure ones; it printed "pure Python" and left the bench's monolithic run so.
    (`ssmr_fmu_dir`: the FMUs built, so the compiled modules of these sources are in the cache.)"""
    probe = ("from orchestration.compiled import mode; first = mode(); import orchestration.analysis; "
             "print(first, mode())")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, env=_env())
    assert out.returncode == 0, out.stderr
    first, after = out.stdout.split()
    monkeypatch.delenv(PURE, raising=False)   # the probe runs without it (`_env`): so does the expectation
    assert first == after and first == ("compiled" if _compiler_available() else "python"), out.stdout
