"""A wheel that works: built from this checkout, installed into a fresh venv, run from an empty folder.

The slow test builds the wheel (`pip wheel --no-deps`) from a copy of the checkout (so no build/ or
egg-info is left in the tree and no stale build/lib file can slip into the wheel), installs it into a
new venv without extras (dependencies from the package index or pip's cache), and from an empty folder runs
`ssmr-cosim run` (FMUs built into the user cache, CSV under the folder's results/; no rate check without the
[analysis] extra), runs again (the FMUs are reused: same files, no rebuild), `ssmr-cosim analyze` (refused in one
line naming the extra), then with the [analysis] extra `ssmr-cosim bench` and `ssmr-cosim build`. The fast tests check where
`default_fmu_dir` puts the FMUs.
"""
from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

from orchestration import fmus

ROOT = Path(__file__).resolve().parents[1]
MODELS = fmus.MODELS
# Files the installed copy reads at run time or builds the FMUs from (docs/install.md).
WHEEL_MUST_HOLD = (
    ["ssmr_components/build.py", "ssmr_components/fmukit/__init__.py", "ssmr_components/fmukit/slave.py",
     "ssmr_components/native.py", "ssmr_components/fmukit/native.py", "orchestration/compiled.py",
     "orchestration/components.py",
     "modelmath/__init__.py", "orchestration/cli.py", "orchestration/analysis/__init__.py",
     "orchestration/scenarios/paper_analysis.md", "ssmr_components/fmuloader.py",
     "ssmr_components/loader/fmi2_loader.c", "orchestration/sweep/engine.py",
     "orchestration/sweep/studies/paper-fig11.toml", "orchestration/sweep/studies/regulation-1-tuning.toml",
     "orchestration/bench/__init__.py", "orchestration/bench/bench_floor.py", "orchestration/bench/monolithic.py",
     "orchestration/engine/__init__.py", "orchestration/engine/master.py", "orchestration/export/__init__.py",
     "orchestration/export/ssp.py", "orchestration/export/container.py", "orchestration/files.py",
     "orchestration/sweep/runs.py", "orchestration/validation/__init__.py", "orchestration/validation/ratecheck.py",
     "orchestration/validation/outcome.py"]
    + [f"ssmr_components/{p.name}" for p in sorted((ROOT / "components").glob("ssmr_*.py"))]
    + [f"modelmath/{p.name}" for p in sorted((ROOT / "components" / "modelmath").glob("*.py"))]
    + [p.relative_to(ROOT).as_posix() for p in sorted((ROOT / "orchestration" / "scenarios").rglob("*.toml"))]
)
_NOT_COPIED_AT_ROOT = {".git", "build", "dist", "fmus", "results", ".pytest_cache", ".hypothesis"}


def _ignore(folder: str, names: list[str]) -> set[str]:
    skip = {n for n in names if n == "__pycache__" or n.endswith(".egg-info")}
    if Path(folder) == ROOT:
        skip |= _NOT_COPIED_AT_ROOT & set(names)
    return skip


def _checkout_stamp() -> str:
    """source_version of this checkout's components/build.py (not of whatever `orchestration` is imported)."""
    spec = importlib.util.spec_from_file_location("ssmr_checkout_build", ROOT / "components" / "build.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.source_version()


def _run(cmd, cwd: Path, env: dict, timeout: float = 600) -> subprocess.CompletedProcess:
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd} exited {proc.returncode}:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(wheel, venv, env): the wheel built from a copy of the checkout, installed into a fresh venv."""
    tmp = tmp_path_factory.mktemp("packaging")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV", "SSMR_COSIM_CACHE_DIR", fmus.FMU_DIR_ENV)}
    env["XDG_CACHE_HOME"] = str(tmp / "cache")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=_ignore)
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", tmp / "wheel", src], tmp, env)
    (wheel,) = (tmp / "wheel").glob("ssmr_cosim-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", venv], tmp, env)
    _run([venv / "bin" / "python", "-m", "pip", "install", "--quiet", wheel], tmp, env, timeout=1200)
    yield wheel, venv, env
    shutil.rmtree(venv, ignore_errors=True)  # about 0.6 GB; pytest keeps its last three temporary folders


@pytest.mark.slow
def test_installed_wheel_builds_and_runs_the_fmus_from_an_empty_folder(installed, tmp_path):
    wheel, venv, env = installed
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    assert not [n for n in WHEEL_MUST_HOLD if n not in names], "missing from the wheel"
    assert not [n for n in names if n.startswith(("tests/", "results/", "fmus/", "components/"))]
    assert not [n for n in names if n.endswith(".csv")                 # no validation study or record
                or (n.endswith(".toml") and ("holdout" in n or "rate-validation" in n))]

    python = venv / "bin" / "python"
    where = _run([python, "-c", "import orchestration, modelmath, ssmr_components.build as b, sys; "
                  "print(orchestration.__file__); print(modelmath.__file__); print(b.__file__); "
                  "print(sys.prefix)"], tmp_path, env).stdout.split()
    site = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     tmp_path, env).stdout.strip())
    assert all(Path(p).is_relative_to(site) for p in where[:3]), where
    assert Path(where[3]) == venv

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    cache = Path(env["XDG_CACHE_HOME"]) / "ssmr-cosim" / "fmus" / version
    empty = tmp_path / "empty"
    empty.mkdir()
    cli = venv / "bin" / "ssmr-cosim"
    run = [cli, "run", "paper-regulation-1", "--level", "kinematic", "--stop-time", "0.5", "--no-plot", "--quiet"]
    _run(run, empty, env)
    csv = empty / "results" / "paper-regulation-1-kinematic" / "paper-regulation-1-kinematic.csv"
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("time,") and float(lines[-1].split(",")[0]) == pytest.approx(0.5)
    built = {m: cache / f"{m}.fmu" for m in MODELS}
    assert all(p.is_file() for p in built.values()), sorted(p.name for p in cache.glob("*"))
    stamp = _checkout_stamp()  # an installed wheel stamps what this checkout stamps
    if shutil.which("cc"):     # the model math compiled by that build: in the same user cache, kind "compiled"
        compiled = Path(env["XDG_CACHE_HOME"]) / "ssmr-cosim" / "compiled"
        assert [d for d in compiled.iterdir() if (d / "complete.txt").is_file()], sorted(compiled.iterdir())
    assert {fmus.fmu_stamp(p) for p in built.values()} == {stamp}

    before = {m: p.stat().st_mtime_ns for m, p in built.items()}
    second = _run([cli, "-v", *run[1:]], empty, env)
    assert "building FMUs" not in second.stderr
    assert {m: p.stat().st_mtime_ns for m, p in built.items()} == before
    _run([*run, "--no-build"], empty, env)  # the staleness check passes: no build needed
    # the core install has no analysis stack: analyze says which extra it needs, in one line
    refused = subprocess.run([str(cli), "analyze", "paper-regulation-1"], cwd=empty, env=env, capture_output=True,
                             text=True, timeout=600)
    assert refused.returncode == 2 and refused.stderr.strip().splitlines() == [
        "error: ssmr-cosim analyze needs the [analysis] extra (control is not installed): "
        "pip install 'ssmr-cosim[analysis]'"]
    _run([python, "-m", "pip", "install", "--quiet", f"{wheel}[analysis]"], tmp_path, env, timeout=1200)
    # bench checks the FMUs again after a run in the same process (the run's FMUs put their own
    # modelmath on sys.path and in sys.modules; the stamp must not follow them)
    _run([cli, "bench", "--stop-time", "0.2", "--levels", "kinematic", "--steps", "50", "--no-libcosim",
          "--full-stop-time", "0.2"], empty, env)
    assert {m: p.stat().st_mtime_ns for m, p in built.items()} == before

    out = _run([cli, "build"], empty, env).stdout.splitlines()
    assert [Path(line) for line in out[:-1]] == [built[m] for m in MODELS] and out[-1].startswith("built 7 FMUs")
    assert all(p.stat().st_mtime_ns > before[m] for m, p in built.items())
    assert sorted(p.name for p in empty.iterdir()) == ["results"]  # nothing else written into the folder

    elsewhere = tmp_path / "env_fmus"
    out = _run([cli, "build"], empty, {**env, fmus.FMU_DIR_ENV: str(elsewhere)}).stdout.splitlines()
    assert [Path(line) for line in out[:-1]] == [elsewhere / f"{m}.fmu" for m in MODELS]


def test_default_fmu_dir_checkout_cache_and_environment(monkeypatch, tmp_path):
    """Checkout: <project>/fmus; installed: the XDG cache (~/.cache if unset or relative); the variable wins."""
    monkeypatch.delenv(fmus.FMU_DIR_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    version = fmus.build_module().project_version()
    monkeypatch.setattr(fmus, "SOURCE_CHECKOUT", True)
    assert fmus.default_fmu_dir() == fmus.PROJECT_ROOT / "fmus"
    monkeypatch.setattr(fmus, "SOURCE_CHECKOUT", False)
    assert fmus.default_fmu_dir() == tmp_path / "xdg" / "ssmr-cosim" / "fmus" / version
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")
    assert fmus.default_fmu_dir() == Path.home() / ".cache" / "ssmr-cosim" / "fmus" / version
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert fmus.default_fmu_dir() == Path.home() / ".cache" / "ssmr-cosim" / "fmus" / version
    monkeypatch.setenv(fmus.FMU_DIR_ENV, str(tmp_path / "mine"))
    assert fmus.default_fmu_dir() == tmp_path / "mine"
    monkeypatch.setattr(fmus, "SOURCE_CHECKOUT", True)
    assert fmus.default_fmu_dir() == tmp_path / "mine"


def test_unwritable_checkout_builds_into_the_cache(monkeypatch, tmp_path):
    """A checkout where fmus/ cannot be made (here: the project path runs through a file) uses the cache.

    (As root, os.access calls every folder writable; that is why a checkout is recognised first.)
    """
    monkeypatch.delenv(fmus.FMU_DIR_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    monkeypatch.setattr(fmus, "SOURCE_CHECKOUT", True)
    monkeypatch.setattr(fmus, "PROJECT_ROOT", blocker)
    assert fmus.default_fmu_dir().parent == tmp_path / "xdg" / "ssmr-cosim" / "fmus"
