"""This process's `modelmath`: the mypyc-compiled modules of exactly its sources when they exist, else Python.

The analysis, the bench's monolithic run, the tests and the FMUs loaded into this interpreter (they share
its `sys.modules`, `fmus.share_modelmath`) all import one `modelmath`. `activate`, run when
`orchestration.analysis` is first imported and by `fmus.share_modelmath` before the FMUs load (not by the
`orchestration` package itself: the generic engine imports no model math), gives that package the compiled modules a build left in the
cache (components/native.py) for the current bytes of every ``modelmath/*.py``: it hashes the sources,
and only a folder compiled from that same hash is used, placed first on ``modelmath.__path__`` (the
compiled folder holds extension modules only; `params`, `interfaces` and ``__init__`` come from the
sources; every compiled module is imported then, so none is imported later from a hash the sources no longer
have). No compiled folder for these sources (never built, or a source edited since the last build),
``SSMR_COSIM_PURE_PYTHON=1``, or `modelmath` imported before either: pure Python. The first
process after an edit therefore runs Python; `ssmr-cosim build` (or any run that rebuilds stale FMUs)
compiles the new sources for the processes after it.
"""
from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import logging
import os
import sys
import sysconfig
from pathlib import Path

from .components import component_module

__all__ = ["activate", "mode"]

logger = logging.getLogger(__name__)


def mode() -> str:
    """"compiled" if this process's `modelmath.blocks` is an extension module, else "python". Activates first
    (`activate`): asked before anything had imported `modelmath`, importing it here would fix the process on
    pure Python (the bench asked first and its monolithic run, after it, ran pure Python)."""
    activate()
    import modelmath.blocks
    return "compiled" if modelmath.blocks.__file__.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES)) \
        else "python"


def activate() -> str | None:
    """Import `modelmath` with the compiled modules of its current sources first on its path, if any.

    Returns the compiled folder used, or None (pure Python; `modelmath` is then left to the ordinary
    import). A no-op when `modelmath` is already imported. Any failure leaves pure Python, logged.
    """
    if "modelmath" in sys.modules:
        return None
    try:
        native = component_module("native.py")
        if native is None or os.environ.get(native.PURE_PYTHON_ENV) == "1":
            return None
        spec = importlib.util.find_spec("modelmath")
        if spec is None or not spec.submodule_search_locations:
            return None
        folder = native.lookup(Path(list(spec.submodule_search_locations)[0]))
        if folder is None:
            return None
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
        return None
    logger.debug("modelmath: compiled modules from %s", folder)
    return folder
