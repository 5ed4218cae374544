"""The model math compiled by mypyc from its one source, for the building Python, cached by source hash.

`modelmath`'s law modules (`COMPILED_MODULES`: the laws, the friction map, the integrators, the blocks)
are compiled by mypyc from the same ``.py`` files the pure-Python FMUs and the analysis run: no second
copy of a law exists anywhere. mypyc compiles the type annotations the modules already carry into C
(unboxed floats, direct calls between compiled functions); `params` and `interfaces` (dataclass records
and tables, not on a step's hot path) stay Python. The C compiler gets ``-ffp-contract=off`` and no
fast-math flag, so each floating-point operation is the one Python evaluates, in Python's order.

The result of one compilation is a folder ``<cache>/<key>/``: ``modelmath/<module><EXT>`` for each compiled
module and mypyc's shared library ``<group>__mypyc<EXT>``, where ``<key>`` hashes the bytes of every
``modelmath/*.py``, the interpreter's extension suffix, mypy's version and the compiler flags (`cache_key`).
An edited ``.py`` gives another key, so compiled modules never stand in for sources they were not built from;
nothing is ever written into the source folder. ``<cache>`` is the caller's: this build-time module, loaded
from its file, knows no location. The orchestration passes the user cache's kind ``compiled``
(`orchestration.compiled.cache_folder`, `orchestration.usercache`), to build.py as ``--compiled-cache``; it
also bounds that cache after each build and marks a folder used when a process loads it.

Without a C compiler or mypy, or with ``SSMR_COSIM_PURE_PYTHON=1``, `ensure_compiled` returns no folder
and the reason, and the FMUs ship pure Python.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

__all__ = ["COMPILED_MODULES", "PURE_PYTHON_ENV", "CFLAGS", "pure_python_requested", "cache_key", "group_name",
           "lookup", "ensure_compiled", "compiled_files"]

COMPILED_MODULES = ("records", "kinematics", "friction", "transform", "drive", "integrate", "reference", "motor_law",
                    "kinematic_law", "dynamics", "dynamic_law", "blocks")
"""The `modelmath` modules compiled, leaves first (each imports only modules before it, params excepted)."""
PURE_PYTHON_ENV = "SSMR_COSIM_PURE_PYTHON"
CFLAGS = "-ffp-contract=off -fno-fast-math"
"""Added to the compiler's flags: IEEE evaluation as Python does it (no FMA contraction, no fast-math)."""
_DONE = "complete.txt"


def pure_python_requested() -> bool:
    """Whether ``SSMR_COSIM_PURE_PYTHON=1`` asks for pure-Python model math (builds and processes alike)."""
    return os.environ.get(PURE_PYTHON_ENV) == "1"


def _mypy_version() -> str | None:
    try:
        from mypy.version import __version__
    except ImportError:
        return None
    return __version__


def cache_key(package: Path) -> str:
    """SHA-256 (20 hex) of every ``*.py`` of the `modelmath` folder `package` (names and bytes), the
    extension suffix of this Python, mypy's version and `CFLAGS`."""
    digest = hashlib.sha256()
    for f in sorted(Path(package).glob("*.py")):
        digest.update(f.name.encode())
        digest.update(f.read_bytes())
    digest.update(f"{sysconfig.get_config_var('EXT_SUFFIX')}|{_mypy_version()}|{CFLAGS}".encode())
    return digest.hexdigest()[:20]


def group_name(key: str) -> str:
    """Name of mypyc's shared library for one key (importable top-level: ``<name>__mypyc``)."""
    return f"modelmath_native_{key[:12]}"


def compiled_files(folder: Path) -> list[tuple[str, Path]]:
    """(path relative to the folder holding the `modelmath` package, file) of one compiled folder."""
    folder = Path(folder)
    return sorted((f.relative_to(folder).as_posix(), f) for f in folder.rglob(f"*{sysconfig.get_config_var('EXT_SUFFIX')}"))


def lookup(package: Path, cache: Path) -> Path | None:
    """The compiled folder of these exact sources for this Python in the folder `cache`, or None (not compiled
    yet, or ``SSMR_COSIM_PURE_PYTHON=1``). Never compiles."""
    if pure_python_requested() or _mypy_version() is None:
        return None
    folder = Path(cache) / cache_key(package)
    return folder if (folder / _DONE).is_file() else None


def _compiler() -> str | None:
    cc = (os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc").split()[0]
    return shutil.which(cc)


def ensure_compiled(package: Path, cache: Path) -> tuple[Path | None, str]:
    """The compiled folder of the `modelmath` folder `package` for this Python in the folder `cache`,
    compiling it there if needed.

    Returns (folder, "") or (None, why the model math stays pure Python). The compilation runs in a
    subprocess in a temporary folder (a copy of the package), is checked by importing every compiled
    module in another fresh interpreter, and lands in the cache by one rename, so concurrent builds
    and interrupted ones leave no half folder behind.
    """
    package = Path(package)
    if pure_python_requested():
        return None, f"{PURE_PYTHON_ENV}=1"
    if _mypy_version() is None:
        return None, "mypy (mypyc) is not installed"
    if _compiler() is None:
        return None, "no C compiler found"
    key = cache_key(package)
    final = Path(cache) / key
    if (final / _DONE).is_file():
        return final, ""
    final.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{key}.", dir=final.parent) as tmp:
        work = Path(tmp) / "src"
        shutil.copytree(package, work / "modelmath", ignore=shutil.ignore_patterns("__pycache__", "*.so"))
        files = [f"modelmath/{m}.py" for m in COMPILED_MODULES]
        setup = ("import sys\nfrom setuptools import setup\nfrom mypyc.build import mypycify\n"
                 f"setup(name={group_name(key)!r}, ext_modules=mypycify({files!r}, group_name={group_name(key)!r}),"
                 " script_args=['build_ext', '--inplace'])\n")
        env = dict(os.environ, CFLAGS=f"{os.environ.get('CFLAGS', '')} {CFLAGS}".strip())
        proc = subprocess.run([sys.executable, "-c", setup], cwd=work, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            return None, f"mypyc failed: {(proc.stdout + proc.stderr).strip()[-1500:]}"
        out = Path(tmp) / "out"
        (out / "modelmath").mkdir(parents=True)
        suffix = sysconfig.get_config_var("EXT_SUFFIX")
        for m in COMPILED_MODULES:
            shutil.copy2(work / "modelmath" / f"{m}{suffix}", out / "modelmath" / f"{m}{suffix}")
        shutil.copy2(work / f"{group_name(key)}__mypyc{suffix}", out / f"{group_name(key)}__mypyc{suffix}")
        check = ("import importlib, sys; sys.path.insert(0, sys.argv[1]); "
                 f"[importlib.import_module('modelmath.' + m) for m in {COMPILED_MODULES!r}]; "
                 "import modelmath.blocks as b; assert b.__file__.endswith(sys.argv[2]), b.__file__")
        shutil.copytree(package, out / "check" / "modelmath", ignore=shutil.ignore_patterns("__pycache__"))
        for m in COMPILED_MODULES:
            shutil.copy2(out / "modelmath" / f"{m}{suffix}", out / "check" / "modelmath")
        shutil.copy2(out / f"{group_name(key)}__mypyc{suffix}", out / "check")
        proc = subprocess.run([sys.executable, "-c", check, str(out / "check"), suffix], capture_output=True, text=True)
        shutil.rmtree(out / "check")
        if proc.returncode != 0:
            return None, f"the compiled modules do not import: {proc.stderr.strip()[-1500:]}"
        (out / _DONE).write_text(f"{key}\n{' '.join(COMPILED_MODULES)}\n")
        try:
            out.rename(final)
        except OSError:   # another build put the same key there first
            if not (final / _DONE).is_file():
                raise
    return final, ""
