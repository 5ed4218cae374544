"""This process's `modelmath`: compiled or pure Python, chosen once by `use_model_math` at program start.

The analysis, the bench's monolithic run, the tests and the FMUs loaded into this interpreter (they share
its `sys.modules`, `fmus.share_modelmath`) all import one `modelmath`. Which one is decided by one explicit
call, `use_model_math`, made before anything imports `modelmath`: the command line makes it first thing
(`orchestration.cli.main`), a program using the Python API makes it itself, a sweep's worker processes make the
client's choice (`orchestration.sweep.engine.FmuPlugin`), the test suite in tests/conftest.py. Importing a
module never switches: a process that makes no call imports the sources, pure Python.

``"compiled"`` (or ``"auto"`` when a build exists) gives the package the modules a build compiled by mypyc
into the user cache (components/native.py; `orchestration.usercache`, kind ``compiled``) for the current
bytes of every ``modelmath/*.py``: only a folder compiled from that same hash is used, placed first on
``modelmath.__path__`` (the compiled folder holds extension modules only; `params`, `interfaces` and
``__init__`` come from the sources; every compiled module is imported then, so none is imported later from a
hash the sources no longer have). No compiled folder for these sources (never built, or a source edited
since the last build) or ``SSMR_COSIM_PURE_PYTHON=1``: ``"auto"`` gives pure Python. The first process after
an edit therefore runs Python; `ssmr-cosim build` (or any run that rebuilds stale FMUs) compiles the new
sources for the processes after it, and bounds the cache (`after_build`).
"""
from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import logging
import sys
import sysconfig
from pathlib import Path

from . import usercache
from .components import component_module
from .engine.errors import ConfigError

__all__ = ["KINDS", "use_model_math", "mode", "cache_folder", "after_build"]

logger = logging.getLogger(__name__)

KINDS = ("auto", "compiled", "python")
"""What `use_model_math` takes: the compiled modules if built (else Python), the compiled ones or an error,
or pure Python."""
_chosen: str | None = None
"""The choice this process made ("compiled" or "python"), None before `use_model_math`."""


def cache_folder() -> Path:
    """The folder of the compiled model math: the user cache's kind ``compiled`` (one folder per source key)."""
    return usercache.folder("compiled")


def _sources() -> Path | None:
    """The folder of the `modelmath` sources this process imports (not imported here), or None."""
    spec = importlib.util.find_spec("modelmath") if "modelmath" not in sys.modules else sys.modules["modelmath"].__spec__
    return Path(spec.origin).parent if spec is not None and spec.origin else None


def _built() -> tuple[Path | None, str]:
    """(the compiled folder of the current sources, "") or (None, why there is none)."""
    native = component_module("native.py")
    sources = _sources()
    if native is None or sources is None:
        return None, "the FMU sources (components/native.py) or modelmath are not installed"
    if native.pure_python_requested():
        return None, f"{native.PURE_PYTHON_ENV}=1"
    folder = native.lookup(sources, cache_folder())
    return (folder, "") if folder is not None else (None, "no build of the current sources in the cache "
                                                          f"{cache_folder()} (`ssmr-cosim build` compiles them)")


def _loaded() -> str:
    import modelmath.blocks
    return "compiled" if modelmath.blocks.__file__.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES)) \
        else "python"


def use_model_math(kind: str = "auto") -> str:
    """Choose this process's `modelmath`, once, before anything imports it.

    Parameters
    ----------
    kind : {"auto", "compiled", "python"}
        ``"auto"``: the compiled modules of the current sources if a build left them in the user cache, else
        pure Python; ``"compiled"``: those or an error; ``"python"``: the sources.

    Returns
    -------
    str
        ``"compiled"`` or ``"python"``: what the process runs from now on. A later call returns the same
        (``"auto"`` accepts either).

    Raises
    ------
    ConfigError
        If `kind` is unknown; if ``"compiled"`` is asked and there is no build of the current sources; if
        `modelmath` was imported before the first call (the choice would be the import order's); or if a
        later call asks for the other kind.
    """
    global _chosen
    if kind not in KINDS:
        raise ConfigError(f"model math {kind!r}: expected one of {', '.join(KINDS)}")
    if _chosen is not None:
        if kind not in ("auto", _chosen):
            raise ConfigError(f"model math {kind!r} asked, but this process already runs {_chosen} model math "
                              "(use_model_math chooses once, at program start)")
        return _chosen
    if "modelmath" in sys.modules:
        raise ConfigError("modelmath was imported before use_model_math() chose compiled or pure Python: call it "
                          "at program start, before anything imports modelmath")
    folder, why = (None, "pure Python asked") if kind == "python" else _built()
    if folder is None and kind == "compiled":
        raise ConfigError(f"compiled model math asked, but {why}")
    if folder is not None and not _activate(folder):
        if kind == "compiled":
            raise ConfigError(f"compiled model math asked, but the modules in {folder} do not load (see the log)")
        folder = None
    if folder is None:
        importlib.import_module("modelmath")
    _chosen = _loaded()
    logger.debug("modelmath: %s%s", _chosen, f" from {folder}" if folder is not None else f" ({why})")
    return _chosen


def mode() -> str:
    """"compiled" if this process's `modelmath.blocks` is an extension module, else "python" (also before any
    choice: what importing it would give). Never imports or chooses anything."""
    if _chosen is not None:
        return _chosen
    return _loaded() if "modelmath" in sys.modules else "python"


def _activate(folder: Path) -> bool:
    """Import `modelmath` with `folder`'s compiled modules first on its path; False (nothing imported, logged)
    if they do not load."""
    try:
        native = component_module("native.py")
        spec = importlib.util.find_spec("modelmath")
        suffix = sysconfig.get_config_var("EXT_SUFFIX")
        group = native.group_name(folder.name) + "__mypyc"
        if group not in sys.modules:
            lib = importlib.util.spec_from_file_location(group, folder / f"{group}{suffix}")
            sys.modules[group] = importlib.util.module_from_spec(lib)
            lib.loader.exec_module(sys.modules[group])
        package = importlib.util.module_from_spec(spec)
        package.__path__.insert(0, str(folder / "modelmath"))
        sys.modules["modelmath"] = package
        spec.loader.exec_module(package)
        for name in native.COMPILED_MODULES:   # all now: no later import can meet sources edited since the hash
            importlib.import_module(f"modelmath.{name}")
    except Exception as exc:  # pure Python is always correct; say why it is used
        logger.warning("modelmath runs as Python: the compiled modules did not load (%r)", exc)
        for name in [n for n in sys.modules if n == "modelmath" or n.startswith("modelmath.")]:
            del sys.modules[name]
        return False
    usercache.touch(folder)      # a use: the cache's eviction keeps it longer
    return True


def after_build() -> list[Path]:
    """After a build compiled (or reused) the model math: mark the current sources' folder used and bound the
    user cache (`usercache.evict`, that folder last). Returns the entries removed."""
    folder, _ = _built()
    if folder is not None:
        usercache.touch(folder)
    return usercache.evict(keep=folder)
