"""Import `modelmath` preferring its compiled modules, falling back to the .py files (logged).

An FMU built with a C compiler carries mypyc-compiled modules (``<module>.cpython-311-...so``) beside
the ``.py`` files of ``resources/modelmath/`` (components/native.py); the import system prefers an
extension module to the source of the same name. This module imports every law module once, so that
an extension which does not load in this interpreter (another libc, a damaged file) is replaced by
its ``.py`` source, and says which it used: `MODE` and a log record of logger ``fmukit``. An extension
built for another Python version is not even considered by that Python (its file suffix names the
version): the ``.py`` is used, and logged too. In a process that imported `modelmath` already (an
importer written in Python: the FMUs share its modules), that copy is used as it is.
"""
from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import logging
import sys
from pathlib import Path

__all__ = ["LAW_MODULES", "MODE", "import_modelmath"]

logger = logging.getLogger("fmukit")

LAW_MODULES = ("params", "interfaces", "records", "kinematics", "friction", "transform", "drive", "integrate",
               "reference", "motor_law", "kinematic_law", "dynamics", "dynamic_law", "blocks")
"""Every modelmath module, leaves first: each imports only modules before it."""
MODE = "unknown"
"""What `import_modelmath` found: "compiled", "python" or "mixed" (some compiled, some not)."""


def _is_compiled(module) -> bool:
    return any(str(getattr(module, "__file__", "") or "").endswith(s) for s in importlib.machinery.EXTENSION_SUFFIXES)


def _load_source(name: str, folder: Path):
    """Import modelmath.<name> from its .py file (the extension beside it did not load)."""
    spec = importlib.util.spec_from_file_location(f"modelmath.{name}", folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[spec.name]
        raise
    setattr(sys.modules["modelmath"], name, module)
    return module


def import_modelmath() -> str:
    """Import every modelmath module (compiled where it loads, else its .py); return and set `MODE`."""
    global MODE
    import modelmath
    folder = Path(modelmath.__file__).parent
    compiled = []
    for name in LAW_MODULES:
        try:
            module = importlib.import_module(f"modelmath.{name}")
        except ImportError as exc:
            if not (folder / f"{name}.py").is_file():
                raise
            logger.warning("modelmath.%s: the compiled module does not load (%s); using %s.py", name, exc, name)
            module = _load_source(name, folder)
        compiled.append(_is_compiled(module))
    MODE = "compiled" if all(compiled[2:]) else "mixed" if any(compiled) else "python"
    shipped = sorted(f.name for f in folder.glob("*.so"))
    if MODE != "compiled" and shipped:
        logger.info("modelmath runs as Python here (%s): the compiled modules shipped (%s) are not for this "
                    "interpreter (%s)", MODE, ", ".join(shipped), importlib.machinery.EXTENSION_SUFFIXES[0])
    else:
        logger.debug("modelmath runs %s (from %s)", MODE, folder)
    return MODE
