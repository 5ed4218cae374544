"""The Linux loader of the SSMR FMUs: compiled at build time, it makes them load in hosts that are not Python.

pythonfmu 0.7's export library (binaries/linux64/<id>.so) calls the CPython C API but is not linked to libpython,
so a C host (a compliance checker, Simulink, OMEdit, tests/c_host/host.c) had to be started with
LD_PRELOAD=libpython and PYTHONHOME. `install_loader` renames that library to binaries/linux64/<id>_pythonfmu.so
and puts in its place a small C library (components/loader/fmi2_loader.c, compiled here with the system C
compiler) that, at the first fmi2Instantiate, finds a CPython (one already in the process, else the file named by
SSMR_COSIM_LIBPYTHON, else the building interpreter's libpython recorded here), gives it its home if it starts
it, loads the pythonfmu library and forwards every fmi2* call to it. See the C file and docs/interop.md.

What the FMU needs is also written, for people, to resources/ssmr_python.txt (the loader does not read it: the
paths are compiled in).
"""
from __future__ import annotations

import functools
import importlib.util
import os
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path
from typing import NamedTuple
from xml.etree import ElementTree as ET

__all__ = ["LOADER_SOURCES", "LIBPYTHON_VARIABLE", "PYTHON_RECORD_FILE", "RecordedPython", "recorded_python",
           "find_compiler", "compile_loader", "install_loader"]

LOADER_SOURCES = (Path(__file__).resolve().parent / "loader" / "fmi2_loader.c",)
LIBPYTHON_VARIABLE = "SSMR_COSIM_LIBPYTHON"
PYTHON_RECORD_FILE = "ssmr_python.txt"
_COMPILERS = ("cc", "gcc", "clang")
_BINARIES = "binaries/linux64/"


class RecordedPython(NamedTuple):
    """The CPython an FMU built here needs in a host that has none: the building interpreter's.

    Attributes
    ----------
    libpython : str
        Full path of its shared libpython ("" if it has none: a statically linked Python).
    soname : str
        That library's soname (e.g. "libpython3.11.so.1.0"), to find it if a host already loaded it.
    home : str
        Its base prefix (`sys.base_prefix`), the PYTHONHOME of an interpreter the loader starts.
    """

    libpython: str
    soname: str
    home: str


def recorded_python() -> RecordedPython:
    """The running interpreter's shared libpython, its soname and its base prefix.

    The runtime file LIBDIR/INSTSONAME (libpython3.11.so.1.0) is preferred to LIBDIR/LDLIBRARY (the
    libpython3.11.so link of the development files, absent where those are not installed).
    """
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    soname = sysconfig.get_config_var("INSTSONAME") or ""
    candidates = [sysconfig.get_config_var(k) or "" for k in ("INSTSONAME", "LDLIBRARY")]
    libpython = next((str(Path(libdir, name)) for name in candidates
                      if libdir and ".so" in name and Path(libdir, name).is_file()), "")
    return RecordedPython(libpython, soname if ".so" in soname else "", sys.base_prefix)


def find_compiler() -> list[str]:
    """The C compiler command: $CC if set (it may carry options), else the first of cc, gcc, clang on PATH.

    Raises
    ------
    RuntimeError
        If none is found; the message names what was tried.
    """
    env = os.environ.get("CC", "").strip()
    tried = [f"$CC={env!r}"] if env else []
    if env:
        command = shlex.split(env)
        if shutil.which(command[0]):
            return command
    for name in _COMPILERS:
        if shutil.which(name):
            return [name]
    tried += [f"{name} on PATH" for name in _COMPILERS]
    raise RuntimeError("no C compiler found to build the FMUs' Linux loader (components/loader/fmi2_loader.c); "
                       f"tried {', '.join(tried)}. Install one (Debian: apt-get install gcc) or set CC to its "
                       "command")


def _c_string(text: str) -> str:
    """`text` as a C string literal (bytes outside printable ASCII, quotes and backslashes as octal escapes)."""
    out = []
    for byte in text.encode():
        ch = chr(byte)
        out.append(ch if 32 <= byte < 127 and ch not in '"\\?' else f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def _fmi2_headers() -> Path | None:
    """fmpy's copy of the FMI 2.0 headers (the loader then checks its signatures against them), if installed."""
    spec = importlib.util.find_spec("fmpy")
    if spec is None or not spec.origin:
        return None
    headers = Path(spec.origin).parent / "c-code"
    return headers if (headers / "fmi2FunctionTypes.h").is_file() else None


@functools.cache
def compile_loader(python: RecordedPython | None = None, compiler: tuple[str, ...] | None = None) -> bytes:
    """Compile components/loader/fmi2_loader.c for `python` (default: `recorded_python()`); the .so's bytes.

    Parameters
    ----------
    python : RecordedPython, optional
        The CPython compiled into the loader.
    compiler : tuple of str, optional
        The compiler command (default: `find_compiler()`).

    Raises
    ------
    RuntimeError
        If no compiler is found or the compilation fails (with the compiler's output).
    """
    python = python or recorded_python()
    command = list(compiler or find_compiler())
    with tempfile.TemporaryDirectory(prefix="ssmr_loader_") as tmp:
        config = Path(tmp, "ssmr_python_config.h")
        config.write_text("".join(f"#define SSMR_{name} {_c_string(value)}\n" for name, value in
                                  (("LIBPYTHON", python.libpython), ("PYTHON_SONAME", python.soname),
                                   ("PYTHONHOME", python.home))))
        out = Path(tmp, "loader.so")
        headers = _fmi2_headers()
        command += ["-std=c11", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra", "-Werror",
                    "-Wl,--no-undefined", *([f"-I{headers}"] if headers else []), "-include", str(config),
                    str(LOADER_SOURCES[0]), "-o", str(out), "-ldl", "-lpthread"]
        try:
            proc = subprocess.run(command, capture_output=True, text=True)
        except OSError as exc:
            raise RuntimeError(f"the C compiler {command[0]!r} could not be run: {exc}") from exc
        if proc.returncode != 0:
            raise RuntimeError(f"compiling the FMU loader failed ({shlex.join(command)}):\n{proc.stderr[-3000:]}")
        return out.read_bytes()


def _model_identifier(description: bytes) -> str:
    node = ET.fromstring(description).find("CoSimulation")
    if node is None or not node.get("modelIdentifier"):
        raise ValueError("modelDescription.xml has no <CoSimulation modelIdentifier=...>: not a co-simulation FMU")
    return node.get("modelIdentifier")


def install_loader(fmu: Path | str, python: RecordedPython | None = None) -> None:
    """Rewrite the FMU `fmu` in place: its Linux pythonfmu library behind the loader.

    binaries/linux64/<id>.so becomes <id>_pythonfmu.so, the loader compiled for `python` (default: this
    interpreter) becomes <id>.so, and resources/ssmr_python.txt says which Python the FMU needs. Nothing is done
    when not running on Linux (the compiler would not build a linux64 library) or when the FMU has no Linux binary.

    Parameters
    ----------
    fmu : Path or str
        A co-simulation FMU as pythonfmu built it (rewritten through a temporary file beside it, then renamed).
    python : RecordedPython, optional
        The CPython recorded in the loader (default: `recorded_python()`, the building interpreter's).

    Raises
    ------
    ValueError
        If the FMU is not a co-simulation FMU or already has the loader.
    RuntimeError
        If the loader cannot be compiled (see `compile_loader`).
    """
    fmu = Path(fmu)
    if not sys.platform.startswith("linux"):
        return
    with zipfile.ZipFile(fmu) as zin:
        names = zin.namelist()
        model_id = _model_identifier(zin.read("modelDescription.xml"))
        library, renamed = f"{_BINARIES}{model_id}.so", f"{_BINARIES}{model_id}_pythonfmu.so"
        if library not in names:
            return
        if renamed in names:
            raise ValueError(f"{fmu}: already has the loader ({renamed} exists)")
        python = python or recorded_python()
        loader = compile_loader(python)
        record = (f"# The CPython this FMU's Linux loader loads when the host has none (informational: the paths are"
                  f" compiled into {library}). Override with {LIBPYTHON_VARIABLE}=/path/to/libpython3.11.so.\n"
                  f"libpython={python.libpython}\nsoname={python.soname}\nhome={python.home}\n")
        tmp = fmu.with_name(f".{fmu.name}.loader.tmp")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
            for item in zin.infolist():
                data = zin.read(item.filename)
                if item.filename == library:
                    original = zipfile.ZipInfo(renamed, item.date_time)
                    original.compress_type, original.external_attr = item.compress_type, item.external_attr
                    zout.writestr(original, data)
                    shim = zipfile.ZipInfo(library, item.date_time)
                    shim.compress_type, shim.external_attr = item.compress_type, item.external_attr
                    zout.writestr(shim, loader)
                else:
                    zout.writestr(item, data)
            info = zipfile.ZipInfo(f"resources/{PYTHON_RECORD_FILE}", zin.getinfo(library).date_time)
            info.compress_type = zipfile.ZIP_DEFLATED
            zout.writestr(info, record)
    tmp.replace(fmu)
